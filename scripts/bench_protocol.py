"""
The paper's protocol over many seeds, for SelfReflectAC, its ablations and SB3 baselines on the
same features and the same 30 training episodes. Reports cool-down success (ground truth), SPL
against the oracle and steps, with median, IQM and 95 % bootstrap confidence intervals.

    python scripts/bench_protocol.py --seeds 10 --workers 2 --out runs/bench_protocol

``--resume`` keeps the runs already under ``--out`` (each run's records are written as it ends).
"""

import argparse
import json
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
import torch as th

from sb3_selfreflect import EpisodeRecord
from sb3_selfreflect.experiments.protocol import ProtocolConfig, protocol_world, run_protocol
from sb3_selfreflect.experiments.statistics import bootstrap_ci, iqm

VARIANTS: dict[str, dict[str, Any]] = {
    "SelfReflectAC (conjugate, reflect + rewind)": {},
    "SelfReflectAC, no reflection": dict(reflection_kwargs=None),
    "SelfReflectAC, reflect only": dict(reflection_kwargs=dict(allow_rewind=False)),
    "SelfReflectAC, rewind only": dict(reflection_kwargs=dict(allow_reflect=False)),
    "SelfReflectAC, accumulating traces": dict(algo_kwargs=dict(trace_mode="accumulating")),
    "SB3 A2C": dict(algo="a2c", reflection_kwargs=None),
    "SB3 PPO": dict(algo="ppo", reflection_kwargs=None),
}


def run_one(job: tuple[str, int, str, dict[str, Any]]) -> dict[str, Any]:
    """Run one (variant, seed, world) in a worker process with one torch thread; its records stay on disk."""
    th.set_num_threads(1)
    name, seed, out, world = job
    config = ProtocolConfig(seed=seed, env_kwargs=world, **VARIANTS[name])
    result = run_protocol(config, Path(out) / f"{slug(name)}/seed_{seed}", False)
    return measures(name, seed, result)


def measures(name: str, seed: int, result: dict[str, Any]) -> dict[str, Any]:
    """The figures of one run, from its ``episodes.json`` document."""
    records = [EpisodeRecord.from_dict(r) for r in result["records"]]
    cooldown = [r for r in records if not r.learned]
    train = [r for r in records if r.learned]
    oracle = [r.end_info["oracle_steps"] for r in cooldown]
    spl = [r.success * o / max(o, r.length) for r, o in zip(cooldown, oracle)]
    return dict(
        variant=name,
        seed=seed,
        cooldown_success=float(np.mean([r.success for r in cooldown])),
        cooldown_spl=float(np.mean(spl)),
        cooldown_steps=[r.length for r in cooldown],
        cooldown_oracle=oracle,
        train_success=float(np.mean([r.success for r in train])),
        stages=[s["mean_steps"] for s in result["stages"]],
        seconds=result["seconds"]["total"],
    )


def slug(name: str) -> str:
    return "".join(c if c.isalnum() else "_" for c in name.lower()).strip("_")


def summarise(runs: list[dict[str, Any]]) -> list[dict[str, Any]]:
    rng = np.random.default_rng(0)
    rows = []
    for name in VARIANTS:
        mine = [r for r in runs if r["variant"] == name]
        if not mine:
            continue
        success = np.array([r["cooldown_success"] for r in mine])
        spl = np.array([r["cooldown_spl"] for r in mine])
        ratios = [s / o for r in mine for s, o in zip(r["cooldown_steps"], r["cooldown_oracle"]) if s < 500]
        rows.append(
            dict(
                variant=name,
                seeds=len(mine),
                success_iqm=iqm(success),
                success_ci=bootstrap_ci(success, iqm, rng),
                success_median=float(np.median(success)),
                spl_iqm=iqm(spl),
                spl_ci=bootstrap_ci(spl, iqm, rng),
                steps_over_oracle_median=float(np.median(ratios)) if ratios else None,
                train_success_median=float(np.median([r["train_success"] for r in mine])),
                stage_means=np.mean([r["stages"] for r in mine], axis=0).round(1).tolist(),
                seconds_median=float(np.median([r["seconds"] for r in mine])),
            )
        )
    return rows


def paired(runs: list[dict[str, Any]]) -> list[str]:
    """The full method's cool-down success minus each other variant's, seed by seed (same features)."""
    rng = np.random.default_rng(1)
    first = next(iter(VARIANTS))
    full = {r["seed"]: r["cooldown_success"] for r in runs if r["variant"] == first}
    lines = []
    for name in list(VARIANTS)[1:]:
        other = {r["seed"]: r["cooldown_success"] for r in runs if r["variant"] == name}
        seeds = sorted(set(full) & set(other))
        if not seeds:
            continue
        diff = np.array([full[seed] - other[seed] for seed in seeds])
        low, high = bootstrap_ci(diff, np.mean, rng)
        lines.append(
            f"{first} minus {name}: {diff.mean():+.2f} [{low:+.2f}, {high:+.2f}] over {len(seeds)} seeds "
            f"(better on {(diff > 0).sum()}, worse on {(diff < 0).sum()})"
        )
    return lines


def markdown(rows: list[dict[str, Any]]) -> str:
    lines = [
        "| variant | seeds | cool-down success IQM [95 % CI] | median | SPL IQM [95 % CI] | steps / oracle "
        "(successes, median) | training success (median) | stage means (steps) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        ratio = "–" if r["steps_over_oracle_median"] is None else f"{r['steps_over_oracle_median']:.2f}"
        lines.append(
            f"| {r['variant']} | {r['seeds']} | {r['success_iqm']:.2f} [{r['success_ci'][0]:.2f}, "
            f"{r['success_ci'][1]:.2f}] | {r['success_median']:.2f} | {r['spl_iqm']:.2f} [{r['spl_ci'][0]:.2f}, "
            f"{r['spl_ci'][1]:.2f}] | {ratio} | {r['train_success_median']:.2f} | "
            f"{' / '.join(f'{m:.0f}' for m in r['stage_means'])} |"
        )
    return "\n".join(lines)


def plot(rows: list[dict[str, Any]], path: Path) -> None:
    from matplotlib.figure import Figure

    figure = Figure(figsize=(12, 5))
    axes = figure.subplots(1, 2)
    positions = np.arange(len(rows))
    for axis, key, label in ((axes[0], "success", "cool-down success (IQM)"), (axes[1], "spl", "cool-down SPL (IQM)")):
        values = np.array([r[f"{key}_iqm"] for r in rows])
        low = values - np.array([r[f"{key}_ci"][0] for r in rows])
        high = np.array([r[f"{key}_ci"][1] for r in rows]) - values
        axis.bar(positions, values, yerr=[low, high], capsize=4, color="#7fa7d9")
        names = [r["variant"].replace("SelfReflectAC", "SRAC").replace(" (", "\n(") for r in rows]
        axis.set_xticks(positions, names, fontsize=7, rotation=30, ha="right")
        axis.set_ylim(0, 1.05)
        axis.set_ylabel(label)
    figure.suptitle("VisualHoming-v0, paper's protocol (30 training + 5 cool-down episodes), 95 % bootstrap CIs")
    figure.tight_layout()
    figure.savefig(path, dpi=110)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--out", type=Path, default=Path("runs/bench_protocol"))
    parser.add_argument("--variants", nargs="*", default=list(VARIANTS), help="a subset of the variants")
    parser.add_argument("--world", nargs="*", default=[], help="VisualHoming-v0 KEY=VALUE overrides: layout=block")
    parser.add_argument("--resume", action="store_true", help="keep runs already on disk under --out, run the rest")
    args = parser.parse_args()
    world = protocol_world(args.world)
    print(f"command: python {' '.join(sys.argv)}", flush=True)
    runs, jobs = [], []
    for name in args.variants:
        for seed in range(args.seeds):
            done = args.out / slug(name) / f"seed_{seed}" / "episodes.json"
            if args.resume and done.exists():
                runs.append(measures(name, seed, json.loads(done.read_text())))
            else:
                jobs.append((name, seed, str(args.out), world))
    args.out.mkdir(parents=True, exist_ok=True)
    print(f"{len(runs)} runs on disk, {len(jobs)} to run", flush=True)
    with ProcessPoolExecutor(max_workers=args.workers) as pool:
        for run in pool.map(run_one, jobs):
            runs.append(run)
            print(
                f"{run['variant']:45s} seed {run['seed']:2d}: cool-down success {run['cooldown_success']:.2f} "
                f"SPL {run['cooldown_spl']:.2f} steps {run['cooldown_steps']} (oracle {run['cooldown_oracle']}) "
                f"training success {run['train_success']:.2f} [{run['seconds']:.0f} s]",
                flush=True,
            )
    rows = summarise(runs)
    (args.out / "summary.json").write_text(json.dumps(dict(runs=runs, rows=rows), indent=2))
    plot(rows, args.out / "bench_protocol.png")
    print()
    print(markdown(rows))
    print("\npaired cool-down success differences, mean [95 % CI]:")
    print("\n".join(paired(runs)))
    print(f"\nwrote {args.out / 'summary.json'} and {args.out / 'bench_protocol.png'}")


if __name__ == "__main__":
    main()
