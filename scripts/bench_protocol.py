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
from sb3_selfreflect.experiments.protocol import REFLECTION_PRESET, ProtocolConfig, protocol_world, run_protocol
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
from sb3_selfreflect.vision.home_test import HOME_VIEWS
from sb3_selfreflect.vision.simulated import FeatureFit

# The first home views (beside home over 60 degrees) and near misses from 0.45 m: the reach of the
# home test bench, and 12 false stops in 350 protocol episodes.
FIRST_HOME_VIEWS: dict[str, Any] = dict(
    near_miss_radii=(0.45, 0.55, 0.7),
    home_views=(asdict(HOME_VIEWS[0]), asdict(HOME_VIEWS[1]), {**asdict(HOME_VIEWS[2]), "spread": 60.0, "n": 7}),
)


def reflection(**changes: Any) -> dict[str, Any]:
    """The protocol's reflection (:data:`REFLECTION_PRESET`) with ``changes``."""
    return {**REFLECTION_PRESET, **changes}


VARIANTS: dict[str, dict[str, Any]] = {
    # The protocol's SelfReflectAC: the constructor's defaults (Watkins's Q(λ), accumulating traces)
    # on the paper's reward mix, ε 0.05 from the start, reflecting by replay and rewinding
    # (REFLECTION_PRESET), in the protocol's world (the robot's reflex on). A variant's "world"
    # entry overrides the world's keywords; the rows of the results page name the commit they ran at.
    "SelfReflectAC (reflect + rewind)": {},
    "SelfReflectAC, no reflection": dict(reflection_kwargs=None),
    # The world without the robot's reactive behaviour: a bump is only penalised.
    "SelfReflectAC, no reflex": dict(world=dict(reflex=None)),
    # The reflex's side rules beside the default coin.
    "SelfReflectAC, reflex turns away": dict(world=dict(reflex=dict(side="away"))),
    "SelfReflectAC, reflex turns to the freer side": dict(world=dict(reflex=dict(side="freer"))),
    "SelfReflectAC, reflect only": dict(reflection_kwargs=reflection(allow_rewind=False)),
    "SelfReflectAC, rewind only": dict(reflection_kwargs=reflection(allow_reflect=False)),
    # The defaults' traces accumulate; the paper's are conjugate.
    "SelfReflectAC, conjugate traces": dict(algo_kwargs=dict(trace_mode="conjugate")),
    # The paper's stage 1 without reflection (episodes 1-9).
    "SelfReflectAC, no reflection before episode 10": dict(reflection_kwargs=reflection(reflect_after=9)),
    # The pooled maps h_f(s) beside the similarities in the feature vector.
    "SelfReflectAC, pooled codes": dict(fit=dict(feature_kwargs=dict(include_codes=True))),
    # The first home test: 5 goal views over +-15 deg at 3 distances (15; the default 54).
    "SelfReflectAC, 15 goal views": dict(fit=dict(n_goal_views=5, goal_view_distances=(-0.1, 0.0, 0.15))),
    # A touch sensor: a bump bit after the features.
    "SelfReflectAC, bump feature": dict(observe_bumps=True),
    # The paper's configuration (sigmoid units and critic, conjugate traces, ε from 0.3) on the
    # shifted reward, reflecting as the paper does (eq. 17).
    "SelfReflectAC, paper configuration": dict(paper_configuration=True, reflection_kwargs={}),
    # The paper's layers: the actor reads the features directly (no hidden layers), the class
    # scripts/imitate_oracle.py shows can get home.
    "SelfReflectAC, linear actor": dict(algo_kwargs=dict(policy_kwargs=dict(net_arch=[]))),
    # Learning aside, the policy class can get home (scripts/imitate_oracle.py): is 30 episodes the limit?
    "SelfReflectAC, 150 training episodes": dict(training_episodes=150),
    # How a good episode is learned again: the paper's eq. 17 (its learning traces re-added, the
    # protocol's default before issue 41), replay with 1 or 5 sweeps (the default 3), self-imitation
    # (towards the episode's own return, where above the value); and a rewind that keeps what the
    # bumps taught.
    "SelfReflectAC, paper's reflection": dict(reflection_kwargs={}),
    "SelfReflectAC, replay x1": dict(reflection_kwargs=reflection(replay_sweeps=1)),
    "SelfReflectAC, replay x5": dict(reflection_kwargs=reflection(replay_sweeps=5)),
    "SelfReflectAC, self-imitation": dict(reflection_kwargs=reflection(replay_sweeps=1, replay_target="return")),
    "SelfReflectAC, self-imitation x3": dict(reflection_kwargs=reflection(replay_target="return")),
    "SelfReflectAC, replay, rewind keeps bumps": dict(reflection_kwargs=reflection(rewind_keeps_bumps=True)),
    # Which good episodes are reflected on: from the first success on (the first two episodes
    # have nothing to compare with), only an episode as short as the shortest yet (the paper's:
    # the second-shortest), or compared with the last 5 episodes only (the paper's §III window,
    # which also rewinds a late long episode).
    "SelfReflectAC, early reflection": dict(reflection_kwargs=reflection(reflect_early_successes=True)),
    "SelfReflectAC, early reflection, replay x5": dict(
        reflection_kwargs=reflection(reflect_early_successes=True, replay_sweeps=5)
    ),
    "SelfReflectAC, reflect on new bests": dict(reflection_kwargs=reflection(reflect_rank=1)),
    "SelfReflectAC, reflection window 5": dict(reflection_kwargs=reflection(history_window=5)),
    # Stage 1: ε falling from 1.0, 0.3 or 0.1 over the 30 training episodes instead of 0.05 from the
    # start (1.0 with the paper's reflection: the protocol's default before issue 41).
    "SelfReflectAC, epsilon from 1.0": dict(algo_kwargs=dict(exploration_initial_eps=1.0)),
    "SelfReflectAC, no reflection, epsilon from 1.0": dict(
        reflection_kwargs=None, algo_kwargs=dict(exploration_initial_eps=1.0)
    ),
    "SelfReflectAC, paper's reflection, epsilon from 1.0": dict(
        reflection_kwargs={}, algo_kwargs=dict(exploration_initial_eps=1.0)
    ),
    "SelfReflectAC, epsilon from 0.3": dict(algo_kwargs=dict(exploration_initial_eps=0.3)),
    "SelfReflectAC, no reflection, epsilon from 0.3": dict(
        reflection_kwargs=None, algo_kwargs=dict(exploration_initial_eps=0.3)
    ),
    # Longer or shorter eligibility traces than the default λ 0.8: how far back the first
    # episodes' step costs and goal reward reach.
    "SelfReflectAC, lambda 0.95": dict(algo_kwargs=dict(trace_lambda=0.95)),
    "SelfReflectAC, no reflection, lambda 0.95": dict(reflection_kwargs=None, algo_kwargs=dict(trace_lambda=0.95)),
    "SelfReflectAC, lambda 0.6": dict(algo_kwargs=dict(trace_lambda=0.6)),
    "SelfReflectAC, no reflection, lambda 0.6": dict(reflection_kwargs=None, algo_kwargs=dict(trace_lambda=0.6)),
    "SelfReflectAC, epsilon from 0.1": dict(algo_kwargs=dict(exploration_initial_eps=0.1)),
    "SelfReflectAC, no reflection, epsilon from 0.1": dict(
        reflection_kwargs=None, algo_kwargs=dict(exploration_initial_eps=0.1)
    ),
    # A stricter home test than the paper's 0.97 (false stops pass it 0.4-0.6 m from home).
    "SelfReflectAC, goal threshold 0.98": dict(fit=dict(near_miss_radii=None, home_views=None, home_threshold=0.98)),
    # The paper's home test: DeepNRB against the goal views passes 0.97.
    "SelfReflectAC, paper's home test": dict(fit=dict(near_miss_radii=None, home_views=None)),
    "SelfReflectAC, no reflection, paper's home test": dict(
        reflection_kwargs=None, fit=dict(near_miss_radii=None, home_views=None)
    ),
    # The threshold calibrated on the near-miss views, against the goal views only (no home views).
    "SelfReflectAC, calibrated home test": dict(fit=dict(home_views=None)),
    "SelfReflectAC, no reflection, calibrated home test": dict(reflection_kwargs=None, fit=dict(home_views=None)),
    "SelfReflectAC, first home views": dict(fit=FIRST_HOME_VIEWS),
    "SelfReflectAC, no reflection, first home views": dict(reflection_kwargs=None, fit=FIRST_HOME_VIEWS),
    "SB3 A2C": dict(algo="a2c", reflection_kwargs=None),
    "SB3 PPO": dict(algo="ppo", reflection_kwargs=None),
}


def variant_config(name: str, seed: int, world: dict[str, Any]) -> ProtocolConfig:
    """The protocol run of variant ``name``: its settings over the protocol's defaults, on ``world``."""
    settings = dict(VARIANTS[name])
    world = {**world, **settings.pop("world", {})}
    fit = FeatureFit(**settings.pop("fit", {}))
    return ProtocolConfig(seed=seed, env_kwargs=world, fit=fit, **settings)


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
