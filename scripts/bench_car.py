"""
SonarCar-v0 with stock SB3 A2C: (1) raw steps/s with random actions, (2) A2C wall-clock for 10K
steps, (3) success on 20 held-out random maps (seeds never drawn in training) after training with
the hyperparameters of zoo_configs/a2c.yml, over several training seeds, (4) the U trap: A2C
against RecurrentPPO (sb3-contrib, zoo_configs/ppo_lstm.yml). Writes learning curves and a
trajectory picture.

    python scripts/bench_car.py --seeds 5 --out runs/bench_car
"""

import argparse
import json
import statistics
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import yaml

import envs  # noqa: F401  (registers the ids)
from envs.sonar_car import RANDOM_MAP_SEEDS

ROOT = Path(__file__).resolve().parents[1]
HELD_OUT = [RANDOM_MAP_SEEDS[1] + i for i in range(20)]


def zoo_entry(algo_file: str, env_id: str) -> dict[str, Any]:
    """The rl-zoo3 hyperparameters of ``env_id`` in ``zoo_configs/<algo_file>``."""
    return dict(yaml.safe_load((ROOT / "zoo_configs" / algo_file).read_text())[env_id])


def build(algo: str, entry: dict[str, Any], env_kwargs: dict[str, Any], seed: int):
    """An SB3 model and its (normalised) training VecEnv, as rl-zoo3 would build them."""
    import torch as th
    from sb3_contrib import RecurrentPPO
    from stable_baselines3 import A2C
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import VecNormalize

    th.set_num_threads(1)
    entry = dict(entry)
    for key in ("n_timesteps", "env_kwargs"):
        entry.pop(key, None)
    venv = make_vec_env("SonarCar-v0", n_envs=entry.pop("n_envs", 1), seed=seed, env_kwargs=env_kwargs)
    if entry.pop("normalize", False):
        venv = VecNormalize(venv, gamma=entry.get("gamma", 0.99))
    if "policy_kwargs" in entry:
        entry["policy_kwargs"] = eval(entry["policy_kwargs"], {"nn": th.nn})
    algorithm = {"a2c": A2C, "ppo_lstm": RecurrentPPO}[algo]
    return algorithm(env=venv, seed=seed, device="cpu", **entry), venv


def evaluate(model, venv, env_kwargs: dict[str, Any], map_seeds: list[int]) -> tuple[float, list]:
    """Deterministic success rate, one episode per map, with the training normalisation frozen."""
    successes, paths = [], []
    recurrent = model.__class__.__name__ == "RecurrentPPO"
    for map_seed in map_seeds:
        env = gym.make("SonarCar-v0", **{**env_kwargs, "map_seed": map_seed})
        obs, info = env.reset(seed=0)
        state, start, path, done = None, np.ones(1, bool), [info["position"]], False
        while not done:
            normalised = venv.normalize_obs(obs) if hasattr(venv, "normalize_obs") else obs
            if recurrent:
                action, state = model.predict(normalised, state=state, episode_start=start, deterministic=True)
                start = np.zeros(1, bool)
            else:
                action, _ = model.predict(normalised, deterministic=True)
            obs, _, terminated, truncated, info = env.step(int(action))
            path.append(info["position"])
            done = terminated or truncated
        successes.append(bool(info["is_success"]))
        paths.append(path)
    return float(np.mean(successes)), paths


def reference_success(policy: str, env_kwargs: dict[str, Any], map_seeds: list[int], seed: int) -> float:
    """Success of a policy that learns nothing, one episode per map: what A2C must beat."""
    rng = np.random.default_rng(seed)
    successes = []
    for map_seed in map_seeds:
        env = gym.make("SonarCar-v0", **{**env_kwargs, "map_seed": map_seed})
        obs, info = env.reset(seed=0)
        done = False
        while not done:
            if policy == "random":
                action = int(rng.integers(3))
            else:  # steer toward the target, blind to walls: turn while it lies more than 10 degrees off
                off = float(obs[3]) * 180.0
                action = 1 if off > 10.0 else 2 if off < -10.0 else 0
            obs, _, terminated, truncated, info = env.step(action)
            done = terminated or truncated
        successes.append(bool(info["is_success"]))
    return float(np.mean(successes))


def train_and_evaluate(job: tuple[str, str, int, dict[str, Any], list[int], int]) -> dict[str, Any]:
    from stable_baselines3.common.callbacks import BaseCallback

    algo, algo_file, seed, env_kwargs, map_seeds, steps = job
    entry = zoo_entry(algo_file, "SonarCar-v0")
    model, venv = build(algo, entry, env_kwargs, seed)
    curve: list[tuple[int, float]] = []

    class Curve(BaseCallback):
        def _on_step(self) -> bool:
            for info, done in zip(self.locals["infos"], self.locals["dones"]):
                if done:
                    curve.append((self.num_timesteps, float(info["is_success"])))
            return True

    start = time.perf_counter()
    model.learn(steps, callback=Curve())
    seconds = time.perf_counter() - start
    venv.training = False
    success, paths = evaluate(model, venv, env_kwargs, map_seeds)
    return dict(algo=algo, seed=seed, success=success, seconds=seconds, curve=curve, paths=paths, maps=map_seeds)


def raw_speed(steps: int, repeats: int, car_map: str = "obstacles") -> list[float]:
    """Steps per second with random actions, resets included (``car_map="random"``: a new map each reset)."""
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
    entry = zoo_entry("a2c.yml", "SonarCar-v0")
    times = []
    for seed in range(repeats):
        model, _ = build("a2c", entry, entry["env_kwargs"], seed)
        start = time.perf_counter()
        model.learn(10_000)
        times.append(time.perf_counter() - start)
    return times


def pictures(runs: list[dict[str, Any]], out: Path, env_kwargs: dict[str, Any]) -> None:
    from matplotlib.figure import Figure

    figure = Figure(figsize=(7, 4))
    axis = figure.subplots()
    for run in runs:
        if run["algo"] != "a2c" or not run["curve"]:
            continue
        steps, success = np.array(run["curve"]).T
        window = max(1, len(success) // 20)
        smooth = np.convolve(success, np.ones(window) / window, mode="valid")
        axis.plot(steps[window - 1 :], smooth, label=f"seed {run['seed']}")
    axis.set_xlabel("environment steps")
    axis.set_ylabel("training success (moving average)")
    axis.set_title("A2C on SonarCar-v0, random maps")
    axis.legend()
    figure.tight_layout()
    figure.savefig(out / "sonar_car_learning_curves.png", dpi=110)
    best = max((r for r in runs if r["algo"] == "a2c"), key=lambda r: r["success"])
    env = gym.make("SonarCar-v0", **{**env_kwargs, "map_seed": best["maps"][0]}, render_mode="rgb_array")
    env.reset(seed=0)
    canvas = env.unwrapped
    path = np.array(best["paths"][0])
    canvas._trail, canvas._sonar_hits = [tuple(p) for p in path], []
    canvas.x, canvas.y = path[-1]
    canvas.heading = float(np.arctan2(*(path[-1] - path[-2])[::-1]))
    import cv2

    cv2.imwrite(str(out / "sonar_car_trajectory.png"), cv2.cvtColor(env.render(), cv2.COLOR_RGB2BGR))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--out", type=Path, default=Path("runs/bench_car"))
    parser.add_argument("--u-trap-steps", type=int, default=50_000)
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    print(f"command: python {' '.join(sys.argv)}", flush=True)
    rates = raw_speed(20_000, 5)
    print(
        f"(1) raw steps/s, random actions, obstacles map: median {statistics.median(rates):.0f} (min {min(rates):.0f})"
    )
    random_rates = raw_speed(20_000, 5, "random")
    print(
        f"    random maps, a new one at each reset, resets included: median {statistics.median(random_rates):.0f} "
        f"(min {min(random_rates):.0f})"
    )
    times = a2c_wall_clock(3)
    print(
        f"(2) A2C 10K steps wall-clock (a2c.yml, 8 envs): median {statistics.median(times):.1f} s "
        f"(max {max(times):.1f} s)"
    )
    entry = zoo_entry("a2c.yml", "SonarCar-v0")
    steps = int(entry["n_timesteps"])
    jobs = [("a2c", "a2c.yml", seed, entry["env_kwargs"], HELD_OUT, steps) for seed in range(args.seeds)]
    u_trap = {"map": "u_trap", "wall_mode": "block"}
    for seed in range(3):
        jobs.append(("a2c", "a2c.yml", 100 + seed, u_trap, [0], args.u_trap_steps))
        jobs.append(("ppo_lstm", "ppo_lstm.yml", 100 + seed, u_trap, [0], args.u_trap_steps))
    with ProcessPoolExecutor(max_workers=args.workers) as pool:
        runs = list(pool.map(train_and_evaluate, jobs))
    held_out = [r for r in runs if r["maps"] == HELD_OUT]
    success = [r["success"] for r in held_out]
    print(
        f"(3) A2C, {steps} steps, success on 20 held-out random maps over {len(success)} seeds: median "
        f"{statistics.median(success):.2f}, min {min(success):.2f}, max {max(success):.2f}; per seed {success}"
    )
    random_walk = [reference_success("random", entry["env_kwargs"], HELD_OUT, seed) for seed in range(3)]
    steer = reference_success("steer", entry["env_kwargs"], HELD_OUT, 0)
    print(f"    references on the same maps: random actions {random_walk} (3 seeds), steer to target {steer:.2f}")
    for algo in ("a2c", "ppo_lstm"):
        trap = [r["success"] for r in runs if r["maps"] == [0] and r["algo"] == algo]
        print(f"(4) u_trap, {args.u_trap_steps} steps, {algo}: success {trap} (3 training seeds)")
    pictures(held_out, args.out, entry["env_kwargs"])
    slim = [{k: v for k, v in r.items() if k != "paths"} for r in runs]
    record = dict(raw=rates, raw_random_maps=random_rates, a2c_10k=times, random=random_walk, steer=steer, runs=slim)
    (args.out / "bench_car.json").write_text(json.dumps(record, indent=2))
    print(f"wrote {args.out / 'bench_car.json'}, sonar_car_learning_curves.png, sonar_car_trajectory.png")


if __name__ == "__main__":
    main()
