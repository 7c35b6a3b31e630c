"""
The README's quick start: train SelfReflectAC with self-reflection on the grid world, then
evaluate its greedy policy against the shortest path.

    python scripts/quickstart.py
"""

import gymnasium as gym
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.monitor import Monitor

import envs  # noqa: F401  (registers the ids)
from sb3_selfreflect import SelfReflectAC, SelfReflectionCallback

env = Monitor(gym.make("GridHoming-v0", step_reward=0.07))
model = SelfReflectAC("BlendedPolicy", env, seed=0, verbose=0)
model.learn(5000, callback=SelfReflectionCallback())
model.save("grid_homing_selfreflect")

rewards, lengths = evaluate_policy(model, env, n_eval_episodes=3, deterministic=True, return_episode_rewards=True)
print(f"episodes: {len(model.episode_history)}, reflected {model.n_reflected}, rewound {model.n_rewound}")
print(f"greedy episode lengths {[int(n) for n in lengths]} (shortest path: {env.unwrapped.oracle_steps} steps)")
