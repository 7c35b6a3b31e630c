"""
The paper's protocol over many seeds, for SelfReflectAC, its ablations and SB3 baselines on the
same features and the same 30 training episodes. Reports cool-down success (ground truth), SPL
against the oracle and steps, with median, IQM and 95 % stratified bootstrap confidence intervals,
paired differences (cool-down success, training steps) and probabilities of improvement between
variants (rliable), and performance profiles.

    python scripts/bench_protocol.py --seeds 10 --workers 2 --out runs/bench_protocol
    python scripts/bench_protocol.py --seeds 20 --variants "SelfReflectAC (reflect + rewind)" \
        "SelfReflectAC, no reflection" --pairs "SelfReflectAC (reflect + rewind)" "SelfReflectAC, no reflection"
    python scripts/bench_protocol.py --seeds 10 --address head-host:6379 --out /shared/bench_protocol

Jobs run on Ray when it is installed (``--address`` joins a cluster), else on a process pool
(docs/SCALING.md). Each run's result is written under ``--out/jobs`` as it ends (its records under
``--out/records``), keyed by the world and the variant's settings; the same command again runs
only the runs that are missing (resume after a crash), and another world or setting runs anew.
"""

import argparse
import json
import sys
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from sb3_selfreflect import EpisodeRecord
from sb3_selfreflect.experiments import statistics
from sb3_selfreflect.experiments.protocol import protocol_world, run_protocol
from sb3_selfreflect.experiments.results import add_result_arguments, publish
from sb3_selfreflect.experiments.sweep import (
    Job,
    add_sweep_arguments,
    digest,
    positive_int,
    report_failures,
    run_sweep,
    slug,
)
from sb3_selfreflect.experiments.variants import VARIANTS, variant_config


def run_one(name: str, seed: int, records: str, world: dict[str, Any]) -> dict[str, Any]:
    """Run one (variant, seed, world) in a worker; its records go to ``records``."""
    config = variant_config(name, seed, world)
    result = run_protocol(config, records, False)
    return dict(measures(name, seed, result), world=config.env_kwargs)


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
        # The paper: home in 35 of 35 episodes, "a desired orientation" (home in view) in 80 %.
        orientation=float(np.mean([bool(r.end_info["orientation_ok"]) for r in records])),
        stages=[s["mean_steps"] for s in result["stages"]],
        # How fast it learns: the steps of all its training episodes.
        train_steps=sum(r.length for r in train),
        # Training and cool-down: episodes that stopped away from home (the home test passed there),
        # and episodes that hit the step cap.
        false_stops=sum(not r.success and r.length < result["config"]["max_episode_steps"] for r in records),
        capped=sum(r.length >= result["config"]["max_episode_steps"] for r in records),
        episodes=len(records),
        home_threshold=result.get("home_threshold"),
        seconds=result["seconds"]["total"],
    )


def load_run(job: Job) -> dict[str, Any]:
    """
    A finished job's figures, from its records rather than its stored result: a result written by
    an earlier version of this script (fewer measures) still counts in full.
    """
    name, seed = job.kwargs["name"], job.kwargs["seed"]
    result = json.loads((Path(job.kwargs["records"]) / "episodes.json").read_text())
    return dict(measures(name, seed, result), world=variant_config(name, seed, job.kwargs["world"]).env_kwargs)


def summarise(runs: list[dict[str, Any]]) -> list[dict[str, Any]]:
    rows = []
    for name in VARIANTS:
        mine = [r for r in runs if r["variant"] == name]
        if not mine:
            continue
        success = np.array([r["cooldown_success"] for r in mine])
        spl = np.array([r["cooldown_spl"] for r in mine])
        ratios = [s / o for r in mine for s, o in zip(r["cooldown_steps"], r["cooldown_oracle"]) if s < 500]
        # A cool-down episode ends home, at the step cap, or in a false stop (DeepNRB passed the goal
        # threshold away from home): successes are the episodes that ended before the cap at home.
        ended = sum(s < 500 for r in mine for s in r["cooldown_steps"])
        homes = round(sum(r["cooldown_success"] * len(r["cooldown_steps"]) for r in mine))
        episodes = sum(len(r["cooldown_steps"]) for r in mine)
        success_iqm, spl_iqm = statistics.iqm(success), statistics.iqm(spl)
        rows.append(
            dict(
                variant=name,
                seeds=len(mine),
                success_iqm=success_iqm.point,
                success_ci=success_iqm[1:],
                success_median=float(np.median(success)),
                spl_iqm=spl_iqm.point,
                spl_ci=spl_iqm[1:],
                steps_over_oracle_median=float(np.median(ratios)) if ratios else None,
                train_success_median=float(np.median([r["train_success"] for r in mine])),
                orientation_median=float(np.median([r["orientation"] for r in mine])),
                stage_means=np.mean([r["stages"] for r in mine], axis=0).round(1).tolist(),
                cooldown_episodes=episodes,
                at_cap=episodes - ended,
                false_stops=ended - homes,
                all_false_stops=sum(r.get("false_stops", 0) for r in mine),
                all_capped=sum(r.get("capped", 0) for r in mine),
                all_episodes=sum(r.get("episodes", 0) for r in mine),
                seconds_median=float(np.median([r["seconds"] for r in mine])),
            )
        )
    return rows


def paired(runs: list[dict[str, Any]], pairs: list[tuple[str, str]]) -> list[str]:
    """
    For each pair (A, B), seed by seed (same world, same features): A's cool-down success minus
    B's, with the probability that a run of A scores above a run of B, and A's training steps
    minus B's (below 0: A learns faster).
    """
    by_variant: dict[str, dict[int, dict[str, Any]]] = {}
    for run in runs:
        by_variant.setdefault(run["variant"], {})[run["seed"]] = run
    lines = []
    for first, name in pairs:
        seeds = sorted(set(by_variant.get(first, {})) & set(by_variant.get(name, {})))
        if not seeds:
            continue
        mine, theirs = ([by_variant[v][seed] for seed in seeds] for v in (first, name))
        success = [np.array([r["cooldown_success"] for r in side]) for side in (mine, theirs)]
        steps = [np.array([r["train_steps"] for r in side], dtype=float) for side in (mine, theirs)]
        gain = statistics.paired_difference(*success)
        improvement = statistics.probability_of_improvement(*success)
        faster = statistics.paired_difference(*steps)
        lines.append(
            f"{first} minus {name}, over {len(seeds)} seeds: cool-down success {gain.point:+.2f} "
            f"[{gain.low:+.2f}, {gain.high:+.2f}] (better on {(success[0] > success[1]).sum()}, worse on "
            f"{(success[0] < success[1]).sum()}), P(improvement) {improvement}; training steps "
            f"{faster.point:+.0f} [{faster.low:+.0f}, {faster.high:+.0f}] (ratio {steps[0].sum() / steps[1].sum():.2f})"
        )
    return lines


def markdown(rows: list[dict[str, Any]]) -> str:
    lines = [
        "| variant | seeds | cool-down success IQM [95 % CI] | median | SPL IQM [95 % CI] | steps / oracle "
        "(successes, median) | at the cap | false stops | training success (median) | home in view at the end "
        "(median) | stage means (steps) | all episodes: false stops, at the cap |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        ratio = "–" if r["steps_over_oracle_median"] is None else f"{r['steps_over_oracle_median']:.2f}"
        lines.append(
            f"| {r['variant']} | {r['seeds']} | {r['success_iqm']:.2f} [{r['success_ci'][0]:.2f}, "
            f"{r['success_ci'][1]:.2f}] | {r['success_median']:.2f} | {r['spl_iqm']:.2f} [{r['spl_ci'][0]:.2f}, "
            f"{r['spl_ci'][1]:.2f}] | {ratio} | {r['at_cap']}/{r['cooldown_episodes']} | "
            f"{r['false_stops']}/{r['cooldown_episodes']} | {r['train_success_median']:.2f} | "
            f"{r['orientation_median']:.2f} | "
            f"{' / '.join(f'{m:.0f}' for m in r['stage_means'])} | "
            f"{r['all_false_stops']}, {r['all_capped']} of {r['all_episodes']} |"
        )
    return "\n".join(lines)


def plot(rows: list[dict[str, Any]], runs: list[dict[str, Any]], path: Path) -> None:
    from matplotlib.figure import Figure

    figure = Figure(figsize=(17, 5))
    axes = figure.subplots(1, 3)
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
    success = {r["variant"]: [run["cooldown_success"] for run in runs if run["variant"] == r["variant"]] for r in rows}
    statistics.plot_performance_profiles(success, np.linspace(0, 1, 21), axes[2], "cool-down success (τ)")
    axes[2].set_title("performance profiles: share of seeds above τ")
    figure.suptitle("VisualHoming-v0, paper's protocol (30 training + 5 cool-down episodes), 95 % bootstrap CIs")
    figure.tight_layout()
    figure.savefig(path, dpi=110)


def parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=positive_int, default=10)
    parser.add_argument("--out", type=Path, default=Path("runs/bench_protocol"))
    parser.add_argument(
        "--variants",
        nargs="*",
        default=list(VARIANTS),
        choices=list(VARIANTS),
        metavar="VARIANT",
        help="a subset of the variants: " + "; ".join(VARIANTS),
    )
    parser.add_argument("--world", nargs="*", default=[], help="VisualHoming-v0 KEY=VALUE overrides: layout=block")
    parser.add_argument(
        "--pairs",
        nargs="*",
        default=None,
        metavar="VARIANT",
        help="variants to compare seed by seed, two at a time: A B [C D ...] (default: the first against each other)",
    )
    add_sweep_arguments(parser)
    add_result_arguments(parser, "The paper's protocol, 10 seeds: SelfReflectAC beside its ablations and SB3")
    return parser


def main() -> None:
    args = parser().parse_args()
    if args.pairs is None:
        pairs = [(args.variants[0], name) for name in args.variants[1:]]
    elif len(args.pairs) % 2 or not set(args.pairs) <= set(VARIANTS):
        raise SystemExit(f"--pairs needs known variants, two at a time; got {args.pairs}")
    else:
        pairs = list(zip(args.pairs[::2], args.pairs[1::2]))
    world = protocol_world(args.world)
    print(f"command: python {' '.join(sys.argv)}", flush=True)
    out = args.out.resolve()
    jobs = []
    for name in args.variants:
        # Keyed by the whole configuration the variant runs (its settings over the protocol's and
        # the feature fit's defaults, and the world): a changed default is a new run, not a stale one.
        settings = asdict(variant_config(name, 0, world))
        del settings["seed"]
        folder = f"{slug(name)}_{digest(settings)}"
        for seed in range(args.seeds):
            records = str(out / "records" / folder / f"seed_{seed}")
            jobs.append(Job(f"{folder}/seed_{seed}", dict(name=name, seed=seed, records=records, world=world)))

    def show(key: str, run: dict[str, Any]) -> None:
        print(
            f"{run['variant']:45s} seed {run['seed']:2d}: cool-down success {run['cooldown_success']:.2f} "
            f"SPL {run['cooldown_spl']:.2f} steps {run['cooldown_steps']} (oracle {run['cooldown_oracle']}) "
            f"training success {run['train_success']:.2f} [{run['seconds']:.0f} s]",
            flush=True,
        )

    sweep = run_sweep(run_one, jobs, out / "jobs", args.workers, args.backend, args.address, on_result=show)
    runs = [load_run(job) for job in jobs if job.key in sweep.results]
    rows = summarise(runs)
    (out / "summary.json").write_text(json.dumps(dict(runs=runs, rows=rows), indent=2))
    plot(rows, runs, out / "bench_protocol.png")
    table = markdown(rows)
    differences = "\n".join(
        ["Paired differences, mean [95 % CI], and probability of improvement:", "", *paired(runs, pairs)]
    )
    print(f"\n{table}\n\n{differences}")
    publish(args, table, differences)
    print(f"\nwrote {out / 'summary.json'} and {out / 'bench_protocol.png'}")
    sys.exit(report_failures(sweep))


if __name__ == "__main__":
    main()
