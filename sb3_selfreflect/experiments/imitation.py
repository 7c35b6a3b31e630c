"""
Imitation of the oracle on the protocol's features (DAgger, Ross et al., 2011): the oracle's
actions from a pose, a linear policy of the actor's class (argmax of one linear score per action)
fitted by multinomial logistic regression, and the rollouts that label the states visited.
``scripts/imitate_oracle.py`` runs the rounds.
"""

from typing import Any

import gymnasium as gym
import numpy as np
import torch

from sb3_selfreflect.envs.actions import FORWARD
from sb3_selfreflect.envs.homing.oracle import shortest_actions
from sb3_selfreflect.envs.homing.visual_homing import VisualHomingEnv
from sb3_selfreflect.vision.visual_goal import VisualGoal


def oracle_actions(world: VisualHomingEnv, heading_tolerance: float | None) -> list[int] | None:
    """
    The oracle's actions from the robot's pose ([] at home), or None where home is out of reach.

    :param heading_tolerance: radians; the oracle also turns to face home within it
    """
    x, y, heading = (float(v) for v in world.robot.pose)
    return shortest_actions(
        world.spec_arena, (x, y, heading), world.motion, world.robot.spec.radius, world.goal_radius, heading_tolerance
    )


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
