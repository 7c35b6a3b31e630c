"""
Where the time of one protocol seed goes: the paper's protocol as ``reproduce_paper.py`` runs it
(``run_protocol``), with wall-clock timers around the parts of a step and of the preparation.
Times are inclusive (a part's row holds the rows indented under it) and summed over the seed; the
timers add a few microseconds a call.

    python scripts/profile_protocol.py --seed 0
"""

import argparse
import sys
import tempfile
import time
from collections import defaultdict
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

from sb3_selfreflect.envs.homing.diff_drive import DiffDriveRobot
from sb3_selfreflect.envs.homing.visual_homing import VisualHomingEnv
from sb3_selfreflect.experiments import protocol
from sb3_selfreflect.experiments.protocol import EpisodeRecorder, ProtocolConfig, run_protocol
from sb3_selfreflect.experiments.results import add_result_arguments, publish
from sb3_selfreflect.selfreflect_ac import SelfReflectAC, SelfReflectionCallback
from sb3_selfreflect.selfreflect_ac.traces import EligibilityTrace
from sb3_selfreflect.vision import simulated
from sb3_selfreflect.vision.features import DeepNRBFeatures
from sb3_selfreflect.vision.home_test import HomeTest
from sb3_selfreflect.vision.patch_autoencoder import PatchAutoencoder
from sb3_selfreflect.vision.visual_goal import VisualGoalWrapper

# (label, depth, owner, attribute): the parts timed, in the table's order.
PARTS: tuple[tuple[str, int, Any, str], ...] = (
    ("camera renders, all (steps, resets, the identification's views)", 0, DiffDriveRobot, "camera_image"),
    ("preparation: goal views, exploration, feature fit", 0, protocol, "fit_features"),
    ("exploration walk (renders included)", 1, simulated, "explore"),
    ("patch autoencoder fit", 1, PatchAutoencoder, "fit"),
    ("home test: its views, near misses, calibration", 0, protocol, "fit_home_test"),
    ("learning step (SelfReflectAC)", 0, SelfReflectAC, "_learning_step"),
    ("the wrapped world's step", 1, VisualGoalWrapper, "step"),
    ("VisualHoming-v0 step (physics, reflex, ground truth, its render)", 2, VisualHomingEnv, "step"),
    ("codes: normalisation, convolution, pooling", 2, DeepNRBFeatures, "codes"),
    ("radial-basis features and DeepNRB", 2, DeepNRBFeatures, "from_codes"),
    ("home test score", 2, HomeTest, "score"),
    ("act: Q-values and the gradients of the chosen one", 1, SelfReflectAC, "_act_with_gradients"),
    ("trace resets", 2, EligibilityTrace, "reset"),
    ("update: TD error, traces, weights", 1, SelfReflectAC, "_update"),
    ("value of the next state", 1, SelfReflectAC, "_value"),
    ("acting average", 1, SelfReflectAC, "_update_average"),
    ("reflection callback's step", 1, SelfReflectionCallback, "on_step"),
    ("episode recorder's step", 1, EpisodeRecorder, "on_step"),
    ("logging (SB3 logger, TensorBoard)", 1, SelfReflectAC, "dump_logs"),
)


@contextmanager
def timers(totals: dict[str, list[float]]) -> Iterator[None]:
    """Wrap each part of :data:`PARTS` with a timer adding to ``totals[label]`` = [seconds, calls]."""
    saved = []
    for label, _, owner, attribute in PARTS:
        original = getattr(owner, attribute)
        saved.append((owner, attribute, original))

        def timed(*args: Any, _original: Callable = original, _label: str = label, **kwargs: Any) -> Any:
            start = time.perf_counter()
            try:
                return _original(*args, **kwargs)
            finally:
                totals[_label][0] += time.perf_counter() - start
                totals[_label][1] += 1

        setattr(owner, attribute, timed)
    try:
        yield
    finally:
        for owner, attribute, original in reversed(saved):
            setattr(owner, attribute, original)


def parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seed", type=int, default=0, help="the protocol's seed")
    add_result_arguments(parser, "Profile: one protocol seed")
    return parser


def main() -> None:
    args = parser().parse_args()
    totals: dict[str, list[float]] = defaultdict(lambda: [0.0, 0])
    with tempfile.TemporaryDirectory() as out, timers(totals):
        started = time.perf_counter()
        result = run_protocol(ProtocolConfig(seed=args.seed), out, verbose=False)
        total = time.perf_counter() - started
    steps = sum(record["length"] for record in result["records"])
    training = sum(record["length"] for record in result["records"] if record["learned"])
    lines = [
        f"seed {args.seed}: {total:.1f} s, {steps} steps ({training} of them learning), "
        f"preparation {result['seconds']['preparation']:.1f} s",
        "",
        "| part | seconds | calls | ms a call | share of the seed |",
        "|---|---|---|---|---|",
    ]
    for label, depth, _, _ in PARTS:
        seconds, calls = totals[label]
        indent = "· " * depth
        per_call = f"{seconds / calls * 1e3:.3f}" if calls else "–"
        lines.append(f"| {indent}{label} | {seconds:.2f} | {calls} | {per_call} | {seconds / total:.1%} |")
    table = "\n".join(lines)
    print(f"command: python {' '.join(sys.argv)}")
    print(table)
    publish(args, table)


if __name__ == "__main__":
    main()
