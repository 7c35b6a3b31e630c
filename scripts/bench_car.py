"""
SonarCar with stock SB3 A2C: (1) raw steps/s with random actions, on a fixed map and on random
maps with resets; (2) A2C wall-clock for 10K steps; (3) success on 20 held-out random maps (seeds
never drawn in training) after training with the shipped a2c.yml, per training seed; (4) the
U-trap family (SonarCarUTrap-v0): success on 20 held-out U-trap maps per training seed, for A2C,
A2C on 4 stacked frames (rl-zoo3's ``frame_stack``) and RecurrentPPO (sb3-contrib), with their
SonarCarUTrap-v0 entries of the shipped zoo_configs. Writes learning curves and trajectory pictures.

    python scripts/bench_car.py --seeds 10 --u-seeds 10 --out runs/bench_car
    python scripts/bench_car.py --only u_family --u-seeds 10 --out runs/bench_car
    python scripts/bench_car.py --only held_out --seeds 20 --held-out-env observe_turning=true --out runs/bench_car
    python scripts/bench_car.py --only u_family --u-learners RecurrentPPO --u-env depth_curriculum=100 --out runs/u
    python scripts/bench_car.py --only u_family --u-learners RecurrentPPO --curve-every 100000 --out runs/u

``--held-out-env``/``--u-env`` change the world (its keywords: more sonars, the distance, the
turning, the curriculum; docs/WORLDS.md) and ``--held-out-hyper``/``--u-hyper`` the learner's
hyperparameters, on top of the zoo entry. The seeds below 0.90 have their failed held-out episodes
drawn in ``<out>/<world>_failures.png``. ``--curve-every N`` evaluates on the held-out maps every N
training steps as well (``<out>/<world>_held_out_curves.png``).

Training jobs run on Ray when it is installed (``--address`` joins a cluster), else on a process
pool (docs/SCALING.md); each job's result is written under ``--out/jobs`` as it ends, under a
digest of the configuration it trains with, so the same command again trains only what is missing
and a changed configuration is trained anew.
"""

import argparse
import json
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from sb3_selfreflect.envs.car.sonar_car import RANDOM_MAP_SEEDS
from sb3_selfreflect.experiments.keywords import key_values
from sb3_selfreflect.experiments.sweep import (
    Job,
    add_sweep_arguments,
    digest,
    non_negative_int,
    positive_int,
    report_failures,
    run_sweep,
)
from sb3_selfreflect.experiments.zoo import (
    CAR_LEARNERS,
    ZOO_CONFIGS,
    build_model,
    effective_entry,
    evaluate_on_maps,
    zoo_entry,
)

ROOT = Path(__file__).resolve().parents[1]
HELD_OUT = [RANDOM_MAP_SEEDS[1] + i for i in range(20)]
SECTIONS = ("speed", "held_out", "u_family")


def reference_success(policy: str, env_id: str, env_kwargs: dict[str, Any], map_seeds: list[int], seed: int) -> float:
    """Success of a policy that learns nothing, one episode per map: what a learner must beat."""
    rng = np.random.default_rng(seed)
    successes = []
    for map_seed in map_seeds:
        env = gym.make(env_id, **{**env_kwargs, "map_seed": map_seed})
        angle = len(env.unwrapped.sonar_angles)  # the angle to the target follows the sonars
        obs, info = env.reset(seed=0)
        done = False
        while not done:
            if policy == "random":
                action = int(rng.integers(3))
            else:  # steer toward the target, blind to walls: turn while it lies more than 10 degrees off
                off = float(obs[angle]) * 180.0
                action = 1 if off > 10.0 else 2 if off < -10.0 else 0
            obs, _, terminated, truncated, info = env.step(action)
            done = terminated or truncated
        successes.append(bool(info["is_success"]))
    return float(np.mean(successes))


def train_and_evaluate(
    variant: str,
    algo: str,
    algo_file: str,
    env_id: str,
    seed: int,
    map_seeds: list[int],
    frame_stack: int | None,
    env_overrides: dict[str, Any] | None = None,
    hyper_overrides: dict[str, Any] | None = None,
    deterministic: bool = True,
    curve_every: int = 0,
) -> dict[str, Any]:
    """
    Train one seed of a zoo entry and evaluate it on ``map_seeds``.

    :param curve_every: also evaluate on ``map_seeds`` every this many steps while training (0:
        never), into ``held_out_curve``; the evaluations act greedily, so the training is the same
        with or without them, and their time is not counted in ``seconds``. Each sees the policy
        of the rollout under way, before its update (the last point is one update short of the end).
    :return: the run: final ``success`` and ``paths``, the training episodes' success ``curve``
        and the ``held_out_curve`` as (steps, success) pairs
    """
    import torch as th
    from stable_baselines3.common.callbacks import BaseCallback

    import sb3_selfreflect.envs  # noqa: F401  (a Ray worker runs none of this script's imports: register the ids here)

    th.set_num_threads(1)  # a job a core: the sweep runs them side by side

    entry = effective_entry(ZOO_CONFIGS / algo_file, env_id, env_overrides or {}, hyper_overrides or {})
    model, venv = build_model(algo, entry, env_id, seed, frame_stack)
    env_kwargs = entry.get("env_kwargs") or {}
    curve: list[tuple[int, float]] = []
    held_out_curve: list[tuple[int, float]] = []
    evaluating = 0.0

    class Curves(BaseCallback):
        def _on_step(self) -> bool:
            nonlocal evaluating
            for info, done in zip(self.locals["infos"], self.locals["dones"]):
                if done:
                    curve.append((self.num_timesteps, float(info["is_success"])))
            if curve_every and self.num_timesteps >= curve_every * (len(held_out_curve) + 1):
                start = time.perf_counter()
                held_out = evaluate_on_maps(model, venv, env_id, env_kwargs, map_seeds, deterministic=True)[0]
                held_out_curve.append((self.num_timesteps, held_out))
                evaluating += time.perf_counter() - start
            return True

    steps = int(entry["n_timesteps"])
    start = time.perf_counter()
    model.learn(steps, callback=Curves())
    seconds = time.perf_counter() - start - evaluating
    success, paths = evaluate_on_maps(model, venv, env_id, env_kwargs, map_seeds, deterministic)
    return dict(
        variant=variant, env_id=env_id, algo=algo, seed=seed, steps=steps, success=success,
        seconds=seconds, curve=curve, held_out_curve=held_out_curve, paths=paths, maps=map_seeds,
    )  # fmt: skip


def raw_speed(steps: int, repeats: int, car_map: str = "obstacles") -> list[float]:
    """Steps per second with random actions, resets included (a map family: a new map each reset)."""
    env = gym.make("SonarCar-v0", map=car_map)
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    rates = []
    for _ in range(repeats):
        actions = rng.integers(0, 3, steps)
        start = time.perf_counter()
        for action in actions:
            _, _, terminated, truncated, _ = env.step(int(action))
            if terminated or truncated:
                env.reset()
        rates.append(steps / (time.perf_counter() - start))
    return rates


def a2c_wall_clock(repeats: int) -> list[float]:
    import torch as th

    th.set_num_threads(1)
    entry = zoo_entry(ZOO_CONFIGS / "a2c.yml", "SonarCar-v0")
    times = []
    for seed in range(repeats):
        model, _ = build_model("a2c", entry, "SonarCar-v0", seed)
        start = time.perf_counter()
        model.learn(10_000)
        times.append(time.perf_counter() - start)
    return times


def learning_curves(runs: list[dict[str, Any]], axis: Any, title: str) -> None:
    """Training success (moving average over episodes) per run, coloured by variant."""
    colours = dict(zip(CAR_LEARNERS, ("tab:blue", "tab:orange", "tab:green")))
    for run in runs:
        if not run["curve"]:
            continue
        steps, success = np.array(run["curve"]).T
        window = max(1, len(success) // 20)
        smooth = np.convolve(success, np.ones(window) / window, mode="valid")
        label = (
            run["variant"] if run["seed"] == min(r["seed"] for r in runs if r["variant"] == run["variant"]) else None
        )
        axis.plot(steps[window - 1 :], smooth, color=colours.get(run["variant"], "tab:blue"), alpha=0.6, label=label)
    axis.set_xlabel("environment steps")
    axis.set_ylabel("training success (moving average)")
    axis.set_title(title)
    axis.legend(fontsize=8)


def held_out_curves(runs: list[dict[str, Any]], axis: Any, title: str) -> bool:
    """
    Held-out success against training steps per run (thin), and the median over the runs with a
    point at every step of the first run's curve (thick).

    :return: whether any run has a held-out curve
    """
    curves = [np.array(run["held_out_curve"]) for run in runs if run.get("held_out_curve")]
    if not curves:
        return False
    for points in curves:
        axis.plot(points[:, 0], points[:, 1], color="tab:green", alpha=0.3, linewidth=1)
    length = min(len(points) for points in curves)
    median = np.median([points[:length, 1] for points in curves], axis=0)
    label = f"median of {len(curves)} seeds" if len(curves) > 1 else "one seed"
    axis.plot(curves[0][:length, 0], median, color="tab:green", linewidth=2.5, label=label)
    axis.axhline(0.9, color="grey", linestyle="--", linewidth=1)
    axis.set_xlabel("environment steps")
    axis.set_ylabel("success on the held-out maps (greedy)")
    axis.set_ylim(-0.02, 1.02)
    axis.set_title(title)
    axis.legend(fontsize=8)
    return True


def trajectory(run: dict[str, Any], index: int) -> np.ndarray:
    """The top-down picture (RGB) of ``run``'s ``index``-th evaluation episode."""
    entry = zoo_entry(ZOO_CONFIGS / CAR_LEARNERS.get(run["variant"], ("a2c", "a2c.yml", None))[1], run["env_id"])
    env = gym.make(run["env_id"], **{**(entry.get("env_kwargs") or {}), "map_seed": run["maps"][index]})
    env.reset(seed=0)
    return env.unwrapped.top_down(path=run["paths"][index])


def reached(path: list, env_id: str) -> bool:
    """Whether an evaluation episode's path reached the target: it ended before the world's step cap."""
    cap = gym.spec(env_id).max_episode_steps
    assert cap is not None, f"{env_id} has no step cap"
    return len(path) <= cap  # the start and one position a step: a path of cap + 1 ran out of time


def failures(runs: list[dict[str, Any]], path: Path, limit: int = 24) -> int:
    """
    One picture of the failed held-out episodes of every run below 0.90 (up to ``limit``, worst
    runs first), each tile labelled with its training seed and map: where the seeds that miss fail.

    :return: the number of tiles drawn
    """
    import cv2

    tiles = []
    for run in sorted(runs, key=lambda r: r["success"]):
        if run["success"] >= 0.9:
            break
        for index, (map_seed, points) in enumerate(zip(run["maps"], run["paths"])):
            if not reached(points, run["env_id"]) and len(tiles) < limit:
                tile = cv2.resize(trajectory(run, index), (320, 240), interpolation=cv2.INTER_AREA)
                label = f"seed {run['seed']}, map {map_seed}"
                cv2.putText(tile, label, (6, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
                tiles.append(tile)
    drawn = len(tiles)
    if tiles:
        tiles += [np.full_like(tiles[0], 255)] * (-drawn % 4)
        rows = [np.hstack(tiles[i : i + 4]) for i in range(0, len(tiles), 4)]
        cv2.imwrite(str(path), cv2.cvtColor(np.vstack(rows), cv2.COLOR_RGB2BGR))
    return drawn


def pictures(runs: list[dict[str, Any]], out: Path) -> None:
    """
    Learning curves (held-out ones in ``<world>_held_out_curves.png`` when measured), the best
    run's trajectory on a held-out map it solved, and the failed episodes of the runs below 0.90
    (``<world>_failures.png``), per world.
    """
    import cv2
    from matplotlib.figure import Figure

    worlds = (
        ("SonarCar-v0", "A2C on SonarCar-v0, random maps", "sonar_car"),
        ("SonarCarUTrap-v0", "SonarCarUTrap-v0: a new U-trap each episode", "u_trap"),
    )
    for env_id, title, prefix in worlds:
        mine = [r for r in runs if r["env_id"] == env_id]
        if not mine:
            continue
        figure = Figure(figsize=(8, 4.5))
        learning_curves(mine, figure.subplots(), title)
        figure.tight_layout()
        figure.savefig(out / f"{prefix}_learning_curves.png", dpi=110)
        figure = Figure(figsize=(8, 4.5))
        if held_out_curves(mine, figure.subplots(), title):
            figure.tight_layout()
            figure.savefig(out / f"{prefix}_held_out_curves.png", dpi=110)
        best = max(mine, key=lambda r: r["success"])
        solved = [i for i, points in enumerate(best["paths"]) if reached(points, best["env_id"])]
        picture = trajectory(best, solved[0] if solved else 0)
        cv2.imwrite(str(out / f"{prefix}_trajectory.png"), cv2.cvtColor(picture, cv2.COLOR_RGB2BGR))
        failures(mine, out / f"{prefix}_failures.png")


def configuration(algo_file: str, env_id: str, env_overrides: dict[str, Any], hyper_overrides: dict[str, Any]) -> str:
    """A short digest of the entry a job trains with, so results of another configuration never mix in."""
    return digest(effective_entry(ZOO_CONFIGS / algo_file, env_id, env_overrides, hyper_overrides))


def parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=positive_int, default=10, help="training seeds on random maps (A2C)")
    parser.add_argument("--u-seeds", type=positive_int, default=10, help="training seeds per U-family learner")
    parser.add_argument(
        "--u-learners",
        nargs="*",
        choices=list(CAR_LEARNERS),
        default=list(CAR_LEARNERS),
        help="a subset of the U learners",
    )
    parser.add_argument(
        "--held-out-env", nargs="*", default=[], help="SonarCar-v0 KEY=VALUE overrides: observe_turning=true"
    )
    parser.add_argument(
        "--held-out-hyper", nargs="*", default=[], help="the random-map A2C's KEY=VALUE overrides: n_timesteps=100000"
    )
    parser.add_argument(
        "--u-env", nargs="*", default=[], help="SonarCarUTrap-v0 KEY=VALUE overrides (rewards): life_penalty=-0.1"
    )
    parser.add_argument(
        "--u-hyper", nargs="*", default=[], help="the U learners' hyperparameter KEY=VALUE overrides: n_steps=128"
    )
    parser.add_argument(
        "--stochastic-eval", action="store_true", help="sampled held-out actions (as enjoy --stochastic)"
    )
    parser.add_argument(
        "--curve-every",
        type=non_negative_int,
        default=0,
        help="held-out success every N training steps (0: at the end only)",
    )
    parser.add_argument("--only", nargs="*", choices=SECTIONS, default=list(SECTIONS))
    parser.add_argument("--out", type=Path, default=Path("runs/bench_car"))
    add_sweep_arguments(parser)
    return parser


def main() -> None:
    args = parser().parse_args()
    out = args.out.resolve()
    out.mkdir(parents=True, exist_ok=True)
    print(f"command: python {' '.join(sys.argv)}", flush=True)
    record: dict[str, Any] = {}
    if "speed" in args.only:
        record["raw"] = rates = raw_speed(20_000, 5)
        print(
            f"(1) raw steps/s, random actions, obstacles map: median {statistics.median(rates):.0f} "
            f"(min {min(rates):.0f})"
        )
        for family in ("random", "random_u_trap"):
            record[f"raw_{family}_maps"] = rates = raw_speed(20_000, 5, family)
            print(
                f"    {family} maps, a new one at each reset, resets included: median {statistics.median(rates):.0f} "
                f"(min {min(rates):.0f})"
            )
        record["a2c_10k"] = times = a2c_wall_clock(3)
        print(
            f"(2) A2C 10K steps wall-clock (a2c.yml, 8 envs): median {statistics.median(times):.1f} s "
            f"(max {max(times):.1f} s)"
        )
    jobs = []
    # A job evaluated otherwise (sampled, or with a curve) is another job than the same training's plain one.
    suffix = ("_stochastic" if args.stochastic_eval else "") + (f"_curve{args.curve_every}" if args.curve_every else "")
    if "held_out" in args.only:
        maps_env, maps_hyper = key_values(args.held_out_env), key_values(args.held_out_hyper)
        for seed in range(args.seeds):
            kwargs = dict(variant="A2C", algo="a2c", algo_file="a2c.yml", env_id="SonarCar-v0", frame_stack=None)
            digest = configuration("a2c.yml", "SonarCar-v0", maps_env, maps_hyper)
            folder = f"a2c_{digest}{suffix}"
            kwargs.update(seed=seed, map_seeds=HELD_OUT, deterministic=not args.stochastic_eval)
            kwargs.update(env_overrides=maps_env, hyper_overrides=maps_hyper, curve_every=args.curve_every)
            jobs.append(Job(f"held_out/{folder}/seed_{seed}", kwargs))
    overrides, hyper = key_values(args.u_env), key_values(args.u_hyper)
    if "u_family" in args.only:
        for variant in args.u_learners:
            algo, algo_file, frames = CAR_LEARNERS[variant]
            digest = configuration(algo_file, "SonarCarUTrap-v0", overrides, hyper)
            for seed in range(args.u_seeds):
                kwargs = dict(variant=variant, algo=algo, algo_file=algo_file, env_id="SonarCarUTrap-v0")
                folder = f"{algo}{'_stack' + str(frames) if frames else ''}_{digest}"
                key = f"u_family/{folder}{suffix}/seed_{seed}"
                kwargs.update(frame_stack=frames, seed=seed, map_seeds=HELD_OUT, env_overrides=overrides)
                kwargs.update(hyper_overrides=hyper, deterministic=not args.stochastic_eval)
                kwargs.update(curve_every=args.curve_every)
                jobs.append(Job(key, kwargs))
    sweep = run_sweep(train_and_evaluate, jobs, out / "jobs", args.workers, args.backend, args.address)
    runs = [sweep.results[job.key] for job in jobs if job.key in sweep.results]
    for env_id, number in (("SonarCar-v0", "(3)"), ("SonarCarUTrap-v0", "(4)")):
        mine = [r for r in runs if r["env_id"] == env_id]
        if not mine:
            continue
        entry = zoo_entry(ZOO_CONFIGS / "a2c.yml", env_id)
        walk = [reference_success("random", env_id, entry.get("env_kwargs") or {}, HELD_OUT, seed) for seed in range(3)]
        steer = reference_success("steer", env_id, entry.get("env_kwargs") or {}, HELD_OUT, 0)
        record[f"{env_id}_references"] = dict(random=walk, steer=steer)
        print(
            f"{number} {env_id}, success on 20 held-out maps (seeds {HELD_OUT[0]}..{HELD_OUT[-1]}) per training seed:"
        )
        for variant in dict.fromkeys(r["variant"] for r in mine):
            success = [r["success"] for r in mine if r["variant"] == variant]
            at_90 = sum(s >= 0.9 for s in success)
            seconds = statistics.median(r["seconds"] for r in mine if r["variant"] == variant)
            steps = next(r["steps"] for r in mine if r["variant"] == variant)
            print(
                f"    {variant:24s} {steps} steps: median {statistics.median(success):.2f}, min {min(success):.2f}, "
                f"seeds >= 0.90: {at_90}/{len(success)}; per seed {success} [median {seconds:.0f} s]"
            )
        print(f"    references on the same maps: random actions {walk} (3 seeds), steer to target {steer:.2f}")
    pictures(runs, out)
    record["runs"] = [{k: v for k, v in r.items() if k != "paths"} for r in runs]
    (out / "bench_car.json").write_text(json.dumps(record, indent=2))
    print(f"wrote {out / 'bench_car.json'} and the pictures in {out}")
    sys.exit(report_failures(sweep))


if __name__ == "__main__":
    main()
