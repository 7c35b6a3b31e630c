"""Torch's thread count for a block of work whose numbers must not depend on the machine."""

from collections.abc import Iterator
from contextlib import contextmanager

import torch as th


@contextmanager
def torch_threads(n: int = 1) -> Iterator[None]:
    """
    Run the block with torch on ``n`` threads, then give the caller's count back. A reduction split
    over threads adds in another order, so a fit or a run of many steps drifts apart with the
    number of threads (the patch autoencoder's filters by 2e-3 after 1500 steps, one thread against
    two): on one thread the same seed gives the same numbers on every machine.

    :param n: threads
    """
    if n < 1:
        raise ValueError(f"n={n!r} must be >= 1 thread")
    saved = th.get_num_threads()
    th.set_num_threads(n)
    try:
        yield
    finally:
        th.set_num_threads(saved)
