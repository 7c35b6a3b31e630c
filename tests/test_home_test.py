"""The home test: near-miss places and the threshold calibrated on their views."""

import numpy as np
import pytest

from sb3_selfreflect.vision.features import DeepNRBFeatures
from sb3_selfreflect.vision.home_test import PAPER_THRESHOLD, HomeTest, near_miss_poses


def test_near_miss_poses_ring_home_and_face_the_poster() -> None:
    home, poster = (-0.5, 0.4, np.pi / 2), (-0.5, 0.9)
    poses = near_miss_poses(home, poster, radii=(0.45, 0.7), bearings=8, heading_offsets=(-20.0, 0.0, 20.0))
    assert poses.shape == (2 * 8 * 3, 3)
    distances = np.hypot(poses[:, 0] - home[0], poses[:, 1] - home[1])
    assert np.allclose(np.sort(np.unique(distances.round(9))), [0.45, 0.7])
    bearing = np.arctan2(poster[1] - poses[:, 1], poster[0] - poses[:, 0])
    off = np.rad2deg((poses[:, 2] - bearing + np.pi) % (2 * np.pi) - np.pi)
    assert np.allclose(np.sort(np.unique(off.round(6))), [-20.0, 0.0, 20.0])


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
    raised = HomeTest.calibrate(features, near, margin=0.01, floor=0.0)
    assert raised.threshold == pytest.approx(min(1.0, nrb_near.max() + 0.01), abs=1e-12)


@pytest.mark.parametrize("threshold", [0.0, -0.5, 1.5, float("nan")])
def test_a_threshold_outside_the_unit_interval_is_refused(threshold: float) -> None:
    with pytest.raises(ValueError, match="threshold"):
        HomeTest(threshold)


def test_the_identification_stage_calibrates_on_near_miss_views_inside_no_wall() -> None:
    import gymnasium as gym

    import envs  # noqa: F401  (registers VisualHoming-v0)
    from sb3_selfreflect.vision.simulated import FeatureFit, fit_features, fit_home_test

    env = gym.make("VisualHoming-v0", terminate_on_success=False, image_width=64, image_height=48)
    env.reset(seed=0)
    world = env.unwrapped
    fit = FeatureFit(n_goal_views=3, exploration_images=60, feature_kwargs=dict(epochs=30), near_miss_radii=(0.5,))
    features = fit_features(world, fit, seed=0)
    pose = world.robot.pose.copy()
    calibrated = fit_home_test(world, fit, features)
    assert np.array_equal(world.robot.pose, pose)  # the robot is put back where it was
    home = world.spec_arena.home
    views = []
    for place in near_miss_poses(home, (home[0], world.spec_arena.size / 2), (0.5,)):
        if not world.robot.place(*place):
            views.append(world.camera())
    assert 0 < len(views) < 48  # some of the 16 x 3 places lie in the wall
    nrb = features.deep_nrb(np.stack(views))
    assert calibrated.threshold == max(PAPER_THRESHOLD, float(np.nextafter(float(nrb.max()), 2.0)))
    assert not calibrated(nrb).any()
    assert fit_home_test(world, FeatureFit(near_miss_radii=None), features) == HomeTest()
    env.close()
