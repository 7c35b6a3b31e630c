"""
The paper's visual goal: the agent sees DeepNRB features, decides it is home when the home test
says so (:mod:`sb3_selfreflect.vision.home_test`; the paper's: DeepNRB passes 0.97), and is
rewarded from what it sees. The core (:class:`VisualGoal`) works on images and
actions alone, so a gymnasium wrapper and a VecEnv wrapper for the real robot can share it.
"""

from dataclasses import asdict, dataclass
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from sb3_selfreflect.envs.actions import FORWARD, TURN_LEFT, TURN_RIGHT
from sb3_selfreflect.vision.features import DeepNRBFeatures
from sb3_selfreflect.vision.home_test import HomeTest

# The paper's configuration (sigmoid critic) shifts every step's reward by (1 − γ) c with γ = 0.9
# and c = 0.7, the value of never arriving: inside the critic's range.
SIGMOID_CRITIC_REWARD: dict[str, float] = dict(step_reward=0.07)


@dataclass(frozen=True)
class VisualReward:
    """
    The paper's reward mix (§II.F and its ref. [14]), computed from DeepNRB. Every term is added,
    a cost as a negative reward (the worlds' convention: ``VisualHoming-v0``'s ``turn_reward``,
    ``bump_reward``): every step costs time (``step_reward`` < 0), and from there:

    - ``turn_reward`` (< 0) for a turn (turning costs more than going straight);
    - ``reactive_reward`` (< 0) for reactive behaviour: bumping into something (when the world
      reports ``info["collided"]``) or a turn that undoes the previous one (dithering);
    - ``approach_reward`` for a step that raises DeepNRB while it is above ``approach_threshold``;
    - ``goal_reward`` on arriving: when the home test says home, which ends the episode.

    :param approach_threshold: DeepNRB above which approaching is rewarded
    :param step_reward: reward of every step; a sigmoid critic, which cannot represent negative
        returns, needs it shifted to (1 − γ) c > 0 (:data:`SIGMOID_CRITIC_REWARD`, ``docs/ALGORITHM.md``,
        "Scales")
    :param turn_reward: added for a turn
    :param reactive_reward: added for a bump or a turn undoing the previous one
    :param approach_reward: added for an approaching step
    :param goal_reward: added on arriving
    """

    approach_threshold: float = 0.75
    step_reward: float = -0.01
    turn_reward: float = -0.04
    reactive_reward: float = -0.03
    approach_reward: float = 0.02
    goal_reward: float = 1.0

    def __post_init__(self) -> None:
        if not 0 < self.approach_threshold <= 1:
            raise ValueError(f"approach_threshold={self.approach_threshold!r} must lie in (0, 1]")
        for name, value in asdict(self).items():
            if not np.isfinite(value):
                raise ValueError(f"{name}={value!r} must be finite")

    def __call__(
        self, nrb: float, previous_nrb: float, action: int, previous_action: int | None, bumped: bool, home: bool
    ) -> float:
        """
        :param home: whether the home test says the robot is home
        :return: the reward
        """
        turning = action != FORWARD
        undoing = turning and previous_action is not None and {action, previous_action} == {TURN_LEFT, TURN_RIGHT}
        reward = self.step_reward + (self.turn_reward if turning else 0.0)
        reward += self.reactive_reward if (bumped or undoing) else 0.0
        if nrb >= self.approach_threshold and nrb > previous_nrb:
            reward += self.approach_reward
        if home:
            reward += self.goal_reward
        return float(reward)


class VisualGoal:
    """
    Features, reward and "am I home?" for one robot, from its camera images.

    :param features: a fitted :class:`DeepNRBFeatures`
    :param reward: the reward rule
    :param observe_bumps: append one more feature, 1 after a step that bumped into something (a
        touch sensor): a blocked forward step leaves the image unchanged, and without it a greedy
        policy that drives into a wall sees the same observation, and drives into it, for ever
    :param home_test: decides "home"; ``None``: the paper's (DeepNRB ≥ 0.97)
    """

    def __init__(
        self,
        features: DeepNRBFeatures,
        reward: VisualReward | None = None,
        observe_bumps: bool = False,
        home_test: HomeTest | None = None,
    ) -> None:
        self.features = features
        self.reward = VisualReward() if reward is None else reward
        self.observe_bumps = observe_bumps
        self.home_test = HomeTest() if home_test is None else home_test
        size = features.n_features + int(observe_bumps)
        self.observation_space = spaces.Box(0.0, 1.0, (size,), np.float32)
        self._nrb = 0.0
        self._action: int | None = None

    def reset(self, image: np.ndarray) -> tuple[np.ndarray, dict[str, Any]]:
        """
        :param image: the first camera image of an episode
        :return: (features, info additions)
        """
        observation, score, home = self._see(image)
        self._action = None
        return self._observe(observation, False), {"deep_nrb": self._nrb, "home_score": score, "visual_home": home}

    def _see(self, image: np.ndarray) -> tuple[np.ndarray, float, bool]:
        """:return: the features, the home test's score, whether it says home; DeepNRB in ``_nrb``"""
        codes = self.features.codes(image)
        observation, nrb = self.features.from_codes(codes)
        self._nrb = float(nrb[0])
        score = self.home_test.score(self.features, codes)
        return observation[0], float(score[0]), bool(self.home_test(score)[0])

    def _observe(self, features: np.ndarray, bumped: bool) -> np.ndarray:
        return np.append(features, np.float32(bumped)) if self.observe_bumps else features

    def step(self, image: np.ndarray, action: int, bumped: bool) -> tuple[np.ndarray, float, bool, dict[str, Any]]:
        """
        :param image: the camera image after the action
        :param action: the action taken
        :param bumped: whether the robot touched something (False when unknown)
        :return: (features, reward, home, info additions)
        """
        previous_nrb = self._nrb
        observation, score, home = self._see(image)
        reward = self.reward(self._nrb, previous_nrb, int(action), self._action, bumped, home)
        self._action = int(action)
        info = {"deep_nrb": self._nrb, "home_score": score, "visual_home": home}
        return self._observe(observation, bumped), reward, home, info


class VisualGoalWrapper(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """
    Turn a camera world (image observations, ``Discrete`` forward/left/right actions) into the
    paper's task: the observation is the DeepNRB feature vector, the episode ends when the home
    test says home (the agent *thinks* it is home), the reward is :class:`VisualReward`'s, the
    last camera image stays in ``last_image``. The world's own ``info`` passes through untouched
    (``is_success`` of a simulated world is the ground truth: *is* home); ``deep_nrb``,
    ``home_score`` (the home test's similarity) and ``visual_home`` are added.
    The world's own termination, if any, still ends the episode: build it with
    ``terminate_on_success=False`` to leave the decision to the agent.

    :param env: the camera world
    :param features: a fitted :class:`DeepNRBFeatures`, or the path of a saved one
    :param reward: the reward rule, or the keyword arguments of a :class:`VisualReward`
    :param observe_bumps: append the bump feature (:class:`VisualGoal`) from the world's
        ``info["collided"]``
    :param home_test: a :class:`HomeTest` or the path of a saved one; ``None``: the paper's
    """

    def __init__(
        self,
        env: gym.Env,
        features: DeepNRBFeatures | str,
        reward: VisualReward | dict[str, float] | None = None,
        observe_bumps: bool = False,
        home_test: HomeTest | str | None = None,
    ) -> None:
        gym.utils.RecordConstructorArgs.__init__(
            self, features=features, reward=reward, observe_bumps=observe_bumps, home_test=home_test
        )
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
        test = HomeTest.load(home_test) if isinstance(home_test, str) else home_test
        self.goal = VisualGoal(model, rule, observe_bumps, test)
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
