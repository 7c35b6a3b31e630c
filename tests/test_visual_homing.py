"""VisualHoming-v0: API conformance, determinism, geometry, the oracle, the wheel interface."""

import math

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from helpers import WIDE_WORLD
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import sb3_selfreflect.envs  # noqa: F401  (registers the ids)
from sb3_selfreflect.envs.actions import FORWARD
from sb3_selfreflect.envs.homing.arena import ArenaSpec
from sb3_selfreflect.envs.homing.diff_drive import DiffDriveRobot
from sb3_selfreflect.envs.homing.oracle import (
    GeodesicField,
    Motion,
    circle_hits_rects,
    geodesic_field,
    interior_rects,
    shortest_actions,
)
from sb3_selfreflect.envs.homing.reflex import Reflex, clearance, obstacle_bearing
from sb3_selfreflect.envs.homing.visual_homing import VisualHomingEnv, shows_home_poster

NOISE_FREE = dict(distance_noise=0.0, turn_noise=0.0, drift_noise=0.0)


def wide_world(**kwargs) -> gym.Env:
    """``VisualHoming-v0`` in the earlier default world (:data:`helpers.WIDE_WORLD`), ``kwargs`` on top."""
    return gym.make("VisualHoming-v0", **{**WIDE_WORLD, **kwargs})


@pytest.fixture(scope="module")
def env():
    world = wide_world()
    yield world
    world.close()


def test_spaces_and_checkers(env) -> None:
    assert env.observation_space == gym.spaces.Box(0, 255, (120, 160, 3), np.uint8)
    assert env.action_space == gym.spaces.Discrete(3)
    gym_check_env(env.unwrapped, skip_render_check=True)
    sb3_check_env(env.unwrapped, warn=False)
    small = wide_world(image_width=80, image_height=60, render_mode="rgb_array")
    gym_check_env(small.unwrapped)
    assert small.reset(seed=0)[0].shape == (60, 80, 3)


def test_registration_sets_the_step_cap() -> None:
    world = wide_world()
    assert world.spec.max_episode_steps == 500
    world.reset(seed=0)
    ends = []
    for _ in range(500):
        _, _, terminated, truncated, _ = world.step(1)  # turning in place never arrives
        ends.append((terminated, truncated))
    assert ends[-1] == (False, True) and not any(map(any, ends[:-1]))


def test_same_seed_same_actions_bit_identical() -> None:
    actions = np.random.default_rng(3).integers(0, 3, 60)
    runs = []
    for _ in range(2):
        world = wide_world()
        obs, info = world.reset(seed=42)
        frames, poses = [obs], [info["pose"]]
        for action in actions:
            obs, reward, _, _, info = world.step(int(action))
            frames.append(obs)
            poses.append((*info["pose"], reward))
        runs.append((np.stack(frames), poses))
        reflexes = world.unwrapped.reflex is not None
        world.close()
    assert reflexes, "the registered defaults have the reflex"
    np.testing.assert_array_equal(runs[0][0], runs[1][0])
    assert runs[0][1] == runs[1][1]
    other = wide_world()
    assert other.reset(seed=43)[1]["pose"] != runs[0][1][0][:3]


@pytest.mark.parametrize(
    ("layout", "tolerance"), [("barrier", None), ("block", 30.0), ("open", None), ("zigzag", None)]
)
def test_oracle_path_reaches_home_in_oracle_steps(layout: str, tolerance: float | None) -> None:
    world = wide_world(layout=layout, goal_heading_tolerance=tolerance, **NOISE_FREE)
    for seed in range(3):
        _, info = world.reset(seed=seed)
        actions = world.unwrapped.oracle_actions
        assert info["oracle_steps"] == len(actions) > 0
        for i, action in enumerate(actions):
            _, _, terminated, _, info = world.step(action)
            assert not info["collided"]
            assert terminated == (i == len(actions) - 1), "the oracle path is the shortest: home only at its end"
        assert info["is_success"]
        if tolerance is not None:
            error = (info["pose"][2] - world.unwrapped.spec_arena.home[2] + np.pi) % (2 * np.pi) - np.pi
            assert abs(np.rad2deg(error)) <= tolerance
    world.close()


def test_rewards_along_the_oracle_path_are_the_sum_of_their_terms() -> None:
    # step −0.01, turn −0.02 more, progress 0.5 per metre of geodesic distance, goal 3 at arrival:
    # numbers unlike the defaults, so that every term is seen on its own.
    rewards = dict(step_reward=-0.01, turn_reward=-0.02, progress_reward=0.5, goal_reward=3.0, bump_reward=-0.7)
    world = wide_world(**rewards, **NOISE_FREE)
    _, info = world.reset(seed=1)
    distance = world.unwrapped.geodesic(info["pose"][:2])
    for action in world.unwrapped.oracle_actions:
        _, reward, terminated, _, info = world.step(action)
        now = world.unwrapped.geodesic(info["pose"][:2])
        expected = -0.01 + (-0.02 if action != FORWARD else 0.0) + 0.5 * (distance - now) + (3.0 if terminated else 0.0)
        assert reward == pytest.approx(expected, abs=1e-9), action
        distance = now
    assert terminated and info["is_success"]
    world.close()


def test_heading_tolerance_makes_facing_home_part_of_success() -> None:
    world = wide_world(goal_heading_tolerance=30.0, **NOISE_FREE)
    home = world.unwrapped.spec_arena.home
    assert world.reset(options={"pose": (home[0], home[1], home[2] + np.deg2rad(20))})[1]["is_success"]
    assert not world.reset(options={"pose": (home[0], home[1], home[2] + np.deg2rad(60))})[1]["is_success"]
    plain = wide_world(**NOISE_FREE)
    assert plain.reset(options={"pose": (home[0], home[1], home[2] + np.deg2rad(60))})[1]["is_success"]
    with pytest.raises(ValueError, match="goal_heading_tolerance=0"):
        wide_world(goal_heading_tolerance=0)


def test_goal_views_at_several_distances_and_a_low_barrier() -> None:
    world = wide_world()
    views = world.unwrapped.goal_views(3, 40.0, distances=(-0.1, 0.0, 0.15))
    assert views.shape == (9, 120, 160, 3)
    assert np.abs(views[1].astype(int) - views[7].astype(int)).mean() > 5, "farther views differ"
    low = wide_world(barrier_height=0.08)
    low.reset(seed=0)
    world.reset(seed=0)
    # Behind a barrier below the camera, the robot sees over it: more of the far wall.
    assert np.abs(low.unwrapped.camera().astype(int) - world.unwrapped.camera().astype(int)).mean() > 5


def test_barrier_forces_a_detour() -> None:
    barrier = wide_world(**NOISE_FREE)
    open_arena = wide_world(layout="open", **NOISE_FREE)
    with_barrier = barrier.reset(seed=0)[1]
    without = open_arena.reset(seed=0)[1]
    assert with_barrier["oracle_steps"] >= 2 * without["oracle_steps"]
    assert with_barrier["distance_to_home"] > 1.5 * without["distance_to_home"]


@pytest.mark.parametrize("forward_step", [0.25, 1.0, 3.0])
def test_driving_into_walls_collides_and_never_tunnels(forward_step: float) -> None:
    world = wide_world(forward_step=forward_step, reflex=None, **NOISE_FREE)
    half = world.unwrapped.spec_arena.size / 2
    reach = world.unwrapped.robot.spec.radius  # the footprint collides as its bounding circle
    world.reset(options={"pose": (0.0, 0.6, np.pi / 2)})  # facing the north wall
    collisions = []
    for _ in range(6):
        _, reward, _, _, info = world.step(0)
        collisions.append(info["collided"])
        front = info["pose"][1] + reach
        assert front < half, "never into the wall"
        if info["collided"]:
            assert reward < 0 and front > half - 0.02, "stops just before the wall"
    first = collisions.index(True)
    assert all(collisions[first:]) and first <= int(0.6 / forward_step) + 1
    # The barrier is 6 cm thick: from below it, a long step stops at it, never behind it.
    world.reset(options={"pose": (-0.5, -0.3, np.pi / 2)})
    _, _, _, _, info = world.step(0)
    barrier_face = -0.04 * world.unwrapped.spec_arena.size - 0.03
    assert info["collided"] and barrier_face - 0.02 < info["pose"][1] + reach < barrier_face
    world.close()


def test_a_robot_pressed_against_a_wall_can_still_turn_away() -> None:
    # With a box footprint its front corners could not sweep round: 39 of 40 random walks behind a
    # low barrier ended wedged against it for good.
    world = wide_world(turn_angle=90.0, reflex=None, **NOISE_FREE)
    world.reset(options={"pose": (0.0, 0.9, np.pi / 2)})
    for _ in range(3):
        _, _, _, _, info = world.step(0)
    assert info["collided"], "it drove up to the north wall"
    for action, heading in ((1, np.pi), (2, np.pi / 2), (2, 0.0)):
        _, _, _, _, info = world.step(action)
        assert not info["collided"] and abs(info["pose"][2] - heading) < 1e-9
    _, _, _, _, info = world.step(0)
    assert not info["collided"] and info["pose"][0] > 0.2, "and drive off along the wall"


def test_the_reflex_fires_on_a_blocked_move_and_only_then() -> None:
    world = wide_world(progress_reward=0.0, reflex=dict(side="away"), **NOISE_FREE)
    half, reach = world.unwrapped.spec_arena.size / 2, world.unwrapped.robot.spec.radius
    _, info = world.reset(options={"pose": (0.0, 0.7, np.pi / 2 - 0.3)})  # the north wall ahead, on the left
    y = info["pose"][1]
    for action in (1, 2, 0):  # a turn never bumps; the first forward step is free
        _, reward, _, _, info = world.step(action)
        assert not info["collided"] and info["reflex"] == 0
    assert info["pose"][1] == pytest.approx(y + 0.25 * np.cos(0.3))
    _, reward, _, _, info = world.step(0)
    assert info["collided"] and info["reflex"] == -1, "turned away from the wall on its left: right"
    # Stopped within 1 cm of the wall, backed off 5 cm along the heading, then turned 90 degrees.
    _, y, heading = info["pose"]
    gap = half - (y + 0.05 * np.cos(0.3)) - reach
    assert 0 < gap < 0.01 + 1e-9
    assert heading == pytest.approx(np.pi / 2 - 0.3 - np.pi / 2)
    assert reward == pytest.approx(-0.01 - 0.1), "the bump is charged to the forward step; the reflex's turn is free"
    _, _, _, _, info = world.step(0)
    assert not info["collided"] and info["reflex"] == 0, "it drives off, away from the wall"
    world.close()


def test_reflex_side_rules() -> None:
    world = wide_world(**NOISE_FREE)
    rects = world.unwrapped.spec_arena.solid_rects()
    half = world.unwrapped.spec_arena.size / 2
    # Facing north, the east wall close on the right.
    corner = np.array([half - 0.25, 0.3, np.pi / 2])
    assert clearance(rects, corner, -np.pi / 2) == pytest.approx(0.25)
    assert clearance(rects, corner, np.pi / 2) > 1.5
    assert obstacle_bearing(rects, corner) == pytest.approx(-np.pi / 2)
    rng = np.random.default_rng(0)
    assert Reflex(side="freer").turn_sign(rng, rects, corner) == 1
    assert Reflex(side="away").turn_sign(rng, rects, corner) == 1
    mirrored = corner * [-1, 1, 1]
    assert Reflex(side="freer").turn_sign(rng, rects, mirrored) == -1
    assert Reflex(side="away").turn_sign(rng, rects, mirrored) == -1
    slanted = np.array([0.0, half - 0.2, np.pi / 2 + 0.3])  # the wall on its right
    assert obstacle_bearing(rects, slanted) == pytest.approx(-0.3)
    assert Reflex(side="away").turn_sign(rng, rects, slanted) == 1
    coin = [Reflex().turn_sign(np.random.default_rng(seed), rects, corner) for seed in range(40)]
    assert 10 < coin.count(1) < 30 and set(coin) == {1, -1}
    world.close()


def test_the_random_reflex_is_seeded_and_can_be_switched_off() -> None:
    def bumps(seed: int, reflex) -> list[tuple]:
        world = wide_world(reflex=reflex)
        world.reset(seed=seed, options={"pose": (0.0, 0.9, np.pi / 2)})
        world.unwrapped.np_random = np.random.default_rng(seed)
        out = []
        for _ in range(12):
            _, _, _, _, info = world.step(0)
            out.append((info["reflex"], *np.round(info["pose"], 9)))
        world.close()
        return out

    first = bumps(1, Reflex())
    assert first == bumps(1, Reflex()) and first != bumps(2, Reflex())
    assert sum(bool(b[0]) for b in first) >= 2, "it bumps, turns away and bumps again"
    pressed = bumps(1, None)
    assert not any(b[0] for b in pressed) and len({b[1:3] for b in pressed[2:]}) == 1, "without it: pressed to the wall"


@pytest.mark.parametrize(
    ("reflex", "message"),
    [
        (dict(side="left"), "side='left'"),
        (dict(turn=0.0), "turn=0.0"),
        (dict(backoff=-0.1), "backoff=-0.1"),
        (dict(backoff=float("inf")), "backoff=inf must be a finite number >= 0 metres"),
        (dict(distance=0.1), "unknown keys"),
        ("on", "reflex='on'"),
    ],
)
def test_bad_reflex_is_named(reflex, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        VisualHomingEnv(reflex=reflex)


def test_reset_pose_inside_a_wall_is_an_error(env) -> None:
    with pytest.raises(ValueError, match="touches a wall"):
        env.reset(options={"pose": (0.0, 1.2, 0.0)})


def test_two_envs_in_one_process_are_independent() -> None:
    a, b = wide_world(), wide_world()
    obs_a, _ = a.reset(seed=0)
    obs_b, _ = b.reset(seed=0)
    np.testing.assert_array_equal(obs_a, obs_b)
    for _ in range(6):
        a.step(0)
    np.testing.assert_array_equal(b.unwrapped.camera(), obs_b)
    assert b.unwrapped.robot.pose.tolist() != a.unwrapped.robot.pose.tolist()
    a.close()
    assert b.step(1)[0].shape == (120, 160, 3)
    b.close()


def test_info_ground_truth() -> None:
    world = wide_world(**NOISE_FREE, terminate_on_success=False)
    home = world.unwrapped.spec_arena.home
    _, info = world.reset(options={"pose": home})
    assert info["is_success"] and info["orientation_ok"] and info["distance_to_home"] < 0.05
    _, info = world.reset(options={"pose": (home[0], home[1], home[2] + np.pi)})
    assert info["is_success"] and not info["orientation_ok"]
    _, info = world.reset(options={"pose": (home[0] + 0.6, home[1], np.pi / 2)})
    assert not info["is_success"] and info["heading_error"] == pytest.approx(np.pi / 2, abs=1e-6)
    _, reward, terminated, _, info = world.step(2)  # turn right: away from home
    assert not terminated and reward == pytest.approx(-0.02)
    assert info["heading_error"] == pytest.approx(np.pi / 2 + np.pi / 4, abs=1e-6)
    assert info["tacho"][0] == pytest.approx(-info["tacho"][1])
    world.reset(options={"pose": (home[0] + 0.6, home[1], np.pi)})  # facing home
    _, reward, _, _, info = world.step(0)
    assert reward == pytest.approx(-0.01 + 0.2 * 0.25, abs=0.006)  # progress reward for 0.25 m gained
    assert info["tacho"][0] == pytest.approx(info["tacho"][1])
    assert info["tacho"][0] == pytest.approx(np.rad2deg(0.25 / world.unwrapped.robot.spec.wheel_radius))


def test_goal_views_and_top_down_render() -> None:
    world = wide_world(render_mode="rgb_array")
    world.reset(seed=0)
    pose = world.unwrapped.robot.pose.copy()
    views = world.unwrapped.goal_views(4)
    assert views.shape == (4, 120, 160, 3) and views.dtype == np.uint8
    assert np.abs(views[0].astype(int) - views[-1].astype(int)).mean() > 10, "views differ by orientation"
    # The home poster (red) fills the middle view.
    middle = world.unwrapped.goal_views(1)[0].astype(int)
    red = (middle[..., 0] > 120) & (middle[..., 1] < 40) & (middle[..., 2] < 40)
    assert red.mean() > 0.2
    np.testing.assert_array_equal(world.unwrapped.robot.pose, pose)
    before = world.render()
    for _ in range(4):
        world.step(0)
    after = world.render()
    assert before.shape == after.shape and before.shape[2] == 3
    assert (np.abs(before.astype(int) - after.astype(int)).sum(axis=2) > 0).sum() > 100, "the path is drawn"
    world.close()


def test_wheel_power_interface_and_tachometers() -> None:
    world = wide_world(**NOISE_FREE)
    world.reset(options={"pose": (0.5, -0.6, np.pi / 2)})
    robot: DiffDriveRobot = world.unwrapped.robot
    robot.tacho[:] = 0
    robot.drive(50, 50, duration=0.5)
    speed = 0.5 * robot.spec.max_wheel_speed * robot.spec.wheel_radius
    assert robot.pose[1] == pytest.approx(-0.6 + speed * 0.5, abs=1e-6)
    np.testing.assert_allclose(robot.tacho, np.rad2deg(0.5 * robot.spec.max_wheel_speed * 0.5), rtol=1e-6)
    heading = robot.pose[2]
    robot.drive(-40, 40, duration=0.5)  # spin left in place
    yaw = robot.spec.wheel_radius * 2 * 0.4 * robot.spec.max_wheel_speed / robot.spec.track * 0.5
    assert robot.pose[2] == pytest.approx(heading + yaw, abs=1e-6)
    robot.place(0.0, 0.9, np.pi / 2)
    robot.tacho[:] = 0
    assert robot.drive(100, 100, duration=2.0), "blocked by the north wall"
    assert robot.pose[1] + robot.spec.chassis_half[0] < world.unwrapped.spec_arena.size / 2
    assert robot.tacho[0] < np.rad2deg(robot.spec.max_wheel_speed * 2.0) / 2, "wheels stall against the wall"
    world.close()


def test_geodesic_distance_goes_around_the_barrier() -> None:
    spec = wide_world().unwrapped.spec_arena
    field = geodesic_field(spec, 0.12)
    start = np.array(spec.start[:2])
    straight = np.hypot(*(start - spec.home[:2]))
    assert field(start) > straight + 0.5
    assert field(spec.home[:2]) == 0.0
    rects = interior_rects(spec)
    assert circle_hits_rects(np.array([[-0.4, -0.1]]), rects, 0.1, spec.size / 2)[0]
    assert not circle_hits_rects(np.array([[0.75, -0.1]]), rects, 0.1, spec.size / 2)[0]


# An empty arena, home at the centre of a geodesic cell: the oracles' costs have closed forms.
EMPTY = ArenaSpec(size=4.0, blocks=(), start=(1.0, 1.0, 0.0), home=(0.0125, 0.0125, 0.0))


def test_geodesic_steps_cost_their_length_in_every_direction() -> None:
    field = GeodesicField(EMPTY, robot_radius=0.12)
    i, j = field.cell(EMPTY.home[:2])
    for di in range(-20, 21):
        for dj in range(-20, 21):
            straight, diagonal = abs(abs(di) - abs(dj)), min(abs(di), abs(dj))
            octile = field.resolution * (straight + math.sqrt(2) * diagonal)  # 8-connected moves
            assert field.distance[i + di, j + dj] == pytest.approx(octile, abs=1e-12), (di, dj)


@pytest.mark.parametrize("bearing", range(8))
def test_the_fewest_actions_home_are_the_distance_and_the_turns_to_face_it_from_every_side(bearing: int) -> None:
    # From k steps away along one of 8 bearings, facing any of 8 headings (45° turns): k forward
    # steps and the fewest turns that face home (a goal radius below one step allows no other way).
    motion = Motion(forward_step=0.15, turn_angle=math.radians(45))
    for steps in (1, 3):
        for heading in range(8):
            angle = math.radians(45 * bearing)
            start = (0.0125 + 0.45 * steps / 3 * math.cos(angle), 0.0125 + 0.45 * steps / 3 * math.sin(angle))
            actions = shortest_actions(EMPTY, (*start, math.radians(45 * heading)), motion, 0.12, goal_radius=0.05)
            offset = (bearing + 4 - heading) % 8
            assert actions is not None and len(actions) == steps + min(offset, 8 - offset), (steps, heading)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        (dict(image_width=-160), "image_width=-160"),
        (dict(image_height=0), "image_height=0"),
        (dict(forward_step=0.0), "forward_step=0.0"),
        (dict(turn_angle=270.0), "turn_angle=270.0"),
        (dict(distance_noise=-0.1), "distance_noise=-0.1"),
        (dict(goal_radius=-1.0), "goal_radius=-1.0"),
        (dict(layout="maze"), "layout='maze'"),
        (dict(texture="marble"), "texture='marble'"),
        (dict(arena_size=1.0), "size=1.0"),
        (dict(barrier_gap=0.1), "barrier_gap=0.1"),
    ],
)
def test_bad_kwargs_are_named(kwargs: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        wide_world(**kwargs)
    with pytest.raises(ValueError, match="render_mode='human'"):
        VisualHomingEnv(render_mode="human")


def test_world_variations_change_the_views() -> None:
    views = {}
    for name, kwargs in {
        "default": {},
        "palette": dict(palette_seed=5),
        "plain": dict(texture="plain"),
        "dim": dict(light_ambient=0.2),
    }.items():
        world = wide_world(**kwargs)
        world.unwrapped.robot.place(0.6, 0.0, np.pi / 2)
        views[name] = world.unwrapped.camera().astype(int)
        world.close()
    for name in ("palette", "plain", "dim"):
        assert np.abs(views[name] - views["default"]).mean() > 3, name


def test_home_poster_sighting_sees_occlusion() -> None:
    tall = wide_world(**NOISE_FREE)  # a 0.2 m barrier, above the 0.11 m camera
    low = wide_world(barrier_height=0.06, **NOISE_FREE)
    home = tall.unwrapped.spec_arena.home
    for env in (tall, low):
        env.reset(options={"pose": home})
        assert shows_home_poster(env.unwrapped.camera())
        env.reset(options={"pose": (home[0], home[1], home[2] + np.pi)})
        assert not shows_home_poster(env.unwrapped.camera()), "facing away"
    assert not shows_home_poster(tall.reset(seed=0)[0]), "the tall barrier hides it from the start"
    assert shows_home_poster(low.reset(seed=0)[0]), "over the low one it is in view"
