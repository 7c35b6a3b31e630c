"""
One SelfReflectAC run on a task of bench_general.py, traced every 10 % of its steps: ε, episodes,
mean training return of the last 50 episodes, mean |δ|, the critic's w and b, V and Q at the
start state, reflect/rewind counts and the greedy success rate (the benchmark's evaluation). With
``--final-episodes N``, the greedy success over N episodes at the end (the benchmark's first ones
and more) of the policy ``predict`` acts with (the average) and of the learning policy apart: how
far a seed's rate lies from the task's line.

    python scripts/diagnose_general.py FrozenLake-4x4 --seed 0 --kwargs '{"kappa": 2.0}'
    python scripts/diagnose_general.py Acrobot --seed 3 --no-reflection --final-episodes 200
"""

import argparse
import dataclasses
import json

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3.common.callbacks import BaseCallback

import sb3_selfreflect.envs  # noqa: F401  (registers GridHoming-v0)
from sb3_selfreflect import SelfReflectAC, SelfReflectionCallback
from sb3_selfreflect.experiments.sweep import non_negative_int
from sb3_selfreflect.experiments.tasks import TASKS, greedy_rate


class Trace(BaseCallback):
    """Prints the run's state every ``every`` steps."""

    def __init__(self, every: int, eval_env: gym.Env, task_name: str) -> None:
        super().__init__()
        self.every, self.eval_env, self.task = every, eval_env, TASKS[task_name]
        self.td_errors: list[float] = []

    def _on_step(self) -> bool:
        self.td_errors.append(abs(self.locals.get("td_error", 0.0)))
        if self.num_timesteps % self.every:
            return True
        model = self.model
        policy = model.policy
        observation, _ = self.eval_env.reset(seed=0)
        with th.no_grad():
            obs = model._obs_tensor(observation)
            value, q = float(policy.predict_values(obs).item()), policy.q_values(obs).numpy().ravel()
            bias = None if policy.critic_net.bias is None else float(policy.critic_net.bias.detach())
        returns = [e.episode_return for e in model.episode_history[-50:]] or [float("nan")]
        print(
            f"{self.num_timesteps:7d} eps {model.exploration_rate:.2f} episodes {len(model.episode_history):5d} "
            f"return(50) {np.mean(returns):8.2f} |td| {np.mean(self.td_errors[-1000:]):.3f} "
            f"w {np.round(policy.critic_net.weight.detach().numpy().ravel(), 2)} "
            f"b {None if bias is None else round(bias, 2)} V0 {value:.2f} Q0 {np.round(q, 3)} "
            f"reflected {model.n_reflected} rewound {model.n_rewound} "
            f"greedy success {greedy_rate(model, self.eval_env, self.task):.2f}",
            flush=True,
        )
        return True


def parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("task", choices=list(TASKS))
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--kwargs", type=json.loads, default={}, help="SelfReflectAC hyperparameters (JSON)")
    parser.add_argument("--reflection", type=json.loads, default={}, help="SelfReflectionCallback arguments (JSON)")
    parser.add_argument("--no-reflection", action="store_true")
    parser.add_argument("--final-episodes", type=non_negative_int, default=0, help="greedy episodes at the end")
    return parser


def main() -> None:
    args = parser().parse_args()
    th.set_num_threads(1)
    task = TASKS[args.task]
    env, eval_env = task.make(), task.make()
    model = SelfReflectAC("BlendedPolicy", env, seed=args.seed, **args.kwargs)
    callbacks: list[BaseCallback] = [Trace(task.steps // 10, eval_env, args.task)]
    if not args.no_reflection:
        callbacks.append(SelfReflectionCallback(**args.reflection))
    model.learn(task.steps, callback=callbacks)
    if args.final_episodes > 0:
        final = dataclasses.replace(task, eval_episodes=args.final_episodes)
        # Without an average the two are one policy: score it once.
        policies = [("acting", model)] + ([("learning", model.policy)] if model.averaged_policy is not None else [])
        for name, acting in policies:
            rate = greedy_rate(acting, eval_env, final)
            print(f"{name} policy: greedy success {rate:.3f} over {final.eval_episodes} episodes", flush=True)


if __name__ == "__main__":
    main()
