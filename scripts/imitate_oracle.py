"""
What the protocol's policy class can do behind the barrier, learning aside: a linear policy on the
protocol's features (argmax over one linear score per action, the class of SelfReflectAC's actor),
trained by imitation of the oracle with DAgger (Ross et al., 2011), then run frozen and greedy from
the start region as the paper's cool-down does.

Each round runs ``--episodes`` episodes from the start region with the current policy (round 0:
the oracle), labels every state visited with the oracle's first action from there, and fits a
multinomial logistic regression (L2) on all the labels so far. The frozen greedy policy of each
round is evaluated on ``--eval-episodes`` start poses with two stopping rules: the protocol's
visual goal (the home test, ``--home-test``: the paper's DeepNRB >= 0.97, the threshold
calibrated on near-miss views, or that and the home views, the default) and the ground truth
(within the goal radius), which separates what the policy can do from what the home test lets
it show. Labels on held-out states (the last
round's, before they join the training set) measure how far the features tell the oracle's
action at all.

    python scripts/imitate_oracle.py --rounds 6 --episodes 20
    python scripts/imitate_oracle.py --codes --bumps
    python scripts/imitate_oracle.py --home-test paper
"""

import argparse
import sys
from typing import Any

import gymnasium as gym
import numpy as np

import sb3_selfreflect.envs  # noqa: F401  (registers the ids)
from sb3_selfreflect.envs.homing.visual_homing import VisualHomingEnv
from sb3_selfreflect.experiments.imitation import LinearPolicy, rollout
from sb3_selfreflect.experiments.protocol import add_goal_view_arguments, goal_view_layout, protocol_world
from sb3_selfreflect.experiments.sweep import positive_int
from sb3_selfreflect.vision.simulated import FeatureFit, fit_features, fit_home_test
from sb3_selfreflect.vision.visual_goal import VisualGoal

# FeatureFit's home-test fields of each --home-test choice.
HOME_TESTS: dict[str, dict[str, Any]] = {
    "paper": dict(near_miss_radii=None, home_views=None),
    "calibrated": dict(home_views=None),
    "views": {},
}


def parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--rounds", type=positive_int, default=6, help="DAgger rounds after the oracle's")
    parser.add_argument("--episodes", type=positive_int, default=20, help="episodes per round")
    parser.add_argument("--eval-episodes", type=positive_int, default=20, help="frozen greedy episodes per evaluation")
    parser.add_argument("--max-steps", type=positive_int, default=500)
    parser.add_argument("--codes", action="store_true", help="add the pooled codes (include_codes)")
    parser.add_argument("--bumps", action="store_true", help="add the bump feature (observe_bumps)")
    parser.add_argument("--l2", type=float, default=1e-3)
    parser.add_argument(
        "--oracle-heading", type=float, default=None, help="degrees: the oracle's labels also face home within this"
    )
    parser.add_argument("--world", nargs="*", default=[], help="VisualHoming-v0 KEY=VALUE overrides")
    parser.add_argument(
        "--home-test",
        choices=tuple(HOME_TESTS),
        default="views",
        help="the visual stop: the paper's DeepNRB >= 0.97, calibrated on near misses, or that on the home views",
    )
    add_goal_view_arguments(parser)
    return parser


def main() -> None:
    args = parser().parse_args()
    print(f"command: python {' '.join(sys.argv)}", flush=True)
    world_kwargs = protocol_world(args.world)
    env = gym.make("VisualHoming-v0", max_episode_steps=None, **{**world_kwargs, "terminate_on_success": False})
    env.reset(seed=0)
    world = env.unwrapped
    assert isinstance(world, VisualHomingEnv)
    fit = FeatureFit(
        **goal_view_layout(args), feature_kwargs={"include_codes": args.codes}, **HOME_TESTS[args.home_test]
    )
    features = fit_features(world, fit, seed=0)
    home = fit_home_test(world, fit, features)
    goal = VisualGoal(features, observe_bumps=args.bumps, home_test=home)
    print(f"home test: {home}", flush=True)
    print(f"features: {goal.observation_space.shape[0]} (codes {args.codes}, bump {args.bumps})", flush=True)
    tolerance = None if args.oracle_heading is None else float(np.deg2rad(args.oracle_heading))

    xs: list[np.ndarray] = []
    ys: list[int] = []
    policy: LinearPolicy | None = None
    for round_index in range(args.rounds + 1):
        new_x: list[np.ndarray] = []
        new_y: list[int] = []
        for episode in range(args.episodes):
            seed = 10_000 * (round_index + 1) + episode
            run = rollout(env, goal, policy, seed, args.max_steps, False, tolerance)
            new_x += run["x"]
            new_y += run["y"]
        if policy is not None and new_x:
            agreement = float((policy.act(np.stack(new_x)) == np.array(new_y)).mean())
        else:
            agreement = float("nan")
        xs += new_x
        ys += new_y
        x, y = np.stack(xs), np.array(ys)
        policy = LinearPolicy(args.l2).fit(x, y)
        train_agreement = float((policy.act(x) == y).mean())
        line = [f"round {round_index}: {len(ys)} labels, fit agreement {train_agreement:.2f}"]
        line.append(f"held-out agreement {agreement:.2f}")
        for visual_stop in (True, False):
            runs = [
                rollout(env, goal, policy, seed, args.max_steps, visual_stop, tolerance)
                for seed in range(args.eval_episodes)
            ]
            home = np.mean([r["home"] for r in runs])
            steps = np.median([r["steps"] for r in runs if r["home"]]) if any(r["home"] for r in runs) else None
            pressed = sum(r["pressed"] for r in runs)
            false_stops = [r["distance"] for r in runs if r["stopped"] and not r["home"]]
            rule = "visual stop" if visual_stop else "true stop"
            line.append(
                f"{rule}: home {home:.2f} (median steps {steps}, pressed {pressed}, "
                f"false stops {len(false_stops)}{' at ' + str(false_stops) + ' m' if false_stops else ''})"
            )
        print("; ".join(line), flush=True)
    env.close()


if __name__ == "__main__":
    main()
