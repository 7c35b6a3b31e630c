"""
The README's quick start: train SelfReflectAC with its defaults and self-reflection on gymnasium's
FrozenLake (4x4, not slippery), then evaluate its greedy policy.

    python scripts/quickstart.py
"""

import gymnasium as gym
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.monitor import Monitor

from sb3_selfreflect import SelfReflectAC, SelfReflectionCallback

env = Monitor(gym.make("FrozenLake-v1", is_slippery=False))
model = SelfReflectAC("BlendedPolicy", env, seed=0, verbose=0)
model.learn(20_000, callback=SelfReflectionCallback())
model.save("frozen_lake_selfreflect")

rewards, lengths = evaluate_policy(model, env, n_eval_episodes=3, deterministic=True, return_episode_rewards=True)
print(f"episodes: {len(model.episode_history)}, reflected {model.n_reflected}, rewound {model.n_rewound}")
print(f"greedy returns {rewards}, lengths {[int(n) for n in lengths]} (shortest path: 6 steps)")
