"""
The paper's feature preparation in a simulated VisualHoming world: goal identification, the
exploratory run, and fitting :class:`DeepNRBFeatures`; and the wrapper that does it for rl-zoo3.
"""

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from sb3_selfreflect.envs.actions import exploration_action
from sb3_selfreflect.envs.homing.visual_homing import VisualHomingEnv
from sb3_selfreflect.vision.features import DeepNRBFeatures
from sb3_selfreflect.vision.home_test import (
    HOME_VIEWS,
    NEAR_MISS_RADII,
    PAPER_THRESHOLD,
    HomeTest,
    ViewPlaces,
    home_view_poses,
    near_miss_poses,
)
from sb3_selfreflect.vision.visual_goal import VisualGoalWrapper


@dataclass
class FeatureFit:
    """
    How the feature model is prepared in simulation (the paper's §III, steps 1–3).

    :param n_goal_views: snapshots of home per distance
    :param goal_view_spread: degrees between the first and the last goal view
    :param goal_view_distances: metres behind home of each set of goal views
    :param exploration_images: images of the exploratory run
    :param exploration_walk: steps of random walk from each place the robot is put down
    :param feature_kwargs: keyword arguments of :class:`DeepNRBFeatures`
    :param near_miss_radii: metres from home of the operator's near-miss rings
        (:func:`~sb3_selfreflect.vision.home_test.near_miss_poses`) that calibrate the home test;
        ``None``: none, the threshold is ``home_threshold``
    :param home_views: where the home test's own snapshots of home are taken
        (:func:`~sb3_selfreflect.vision.home_test.home_view_poses`); ``None``: it compares with
        the goal views, as the paper's DeepNRB does
    :param home_threshold: the home test's least threshold (the paper's: 0.97)

    ``home_views`` may also hold each :class:`~sb3_selfreflect.vision.home_test.ViewPlaces` as the
    mapping of its fields (YAML, JSON).
    """

    # 9 headings x 6 distances: with 5 x 3, 2 % of the views facing the poster 0.45-0.9 m from home
    # passed for home, and 101 of 300 training episodes stopped there (docs/history/BENCHMARKS.md).
    n_goal_views: int = 9
    goal_view_spread: float = 30.0
    goal_view_distances: tuple[float, ...] = (-0.1, -0.05, 0.0, 0.05, 0.1, 0.15)
    exploration_images: int = 400
    exploration_walk: int = 20
    feature_kwargs: dict[str, Any] = field(default_factory=dict)
    near_miss_radii: tuple[float, ...] | None = NEAR_MISS_RADII
    home_views: tuple[ViewPlaces, ...] | None = HOME_VIEWS
    home_threshold: float = PAPER_THRESHOLD

    def __post_init__(self) -> None:
        for name in ("n_goal_views", "exploration_images", "exploration_walk"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name}={getattr(self, name)!r} must be >= 1")
        if self.home_views is not None:
            self.home_views = tuple(
                group
                if isinstance(group, ViewPlaces)
                else ViewPlaces(tuple(tuple(place) for place in group["places"]), group["spread"], group["n"])
                for group in self.home_views
            )


def explore(
    world: VisualHomingEnv, n_images: int, rng: np.random.Generator, walk: int = 20
) -> tuple[np.ndarray, np.ndarray]:
    """
    The exploratory run: the exploration walk (:func:`sb3_selfreflect.envs.actions.exploration_action`), the
    robot being put down at a random free place every ``walk`` steps, as a person would carry it
    around so that the images cover the whole arena.

    :param world: the simulated world
    :param n_images: images to collect
    :param rng: random generator
    :param walk: steps between two placements
    :return: the images, (n_images, H, W, 3) uint8, and the poses they were taken at, (n_images, 3)
    """
    half = world.spec_arena.size / 2 - world.robot.spec.radius
    images: list[np.ndarray] = []
    poses: list[np.ndarray] = []
    while len(images) < n_images:
        x, y, heading = rng.uniform(-half, half), rng.uniform(-half, half), rng.uniform(-np.pi, np.pi)
        if world.robot.place(x, y, heading):
            continue
        image, info = world.reset(options={"pose": (x, y, heading)})
        images.append(image)
        poses.append(world.robot.pose.copy())
        for _ in range(walk - 1):
            if len(images) == n_images:
                break
            before = world.robot.pose.copy()
            image, _, _, _, info = world.step(exploration_action(rng, bumped=info["collided"]))
            if not np.array_equal(world.robot.pose, before):  # a blocked step shows nothing new
                images.append(image)
                poses.append(world.robot.pose.copy())
    return np.stack(images), np.stack(poses)


def fit_features(world: VisualHomingEnv, fit: FeatureFit, seed: int = 0) -> DeepNRBFeatures:
    """
    Goal identification, the exploratory run and the feature model, in the simulated world.

    :param world: the simulated world
    :param fit: the goal-view, exploration and feature settings
    :param seed: seeds the exploration and the autoencoder
    :return: the fitted features
    """
    goal_views = world.goal_views(fit.n_goal_views, fit.goal_view_spread, tuple(fit.goal_view_distances))
    images, _ = explore(world, fit.exploration_images, np.random.default_rng(seed), fit.exploration_walk)
    return DeepNRBFeatures(**{"seed": seed, **fit.feature_kwargs}).fit(images, goal_views)


def fit_home_test(world: VisualHomingEnv, fit: FeatureFit, features: DeepNRBFeatures) -> HomeTest:
    """
    The home test of the identification stage: against the home views (``fit.home_views``) or
    the goal views, at ``fit.home_threshold`` or calibrated on the views of the near-miss places
    (``fit.near_miss_radii``), the places inside a wall left out.

    :param world: the simulated world
    :param fit: the identification settings
    :param features: the fitted features
    """
    home, poster = world.spec_arena.home, (world.spec_arena.home[0], world.spec_arena.size / 2)
    views = None if fit.home_views is None else views_at(world, home_view_poses(home, poster, fit.home_views))[0]
    if fit.near_miss_radii is None:
        return HomeTest(fit.home_threshold, None if views is None else features.codes(views))
    near = near_miss_views(world, tuple(fit.near_miss_radii))
    return HomeTest.calibrate(features, near, views, floor=fit.home_threshold)


def near_miss_views(world: VisualHomingEnv, radii: tuple[float, ...] = NEAR_MISS_RADII) -> np.ndarray:
    """:return: the camera views at the near-miss places (:func:`near_miss_poses`) inside no wall"""
    home = world.spec_arena.home
    return views_at(world, near_miss_poses(home, (home[0], world.spec_arena.size / 2), radii))[0]


def views_at(world: VisualHomingEnv, poses: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """
    The robot put at each pose in turn, then back where it was.

    :return: the camera views of the poses inside no wall, and those poses
    """
    saved = world.robot.pose.copy()
    views, kept = [], []
    for pose in poses:
        if not world.robot.place(*pose):  # True: it would touch a wall
            views.append(world.camera())
            kept.append(pose)
    world.robot.place(*saved)
    return np.stack(views), np.array(kept)


class SimulatedVisualGoalWrapper(VisualGoalWrapper):
    """
    :class:`VisualGoalWrapper` for a simulated VisualHoming world that loads its feature model
    from ``features`` and its home test from ``home_test``, or first fits them
    (:func:`fit_features`, :func:`fit_home_test`) and saves them there. For rl-zoo3 YAML
    (``env_wrapper``), where nothing else would prepare the files.

    :param env: a VisualHoming-v0 environment
    :param features: path of the ``.npz`` feature model
    :param reward: keyword arguments of :class:`VisualReward`
    :param seed: seed of the fitting
    :param home_test: path of the ``.npz`` home test; ``None``: beside the features,
        ``<features>.home_test.npz``
    :param fit_kwargs: fields of :class:`FeatureFit`
    """

    def __init__(
        self,
        env: gym.Env,
        features: str,
        reward: dict[str, float] | None = None,
        seed: int = 0,
        home_test: str | None = None,
        **fit_kwargs: Any,
    ) -> None:
        path = Path(features)
        test_path = path.with_suffix(".home_test.npz") if home_test is None else Path(home_test)
        world = env.unwrapped
        if not isinstance(world, VisualHomingEnv):
            raise ValueError(f"SimulatedVisualGoalWrapper needs a VisualHoming-v0 world, got {type(world).__name__}")
        fit = FeatureFit(**fit_kwargs)
        if not path.exists():
            path.parent.mkdir(parents=True, exist_ok=True)
            fit_features(world, fit, seed).save(path)
        if not test_path.exists():
            test_path.parent.mkdir(parents=True, exist_ok=True)
            fit_home_test(world, fit, DeepNRBFeatures.load(path)).save(test_path)
        super().__init__(env, str(path), reward, home_test=str(test_path))
