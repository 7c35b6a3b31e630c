"""
Why the protocol's cool-down fails where training succeeds: the trained models of a
``bench_protocol.py`` run, each given 5 more episodes from behind the barrier three ways — the
frozen greedy policy (the protocol's cool-down), the frozen policy with the final ε, and the
policy still learning online (no reflection) with the final ε — and the share of episodes that
get home before the step cap.

    python scripts/diagnose_cooldown.py \\
        runs/bench_protocol_paper_world/records/selfreflectac__reflect___rewind_153dfa04fc
"""

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3.common.callbacks import BaseCallback, StopTrainingOnMaxEpisodes
from stable_baselines3.common.monitor import Monitor

import sb3_selfreflect.envs  # noqa: F401  (registers VisualHoming-v0)
from sb3_selfreflect import SelfReflectAC
from sb3_selfreflect.experiments.sweep import positive_int
from sb3_selfreflect.vision.visual_goal import VisualGoalWrapper

MODES: tuple[str, ...] = ("greedy, frozen", "final ε, frozen", "final ε, learning")


class Arrivals(BaseCallback):
    """Whether each episode ended at home before the step cap."""

    def __init__(self) -> None:
        super().__init__()
        self.home: list[bool] = []

    def _on_step(self) -> bool:
        if self.locals["dones"][0]:
            info = self.locals["infos"][0]
            self.home.append(bool(info["is_success"]) and not info.get("TimeLimit.truncated", False))
        return True


def episodes(run: Path, mode: str, n: int, seed: int) -> list[bool]:
    """:return: for each of ``n`` episodes of the model in ``run``, whether it got home"""
    config: dict[str, Any] = json.loads((run / "episodes.json").read_text())["config"]
    world = gym.make(
        "VisualHoming-v0",
        max_episode_steps=config["max_episode_steps"],
        **{"terminate_on_success": False, **config["env_kwargs"]},
    )
    env = Monitor(VisualGoalWrapper(world, str(run / "features.npz"), config["reward_kwargs"] or None))
    env.reset(seed=seed)
    model = SelfReflectAC.load(run / "model.zip", env=env)
    model.exploration_rate = model.exploration_final_eps  # where training left it
    if mode == "final ε, learning":
        arrivals = Arrivals()
        budget = n * config["max_episode_steps"]
        model.learn(budget, callback=[arrivals, StopTrainingOnMaxEpisodes(n)], reset_num_timesteps=False)
        return arrivals.home
    home = []
    for _ in range(n):
        observation, _ = env.reset()
        terminated = truncated = False
        while not (terminated or truncated):
            action, _ = model.predict(observation, deterministic=mode == "greedy, frozen")
            observation, _, terminated, truncated, info = env.step(int(action))
        home.append(bool(info["is_success"]) and not truncated)
    return home


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("variant", type=Path, help="a records folder of bench_protocol.py (holds seed_N/)")
    parser.add_argument("--episodes", type=positive_int, default=5)
    args = parser.parse_args()
    th.set_num_threads(1)
    print(f"command: python {' '.join(sys.argv)}")
    runs = sorted(args.variant.glob("seed_*"), key=lambda p: int(p.name.split("_")[1]))
    for mode in MODES:
        rates = []
        for run in runs:
            seed = 1000 + int(run.name.split("_")[1])
            rates.append(float(np.mean(episodes(run, mode, args.episodes, seed))))
        print(f"{mode:18s}: home in {np.mean(rates):.2f} of episodes; per seed {' '.join(f'{r:.1f}' for r in rates)}")


if __name__ == "__main__":
    main()
