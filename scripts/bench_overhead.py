"""
Learning steps/s of SelfReflectAC (its defaults, the paper's configuration, the policy actor without and
with layer norm, the latter also by the eager step the compiled one replaced) against stock SB3 A2C
(default n_steps=5) on the same world.

All learn for the same number of environment steps in one process, alternating, several times;
the script prints each run, the medians and their ratios (target: SelfReflectAC / A2C >= 1.0).

    python scripts/bench_overhead.py --steps 5000 --repeats 5
"""

import argparse
import statistics
import sys
import time

import gymnasium as gym
import torch as th
from stable_baselines3 import A2C

import sb3_selfreflect.envs  # noqa: F401  (registers the ids)
from sb3_selfreflect import SelfReflectAC, SelfReflectionCallback, paper_hyperparameters
from sb3_selfreflect.experiments.results import add_result_arguments, publish
from sb3_selfreflect.experiments.sweep import positive_int

ENV_ID = "GridHoming-v0"
# The grid world with returns in (0, 1), so that the paper's sigmoid critic learns too (docs/ALGORITHM.md).
ENV_KWARGS = dict(step_reward=0.07)
LAYER_NORM_POLICY = {"policy_kwargs": {"actor_output": "policy", "layer_norm": True}}
SELFREFLECT = {
    "SelfReflectAC": {},
    "SelfReflectAC (paper)": paper_hyperparameters(),
    "SelfReflectAC (policy actor)": {"policy_kwargs": {"actor_output": "policy"}},
    "SelfReflectAC (policy actor, layer norm)": LAYER_NORM_POLICY,
    "SelfReflectAC (policy actor, layer norm, eager step)": LAYER_NORM_POLICY,
}


class EagerStepSelfReflectAC(SelfReflectAC):
    """The policy actor's step by tensor operations, as before the compiled step: what the latter gains."""

    def _bind_compiled_step(self) -> None:
        self._compiled_step = None


def steps_per_second(algo: str, steps: int, seed: int) -> float:
    env = gym.make(ENV_ID, **ENV_KWARGS)
    if algo in SELFREFLECT:
        algorithm = EagerStepSelfReflectAC if "eager step" in algo else SelfReflectAC
        model = algorithm("BlendedPolicy", env, seed=seed, **SELFREFLECT[algo])
        callback = SelfReflectionCallback()
    else:
        model = A2C("MlpPolicy", env, seed=seed, device="cpu")
        callback = None
    start = time.perf_counter()
    model.learn(steps, callback=callback)
    return steps / (time.perf_counter() - start)


def parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=positive_int, default=5000)
    parser.add_argument("--repeats", type=positive_int, default=5)
    parser.add_argument("--threads", type=positive_int, default=1, help="torch threads (1: what a small net wants)")
    add_result_arguments(parser, "Speed: SelfReflectAC against SB3 A2C")
    return parser


def main() -> None:
    args = parser().parse_args()
    th.set_num_threads(args.threads)
    rates: dict[str, list[float]] = {name: [] for name in [*SELFREFLECT, "A2C"]}
    print(f"command: python {' '.join(sys.argv)}")
    for repeat in range(args.repeats):
        for algo in rates:
            rates[algo].append(steps_per_second(algo, args.steps, seed=repeat))
            print(f"repeat {repeat}  {algo:40s} {rates[algo][-1]:8.0f} steps/s")
    medians = {algo: statistics.median(values) for algo, values in rates.items()}
    print(f"\n{ENV_ID}, {args.steps} learning steps, {args.repeats} repeats, torch threads {args.threads}")
    for algo, median in medians.items():
        print(f"  {algo:40s} median {median:8.0f} steps/s  (min {min(rates[algo]):.0f}, max {max(rates[algo]):.0f})")
    table = [
        "| learner | steps/s (median, min–max) | ratio to A2C (median, min–max) |",
        "|---|---|---|",
        f"| A2C | {medians['A2C']:.0f} ({min(rates['A2C']):.0f}–{max(rates['A2C']):.0f}) | – |",
    ]
    for name in SELFREFLECT:
        ratios = [s / a for s, a in zip(rates[name], rates["A2C"])]
        ratio = f"{statistics.median(ratios):.2f} ({min(ratios):.2f}–{max(ratios):.2f})"
        print(f"  ratio {name} / A2C: median {ratio}")
        rate = f"{medians[name]:.0f} ({min(rates[name]):.0f}–{max(rates[name]):.0f})"
        table.append(f"| {name} | {rate} | {ratio} |")
    publish(
        args,
        "\n".join(table),
        f"{ENV_ID}, {args.steps} learning steps a run, {args.repeats} repeats, torch threads {args.threads}; the "
        "learners alternate in one process, so the ratio compares them on the same machine at the same moment.",
    )


if __name__ == "__main__":
    main()
