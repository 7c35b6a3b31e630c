"""SonarCar-v0: API conformance, maps, sonar geometry, walls, sand, rewards, map files."""

import math

import cv2
import gymnasium as gym
import numpy as np
import pytest
import yaml
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import sb3_selfreflect.envs  # noqa: F401  (registers the ids)
from sb3_selfreflect.envs.car.car_maps import (
    BUILTIN_MAPS,
    GRID,
    CarMap,
    load_map,
    random_map,
    save_png,
    u_trap_map,
    u_trap_of,
)
from sb3_selfreflect.envs.car.sonar_car import SonarCarEnv


@pytest.mark.parametrize("name", [*BUILTIN_MAPS, "random"])
def test_checkers_pass_for_every_builtin_map(name: str) -> None:
    env = gym.make("SonarCar-v0", map=name)
    gym_check_env(env.unwrapped, skip_render_check=True)
    sb3_check_env(env.unwrapped, warn=False)
    assert env.observation_space == gym.spaces.Box(
        np.array([0, 0, 0, -1], np.float32), np.array([1, 1, 1, 1], np.float32), dtype=np.float32
    )
    env.close()


def test_registration_and_truncation() -> None:
    env = gym.make("SonarCar-v0", map="open")
    assert env.spec.max_episode_steps == 400
    env.reset(seed=0)
    ends = [env.step(1)[2:4] for _ in range(400)]  # circling never arrives
    assert ends[-1] == (False, True) and not any(map(any, ends[:-1]))


def test_same_seed_same_actions_identical() -> None:
    actions = np.random.default_rng(0).integers(0, 3, 300)
    runs = []
    for _ in range(2):
        env = gym.make("SonarCar-v0", map="random")
        obs, _ = env.reset(seed=7)
        trace = [obs]
        for action in actions:
            obs, reward, terminated, truncated, _ = env.step(int(action))
            trace.append(np.append(obs, reward))
            if terminated or truncated:
                trace.append(env.reset()[0])
        runs.append(np.concatenate(trace))
    np.testing.assert_array_equal(runs[0], runs[1])


def scripted(walls=(), sand=(), start=(1.0, 3.0, 0.0), target=(7.0, 3.0), **kwargs) -> SonarCarEnv:
    env = SonarCarEnv(map="open", **kwargs)
    env._build(CarMap((8.0, 6.0), tuple(walls), tuple(sand), start, target, "scripted"))
    env.reset(seed=0)
    return env


def test_sonars_read_the_true_distances() -> None:
    # A wall across at x = 3 (face at 2.95), the border at y = 6 and y = 0.
    env = scripted(walls=[(3.0, 0.0, 3.0, 6.0, 0.1)], start=(1.0, 3.0, 0.0), sonar_range=4.0)
    obs, info = env.reset(seed=0)
    front, left, right, angle = obs * [4, 4, 4, math.pi]
    assert info["sonars"] == pytest.approx((front, left, right), abs=1e-5)  # metres, the same readings
    assert front == pytest.approx(1.95, abs=1e-3)
    # At ±45° the left ray meets the wall face x = 2.95 after 1.95 / cos 45° = 2.758 m (y = 4.95 < 6).
    assert left == pytest.approx(1.95 / math.cos(math.pi / 4), abs=1e-3)
    assert right == pytest.approx(1.95 / math.cos(math.pi / 4), abs=1e-3)
    assert angle == pytest.approx(0.0, abs=1e-6)
    env = scripted(start=(4.0, 3.0, math.pi / 2), sonar_range=2.0)
    obs, _ = env.reset(seed=0)
    assert obs[0] == 1.0  # 3 m to the north border: out of range
    assert obs[3] == pytest.approx(-0.5 + math.atan2(0, 3.0) / math.pi, abs=1e-6)  # target 90° to the right


def test_left_and_right_sonars_see_their_own_side() -> None:
    # A wall along y = 5.2 (face at 5.15) above the car only; the car at y = 4.5 heads east.
    env = scripted(walls=[(0.0, 5.2, 8.0, 5.2, 0.1)], start=(1.0, 4.5, 0.0), target=(7.0, 5.0), sonar_range=4.0)
    obs, _ = env.reset(seed=0)
    front, left, right, angle = obs * [4, 4, 4, math.pi]
    assert left == pytest.approx(0.65 / math.sin(math.pi / 4), abs=1e-3)  # up-left ray meets the wall
    assert right == 4.0 and front == 4.0  # the border below (4.5 / sin 45° = 6.4 m) and ahead: out of range
    assert angle == pytest.approx(math.atan2(0.5, 6.0), abs=1e-6) and angle > 0  # target to the left
    obs, *_ = env.step(1)  # +20°: a left turn brings the left ray closer to the wall
    assert env.heading == pytest.approx(math.radians(20)) and obs[1] * 4 < left


def test_more_sonars_read_their_own_directions_before_the_angle() -> None:
    # The wall across at x = 3 (face 2.95); the car at (1, 3) heading east; borders at y = 0 and 6.
    angles = (0.0, 45.0, -45.0, 90.0, -90.0, 180.0)
    env = scripted(walls=[(3.0, 0.0, 3.0, 6.0, 0.1)], sonar_angles=angles, sonar_range=4.0)
    obs, info = env.reset(seed=0)
    assert env.observation_space.shape == (7,) and env.observation_space.contains(obs)
    assert obs[:6] * 4 == pytest.approx([1.95, 1.95 * math.sqrt(2), 1.95 * math.sqrt(2), 3.0, 3.0, 1.0], abs=1e-3)
    assert obs[6] == pytest.approx(0.0, abs=1e-6) and len(info["sonars"]) == 6  # the angle comes last
    assert info["sonar_angles"] == angles
    with pytest.raises(ValueError, match="at least one sonar"):
        SonarCarEnv(sonar_angles=())


def test_distance_and_turning_observations_are_appended_in_order() -> None:
    env = scripted(start=(1.0, 3.0, 0.0), target=(7.0, 3.0), observe_distance=True, observe_turning=True)
    obs, _ = env.reset(seed=0)
    assert env.observation_space.shape == (6,) and env.observation_space.contains(obs)
    assert obs[4] == pytest.approx(6.0 / 10.0) and obs[5] == 0.0  # 6 m over the 8 x 6 map's 10 m diagonal
    turns = [1] * 9 + [2] * 3  # 180° left, then 60° back: a net 120° left
    for action in turns:
        obs, *_ = env.step(action)
        assert env.observation_space.contains(obs)
    assert obs[5] == pytest.approx(120.0 / 720.0, abs=1e-6)  # two full turns fill the range
    assert obs[4] == pytest.approx(env._distance / 10.0, abs=1e-6) and obs[4] > 0.6  # it drove off, turning
    for _ in range(60):  # far past two full turns right: clipped, the heading itself unbounded
        obs, *_ = env.step(2)
    assert obs[5] == -1.0 and env.heading == pytest.approx(math.radians(120 - 1200))
    obs, _ = env.reset(seed=0)
    assert obs[5] == 0.0  # the odometry starts again each episode


def test_depth_curriculum_deepens_the_traps_then_draws_the_familys_maps() -> None:
    env = gym.make("SonarCarUTrap-v0", depth_curriculum=4)
    env.reset(seed=3)
    draws = [(env.unwrapped.car_map, int(env.unwrapped.car_map.name.split(":")[1]))]
    for _ in range(5):
        env.reset()
        draws.append((env.unwrapped.car_map, int(env.unwrapped.car_map.name.split(":")[1])))
    # The i-th episode's trap is its seed's with depth scaled by 1/4 + 3/4 * i/4, then the family's own.
    scales = [0.25 + 0.75 * min(i / 4, 1.0) for i in range(6)]
    assert [car_map for car_map, _ in draws] == [u_trap_map(seed, depth_scale=k) for (_, seed), k in zip(draws, scales)]
    assert [car_map for car_map, _ in draws[4:]] == [u_trap_map(seed) for _, seed in draws[4:]]
    shallow = [u_trap_of(u_trap_map(seed, depth_scale=0.25)).depth for seed in range(30)]
    assert all(0.3 - 1e-9 <= d <= 0.55 + 1e-9 for d in shallow)  # a quarter of 1.2-2.2 m
    assert u_trap_map(11, depth_scale=1.0) == u_trap_map(11)
    with pytest.raises(ValueError, match="depth_scale=0"):
        u_trap_map(11, depth_scale=0)
    # A fixed map (a held-out one) and the other family keep their own maps.
    fixed = gym.make("SonarCarUTrap-v0", map_seed=5, depth_curriculum=10)
    assert [fixed.reset(seed=s)[1]["map"] for s in range(2)] == ["u_trap:5"] * 2
    assert fixed.unwrapped.car_map == u_trap_map(5)
    plain, taught = gym.make("SonarCar-v0", map="random"), gym.make("SonarCar-v0", map="random", depth_curriculum=10)
    assert [plain.reset(seed=s)[1]["map"] for s in range(3)] == [taught.reset(seed=s)[1]["map"] for s in range(3)]


@pytest.mark.parametrize("speed", [0.1, 0.5, 3.0])
def test_driving_straight_into_a_wall_never_passes_it(speed: float) -> None:
    env = scripted(walls=[(3.0, 0.0, 3.0, 6.0, 0.1)], speed=speed, wall_mode="block")
    for _ in range(40):
        _, reward, _, _, info = env.step(0)
        assert info["position"][0] < 2.95 - env.car_radius + 1e-6
    # Pressed against the wall the car gets no closer: life penalty −2 plus the wall's −5.
    assert info["touching_wall"] and reward == env.life_penalty + env.wall_reward == -7.0
    slow = scripted(walls=[(3.0, 0.0, 3.0, 6.0, 0.1)], speed=speed, wall_mode="slow")
    xs = []
    for _ in range(40):
        _, _, _, _, info = slow.step(0)
        xs.append(info["position"][0])
        if info["touching_wall"]:
            # In the article's mode the car crosses, but slowly: never more than the slow speed a step.
            assert np.diff(xs[-2:]).max(initial=0) <= speed * slow.wall_speed_factor + 1e-9 or len(xs) == 1


def test_rewards_follow_the_article() -> None:
    env = scripted(sand=[((2.0, 2.0), (3.0, 2.0), (3.0, 4.0), (2.0, 4.0))], start=(1.5, 3.0, 0.0))
    _, reward, _, _, info = env.step(0)  # toward the target
    assert reward == 1.0 and not info["on_sand"]
    rewards = [env.step(0)[1] for _ in range(8)]  # into the sand patch at x = 2
    assert rewards[:3] == [1.0, 1.0, 1.0] and rewards[-1] == -5.0
    env = scripted(start=(1.5, 3.0, math.pi))  # facing away
    assert env.step(0)[1] == -2.0
    env = scripted(sand=[((1.0, 2.0), (3.0, 2.0), (3.0, 4.0), (1.0, 4.0))], start=(1.5, 3.0, 0.0))
    _, reward, _, _, info = env.step(0)
    assert info["on_sand"] and reward == -5.0
    near = scripted(start=(6.65, 3.0, 0.0), target_reward=10.0)
    _, reward, terminated, _, info = near.step(0)
    assert terminated and info["is_success"] and reward == 1.0 + 10.0


def test_sand_slows_the_car() -> None:
    env = scripted(sand=[((0.5, 2.0), (3.0, 2.0), (3.0, 4.0), (0.5, 4.0))], start=(1.0, 3.0, 0.0), speed=0.2)
    before = env.x
    env.step(0)
    assert env.x - before == pytest.approx(0.2 * env.sand_speed_factor)


SAND_PATCH = [((3.0, 2.0), (5.0, 2.0), (5.0, 4.0), (3.0, 4.0))]
EAST, NORTH, WEST, SOUTH = 0.0, math.pi / 2, math.pi, -math.pi / 2


@pytest.mark.parametrize(
    ("start", "lands_on_sand"),
    [
        ((2.94, 3.0, EAST), True), ((5.06, 3.0, WEST), True), ((4.0, 1.94, NORTH), True),
        ((4.0, 4.06, SOUTH), True), ((3.01, 3.0, WEST), False), ((4.99, 3.0, EAST), False),
        ((4.0, 2.01, SOUTH), False), ((4.0, 3.99, NORTH), False),
    ],
)  # fmt: skip
def test_a_move_is_charged_for_the_terrain_it_ends_on_at_the_speed_of_the_one_it_starts_on(
    start: tuple[float, float, float], lands_on_sand: bool
) -> None:
    env = scripted(sand=SAND_PATCH, start=start)
    before = np.array(start[:2])
    _, reward, _, _, info = env.step(0)
    after = np.array(info["position"])
    starts_on_sand = not lands_on_sand
    assert np.linalg.norm(after - before) == pytest.approx(0.1 * (env.sand_speed_factor if starts_on_sand else 1.0))
    assert info["on_sand"] is lands_on_sand
    target = np.array(env.target)
    closer = np.linalg.norm(after - target) < np.linalg.norm(before - target)
    assert reward == (env.sand_reward if lands_on_sand else env.approach_reward if closer else env.life_penalty)


def test_alternate_targets_keep_going() -> None:
    env = scripted(start=(6.65, 3.0, 0.0), alternate_targets=True)
    _, _, terminated, _, info = env.step(0)
    assert info["is_success"] and not terminated and env.target == (6.65, 3.0)  # back to the start


def test_random_maps_are_seeded_and_connected() -> None:
    assert random_map(5) == random_map(5) and random_map(5) != random_map(6)
    for seed in range(20):
        assert random_map(seed).connected(0.25)
    env = gym.make("SonarCar-v0", map="random")
    names = {env.reset(seed=s)[1]["map"] for s in range(5)}
    assert len(names) == 5
    fixed = gym.make("SonarCar-v0", map="random", map_seed=1_000_003)
    assert {fixed.reset(seed=s)[1]["map"] for s in range(3)} == {"random:1000003"}


def test_connectivity_matches_a_breadth_first_search() -> None:
    def reachable(car_map: CarMap, clearance: float) -> bool:
        free = ~car_map.raster(walls=True, inflate=clearance)
        rows, columns = free.shape
        start, goal = (
            (min(int(y / GRID), rows - 1), min(int(x / GRID), columns - 1))
            for x, y in (car_map.start[:2], car_map.target)
        )
        seen, frontier = {start}, [start]
        while frontier and free[start]:
            r, c = frontier.pop()
            for cell in ((r + 1, c), (r - 1, c), (r, c + 1), (r, c - 1)):
                if 0 <= cell[0] < rows and 0 <= cell[1] < columns and free[cell] and cell not in seen:
                    seen.add(cell)
                    frontier.append(cell)
        return free[goal] and goal in seen

    wall_across = CarMap((8.0, 6.0), ((4.0, 0.0, 4.0, 6.0, 0.15),), (), (1.0, 3.0, 0.0), (7.0, 3.0), "across")
    with_gap = CarMap((8.0, 6.0), ((4.0, 0.0, 4.0, 5.0, 0.15),), (), (1.0, 3.0, 0.0), (7.0, 3.0), "gap")
    assert not wall_across.connected(0.25) and with_gap.connected(0.25) and not with_gap.connected(0.6)
    for car_map in [wall_across, with_gap, *(random_map(seed) for seed in range(10))]:
        for clearance in (0.25, 0.6):
            assert car_map.connected(clearance) == reachable(car_map, clearance), (car_map.name, clearance)


def test_a_sand_cell_is_one_whose_centre_lies_in_a_patch_on_every_side_alike() -> None:
    concave = ((1.0, 1.0), (4.0, 1.0), (4.0, 4.0), (2.5, 2.0), (1.0, 4.0))  # a notch from the top
    tilted = ((5.0, 0.7), (7.3, 2.1), (6.1, 4.4), (4.6, 2.9))
    maps = [CarMap((8.0, 6.0), (), (concave, tilted), (0.5, 5.5, 0.0), (7.5, 5.5), "sand"), *map(random_map, range(10))]
    for car_map in maps:
        cells = car_map.raster(walls=False)
        rows, columns = cells.shape
        for row in range(rows):
            for column in range(columns):
                centre = ((column + 0.5) * GRID, (row + 0.5) * GRID)
                sides = [cv2.pointPolygonTest(np.array(p, np.float32), centre, False) for p in car_map.sand]
                if 0 not in sides:  # a centre on an edge may go either way
                    assert cells[row, column] == any(side > 0 for side in sides), (car_map.name, row, column)
    square = CarMap((8.0, 6.0), (), (((3.0, 2.0), (5.0, 2.0), (5.0, 4.0), (3.0, 4.0)),), (0.5, 3.0, 0.0), (7.5, 3.0))
    rows, columns = np.nonzero(square.raster(walls=False))
    assert (columns.min(), columns.max() + 1, rows.min(), rows.max() + 1) == (60, 100, 40, 80)  # x 3–5, y 2–4 m


@pytest.mark.parametrize("family", ["random", "random_u_trap"])
def test_random_map_resets_do_not_grow_the_simulation(family: str) -> None:
    env = SonarCarEnv(map=family)
    for seed in range(300):
        env.reset(seed=seed)
        assert env.client.getNumBodies() == len(env.car_map.wall_boxes())
    env.close()


def test_u_trap_blocks_the_straight_line() -> None:
    env = gym.make("SonarCar-v0", map="u_trap", wall_mode="block")
    env.reset(seed=0)
    for _ in range(80):
        _, _, terminated, _, info = env.step(0)
    assert not terminated and info["touching_wall"] and info["position"][0] < 4.5


def test_u_trap_family_puts_the_target_behind_the_bottom_and_stays_connected() -> None:
    for seed in [*range(150), *range(1_000_000, 1_000_050)]:
        car_map = u_trap_map(seed)
        trap = u_trap_of(car_map)
        along, across = trap.local(car_map.target)
        assert 0 < along <= 1.0 and abs(across) < trap.width / 2, car_map.name  # behind the bottom, within its span
        along, across = trap.local(car_map.start)
        assert along < -trap.depth and abs(across) < trap.width / 2, car_map.name  # before the opening, facing in
        assert 1.2 <= trap.depth <= 2.2 and 1.2 <= trap.width <= 2.4
        assert car_map.connected(0.25), car_map.name
        # The straight line from the start to the target runs into the bottom wall.
        walls = car_map.raster(walls=True)
        line = np.linspace(car_map.start[:2], car_map.target, 500)
        hits = [tuple(q) for q in line if walls[min(int(q[1] / GRID), 119), min(int(q[0] / GRID), 159)]]
        assert hits and all(abs(trap.local(q)[0]) < 0.2 for q in hits), car_map.name
    sizes = {round(u_trap_of(u_trap_map(s)).width, 1) for s in range(50)}
    axes = {round(float(np.degrees(np.arctan2(*u_trap_of(u_trap_map(s)).axis[::-1]))), -1) for s in range(50)}
    assert len(sizes) > 5 and len(axes) > 15  # sizes and orientations vary


def test_u_trap_maps_are_seeded_and_the_id_draws_a_new_one_each_episode() -> None:
    assert u_trap_map(7) == u_trap_map(7) and u_trap_map(7) != u_trap_map(8)
    assert u_trap_map(7, other_walls=False).walls == u_trap_map(7, other_walls=False).walls[:3]
    env = gym.make("SonarCarUTrap-v0")
    assert env.unwrapped.wall_mode == "block" and env.spec.max_episode_steps == 400
    first = [env.reset(seed=s)[1]["map"] for s in range(5)]
    assert len(set(first)) == 5 and first == [env.reset(seed=s)[1]["map"] for s in range(5)]
    fixed = gym.make("SonarCarUTrap-v0", map_seed=1_000_003)
    assert {fixed.reset(seed=s)[1]["map"] for s in range(3)} == {"u_trap:1000003"}
    assert fixed.unwrapped.car_map == u_trap_map(1_000_003)


def test_map_seeds_drive_the_given_maps_in_turn_and_start_again() -> None:
    env = gym.make("SonarCarUTrap-v0", map_seeds=range(1_000_000, 1_000_003))
    names = [env.reset(seed=s)[1]["map"] for s in (0, 5, 0, 9)]  # the reset's seed does not pick the map
    assert names == ["u_trap:1000000", "u_trap:1000001", "u_trap:1000002", "u_trap:1000000"]
    assert env.unwrapped.car_map == u_trap_map(1_000_000)
    for kwargs in (dict(map="obstacles"), dict(map_seed=3), dict(map_seeds=[])):
        with pytest.raises(ValueError, match=r"map_seeds=.* needs a map family"):
            gym.make("SonarCarUTrap-v0", **{"map_seeds": [1, 2], **kwargs})


def test_steering_straight_at_the_target_fails_in_every_u_trap() -> None:
    # A reactive policy that only turns toward the target, as the article's car does near a U.
    for map_seed in range(1_000_000, 1_000_010):
        env = gym.make("SonarCarUTrap-v0", map_seed=map_seed)
        observation, _ = env.reset(seed=0)
        done = False
        while not done:
            off = float(observation[3]) * 180.0
            observation, _, terminated, truncated, info = env.step(1 if off > 10 else 2 if off < -10 else 0)
            done = terminated or truncated
        assert truncated and not info["is_success"], map_seed
        assert abs(u_trap_of(env.unwrapped.car_map).local(info["position"])[1]) < u_trap_of(env.unwrapped.car_map).width


def test_render_draws_the_world() -> None:
    env = gym.make("SonarCar-v0", map="obstacles", render_mode="rgb_array")
    env.reset(seed=0)
    first = env.render()
    for _ in range(20):
        env.step(0)
    second = env.render()
    assert first.shape == second.shape == (372, 492, 3)
    assert (np.abs(first.astype(int) - second.astype(int)).sum(axis=2) > 0).sum() > 100


def test_top_down_draws_a_recorded_path_without_touching_the_car() -> None:
    env = gym.make("SonarCar-v0", map="open")
    env.reset(seed=0)
    for _ in range(10):
        env.step(0)
    own = env.unwrapped.top_down()
    short = env.unwrapped.top_down(path=[(1.0, 3.0), (1.05, 3.0)])
    drawn = env.unwrapped.top_down(path=[(1.0, 3.0), (4.0, 3.0), (4.0, 5.0)])
    assert (np.abs(drawn.astype(int) - short.astype(int)).sum(axis=2) > 0).sum() > 200  # the trail and the car moved
    np.testing.assert_array_equal(env.unwrapped.top_down(), own)  # the car's own picture is as it was
    with pytest.raises(ValueError, match="at least two positions"):
        env.unwrapped.top_down(path=[(1.0, 3.0)])


def test_yaml_and_json_map_files(tmp_path) -> None:
    data = dict(
        size=[6, 4], walls=[[3, 0.5, 3, 3.5]], sand=[[[1, 1], [2, 1], [2, 2]]], start=[0.5, 2, 0], target=[5.5, 2]
    )
    (tmp_path / "m.yaml").write_text(yaml.safe_dump(data))
    car_map = load_map(tmp_path / "m.yaml")
    assert car_map.size == (6.0, 4.0) and car_map.walls[0] == (3.0, 0.5, 3.0, 3.5, 0.15)
    env = gym.make("SonarCar-v0", map=str(tmp_path / "m.yaml"))
    assert env.reset(seed=0)[1]["map"].endswith("m.yaml")
    (tmp_path / "m.json").write_text('{"size": [6, 4], "start": [1, 1, 90], "target": [5, 3]}')
    assert load_map(tmp_path / "m.json").start[2] == pytest.approx(math.pi / 2)


@pytest.mark.parametrize(
    ("walls", "message"),
    [
        ([[1, 0.5, 1, 3.5]], r"the start \(1.00, 2.00\) m is inside a wall"),
        ([[5, 0.5, 5, 3.5]], r"the target \(5.00, 2.00\) m is inside a wall"),
        ([[3, 0, 3, 4]], "the target cannot be reached"),
    ],
)
def test_a_map_file_the_car_cannot_drive_is_refused(tmp_path, walls: list, message: str) -> None:
    path = tmp_path / "walled.yaml"
    path.write_text(yaml.safe_dump(dict(size=[6, 4], walls=walls, start=[1, 2, 0], target=[5, 2])))
    with pytest.raises(ValueError, match=rf"map file .*walled\.yaml: {message}"):
        gym.make("SonarCar-v0", map=str(path))


@pytest.mark.parametrize(
    ("content", "message"),
    [
        ("size: [6, 4]\nstart: [1, 1, 0]\n", "missing 'target'"),
        ("size: [6, 4]\nstart: [1, 1, 0]\ntarget: [9, 1]\n", r"target \(9.0, 1.0\) is outside"),
        ("size: [6, 4]\nstart: [1, 1, 0]\ntarget: [5, 1]\nwalls: [[1, 2, 3]]\n", "wall 0 has 3 numbers"),
        ("size: [6, 4]\nstart: [1, 1, 0]\ntarget: [5, 1]\nlava: []\n", r"1 unknown key\(s\); expected only size"),
        ("size: [6, 4]\nstart: [1, one, 0]\ntarget: [5, 1]\n", "malformed numbers"),
        ("size: [6, 4\n", "not valid YAML"),
        ("- 1\n- 2\n", "expected a mapping"),
    ],
)
def test_malformed_map_files_name_the_file_and_the_problem(tmp_path, content: str, message: str) -> None:
    path = tmp_path / "broken.yaml"
    path.write_text(content)
    with pytest.raises(ValueError, match=rf"map file .*broken\.yaml: .*{message}"):
        load_map(path)
    with pytest.raises(ValueError, match=r"broken\.yaml"):
        gym.make("SonarCar-v0", map=str(path))


def test_png_map_round_trip(tmp_path) -> None:
    original = CarMap(
        (6.0, 4.0),
        ((3.0, 0.5, 3.0, 3.5, 0.2), (1.0, 3.0, 2.5, 3.0, 0.2)),
        (((4.0, 0.5), (5.0, 0.5), (5.0, 1.5), (4.0, 1.5)),),
        (0.5, 2.0, 0.0),
        (5.5, 2.5),
    )
    path = save_png(original, tmp_path / "drawn.png")
    loaded = load_map(path)
    assert loaded.size == original.size
    assert np.hypot(*np.subtract(loaded.target, original.target)) < 0.05
    assert np.hypot(*np.subtract(loaded.start[:2], original.start[:2])) < 0.05
    for walls in (True, False):
        a, b = original.raster(walls=walls), loaded.raster(walls=walls)
        assert a.shape == b.shape
        assert (a != b).mean() < 0.02, "the drawn walls and sand come back (up to a pixel at edges)"
    blank = tmp_path / "blank.png"
    cv2.imwrite(str(blank), np.full((40, 60, 3), 255, np.uint8))
    with pytest.raises(ValueError, match=r"blank\.png: no start pixel"):
        load_map(blank)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        (dict(map="maze"), "map='maze' is unknown"),
        (dict(wall_mode="bounce"), "wall_mode='bounce'"),
        (dict(speed=-1.0), "speed=-1.0"),
        (dict(turn_angle=0.0), "turn_angle=0.0"),
        (dict(depth_curriculum=0, map="random_u_trap"), "depth_curriculum=0 must be"),
        (dict(map="missing.yaml"), "missing.yaml: does not exist"),
    ],
)
def test_bad_kwargs_are_named(kwargs: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        gym.make("SonarCar-v0", **kwargs)


def test_map_problems_name_what_keeps_the_car_from_driving() -> None:
    start, target = (1.0, 3.0, 0.0), (7.0, 3.0)
    assert CarMap((8.0, 6.0), (), (), start, target).problems(0.15) == []
    # A wall face 0.175 m from the start: within a cell of the 0.15 m radius, clear of a 0.05 m one.
    near = CarMap((8.0, 6.0), ((1.2, 2.0, 1.2, 4.0, 0.05),), (), start, target)
    assert near.problems(0.15) == [
        "the start (1.00, 3.00) m is inside a wall or closer to one than the car's radius (0.15 m)"
    ]
    assert near.problems(0.05) == []
    on_target = CarMap((8.0, 6.0), ((7.0, 2.0, 7.0, 4.0, 0.15),), (), start, target)
    assert [p.split(" (")[0] for p in on_target.problems(0.15)] == ["the target"]
    across = CarMap((8.0, 6.0), ((5.0, 0.0, 5.0, 6.0, 0.15),), (), start, target)
    assert across.problems(0.15) == [
        "the target cannot be reached: walls close every way from the start for a car 0.30 m wide"
    ]
    # A gap of 0.4 m lets a 0.3 m car through, not a 0.5 m one.
    gap = CarMap((8.0, 6.0), ((5.0, 0.0, 5.0, 2.8, 0.1), (5.0, 3.2, 5.0, 6.0, 0.1)), (), start, target)
    assert gap.problems(0.1) == [] and len(gap.problems(0.25)) == 1
