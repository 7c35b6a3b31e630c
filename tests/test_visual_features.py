"""Patch autoencoder, DeepNRB features and the visual-goal wrapper, on images rendered by VisualHoming-v0."""

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium.utils.env_checker import check_env as gym_check_env
from helpers import WIDE_WORLD
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import sb3_selfreflect.envs  # noqa: F401  (registers the ids)
from sb3_selfreflect.envs.actions import FORWARD, TURN_LEFT, TURN_RIGHT
from sb3_selfreflect.vision.features import DeepNRBFeatures
from sb3_selfreflect.vision.home_test import HomeTest
from sb3_selfreflect.vision.patch_autoencoder import PatchAutoencoder, sample_patches
from sb3_selfreflect.vision.simulated import explore
from sb3_selfreflect.vision.visual_goal import VisualGoal, VisualGoalWrapper, VisualReward

NOISE_FREE = dict(distance_noise=0.0, turn_noise=0.0, drift_noise=0.0)


@pytest.fixture(scope="module")
def world():
    env = gym.make("VisualHoming-v0", terminate_on_success=False, **WIDE_WORLD, **NOISE_FREE)
    env.reset(seed=0)
    yield env
    env.close()


@pytest.fixture(scope="module")
def explored(world) -> tuple[np.ndarray, np.ndarray]:
    return explore(world.unwrapped, 160, np.random.default_rng(0))


@pytest.fixture(scope="module")
def exploration(explored) -> np.ndarray:
    return explored[0]


@pytest.fixture(scope="module")
def goal_views(world) -> np.ndarray:
    return world.unwrapped.goal_views(5)


@pytest.fixture(scope="module")
def model(exploration, goal_views) -> DeepNRBFeatures:
    return DeepNRBFeatures(epochs=600, seed=0).fit(exploration, goal_views)


def test_exploration_covers_the_arena(explored) -> None:
    images, poses = explored
    assert images.shape == (160, 120, 160, 3) and images.dtype == np.uint8 and poses.shape == (160, 3)
    # Both sides of the barrier (y ≈ -0.1), both halves, all headings.
    assert (poses[:, 1] > 0).mean() > 0.25 and (poses[:, 1] < -0.2).mean() > 0.25
    assert (poses[:, 0] > 0).mean() > 0.25 and (poses[:, 0] < 0).mean() > 0.25
    assert len(np.unique(np.floor((poses[:, 2] % (2 * np.pi)) / (np.pi / 2)))) == 4
    assert len({img.tobytes() for img in images}) > 0.7 * len(images)  # noise-free: a turn back repeats a view


def test_autoencoder_reduces_reconstruction_error_on_real_patches(exploration) -> None:
    images = exploration.astype(np.float32) / 255.0
    images = (images - images.mean(axis=(0, 1, 2))) / images.std(axis=(0, 1, 2))
    patches = sample_patches(images, 1000, 6, np.random.default_rng(1))
    assert patches.shape == (1000, 108)
    autoencoder = PatchAutoencoder(6, 3, 9)
    losses = autoencoder.fit(patches[:800], epochs=600, seed=0)
    held_out = th.as_tensor(patches[800:])
    with th.no_grad():
        error = th.nn.functional.mse_loss(autoencoder(held_out), held_out).item()
    variance = float(patches[800:].var(axis=0).mean())  # error of always answering the mean
    assert losses[-1] < 0.2 * losses[0]
    assert error < 0.35 * variance


def test_filters_are_the_encoder_as_convolutions() -> None:
    rng = np.random.default_rng(0)
    autoencoder = PatchAutoencoder(6, 3, 9)
    autoencoder.fit(rng.normal(size=(200, 108)).astype(np.float32), epochs=5, seed=0)
    filters, bias = autoencoder.filters()
    assert filters.shape == (9, 3, 6, 6) and bias.shape == (9,)
    image = rng.normal(size=(6, 6, 3)).astype(np.float32)
    conv = th.nn.functional.conv2d(
        th.as_tensor(image.transpose(2, 0, 1))[None], th.as_tensor(filters), th.as_tensor(bias)
    )
    with th.no_grad():
        encoded = autoencoder.encode(th.as_tensor(image.reshape(1, -1)))
    np.testing.assert_allclose(th.sigmoid(conv).numpy().ravel(), encoded.numpy().ravel(), rtol=1e-5, atol=1e-6)


def test_codes_equal_a_numpy_sliding_window(model, goal_views) -> None:
    image = goal_views[0]
    scaled = (image.astype(np.float32) / 255.0 - model.mean) / model.std
    stride, size = model.config["stride"], model.config["patch_size"]
    rows = range(0, image.shape[0] - size + 1, stride)
    columns = range(0, image.shape[1] - size + 1, stride)
    maps = np.empty((9, len(rows), len(columns)))
    for a, r in enumerate(rows):
        for b, c in enumerate(columns):
            window = scaled[r : r + size, c : c + size].transpose(2, 0, 1)
            maps[:, a, b] = 1 / (1 + np.exp(-(np.tensordot(model.filters, window, axes=3) + model.bias)))
    d1, d2 = model.config["pool"]
    pooled = [
        maps[
            :,
            (i * maps.shape[1]) // d1 : -((-(i + 1) * maps.shape[1]) // d1),
            (j * maps.shape[2]) // d2 : -((-(j + 1) * maps.shape[2]) // d2),
        ].mean(axis=(1, 2))
        for i in range(d1)
        for j in range(d2)
    ]
    np.testing.assert_allclose(model.codes(image)[0], np.stack(pooled, axis=1), rtol=1e-4, atol=1e-5)


@pytest.mark.parametrize("granularity", ["cell", "filter"])
def test_features_and_deep_nrb_equal_the_radial_basis_formula(model, exploration, goal_views, granularity) -> None:
    # φ_{j,f,c} = exp(−(h_{f,c}(s) − h_{f,c}(v_j))² / 2σ_f²) per cell, or with ‖h_f(s) − h_f(v_j)‖ per
    # filter; DeepNRB = max_j of the mean of φ_j; written out in loops from the codes and σ.
    fitted = (
        model
        if granularity == "cell"
        else DeepNRBFeatures(granularity="filter", epochs=50).fit(exploration, goal_views)
    )
    images = exploration[::40]
    codes, goal = fitted.codes(images), fitted.goal_codes
    expected_phi = np.empty((len(images), *goal.shape) if granularity == "cell" else (len(images), *goal.shape[:2]))
    for n in range(len(images)):
        for j in range(len(goal)):
            for f in range(goal.shape[1]):
                if granularity == "cell":
                    for c in range(goal.shape[2]):
                        d = codes[n, f, c] - goal[j, f, c]
                        expected_phi[n, j, f, c] = np.exp(-(d**2) / (2 * fitted.sigma[f] ** 2))
                else:
                    d = np.sqrt(((codes[n, f] - goal[j, f]) ** 2).sum())
                    expected_phi[n, j, f] = np.exp(-(d**2) / (2 * fitted.sigma[f] ** 2))
    features, nrb = fitted.features_and_nrb(images)
    np.testing.assert_allclose(features, expected_phi.reshape(len(images), -1), rtol=1e-5, atol=1e-7)
    expected_nrb = expected_phi.reshape(len(images), len(goal), -1).mean(axis=2).max(axis=1)
    np.testing.assert_allclose(nrb, expected_nrb, rtol=1e-6)
    assert 0.0 < nrb.min() < 0.99  # views away from home: the test is not of ones


def test_features_shape_range_and_nrb_of_goal_views(model, goal_views) -> None:
    features, nrb = model.features_and_nrb(goal_views)
    assert features.shape == (5, 5 * 9 * 12) and model.n_features == 540
    assert features.dtype == np.float32 and features.min() >= 0 and features.max() <= 1
    np.testing.assert_allclose(nrb, 1.0, atol=1e-6)
    filter_model = DeepNRBFeatures(granularity="filter", epochs=50).fit(goal_views, goal_views)
    assert filter_model.n_features == 45


def test_include_codes_appends_the_pooled_maps(model, exploration, goal_views, tmp_path) -> None:
    with_codes = DeepNRBFeatures(epochs=600, seed=0, include_codes=True).fit(exploration, goal_views)
    features, nrb = with_codes.features_and_nrb(exploration[:7])
    plain, plain_nrb = model.features_and_nrb(exploration[:7])
    assert with_codes.n_features == model.n_features + 9 * 12 == features.shape[1]
    np.testing.assert_array_equal(features[:, : model.n_features], plain)
    np.testing.assert_array_equal(features[:, model.n_features :], model.codes(exploration[:7]).reshape(7, -1))
    np.testing.assert_array_equal(nrb, plain_nrb)
    loaded = DeepNRBFeatures.load(with_codes.save(tmp_path / "codes"))
    np.testing.assert_array_equal(loaded.features(exploration[:7]), features)


def test_deep_nrb_is_lower_far_from_home_and_rises_along_the_oracle_path(world, model) -> None:
    env = world.unwrapped
    env.reset(seed=3)
    frames = [env.camera()]
    for action in env.oracle_actions:
        frames.append(world.step(action)[0])
    nrb = model.deep_nrb(np.stack(frames))
    # Over autoencoder seeds 0-5 and torch's thread counts (which change the fit's rounding): the start
    # 0.84-0.87 (calibrated σ: the goal views score 0.97 against each other), the last four steps above
    # the first four by 0.06-0.09, the correlation with the step 0.50-0.60.
    assert nrb[0] < 0.9
    assert nrb[-4:].mean() > nrb[:4].mean() + 0.04
    assert np.corrcoef(np.arange(len(nrb)), nrb)[0, 1] > 0.4
    home = env.spec_arena.home
    env.robot.place(*home)
    assert model.deep_nrb(env.camera())[0] > 0.99
    env.robot.place(home[0] + 0.5, home[1] - 0.1, home[2])
    assert model.deep_nrb(env.camera())[0] < 0.95


def test_save_load_gives_identical_features(model, exploration, tmp_path) -> None:
    path = model.save(tmp_path / "features")
    assert path.name == "features.npz"
    loaded = DeepNRBFeatures.load(path)
    np.testing.assert_array_equal(loaded.features(exploration[:20]), model.features(exploration[:20]))
    assert loaded.config == model.config and loaded.image_shape == model.image_shape
    (tmp_path / "bad.npz").write_bytes(b"not a numpy file")
    with pytest.raises(ValueError, match=r"bad\.npz"):
        DeepNRBFeatures.load(tmp_path / "bad.npz")


def test_black_image_gives_finite_features(model) -> None:
    features, nrb = model.features_and_nrb(np.zeros((120, 160, 3), np.uint8))
    assert np.isfinite(features).all() and np.isfinite(nrb).all()
    assert 0.0 <= nrb[0] < 0.9


def test_bad_images_and_settings(model) -> None:
    with pytest.raises(ValueError, match="fitted on"):
        model.features(np.zeros((60, 80, 3), np.uint8))
    with pytest.raises(ValueError, match="RGB images"):
        model.features(np.zeros((4, 120, 160), np.uint8))
    with pytest.raises(RuntimeError, match="not fitted"):
        DeepNRBFeatures().features(np.zeros((120, 160, 3), np.uint8))
    for kwargs, message in (
        (dict(granularity="pixel"), "granularity='pixel'"),
        (dict(stride=0), "stride=0"),
        (dict(pool=(0, 2)), "pool="),
        (dict(sigma=-1.0), "sigma=-1.0"),
    ):
        with pytest.raises(ValueError, match=message):
            DeepNRBFeatures(**kwargs)


def test_visual_reward_rule() -> None:
    rule = VisualReward(
        step_reward=0.07, turn_reward=-0.02, reactive_reward=-0.03, approach_reward=0.02, goal_reward=1.0
    )
    assert rule(0.5, 0.4, FORWARD, None, bumped=False, home=False) == pytest.approx(0.07)
    assert rule(0.5, 0.4, TURN_LEFT, FORWARD, bumped=False, home=False) == pytest.approx(0.05)
    assert rule(0.5, 0.4, TURN_LEFT, TURN_RIGHT, bumped=False, home=False) == pytest.approx(0.02)  # undoing a turn
    assert rule(0.5, 0.4, FORWARD, None, bumped=True, home=False) == pytest.approx(0.04)
    assert rule(0.8, 0.7, FORWARD, None, bumped=False, home=False) == pytest.approx(0.09)  # approaching
    assert rule(0.8, 0.9, FORWARD, None, bumped=False, home=False) == pytest.approx(0.07)  # receding
    assert rule(0.98, 0.9, FORWARD, None, bumped=False, home=True) == pytest.approx(1.09)
    assert rule(0.5, 0.9, FORWARD, None, bumped=False, home=True) == pytest.approx(1.07)  # home is the test's word
    with pytest.raises(ValueError, match="approach_threshold"):
        VisualReward(approach_threshold=1.5)


def test_visual_reward_with_another_approach_threshold() -> None:
    rule = VisualReward(approach_threshold=0.5, step_reward=0.07, approach_reward=0.02)
    assert rule(0.6, 0.55, FORWARD, None, bumped=False, home=False) == pytest.approx(0.09)  # approaching above 0.5
    assert rule(0.45, 0.4, FORWARD, None, bumped=False, home=False) == pytest.approx(0.07)  # rising below 0.5


def test_visual_goal_stops_where_its_home_test_says(model, exploration) -> None:
    nrbs = model.deep_nrb(exploration)
    image, nrb = exploration[np.argmin(np.abs(nrbs - 0.6))], float(nrbs[np.argmin(np.abs(nrbs - 0.6))])
    rule = VisualReward(approach_threshold=0.1)
    goal = VisualGoal(model, rule, home_test=HomeTest(nrb - 0.01))
    _, info = goal.reset(image)
    assert info["visual_home"] and info["home_score"] == pytest.approx(nrb) and info["deep_nrb"] == pytest.approx(nrb)
    _, reward, home, info = goal.step(image, FORWARD, bumped=False)
    assert home and info["visual_home"] and reward == pytest.approx(rule.step_reward + rule.goal_reward)
    goal = VisualGoal(model, rule, home_test=HomeTest(nrb + 0.01))
    assert not goal.reset(image)[1]["visual_home"]
    assert not goal.step(image, FORWARD, bumped=False)[2]
    assert VisualGoal(model).home_test == HomeTest()  # the paper's: DeepNRB >= 0.97
    # A test with its own views of home scores against them, not against the goal views.
    views = HomeTest(0.99, model.codes(image))
    goal = VisualGoal(model, rule, home_test=views)
    _, info = goal.reset(image)
    assert info["home_score"] == pytest.approx(1.0) and info["visual_home"] and info["deep_nrb"] == pytest.approx(nrb)


def test_wrapper_spaces_checkers_and_ground_truth(world, model) -> None:
    env = VisualGoalWrapper(world, model)
    assert env.observation_space == gym.spaces.Box(0.0, 1.0, (540,), np.float32)
    gym_check_env(env, skip_render_check=True)
    sb3_check_env(env, warn=False)
    observation, info = env.reset(seed=1)
    assert observation.shape == (540,) and "deep_nrb" in info and "oracle_steps" in info
    _, _, terminated, truncated, info = env.step(FORWARD)
    assert not terminated and not truncated
    assert {"is_success", "orientation_ok", "pose", "deep_nrb", "visual_home"} <= set(info)


def test_wrapper_can_observe_bumps(world, model) -> None:
    env = VisualGoalWrapper(world, model, reward=dict(approach_reward=0.0), observe_bumps=True)
    assert env.observation_space.shape == (541,)
    observation, _ = env.reset(options={"pose": (0.0, 0.9, np.pi / 2)})  # facing the north wall
    assert observation[-1] == 0.0
    np.testing.assert_array_equal(observation[:-1], model.features(world.unwrapped.camera())[0])
    before = observation
    observation, reward, _, _, info = env.step(FORWARD)
    assert info["collided"] and info["reflex"] and observation[-1] == 1.0, "it reached the wall"
    rule = env.goal.reward
    assert reward == pytest.approx(rule.step_reward + rule.reactive_reward), "the bump is charged to forward"
    assert np.abs(observation[:-1] - before[:-1]).max() > 0.05, "the reflex turned it: the view changed"
    observation, _, _, _, info = env.step(TURN_LEFT)
    assert not info["collided"] and observation[-1] == 0.0


def test_wrapper_ends_the_episode_when_the_agent_thinks_it_is_home(world, model) -> None:
    env = VisualGoalWrapper(world, model, reward=dict(goal_reward=0.5))
    home = world.unwrapped.spec_arena.home
    _, info = env.reset(options={"pose": (home[0], home[1], home[2] - np.deg2rad(45))})
    assert not info["visual_home"]
    _, reward, terminated, _, info = env.step(TURN_LEFT)  # now facing the poster
    assert terminated and info["visual_home"] and info["deep_nrb"] >= 0.97 and info["is_success"]
    rule = env.goal.reward
    assert reward == pytest.approx(rule.step_reward + rule.turn_reward + rule.approach_reward + 0.5)


def test_wrapper_rejects_worlds_it_cannot_use(model) -> None:
    with pytest.raises(ValueError, match="RGB image observations"):
        VisualGoalWrapper(gym.make("GridHoming-v0"), model)
    with pytest.raises(ValueError, match="fitted on"):
        VisualGoalWrapper(gym.make("VisualHoming-v0", image_width=80, image_height=60), model)
