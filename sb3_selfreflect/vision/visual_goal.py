"""
The paper's visual goal: the agent sees DeepNRB features, decides it is home when DeepNRB passes a
threshold, and is rewarded from what it sees. The core (:class:`VisualGoal`) works on images and
actions alone, so a gymnasium wrapper and a VecEnv wrapper for the real robot can share it.
"""

from dataclasses import asdict, dataclass
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from envs.actions import FORWARD, TURN_LEFT, TURN_RIGHT
from sb3_selfreflect.vision.features import DeepNRBFeatures

# The paper's configuration (sigmoid critic) shifts every step's reward by (1 − γ) c with γ = 0.9
# and c = 0.7, the value of never arriving: inside the critic's range.
SIGMOID_CRITIC_REWARD: dict[str, float] = dict(step_reward=0.07)


@dataclass(frozen=True)
class VisualReward:
    """
    The paper's reward mix (§II.F and its ref. [14]), computed from DeepNRB: every step costs time
    (``step_reward`` < 0), and from there:

    - ``turn_cost`` for a turn (turning costs more than going straight);
    - ``reactive_cost`` for reactive behaviour: bumping into something (when the world reports
      ``info["collided"]``) or a turn that undoes the previous one (dithering);
    - ``approach_reward`` for a step that raises DeepNRB while it is above ``approach_threshold``;
    - ``goal_reward`` on arriving: DeepNRB ≥ ``goal_threshold``, which ends the episode.

    :param goal_threshold: DeepNRB at which the agent is home (the paper: 0.97)
    :param approach_threshold: DeepNRB above which approaching is rewarded
    :param step_reward: reward of every step; a sigmoid critic, which cannot represent negative
        returns, needs it shifted to (1 − γ) c > 0 (:data:`SIGMOID_CRITIC_REWARD`, ``docs/ALGORITHM.md``,
        "Scales")
    :param turn_cost: subtracted for a turn
    :param reactive_cost: subtracted for a bump or a turn undoing the previous one
    :param approach_reward: added for an approaching step
    :param goal_reward: added on arriving
    """

    goal_threshold: float = 0.97
    approach_threshold: float = 0.75
    step_reward: float = -0.01
    turn_cost: float = 0.04
    reactive_cost: float = 0.03
    approach_reward: float = 0.02
    goal_reward: float = 1.0

    def __post_init__(self) -> None:
        if not 0 < self.approach_threshold <= self.goal_threshold <= 1:
            raise ValueError(
                f"need 0 < approach_threshold <= goal_threshold <= 1, got approach_threshold="
                f"{self.approach_threshold!r}, goal_threshold={self.goal_threshold!r}"
            )
        for name, value in asdict(self).items():
            if not np.isfinite(value):
                raise ValueError(f"{name}={value!r} must be finite")

    def __call__(
        self, nrb: float, previous_nrb: float, action: int, previous_action: int | None, bumped: bool
    ) -> tuple[float, bool]:
        """
        :return: (reward, home)
        """
        turning = action != FORWARD
        undoing = turning and previous_action is not None and {action, previous_action} == {TURN_LEFT, TURN_RIGHT}
        reward = self.step_reward - (self.turn_cost if turning else 0.0)
        reward -= self.reactive_cost if (bumped or undoing) else 0.0
        if nrb >= self.approach_threshold and nrb > previous_nrb:
            reward += self.approach_reward
        home = nrb >= self.goal_threshold
        if home:
            reward += self.goal_reward
        return float(reward), bool(home)


class VisualGoal:
    """
    Features, reward and "am I home?" for one robot, from its camera images.

    :param features: a fitted :class:`DeepNRBFeatures`
    :param reward: the reward rule
    :param observe_bumps: append one more feature, 1 after a step that bumped into something (a
        touch sensor): a blocked forward step leaves the image unchanged, and without it a greedy
        policy that drives into a wall sees the same observation, and drives into it, for ever
    """

    def __init__(
        self, features: DeepNRBFeatures, reward: VisualReward | None = None, observe_bumps: bool = False
    ) -> None:
        self.features = features
        self.reward = VisualReward() if reward is None else reward
        self.observe_bumps = observe_bumps
        size = features.n_features + int(observe_bumps)
        self.observation_space = spaces.Box(0.0, 1.0, (size,), np.float32)
        self._nrb = 0.0
        self._action: int | None = None

    def reset(self, image: np.ndarray) -> tuple[np.ndarray, dict[str, Any]]:
        """
        :param image: the first camera image of an episode
        :return: (features, info additions)
        """
        observation, nrb = self.features.features_and_nrb(image)
        self._nrb, self._action = float(nrb[0]), None
        return self._observe(observation[0], False), {
            "deep_nrb": self._nrb,
            "visual_home": self._nrb >= self.reward.goal_threshold,
        }

    def _observe(self, features: np.ndarray, bumped: bool) -> np.ndarray:
        return np.append(features, np.float32(bumped)) if self.observe_bumps else features

    def step(self, image: np.ndarray, action: int, bumped: bool) -> tuple[np.ndarray, float, bool, dict[str, Any]]:
        """
        :param image: the camera image after the action
        :param action: the action taken
        :param bumped: whether the robot touched something (False when unknown)
        :return: (features, reward, home, info additions)
        """
        observation, nrb = self.features.features_and_nrb(image)
        reward, home = self.reward(float(nrb[0]), self._nrb, int(action), self._action, bumped)
        self._nrb, self._action = float(nrb[0]), int(action)
        return self._observe(observation[0], bumped), reward, home, {"deep_nrb": self._nrb, "visual_home": home}


class VisualGoalWrapper(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """
    Turn a camera world (image observations, ``Discrete`` forward/left/right actions) into the
    paper's task: the observation is the DeepNRB feature vector, the episode ends when DeepNRB
    reaches the goal threshold (the agent *thinks* it is home), the reward is
    :class:`VisualReward`'s, the last camera image stays in ``last_image``. The world's own
    ``info`` passes through untouched (``is_success`` of a
    simulated world is the ground truth: *is* home); ``deep_nrb`` and ``visual_home`` are added.
    The world's own termination, if any, still ends the episode: build it with
    ``terminate_on_success=False`` to leave the decision to the agent.

    :param env: the camera world
    :param features: a fitted :class:`DeepNRBFeatures`, or the path of a saved one
    :param reward: the reward rule, or the keyword arguments of a :class:`VisualReward`
    :param observe_bumps: append the bump feature (:class:`VisualGoal`) from the world's
        ``info["collided"]``
    """

    def __init__(
        self,
        env: gym.Env,
        features: DeepNRBFeatures | str,
        reward: VisualReward | dict[str, float] | None = None,
        observe_bumps: bool = False,
    ) -> None:
        gym.utils.RecordConstructorArgs.__init__(self, features=features, reward=reward, observe_bumps=observe_bumps)
        super().__init__(env)
        space = env.observation_space
        if not (isinstance(space, spaces.Box) and space.dtype == np.uint8 and space.shape[-1:] == (3,)):
            raise ValueError(f"VisualGoalWrapper needs RGB image observations (uint8, H×W×3), got {space}")
        if not isinstance(env.action_space, spaces.Discrete) or env.action_space.n < 3:
            raise ValueError(f"VisualGoalWrapper needs Discrete forward/left/right actions, got {env.action_space}")
        model = DeepNRBFeatures.load(features) if isinstance(features, str) else features
        if model.image_shape is not None and tuple(model.image_shape) != tuple(space.shape):
            raise ValueError(
                f"the feature model was fitted on {model.image_shape} images, the world gives {space.shape}"
            )
        rule = VisualReward(**reward) if isinstance(reward, dict) else reward
        self.goal = VisualGoal(model, rule, observe_bumps)
        self.observation_space = self.goal.observation_space
        self.last_image: np.ndarray | None = None

    def reset(self, **kwargs) -> tuple[np.ndarray, dict[str, Any]]:
        image, info = self.env.reset(**kwargs)
        self.last_image = image
        observation, extra = self.goal.reset(image)
        return observation, {**info, **extra}

    def step(self, action: int) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        image, _, terminated, truncated, info = self.env.step(action)
        self.last_image = image
        observation, reward, home, extra = self.goal.step(image, action, bool(info.get("collided", False)))
        return observation, reward, terminated or home, truncated and not home, {**info, **extra}
