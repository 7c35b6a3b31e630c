"""
What the protocol's policy class can do behind the barrier, learning aside: a linear policy on the
protocol's features (argmax over one linear score per action, the class of SelfReflectAC's actor),
trained by imitation of the oracle with DAgger (Ross et al., 2011), then run frozen and greedy from
the start region as the paper's cool-down does.

Each round runs ``--episodes`` episodes from the start region with the current policy (round 0:
the oracle), labels every state visited with the oracle's first action from there, and fits a
multinomial logistic regression (L2) on all the labels so far. The frozen greedy policy of each
round is evaluated on ``--eval-episodes`` start poses with two stopping rules: the protocol's
visual goal (DeepNRB >= 0.97) and the ground truth (within the goal radius), which separates what
the policy can do from what the home test lets it show. Labels on held-out states (the last
round's, before they join the training set) measure how far the features tell the oracle's
action at all.

    python scripts/imitate_oracle.py --rounds 6 --episodes 20
    python scripts/imitate_oracle.py --codes --bumps
"""

import argparse
import sys
from typing import Any

import gymnasium as gym
import numpy as np
import torch

import envs  # noqa: F401  (registers the ids)
from envs.actions import FORWARD
from envs.oracle import shortest_actions
from envs.visual_homing import VisualHomingEnv
from sb3_selfreflect.experiments.protocol import add_goal_view_arguments, goal_view_layout, protocol_world
from sb3_selfreflect.vision.simulated import FeatureFit, fit_features
from sb3_selfreflect.vision.visual_goal import VisualGoal


def oracle_actions(world: VisualHomingEnv, heading_tolerance: float | None) -> list[int] | None:
    """
    The oracle's actions from the robot's pose ([] at home), or None where home is out of reach.

    :param heading_tolerance: radians; the oracle also turns to face home within it
    """
    actions = shortest_actions(
        world.spec_arena,
        tuple(world.robot.pose),
        world.motion,
        world.robot.spec.radius,
        world.goal_radius,
        heading_tolerance,
    )
    return actions


class LinearPolicy:
    """
    Argmax of one linear score per action on standardised features, fitted as a multinomial
    logistic regression.

    :param l2: weight decay of the fit
    """

    def __init__(self, l2: float = 1e-3) -> None:
        self.l2 = l2
        self.mean: np.ndarray | None = None
        self.scale: np.ndarray | None = None
        self.weights: torch.Tensor | None = None

    def fit(self, x: np.ndarray, y: np.ndarray, n_actions: int = 3) -> "LinearPolicy":
        self.mean, self.scale = x.mean(axis=0), x.std(axis=0) + 1e-6
        inputs = torch.as_tensor((x - self.mean) / self.scale, dtype=torch.float64)
        targets = torch.as_tensor(y, dtype=torch.long)
        weights = torch.zeros(inputs.shape[1] + 1, n_actions, dtype=torch.float64, requires_grad=True)
        optimizer = torch.optim.LBFGS([weights], max_iter=300, line_search_fn="strong_wolfe")
        ones = torch.ones(len(inputs), 1, dtype=torch.float64)
        design = torch.cat([inputs, ones], dim=1)

        def closure() -> torch.Tensor:
            optimizer.zero_grad()
            loss = torch.nn.functional.cross_entropy(design @ weights, targets)
            loss = loss + self.l2 * (weights[:-1] ** 2).sum()
            loss.backward()
            return loss

        optimizer.step(closure)
        self.weights = weights.detach()
        return self

    def act(self, x: np.ndarray) -> np.ndarray:
        assert self.weights is not None and self.mean is not None and self.scale is not None
        inputs = torch.as_tensor((np.atleast_2d(x) - self.mean) / self.scale, dtype=torch.float64)
        scores = inputs @ self.weights[:-1] + self.weights[-1]
        return scores.argmax(dim=1).numpy()


def rollout(
    env: gym.Env,
    goal: VisualGoal,
    policy: LinearPolicy | None,
    seed: int,
    max_steps: int,
    visual_stop: bool,
    heading_tolerance: float | None = None,
) -> dict[str, Any]:
    """
    One episode from the start region; ``policy=None`` follows the oracle. Without the visual stop
    the episode ends on the oracle's arrival, and every state visited is labelled with the oracle's
    action; with it, the episode ends when DeepNRB passes the goal threshold, and nothing is
    labelled (the oracle's search is the costly part of a step).

    :param heading_tolerance: radians; the oracle's labels also turn to face home within it

    :return: the observations and oracle labels of the states visited, the steps, whether the
        robot stopped at home (ground truth), whether it ended pressed into a wall, whether it
        stopped before the step cap, and its path distance to home at the end (metres)
    """
    world = env.unwrapped
    assert isinstance(world, VisualHomingEnv)
    image, info = env.reset(seed=seed)
    observation, _ = goal.reset(image)
    observations, labels, bumps = [], [], 0
    steps, home, stopped = 0, False, False
    while steps < max_steps:
        label = None
        if not visual_stop:
            actions = oracle_actions(world, heading_tolerance)
            if actions == []:
                home = stopped = True
                break
            if actions:
                label = actions[0]
                observations.append(observation)
                labels.append(label)
        if policy is not None:
            action = int(policy.act(observation)[0])
        else:
            action = FORWARD if label is None else label  # home out of the oracle's reach: drive on
        image, _, _, _, info = env.step(action)
        steps += 1
        observation, _, visual_home, _ = goal.step(image, action, bool(info["collided"]))
        bumps = bumps + 1 if info["collided"] else 0
        if visual_stop and visual_home:
            home, stopped = bool(info["is_success"]), True
            break
    return dict(
        x=observations,
        y=labels,
        steps=steps,
        home=home,
        pressed=not stopped and bumps >= 10,
        stopped=stopped,
        distance=round(float(info["distance_to_home"]), 2),
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--rounds", type=int, default=6, help="DAgger rounds after the oracle's")
    parser.add_argument("--episodes", type=int, default=20, help="episodes per round")
    parser.add_argument("--eval-episodes", type=int, default=20, help="frozen greedy episodes per evaluation")
    parser.add_argument("--max-steps", type=int, default=500)
    parser.add_argument("--codes", action="store_true", help="add the pooled codes (include_codes)")
    parser.add_argument("--bumps", action="store_true", help="add the bump feature (observe_bumps)")
    parser.add_argument("--l2", type=float, default=1e-3)
    parser.add_argument(
        "--oracle-heading", type=float, default=None, help="degrees: the oracle's labels also face home within this"
    )
    parser.add_argument("--world", nargs="*", default=[], help="VisualHoming-v0 KEY=VALUE overrides")
    add_goal_view_arguments(parser)
    args = parser.parse_args()
    print(f"command: python {' '.join(sys.argv)}", flush=True)
    world_kwargs = protocol_world(args.world)
    env = gym.make("VisualHoming-v0", max_episode_steps=None, **{**world_kwargs, "terminate_on_success": False})
    env.reset(seed=0)
    world = env.unwrapped
    assert isinstance(world, VisualHomingEnv)
    fit = FeatureFit(**goal_view_layout(args), feature_kwargs={"include_codes": args.codes})
    features = fit_features(world, fit, seed=0)
    goal = VisualGoal(features, observe_bumps=args.bumps)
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
