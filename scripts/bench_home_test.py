"""
The home test alone (``sb3_selfreflect.vision.home_test``), on the protocol's world and features:
for each world seed, the features fitted as the protocol fits them (``fit_features``), the
near-miss views an operator takes (:func:`near_miss_poses`, inside no wall), and held-out poses
that neither fit nor calibrate anything:

1. by distance ring from home (0-0.2, 0.2-0.4, 0.4-0.5, 0.5-0.6, 0.6-1.0, > 1.0 m), random
   headings: the share of views the test calls home (targets: 0 beyond 0.6 m, <= 0.5 % at 0.4-0.6 m);
2. the same rings facing the poster within 30 degrees (where a learner that drives at the poster
   stops);
3. found at home: from poses within 0.3 m of home facing within 30 degrees of the poster, the
   share from which the test says home at once or after at most 3 noise-free actions of the
   learner's own (forward, left, right), and the mean fewest actions.

Each test is compared on the same views: the paper's (DeepNRB >= 0.97 against the goal views),
the threshold calibrated on the near misses against the goal views, and the shipped test
(``fit_home_test`` with ``FeatureFit``'s defaults: calibrated against the home views).

    python scripts/bench_home_test.py --seeds 5 --json docs/results/home_test.json
"""

import argparse
import itertools
import json
import sys
from dataclasses import replace
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch

import sb3_selfreflect.envs  # noqa: F401  (registers VisualHoming-v0)
from sb3_selfreflect.envs.homing.visual_homing import VisualHomingEnv
from sb3_selfreflect.experiments.sweep import positive_int
from sb3_selfreflect.vision.features import DeepNRBFeatures
from sb3_selfreflect.vision.home_test import HomeTest
from sb3_selfreflect.vision.simulated import FeatureFit, fit_features, fit_home_test, views_at

RINGS: tuple[tuple[float, float], ...] = ((0, 0.2), (0.2, 0.4), (0.4, 0.5), (0.5, 0.6), (0.6, 1.0), (1.0, np.inf))


def held_out_poses(
    world: VisualHomingEnv, rng: np.random.Generator, n: int, ring: tuple[float, float], facing: float | None
) -> np.ndarray:
    """``n`` free poses in ``ring`` metres of home; random headings, or within ``facing`` degrees of the poster."""
    hx, hy, _ = world.spec_arena.home
    half = world.spec_arena.size / 2 - world.robot.spec.radius
    poster = (hx, world.spec_arena.size / 2)
    poses: list[tuple[float, float, float]] = []
    while len(poses) < n:
        if np.isfinite(ring[1]):
            radius, angle = np.sqrt(rng.uniform(ring[0] ** 2, ring[1] ** 2)), rng.uniform(0, 2 * np.pi)
            x, y = hx + radius * np.cos(angle), hy + radius * np.sin(angle)
        else:
            x, y = rng.uniform(-half, half, 2)
        if not ring[0] <= np.hypot(x - hx, y - hy) < ring[1]:
            continue
        heading = (
            rng.uniform(-np.pi, np.pi)
            if facing is None
            else np.arctan2(poster[1] - y, poster[0] - x) + np.deg2rad(rng.uniform(-facing, facing))
        )
        if not world.robot.place(x, y, heading):
            poses.append((x, y, heading))
    return np.array(poses)


def fewest_actions(
    world: VisualHomingEnv, features: DeepNRBFeatures, tests: dict[str, HomeTest], pose: np.ndarray
) -> dict[str, int | None]:
    """:return: per test, the fewest noise-free actions (0-3) after which it says home from ``pose``, or None"""
    found: dict[str, int | None] = dict.fromkeys(tests)
    for length in range(4):
        for actions in itertools.product(range(3), repeat=length):
            world.robot.place(*pose)
            for action in actions:
                world.robot.move(*world.motion.displacement(action))
            codes = features.codes(world.camera())
            for name, test in tests.items():
                if found[name] is None and test(test.score(features, codes))[0]:
                    found[name] = length
        if all(v is not None for v in found.values()):
            break
    return found


def run_seed(seed: int, per_ring: int, reach_poses: int) -> dict[str, Any]:
    env = gym.make("VisualHoming-v0", terminate_on_success=False)
    env.reset(seed=seed)
    world = env.unwrapped
    assert isinstance(world, VisualHomingEnv)
    fit = FeatureFit()
    features = fit_features(world, fit, seed)
    tests = {
        "paper 0.97": HomeTest(),
        "calibrated": fit_home_test(world, replace(fit, home_views=None), features),
        "home views": fit_home_test(world, fit, features),
    }
    rng = np.random.default_rng(10_000 + seed)
    rings: dict[str, Any] = {}
    for kind, facing in (("random heading", None), ("facing the poster", 30.0)):
        for ring in RINGS:
            poses = held_out_poses(world, rng, per_ring, ring, facing)
            codes = features.codes(views_at(world, poses)[0])
            rings[f"{kind} {ring[0]}-{ring[1]}"] = {
                name: int(test(test.score(features, codes)).sum()) for name, test in tests.items()
            }
    home_poses = held_out_poses(world, rng, reach_poses, (0.0, 0.3), 30.0)
    reach = [fewest_actions(world, features, tests, pose) for pose in home_poses]
    env.close()
    return dict(
        seed=seed,
        thresholds={name: test.threshold for name, test in tests.items()},
        per_ring=per_ring,
        rings=rings,
        reach={name: [r[name] for r in reach] for name in tests},
    )


def summary(results: list[dict[str, Any]]) -> str:
    names = list(results[0]["thresholds"])
    lines = [
        "thresholds per seed: " + "; ".join(f"{n} {[round(r['thresholds'][n], 4) for r in results]}" for n in names)
    ]
    lines.append(f"{'views called home':32s}" + "".join(f"{n:>16s}" for n in names))
    for ring in results[0]["rings"]:
        total = sum(r["per_ring"] for r in results)
        cells = [sum(r["rings"][ring][n] for r in results) for n in names]
        lines.append(f"{ring:32s}" + "".join(f"{c:>7d} ({c / total:6.2%})" for c in cells))
    for name in names:
        found = [s for r in results for s in r["reach"][name]]
        reached = [s for s in found if s is not None]
        mean = f"{np.mean(reached):.2f}" if reached else "-"
        lines.append(
            f"found within 3 actions from {len(found)} poses <= 0.3 m, +-30 deg ({name}): "
            f"{len(reached)}/{len(found)} ({len(reached) / len(found):.1%}); at once {found.count(0)}; "
            f"mean fewest actions {mean}"
        )
    return "\n".join(lines)


def parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=positive_int, default=5, help="how many world seeds")
    parser.add_argument("--first-seed", type=int, default=0, help="the first world seed")
    parser.add_argument("--per-ring", type=positive_int, default=400, help="held-out views per ring and heading kind")
    parser.add_argument("--reach-poses", type=positive_int, default=60, help="poses near home for the 3-action search")
    parser.add_argument("--json", type=Path, default=None, help="write the per-seed results here")
    return parser


def main() -> None:
    args = parser().parse_args()
    torch.set_num_threads(1)
    print(f"command: python {' '.join(sys.argv)}", flush=True)
    results = []
    for seed in range(args.first_seed, args.first_seed + args.seeds):
        results.append(run_seed(seed, args.per_ring, args.reach_poses))
        print(f"seed {seed}: thresholds {results[-1]['thresholds']}", flush=True)
    print(summary(results))
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(results, indent=1))


if __name__ == "__main__":
    main()
