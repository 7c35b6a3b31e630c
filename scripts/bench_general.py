"""
SelfReflectAC with its defaults on gymnasium's small discrete tasks, beside SB3's A2C, PPO and DQN
with theirs, at the same step budget: greedy success per seed, IQM with a 95 % bootstrap CI over
seeds, learning curves (greedy success at 10 points of training) as a PNG.

Deterministic tasks, a seed solved when every greedy episode succeeds: FrozenLake 4x4 and 8x8
(not slippery; sparse 0/1 goal), CliffWalking (−1 per step, −100 for the cliff, success: the goal
before the 200-step cap), CartPole (+1 per step, success: 5 greedy returns ≥ 195), GridHoming-v0
(this project's world, sparse 0/1 goal). Stochastic tasks, scored by the greedy success rate and
solved above a share of episodes: slippery FrozenLake 4x4 and 8x8 (200 episodes, ≥ 90 % of the
optimum), CliffWalking and GridHoming with sticky actions (p = 0.25; 100 episodes, ≥ 0.9), and
Acrobot (continuous observations, −1 per step; success: a return ≥ −100, 20 episodes, ≥ 0.9).
Budgets: ``TASKS``.

    python scripts/bench_general.py --seeds 10 --workers 2 --out runs/bench_general
    python scripts/bench_general.py --seeds 3 --algos SelfReflectAC --tasks FrozenLake-4x4 \\
        --kwargs '{"kappa": 2.0}'       # one variant's hyperparameters, for experiments

Jobs run on Ray when it is installed (``--address`` joins a cluster), else on a process pool
(docs/SCALING.md). Each run's result is written under ``--out/jobs/<configuration>/`` as it ends,
so the same command again runs only what is missing.
"""

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from sb3_selfreflect.experiments import statistics
from sb3_selfreflect.experiments.results import add_result_arguments, publish
from sb3_selfreflect.experiments.sweep import (
    Job,
    add_sweep_arguments,
    digest,
    non_negative_int,
    positive_int,
    report_failures,
    run_sweep,
    slug,
)
from sb3_selfreflect.experiments.tasks import LEARNERS, TASKS, greedy_rate, make_learner


def run_one(
    task_name: str, algo: str, seed: int, kwargs: dict[str, Any], reflection_kwargs: dict[str, Any]
) -> dict[str, Any]:
    """Train one (task, algorithm, seed) and evaluate it greedily at 10 points and at the end."""
    import torch as th
    from stable_baselines3.common.callbacks import BaseCallback

    import sb3_selfreflect.envs  # noqa: F401  (a Ray worker runs none of this script's imports: register the ids here)

    th.set_num_threads(1)
    task = TASKS[task_name]
    env, eval_env = task.make(), task.make()
    model, reflection = make_learner(algo, env, seed, kwargs, reflection_kwargs)
    curve: list[tuple[int, bool]] = []
    every = task.steps // 10

    class Curve(BaseCallback):
        def _on_step(self) -> bool:
            if self.num_timesteps % every == 0:
                curve.append((self.num_timesteps, greedy_rate(self.model, eval_env, task) >= task.min_success_rate))
            return True

    callbacks = [Curve()] + ([reflection] if reflection is not None else [])
    started = time.perf_counter()
    model.learn(task.steps, callback=callbacks)
    seconds = time.perf_counter() - started
    rate = greedy_rate(model, eval_env, task)
    success = rate >= task.min_success_rate
    return dict(task=task_name, algo=algo, seed=seed, success=success, rate=rate, curve=curve, seconds=seconds)


def summarise(runs: list[dict[str, Any]], tasks: list[str], algos: list[str]) -> str:
    """
    A markdown table: per task and algorithm, solved seeds and the IQM [95 % CI] over seeds of the
    score: solved or not (1/0) on a deterministic task, the greedy success rate on a stochastic one.
    """
    header = "| task | " + " | ".join(algos) + " |"
    lines = [header, "|" + "---|" * (len(algos) + 1)]
    for task in tasks:
        cells = []
        for algo in algos:
            cell = [r for r in runs if r["task"] == task and r["algo"] == algo]
            if not cell:
                cells.append("–")
                continue
            scores = [float(r["rate"] if TASKS[task].stochastic else r["success"]) for r in cell]
            solved = sum(bool(r["success"]) for r in cell)
            cells.append(f"{solved}/{len(cell)} · IQM {statistics.iqm(scores)}")
        optimum = f" (optimum {TASKS[task].optimum:.2f})" if TASKS[task].optimum else ""
        lines.append(f"| {task}{optimum} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def plot(runs: list[dict[str, Any]], tasks: list[str], algos: list[str], path: Path) -> None:
    """Mean greedy success over seeds against training steps, one panel per task."""
    from matplotlib.figure import Figure

    figure = Figure(figsize=(4 * len(tasks), 3.4))
    axes = figure.subplots(1, len(tasks), squeeze=False)[0]
    for axis, task in zip(axes, tasks):
        for algo in algos:
            curves = [r["curve"] for r in runs if r["task"] == task and r["algo"] == algo and r["curve"]]
            if curves:
                steps = [s for s, _ in curves[0]]
                axis.plot(steps, np.mean([[float(v) for _, v in c] for c in curves], axis=0), label=algo)
        axis.set_title(task)
        axis.set_xlabel("steps")
        axis.set_ylim(-0.05, 1.05)
    axes[0].set_ylabel("greedy success (share of seeds)")
    axes[-1].legend(fontsize=7)
    figure.tight_layout()
    figure.savefig(path, dpi=100)


def parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=positive_int, default=10)
    parser.add_argument("--first-seed", type=non_negative_int, default=0, help="seeds first-seed, first-seed + 1, ...")
    parser.add_argument("--tasks", nargs="*", default=list(TASKS), choices=list(TASKS))
    parser.add_argument("--algos", nargs="*", default=list(LEARNERS), choices=LEARNERS)
    parser.add_argument("--kwargs", type=json.loads, default={}, help="SelfReflectAC hyperparameters (JSON)")
    parser.add_argument("--reflection", type=json.loads, default={}, help="SelfReflectionCallback arguments (JSON)")
    parser.add_argument("--out", type=Path, default=Path("runs/bench_general"))
    add_sweep_arguments(parser)
    add_result_arguments(parser, "SelfReflectAC's defaults on gymnasium's small tasks")
    return parser


def main() -> None:
    args = parser().parse_args()
    out = args.out.resolve()
    print(f"command: python {' '.join(sys.argv)}", flush=True)
    # One folder per SelfReflectAC configuration, so that runs of different --kwargs never mix.
    config = json.dumps([args.kwargs, args.reflection], sort_keys=True)
    folder = digest([args.kwargs, args.reflection])
    jobs = [
        Job(
            f"{folder}/{task}/{slug(algo)}/seed_{seed}",
            dict(task_name=task, algo=algo, seed=seed, kwargs=args.kwargs, reflection_kwargs=args.reflection),
        )
        for task in args.tasks
        for algo in args.algos
        for seed in range(args.first_seed, args.first_seed + args.seeds)
    ]
    sweep = run_sweep(run_one, jobs, out / "jobs", args.workers, args.backend, args.address)
    runs = [dict(sweep.results[job.key], config=config) for job in jobs if job.key in sweep.results]
    record = dict(kwargs=args.kwargs, reflection=args.reflection, runs=runs)
    (out / "bench_general.json").write_text(json.dumps(record, indent=1))
    table = summarise(runs, args.tasks, args.algos)
    print(table)
    seconds = {a: np.median([r["seconds"] for r in runs if r["algo"] == a]) for a in args.algos}
    timing = "median seconds per run: " + ", ".join(f"{a} {s:.0f}" for a, s in seconds.items())
    print(timing)
    settings = f"SelfReflectAC's --kwargs {json.dumps(args.kwargs)}, --reflection {json.dumps(args.reflection)}. "
    publish(args, table, settings + "Cells: seeds solved · IQM [95 % CI] over seeds; " + timing + ".")
    plot(runs, args.tasks, args.algos, out / "bench_general_curves.png")
    print(f"wrote {out / 'bench_general.json'} and {out / 'bench_general_curves.png'}")
    sys.exit(report_failures(sweep))


if __name__ == "__main__":
    main()
