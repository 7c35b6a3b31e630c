"""The home test: its views of home, near-miss places and the threshold calibrated on their views."""

from pathlib import Path

import numpy as np
import pytest

from sb3_selfreflect.vision.features import DeepNRBFeatures
from sb3_selfreflect.vision.home_test import (
    HOME_VIEWS,
    PAPER_THRESHOLD,
    HomeTest,
    ViewPlaces,
    home_view_poses,
    near_miss_poses,
)


def test_near_miss_poses_ring_home_and_face_the_poster() -> None:
    home, poster = (-0.5, 0.4, np.pi / 2), (-0.5, 0.9)
    poses = near_miss_poses(home, poster, radii=(0.45, 0.7), bearings=8, heading_offsets=(-20.0, 0.0, 20.0))
    assert poses.shape == (2 * 8 * 3, 3)
    distances = np.hypot(poses[:, 0] - home[0], poses[:, 1] - home[1])
    assert np.allclose(np.sort(np.unique(distances.round(9))), [0.45, 0.7])
    bearing = np.arctan2(poster[1] - poses[:, 1], poster[0] - poses[:, 0])
    off = np.rad2deg((poses[:, 2] - bearing + np.pi) % (2 * np.pi) - np.pi)
    assert np.allclose(np.sort(np.unique(off.round(6))), [-20.0, 0.0, 20.0])


def test_home_view_poses_stand_in_homes_frame_and_face_the_poster() -> None:
    home, poster = (-0.5, 0.4, np.pi / 2), (-0.5, 0.9)  # facing north: "left" is west
    views = (ViewPlaces(((0.0, 0.0), (0.0, 0.2)), 90.0, 3), ViewPlaces(((0.1, 0.1), (-0.2, 0.0)), 0.0, 1))
    poses = home_view_poses(home, poster, views)
    assert poses.shape == (2 * 3 + 2, 3)
    np.testing.assert_allclose(poses[:3, :2], [[-0.5, 0.4]] * 3, atol=1e-12)
    np.testing.assert_allclose(np.rad2deg(poses[:3, 2] - np.pi / 2), [-45.0, 0.0, 45.0], atol=1e-9)
    np.testing.assert_allclose(poses[3:6, :2], [[-0.5, 0.6]] * 3, atol=1e-12)
    np.testing.assert_allclose(poses[6:, :2], [[-0.6, 0.5], [-0.3, 0.4]], atol=1e-12)
    bearing = np.arctan2(poster[1] - poses[6:, 1], poster[0] - poses[6:, 0])
    np.testing.assert_allclose(poses[6:, 2], bearing, atol=1e-12)  # facing the poster itself
    shipped = home_view_poses(home, poster)
    assert len(shipped) == sum(len(group.places) * group.n for group in HOME_VIEWS)
    offsets = np.hypot(shipped[:, 0] - home[0], shipped[:, 1] - home[1])
    assert offsets.max() <= 0.3 + 1e-9  # every snapshot inside the 0.4 m a success counts within


@pytest.mark.parametrize("places, spread, n", [((), 30.0, 3), (((0.0, 0.0),), 30.0, 0), (((0.0, 0.0),), 400.0, 3)])
def test_view_places_refuse_an_empty_or_impossible_set(places: tuple, spread: float, n: int) -> None:
    with pytest.raises(ValueError, match="ViewPlaces"):
        ViewPlaces(places, spread, n)


@pytest.fixture(scope="module")
def fitted() -> tuple[DeepNRBFeatures, np.ndarray]:
    rng = np.random.default_rng(0)
    images = rng.integers(0, 256, (40, 24, 32, 3), dtype=np.uint8)
    goal = images[:4]
    return DeepNRBFeatures(n_filters=3, n_patches=200, pool=(2, 2), epochs=50).fit(images, goal), goal


def test_the_calibrated_threshold_passes_no_near_miss_and_every_view_above_it(
    fitted: tuple[DeepNRBFeatures, np.ndarray],
) -> None:
    features, goal = fitted
    rng = np.random.default_rng(1)
    # Near misses: other views, and noisy copies of the goal views (a high DeepNRB, below 1).
    noisy = np.clip(goal.astype(int) + rng.integers(-8, 9, goal.shape), 0, 255).astype(np.uint8)
    near = np.concatenate([rng.integers(0, 256, (20, 24, 32, 3), dtype=np.uint8), noisy])
    nrb_near = features.deep_nrb(near)
    assert 0.5 < nrb_near.max() < 1.0
    test = HomeTest.calibrate(features, near, floor=0.0)
    assert not test(nrb_near).any()  # none of the near misses is home
    highest = float(nrb_near.max())
    assert test.threshold == pytest.approx(highest, abs=1e-12) and test.threshold > highest
    assert test(features.deep_nrb(goal)).all()  # the goal views themselves are
    # Never below the paper's threshold, whatever the near misses score; a margin raises it.
    assert HomeTest.calibrate(features, near[:1]).threshold >= PAPER_THRESHOLD
    margin = (1.0 - highest) / 2
    raised = HomeTest.calibrate(features, near, margin=margin, floor=0.0)
    assert raised.threshold == pytest.approx(highest + margin, abs=1e-12)
    with pytest.raises(ValueError, match="no threshold"):  # a margin past 1 leaves nothing to call home
        HomeTest.calibrate(features, near, margin=2 * (1.0 - highest), floor=0.0)


def reference_score(features: DeepNRBFeatures, images: np.ndarray, views: np.ndarray) -> np.ndarray:
    """max over the views of mean exp(-(h - h_j)^2 / 2 sigma_f^2), in float64 from the codes"""
    h, v = features.codes(images).astype(np.float64), features.codes(views).astype(np.float64)
    sigma = features.sigma.astype(np.float64)[None, None, :, None]
    phi = np.exp(-((h[:, None] - v[None]) ** 2) / (2 * sigma**2))
    return phi.mean(axis=(2, 3)).max(axis=1)


def test_a_test_with_its_own_home_views_scores_against_them(fitted: tuple[DeepNRBFeatures, np.ndarray]) -> None:
    features = fitted[0]
    rng = np.random.default_rng(2)
    images = rng.integers(0, 256, (30, 24, 32, 3), dtype=np.uint8)
    home_views, near = images[:6], images[6:18]
    test = HomeTest.calibrate(features, near, home_views, floor=0.0)
    probe = images[18:]
    np.testing.assert_allclose(
        test.score(features, features.codes(probe)), reference_score(features, probe, home_views), rtol=1e-5
    )
    assert not np.allclose(test.score(features, features.codes(probe)), features.deep_nrb(probe), atol=1e-3)
    highest = reference_score(features, near, home_views).max()
    assert test.threshold == pytest.approx(highest, rel=1e-5) and not test.is_home(features, near).any()
    assert test.is_home(features, home_views).all()  # each home view is itself: score 1
    with pytest.raises(ValueError, match=r"near-miss view 1 scores 1\.000000 against home"):
        HomeTest.calibrate(features, np.concatenate([near[:1], home_views[2:3]]), home_views)
    # The paper's test (no views of its own) is DeepNRB against the goal views.
    np.testing.assert_allclose(HomeTest().score(features, features.codes(probe)), features.deep_nrb(probe))


def test_the_home_views_must_come_from_the_same_feature_model(fitted: tuple[DeepNRBFeatures, np.ndarray]) -> None:
    features, goal = fitted
    other = HomeTest(0.98, np.zeros((2, 5, 4), np.float32))  # 5 filters; the model has 3
    with pytest.raises(ValueError, match="different feature models"):
        other.score(features, features.codes(goal))
    with pytest.raises(ValueError, match="views must be"):
        HomeTest(0.98, np.zeros((0, 3, 4), np.float32))


def test_save_and_load_keep_the_threshold_and_the_views(
    fitted: tuple[DeepNRBFeatures, np.ndarray], tmp_path: Path
) -> None:
    features, goal = fitted
    with_views = HomeTest(0.981234567891, features.codes(goal))
    for test, name in ((with_views, "home_test.npz"), (HomeTest(), "paper.test")):
        path = test.save(tmp_path / name)
        assert path == tmp_path / name and HomeTest.load(path) == test
    assert HomeTest.load(tmp_path / "home_test.npz").threshold == 0.981234567891
    (tmp_path / "old.json").write_text('{"format": "sb3-selfreflect HomeTest 1", "threshold": 0.98}')
    np.savez(tmp_path / "other.npz", meta=np.array('{"format": "something else"}'))
    for bad in ("old.json", "other.npz", "missing.npz"):
        with pytest.raises(ValueError, match=f"{bad}: cannot read a home test"):
            HomeTest.load(tmp_path / bad)


@pytest.mark.parametrize("threshold", [0.0, -0.5, 1.5, float("nan")])
def test_a_threshold_outside_the_unit_interval_is_refused(threshold: float) -> None:
    with pytest.raises(ValueError, match="threshold"):
        HomeTest(threshold)


def test_the_identification_stage_calibrates_on_near_miss_views_inside_no_wall(tmp_path: Path) -> None:
    import gymnasium as gym

    import sb3_selfreflect.envs  # noqa: F401  (registers VisualHoming-v0)
    from sb3_selfreflect.vision.simulated import (
        FeatureFit,
        SimulatedVisualGoalWrapper,
        fit_features,
        fit_home_test,
        views_at,
    )

    env = gym.make("VisualHoming-v0", terminate_on_success=False, image_width=64, image_height=48)
    env.reset(seed=0)
    world = env.unwrapped
    small = dict(n_goal_views=3, exploration_images=60, feature_kwargs=dict(epochs=30))
    fit = FeatureFit(**small, near_miss_radii=(0.5,))
    features = fit_features(world, fit, seed=0)
    pose = world.robot.pose.copy()
    calibrated = fit_home_test(world, fit, features)
    assert np.array_equal(world.robot.pose, pose)  # the robot is put back where it was
    home = world.spec_arena.home
    poster = (home[0], world.spec_arena.size / 2)
    views = []
    for place in near_miss_poses(home, poster, (0.5,)):
        if not world.robot.place(*place):
            views.append(world.camera())
    assert 0 < len(views) < 48  # some of the 16 x 3 places lie in the wall
    home_views = []
    for place in home_view_poses(home, poster):
        if not world.robot.place(*place):
            home_views.append(world.camera())
    world.robot.place(*pose)
    assert calibrated.views is not None and len(calibrated.views) == len(home_views)
    np.testing.assert_array_equal(calibrated.views, features.codes(np.stack(home_views)))
    score = reference_score(features, np.stack(views), np.stack(home_views))
    assert calibrated.threshold == pytest.approx(max(PAPER_THRESHOLD, float(score.max())), rel=1e-6)
    assert not calibrated.is_home(features, np.stack(views)).any()
    # Against the goal views only: the threshold of the first calibration, on DeepNRB.
    on_goal = fit_home_test(world, FeatureFit(**small, near_miss_radii=(0.5,), home_views=None), features)
    nrb = features.deep_nrb(np.stack(views))
    assert on_goal.views is None and on_goal.threshold == max(
        PAPER_THRESHOLD, float(np.nextafter(float(nrb.max()), 2.0))
    )
    assert fit_home_test(world, FeatureFit(near_miss_radii=None, home_views=None), features) == HomeTest()
    fixed = fit_home_test(world, FeatureFit(near_miss_radii=None, home_threshold=0.99), features)
    assert fixed.threshold == 0.99 and fixed.views is not None
    # The rl-zoo3 wrapper fits both files the first time and reads them after.
    path = tmp_path / "features.npz"
    wrapped = SimulatedVisualGoalWrapper(env, str(path), **small, near_miss_radii=(0.5,))
    test_path = tmp_path / "features.home_test.npz"
    assert path.exists() and test_path.exists()
    assert wrapped.goal.home_test == HomeTest.load(test_path) and wrapped.goal.home_test.views is not None
    stamp = test_path.stat().st_mtime_ns
    again = SimulatedVisualGoalWrapper(env, str(path), **small, near_miss_radii=(0.5,))
    assert test_path.stat().st_mtime_ns == stamp and again.goal.home_test == wrapped.goal.home_test
    assert views_at(world, np.array([pose]))[0].shape == (1, 48, 64, 3)
    env.close()
