"""
One runner for the benchmarks' many (variant, seed) jobs: on Ray when the ``cluster`` extra is
installed (a local Ray started in-process, or a running cluster joined by ``address``), else on a
local process pool; the same jobs and results either way.

Each job's result is one JSON file under ``out``, written atomically by the job itself, so a crash
of the driver, a worker or a node keeps every finished job; a re-run skips the jobs whose file is
there. A job that raises is reported with its traceback (and its traceback is written beside the
results) while the others go on.
"""

import argparse
import hashlib
import importlib.util
import json
import os
import sys
import traceback
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from tqdm.auto import tqdm

from sb3_selfreflect.common.checkpoints import write_atomically

BACKENDS = ("auto", "ray", "process")


@dataclass(frozen=True)
class Job:
    """
    :param key: the job's name, unique in the sweep and usable as a relative path
        (``"a2c/seed_3"``); its result is ``<out>/<key>.json``
    :param kwargs: the keyword arguments of the sweep's function for this job (JSON-serialisable
        values keep the record readable, but any picklable value works)
    """

    key: str
    kwargs: dict[str, Any] = field(default_factory=dict)


@dataclass
class SweepResult:
    """
    :param results: every finished job's result by key, those of earlier runs included
    :param failures: the traceback of every job that raised or was lost, by key
    :param ran: the keys run this time (finished or failed), in the order they ended
    """

    results: dict[str, Any]
    failures: dict[str, str]
    ran: list[str]


def digest(configuration: Any) -> str:
    """
    A short stable name of a JSON-serialisable configuration, for job keys: results of another
    configuration then live under another key and never mix in on a re-run.
    """
    return hashlib.sha256(json.dumps(configuration, sort_keys=True).encode()).hexdigest()[:10]


def slug(name: str) -> str:
    """``name`` as one path component of a job key: letters and digits kept, the rest ``_``."""
    return "".join(c if c.isalnum() else "_" for c in name.lower()).strip("_")


def result_path(out: Path, key: str) -> Path:
    """Where the result of job ``key`` lives."""
    return Path(out) / f"{key}.json"


def failure_path(out: Path, key: str) -> Path:
    """Where the traceback of a failed job ``key`` is kept (removed when the job later succeeds)."""
    return Path(out) / f"{key}.failed.txt"


def run_job(function: Callable[..., Any], job: Job, out: str) -> tuple[str, bool, Any]:
    """
    Run one job where it lands (a pool process or a Ray worker) and write its result there.

    :return: (key, whether it finished, the result or the traceback)
    """
    try:
        result = function(**job.kwargs)
        write_atomically(result_path(Path(out), job.key), json.dumps(result, indent=1))
        failure_path(Path(out), job.key).unlink(missing_ok=True)
        return job.key, True, result
    except Exception:
        failed = traceback.format_exc()
        write_atomically(failure_path(Path(out), job.key), failed)
        return job.key, False, failed


def ray_available() -> bool:
    """Whether Ray (the ``cluster`` extra) is installed."""
    return importlib.util.find_spec("ray") is not None


def resolve_backend(backend: str, address: str | None) -> str:
    """
    :param backend: ``"auto"`` (Ray when installed), ``"ray"`` or ``"process"``
    :param address: a Ray cluster to join, which needs Ray
    :return: ``"ray"`` or ``"process"``
    :raises ValueError: for an unknown backend, or Ray asked for (or an address given) without Ray
    """
    if backend not in BACKENDS:
        raise ValueError(f"unknown sweep backend {backend!r}; expected one of {BACKENDS}")
    if backend == "process" and address is not None:
        raise ValueError("--address joins a Ray cluster; it cannot be used with the process backend")
    if backend == "auto":
        backend = "ray" if ray_available() or address is not None else "process"
    if backend == "ray" and not ray_available():
        raise ValueError("the Ray backend needs Ray: pip install 'sb3-selfreflect[cluster]'")
    return backend


def run_sweep(
    function: Callable[..., Any],
    jobs: Sequence[Job],
    out: Path,
    workers: int = 2,
    backend: str = "auto",
    address: str | None = None,
    progress: bool = True,
    on_result: Callable[[str, Any], None] | None = None,
) -> SweepResult:
    """
    Run every job whose result is not yet under ``out``.

    :param function: called as ``function(**job.kwargs)`` in a worker; returns the job's result
        (JSON-serialisable). A module-level function of an importable module or of the script run
        (Ray sends a script's functions by value, a forked pool inherits them). On Ray it runs in a
        fresh process that ran none of the script's imports, so it imports what it needs itself,
        e.g. ``import sb3_selfreflect.envs`` to register the environment ids
    :param jobs: the jobs; their keys must be unique
    :param out: the results directory; on a cluster, one every node can write and read (a shared
        file system), since each job writes its own result
    :param workers: parallel jobs on this machine (a joined Ray cluster schedules on its own CPUs)
    :param backend: ``"auto"``, ``"ray"`` or ``"process"`` (:func:`resolve_backend`)
    :param address: a Ray cluster to join (``"head-host:6379"``), else a local Ray is started
    :param progress: show a progress bar of the jobs done (on stderr)
    :param on_result: called on the driver with ``(key, result)`` as each job of this run finishes
    :return: the results (earlier and new), the failures and the keys run now
    """
    keys = [job.key for job in jobs]
    if len(set(keys)) != len(keys):
        raise ValueError(
            "sweep job keys must be unique; repeated: " + ", ".join(sorted({k for k in keys if keys.count(k) > 1}))
        )
    outside = [key for key in keys if not key or Path(key).is_absolute() or ".." in Path(key).parts]
    if outside:
        raise ValueError(f"sweep job keys must be relative paths inside the results directory: {outside[0]!r}")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    results = {
        job.key: json.loads(result_path(out, job.key).read_text()) for job in jobs if result_path(out, job.key).exists()
    }
    pending = [job for job in jobs if job.key not in results]
    chosen = resolve_backend(backend, address)
    failures: dict[str, str] = {}
    ran: list[str] = []
    bar = tqdm(
        total=len(jobs),
        initial=len(results),
        desc=f"jobs ({chosen})",
        unit="job",
        disable=not progress,
        file=sys.stderr,
    )
    outcomes = (
        _on_ray(function, pending, out, workers, address)
        if chosen == "ray"
        else _on_pool(function, pending, out, workers)
    )
    with bar:
        for key, finished, value in outcomes:
            ran.append(key)
            if finished:
                results[key] = value
                if on_result is not None:
                    on_result(key, value)
            else:
                failures[key] = value
                bar.write(f"job {key} failed:\n{value}", file=sys.stderr)
            bar.set_postfix_str(f"last: {key} {'done' if finished else 'FAILED'}", refresh=False)
            bar.update()
    return SweepResult(results, failures, ran)


def _on_pool(
    function: Callable[..., Any], jobs: Sequence[Job], out: Path, workers: int
) -> Iterator[tuple[str, bool, Any]]:
    if not jobs:
        return
    with ProcessPoolExecutor(max_workers=workers) as pool:
        running = {pool.submit(run_job, function, job, str(out)): job for job in jobs}
        while running:
            done, _ = wait(running, return_when=FIRST_COMPLETED)
            for future in done:
                job = running.pop(future)
                try:
                    yield future.result()
                except Exception:  # the worker process died (killed, out of memory): the pool is lost
                    yield job.key, False, traceback.format_exc()


def _on_ray(
    function: Callable[..., Any], jobs: Sequence[Job], out: Path, workers: int, address: str | None
) -> Iterator[tuple[str, bool, Any]]:
    if not jobs:
        return
    import ray

    with ExitStack() as stack:
        if not ray.is_initialized():
            if address is None:
                stack.enter_context(_ray_on_loopback())
                ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False)
            else:
                ray.init(address=address, log_to_driver=False)
            stack.callback(ray.shutdown)
        # Retries cover a lost worker or node; the job's own exceptions are caught in run_job.
        remote = ray.remote(num_cpus=1, max_retries=2)(run_job)
        function_ref = ray.put(function)
        running = {remote.remote(function_ref, job, str(out.resolve())): job for job in jobs}
        while running:
            done, _ = ray.wait(list(running), num_returns=1)
            for ref in done:
                job = running.pop(ref)
                try:
                    key, finished, value = ray.get(ref)
                except Exception:
                    yield job.key, False, traceback.format_exc()
                    continue
                if finished and not result_path(out, key).exists():
                    # The node that ran it does not share this file system: keep the result here too.
                    write_atomically(result_path(out, key), json.dumps(value, indent=1))
                yield key, finished, value


# Ray's switch for a Ray on one machine (meant for macOS and Windows): off, Ray takes loopback for
# the node's address and binds its servers to it. On (Linux's default), Ray replaces even 127.0.0.1
# (ray.init's _node_ip_address too) by the machine's network address and listens on every
# interface (ray._private.services.resolve_ip_for_localhost, Ray 2.61).
RAY_CLUSTERS_SWITCH = "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"


@contextmanager
def _ray_on_loopback() -> Iterator[None]:
    """While a local Ray starts and runs, nothing it starts listens or talks beyond loopback."""
    import ray._private.ray_constants as ray_constants

    saved = os.environ.get(RAY_CLUSTERS_SWITCH)
    os.environ[RAY_CLUSTERS_SWITCH] = "0"  # for the processes Ray starts, which read it at import
    ray_constants.ENABLE_RAY_CLUSTER = False  # read at import here too, and Ray may be imported already
    try:
        yield
    finally:
        if saved is None:
            del os.environ[RAY_CLUSTERS_SWITCH]
        else:
            os.environ[RAY_CLUSTERS_SWITCH] = saved
        ray_constants.ENABLE_RAY_CLUSTER = ray_constants.env_bool(
            RAY_CLUSTERS_SWITCH, not ray_constants.IS_WINDOWS_OR_OSX
        )


def positive_int(text: str) -> int:
    """An argparse type for a count (seeds, workers, steps): a whole number >= 1, else a usage error naming it."""
    return _whole_number(text, minimum=1)


def non_negative_int(text: str) -> int:
    """An argparse type for a count where 0 means none (e.g. ``--curve-every 0``): a whole number >= 0."""
    return _whole_number(text, minimum=0)


def _whole_number(text: str, minimum: int) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
    if value < minimum:
        raise argparse.ArgumentTypeError(f"{value} must be at least {minimum}")
    return value


def add_sweep_arguments(parser: argparse.ArgumentParser, workers: int = 2) -> None:
    """The runner's command-line flags, the same in every benchmark script."""
    parser.add_argument("--workers", type=positive_int, default=workers, help="parallel jobs on this machine")
    parser.add_argument(
        "--backend", choices=BACKENDS, default="auto", help="ray (when installed, the default) or a local process pool"
    )
    parser.add_argument("--address", default=None, help="join this Ray cluster (head-host:port) instead of a local Ray")


def report_failures(sweep: SweepResult) -> int:
    """Print a one-line summary of the failed jobs; return the exit status (0: none failed)."""
    if not sweep.failures:
        return 0
    print(
        f"{len(sweep.failures)} job(s) failed (tracebacks above and in <out>/<key>.failed.txt); "
        f"re-run the same command to retry them: {', '.join(sorted(sweep.failures))}",
        file=sys.stderr,
    )
    return 1
