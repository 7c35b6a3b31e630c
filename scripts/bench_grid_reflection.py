"""
Greedy success of SelfReflectAC on GridHoming-v0 with different reflection rules, several seeds.

Shows why PaperRule guards its rewinds (docs/ALGORITHM.md): the rule to the letter locks the agent
into repeated failures in a deterministic world.

    python scripts/bench_grid_reflection.py --steps 5000 --seeds 10
"""

import argparse
import sys

import gymnasium as gym
import numpy as np
from stable_baselines3.common.evaluation import evaluate_policy

import sb3_selfreflect.envs  # noqa: F401  (registers the ids)
from sb3_selfreflect import PaperRule, SelfReflectAC, SelfReflectionCallback, paper_hyperparameters
from sb3_selfreflect.experiments.sweep import positive_int

# Returns in (0, 1) for the paper's sigmoid critic: the rules were measured on the paper's configuration.
ENV_KWARGS = dict(step_reward=0.07)
VARIANTS = {
    "no reflection": None,
    "paper rule, literal": dict(decision_fn=PaperRule(rewind_needs_success=False, max_consecutive_rewinds=None)),
    "paper rule, needs success": dict(decision_fn=PaperRule(max_consecutive_rewinds=None)),
    "paper rule, both guards (default)": {},
    "reflect only": dict(allow_rewind=False),
    "rewind only": dict(allow_reflect=False),
}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=positive_int, default=5000)
    parser.add_argument("--seeds", type=positive_int, default=10)
    parser.add_argument("--eval-episodes", type=positive_int, default=5)
    args = parser.parse_args()
    print(f"command: python {' '.join(sys.argv)}")
    print(f"{'variant':36s} {'success':>8s} {'median len':>10s} {'reflected':>9s} {'rewound':>8s}")
    for name, callback_kwargs in VARIANTS.items():
        success, lengths, reflected, rewound = [], [], [], []
        for seed in range(args.seeds):
            env = gym.make("GridHoming-v0", **ENV_KWARGS)
            model = SelfReflectAC("BlendedPolicy", env, seed=seed, **paper_hyperparameters())
            callback = None if callback_kwargs is None else SelfReflectionCallback(**callback_kwargs)
            model.learn(args.steps, callback=callback)
            _, episode_lengths = evaluate_policy(
                model,
                gym.make("GridHoming-v0", **ENV_KWARGS),
                n_eval_episodes=args.eval_episodes,
                return_episode_rewards=True,
                warn=False,
            )
            success += [n < 100 for n in episode_lengths]
            lengths += list(episode_lengths)
            reflected.append(model.n_reflected)
            rewound.append(model.n_rewound)
        print(
            f"{name:36s} {np.mean(success):8.2f} {np.median(lengths):10.1f} "
            f"{np.mean(reflected):9.1f} {np.mean(rewound):8.1f}",
            flush=True,
        )


if __name__ == "__main__":
    main()
