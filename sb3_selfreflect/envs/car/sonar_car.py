"""SonarCar-v0: a constant-speed car steered by its heading from A to B, sensing walls with sonars."""

import math
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pybullet as p
from gymnasium import spaces

from sb3_selfreflect.envs.bullet import direct_client
from sb3_selfreflect.envs.car.car_maps import BUILTIN_MAPS, GRID, CarMap, builtin_map, load_map, random_map, u_trap_map
from sb3_selfreflect.envs.topdown import TopDownCanvas

WALL_MODES: tuple[str, ...] = ("slow", "block")
# Training draws random maps from these seeds; held-out evaluation maps use seeds from the top of the range.
RANDOM_MAP_SEEDS = (0, 1_000_000)
# The net turning that fills the observation's range (``observe_turning``): two full turns, radians.
TURNING_SCALE = 4 * math.pi
# Families of seeded maps: a new one each reset, or the one of ``map_seed``.
MAP_FAMILIES: dict[str, Callable[[int], CarMap]] = {"random": random_map, "random_u_trap": u_trap_map}


class SonarCarEnv(gym.Env):
    """
    The point-to-point car of *Point-to-Point Navigation with Deep Reinforcement Learning*, in
    PyBullet: it drives at constant speed, ẋ = v cos φ, ẏ = v sin φ, and chooses its heading φ.
    Walls are static boxes; the car moves kinematically, and every move is swept with rays of one
    ``rayTestBatch`` (with the sonars), so it never skips a wall at any speed.

    ## Action Space
    ``Discrete(3)``: 0 keep the heading, 1 turn by +``turn_angle`` (left), 2 by −``turn_angle``.

    ## Observation Space
    ``Box([0, 0, 0, -1], [1, 1, 1, 1], (4,), float32)`` by default (the article's): the three sonar
    distances (front, left, right at ``sonar_angles``) divided by ``sonar_range`` (1: nothing in
    range), and the signed angle from the heading to the target divided by π (positive: the target
    is to the left). What a real car could add, each off by default and appended in this order: more
    sonars (one distance per entry of ``sonar_angles``, before the angle); ``observe_distance``, the
    distance to the target divided by the map's diagonal, in [0, 1]; ``observe_turning``, the car's
    net turning since the start (a gyro's or the steering's odometry: + left), divided by
    ``TURNING_SCALE`` (two full turns) and clipped to [−1, 1].

    ## Rewards
    The article's eq. (2): ``sand_reward`` (−5) on sand; otherwise ``approach_reward`` (+1) when the
    distance to the target decreased, else ``life_penalty`` (−2). Touching a wall adds
    ``wall_reward``; reaching the target adds ``target_reward``.

    ## Walls and sand
    ``wall_mode="slow"`` (the article): the car may cross a wall, at ``wall_speed_factor`` of its
    speed, paying ``wall_reward`` each step it touches one. ``"block"``: a wall stops it. Sand slows
    it to ``sand_speed_factor``.

    ## Starting State
    The map's start pose. Maps: ``"open"``, ``"obstacles"``, ``"corridor"``, ``"u_trap"`` (the
    article's Fig. 9, one fixed layout), the families ``"random"`` (walls and sand) and
    ``"random_u_trap"`` (a U of random size, position and orientation open toward the start, the
    target behind its bottom, and up to two other walls: :func:`sb3_selfreflect.envs.car.car_maps.u_trap_map`; the id
    ``SonarCarUTrap-v0``, which blocks at walls), a new seeded map of the family each reset, drawn
    from seeds in ``RANDOM_MAP_SEEDS`` (``map_seed`` fixes one; ``map_seeds`` goes through the
    given ones in turn, one an episode, as an evaluation on held-out maps does), or the path of a
    ``.yaml``/``.json``/``.png`` file (see :func:`sb3_selfreflect.envs.car.car_maps.load_map`).
    ``depth_curriculum=N``: when ``"random_u_trap"`` draws a new map each reset, the U's depth grows
    over this env's first N episodes from a quarter of the drawn depth to all of it (``u_trap_map``'s
    ``depth_scale``), so the first traps are shallow; on any other map, and on the one of a fixed
    ``map_seed`` (a held-out evaluation), it has no effect, so a model trained with it is evaluated
    and shown on full-depth maps with its saved keywords.

    ## Episode End
    Terminated within ``target_radius`` of the target (with ``alternate_targets=True`` the start
    and the target swap instead and the task goes on, as in the Kivy original); truncated after 400
    steps (``max_episode_steps`` at registration).

    ## Info
    ``is_success`` (target reached this step), ``sonars`` (the sonar distances, metres, as in the
    observation), ``sonar_angles`` (their directions, degrees from the heading), ``distance`` to the
    target, ``position``,
    ``heading``, ``on_sand``, ``touching_wall``, ``map`` (its name).

    :param map: map name or file
    :param map_seed: seed of one fixed map of a family (``map="random"`` or ``"random_u_trap"``)
    :param map_seeds: seeds of a family's maps to drive in turn, one an episode, from the first again
        after the last (``enjoy --env-kwargs "map_seeds:range(1000000, 1000020)"``)
    :param speed: metres per step
    :param turn_angle: degrees per turn action
    :param sonar_angles: degrees of the sonars from the heading (the article's three: front, left, right)
    :param sonar_range: metres
    :param car_radius: metres, for wall contact
    :param target_radius: metres
    :param life_penalty: reward of a step that does not get closer
    :param approach_reward: reward of a step that gets closer
    :param sand_reward: reward of a step on sand
    :param wall_reward: added when touching a wall
    :param target_reward: added on reaching the target
    :param wall_mode: ``"slow"`` or ``"block"``
    :param wall_speed_factor: speed factor inside a wall (slow mode)
    :param sand_speed_factor: speed factor on sand
    :param alternate_targets: swap start and target on arrival instead of ending
    :param observe_distance: append the distance to the target to the observation
    :param observe_turning: append the net turning since the start to the observation
    :param depth_curriculum: episodes over which drawn U-traps deepen from shallow (``None``: full depth)
    :param render_mode: ``"rgb_array"`` or ``None``
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 20}

    def __init__(
        self,
        map: str = "obstacles",
        map_seed: int | None = None,
        map_seeds: Sequence[int] | None = None,
        speed: float = 0.1,
        turn_angle: float = 20.0,
        sonar_angles: tuple[float, ...] = (0.0, 45.0, -45.0),
        sonar_range: float = 2.0,
        car_radius: float = 0.15,
        target_radius: float = 0.3,
        life_penalty: float = -2.0,
        approach_reward: float = 1.0,
        sand_reward: float = -5.0,
        wall_reward: float = -5.0,
        target_reward: float = 10.0,
        wall_mode: str = "slow",
        wall_speed_factor: float = 0.2,
        sand_speed_factor: float = 0.5,
        alternate_targets: bool = False,
        observe_distance: bool = False,
        observe_turning: bool = False,
        depth_curriculum: int | None = None,
        render_mode: str | None = None,
    ) -> None:
        if wall_mode not in WALL_MODES:
            raise ValueError(f"wall_mode={wall_mode!r} is unknown; expected one of {WALL_MODES}")
        for name, value in (("speed", speed), ("sonar_range", sonar_range), ("car_radius", car_radius)):
            if not value > 0:
                raise ValueError(f"{name}={value!r} must be > 0")
        if not 0 < turn_angle <= 180:
            raise ValueError(f"turn_angle={turn_angle!r} must lie in (0, 180] degrees")
        if len(sonar_angles) < 1:
            raise ValueError(f"sonar_angles={sonar_angles!r}: at least one sonar")
        if depth_curriculum is not None and not depth_curriculum >= 1:
            raise ValueError(f"depth_curriculum={depth_curriculum!r} must be a number of episodes >= 1")
        for name, value in (("wall_speed_factor", wall_speed_factor), ("sand_speed_factor", sand_speed_factor)):
            if not 0 <= value <= 1:
                raise ValueError(f"{name}={value!r} must lie in [0, 1]")
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ValueError(f"render_mode={render_mode!r} is not supported; use 'rgb_array' or None")
        if map not in MAP_FAMILIES and map not in BUILTIN_MAPS and not Path(map).suffix:
            builtin_map(map)  # raises the error that names the choices
        if map_seeds is not None:
            if map not in MAP_FAMILIES or map_seed is not None or len(map_seeds) == 0:
                raise ValueError(
                    f"map_seeds={map_seeds!r} needs a map family ({', '.join(MAP_FAMILIES)}), no map_seed "
                    f"(got map={map!r}, map_seed={map_seed!r}) and at least one seed"
                )
            map_seeds = [int(seed) for seed in map_seeds]
        self.map_source, self.map_seed, self.map_seeds = map, map_seed, map_seeds
        self._episodes = 0
        self.speed, self.turn = speed, math.radians(turn_angle)
        self.sonar_angles = tuple(math.radians(a) for a in sonar_angles)
        self._sonar_degrees = tuple(float(a) for a in sonar_angles)
        self.sonar_range, self.car_radius, self.target_radius = sonar_range, car_radius, target_radius
        self.life_penalty, self.approach_reward, self.sand_reward = life_penalty, approach_reward, sand_reward
        self.wall_reward, self.target_reward = wall_reward, target_reward
        self.wall_mode, self.wall_speed_factor, self.sand_speed_factor = wall_mode, wall_speed_factor, sand_speed_factor
        self.alternate_targets = alternate_targets
        self.observe_distance, self.observe_turning = observe_distance, observe_turning
        self.depth_curriculum = depth_curriculum
        self.render_mode = render_mode
        low = [0.0] * len(sonar_angles) + [-1.0] + [0.0] * observe_distance + [-1.0] * observe_turning
        self.observation_space = spaces.Box(np.array(low, np.float32), np.ones(len(low), np.float32), dtype=np.float32)
        self.action_space = spaces.Discrete(3)
        self.client = direct_client()
        self._built: CarMap | None = None
        if map in MAP_FAMILIES:
            first = map_seeds[0] if map_seeds else RANDOM_MAP_SEEDS[0] if map_seed is None else map_seed
            self._build(MAP_FAMILIES[map](first))
        elif map in BUILTIN_MAPS:
            self._build(builtin_map(map))
        else:
            loaded = load_map(map)
            # A start or target inside a wall would reset into the wall every episode, silently.
            if problems := loaded.problems(car_radius):
                raise ValueError(f"map file {map}: " + "; ".join(problems))
            self._build(loaded)
        self.x, self.y, self.heading = self.car_map.start
        self.target = self.car_map.target
        self._turning = 0.0
        self._trail: list[tuple[float, float]] = []
        self._sonar_hits: list[tuple[float, float]] = []
        self._distance = 0.0

    def _build(self, car_map: CarMap) -> None:
        """(Re)create the walls of a map; the sand and the wall contact tests use rasters."""
        if car_map == self._built:
            return
        self.client.resetSimulation()
        for cx, cy, half_length, half_width, angle in car_map.wall_boxes():
            shape = self.client.createCollisionShape(p.GEOM_BOX, halfExtents=[half_length, half_width, 0.3])
            self.client.createMultiBody(0, shape, -1, [cx, cy, 0.3], self.client.getQuaternionFromEuler([0, 0, angle]))
        self.car_map = self._built = car_map
        self._sand = car_map.raster(walls=False)
        self._wall_contact = car_map.raster(walls=True, inflate=self.car_radius)

    def _cell(self, x: float, y: float) -> tuple[int, int]:
        rows, columns = self._sand.shape
        return min(max(int(y / GRID), 0), rows - 1), min(max(int(x / GRID), 0), columns - 1)

    # --- sensing --------------------------------------------------------------------------------

    def _sonars_here(self) -> list[float]:
        """The sonar distances from where the car is."""
        sonars, _ = self._cast()
        assert sonars is not None  # only a motion can be cut short
        return sonars

    def _cast(self, motion: tuple[float, float] | None = None) -> tuple[list[float] | None, float]:
        """
        One ``rayTestBatch``: with ``motion`` (dx, dy), three parallel rays sweeping the car's width
        along it and the sonars from where it would end; without, the sonars from here.

        :return: (sonar distances in metres, or None if the motion is cut short; free fraction of it)
        """
        x, y = self.x, self.y
        starts, ends = [], []
        if motion is not None:
            dx, dy = motion
            length = math.hypot(dx, dy)
            ux, uy = dx / length, dy / length
            reach = length + self.car_radius
            for offset in (0.0, self.car_radius, -self.car_radius):
                sx, sy = x - uy * offset, y + ux * offset
                starts.append((sx, sy, 0.1))
                ends.append((sx + ux * reach, sy + uy * reach, 0.1))
            x, y = x + dx, y + dy
        for angle in self.sonar_angles:
            direction = self.heading + angle
            starts.append((x, y, 0.1))
            ends.append((x + self.sonar_range * math.cos(direction), y + self.sonar_range * math.sin(direction), 0.1))
        hits = self.client.rayTestBatch(starts, ends)
        free = 1.0
        if motion is not None:
            nearest = min(hit[2] for hit in hits[:3])
            if nearest < 1.0:
                free = max(0.0, (nearest * reach - self.car_radius - 0.01) / length)
                if free < 1.0:
                    return None, free
        sonars = [hit[2] * self.sonar_range for hit in hits[-len(self.sonar_angles) :]]
        self._sonar_hits = [
            (x + d * math.cos(self.heading + a), y + d * math.sin(self.heading + a))
            for d, a in zip(sonars, self.sonar_angles)
        ]
        return sonars, free

    def _observation(self, sonars: list[float]) -> np.ndarray:
        bearing = math.atan2(self.target[1] - self.y, self.target[0] - self.x)
        angle = (bearing - self.heading + math.pi) % (2 * math.pi) - math.pi
        values = [*(s / self.sonar_range for s in sonars), angle / math.pi]
        if self.observe_distance:
            values.append(min(self._distance / math.hypot(*self.car_map.size), 1.0))
        if self.observe_turning:
            values.append(min(max(self._turning / TURNING_SCALE, -1.0), 1.0))
        return np.array(values, dtype=np.float32)

    def _info(self, success: bool, on_sand: bool, touching: bool, sonars: list[float]) -> dict[str, Any]:
        return {
            "sonars": tuple(sonars),
            "sonar_angles": self._sonar_degrees,
            "is_success": success,
            "distance": self._distance,
            "position": (self.x, self.y),
            "heading": self.heading,
            "on_sand": on_sand,
            "touching_wall": touching,
            "map": self.car_map.name,
        }

    # --- gymnasium API --------------------------------------------------------------------------

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        if self.map_seeds is not None:
            self._build(MAP_FAMILIES[self.map_source](self.map_seeds[self._episodes % len(self.map_seeds)]))
            self._episodes += 1
        elif self.map_source in MAP_FAMILIES and self.map_seed is None:
            map_seed = int(self.np_random.integers(*RANDOM_MAP_SEEDS))
            if self.depth_curriculum is None or self.map_source != "random_u_trap":
                self._build(MAP_FAMILIES[self.map_source](map_seed))
            else:
                progress = min(self._episodes / self.depth_curriculum, 1.0)
                self._build(u_trap_map(map_seed, depth_scale=0.25 + 0.75 * progress))
            self._episodes += 1
        self.x, self.y, self.heading = self.car_map.start
        self.target = self.car_map.target
        self._turning = 0.0
        self._distance = math.hypot(self.target[0] - self.x, self.target[1] - self.y)
        self._trail = [(self.x, self.y)]
        sonars = self._sonars_here()
        return self._observation(sonars), self._info(False, False, False, sonars)

    def step(self, action: int) -> tuple[np.ndarray, float, bool, bool, dict]:
        if not self.action_space.contains(action):
            raise ValueError(f"action {action!r} is not in {self.action_space}")
        action = int(action)
        if action:
            turn = self.turn if action == 1 else -self.turn
            self.heading += turn
            self._turning += turn
        row, column = self._cell(self.x, self.y)
        on_sand = bool(self._sand[row, column])
        touching = bool(self._wall_contact[row, column])
        speed = self.speed * (self.sand_speed_factor if on_sand else 1.0)
        if touching and self.wall_mode == "slow":
            speed *= self.wall_speed_factor
        motion = (speed * math.cos(self.heading), speed * math.sin(self.heading)) if speed > 0 else None
        sonars, free = self._cast(motion)
        if motion is not None:
            # A wall ahead: stop at it ("block"), or go into it at the slow speed ("slow").
            fraction = 1.0 if free >= 1.0 else (free if self.wall_mode == "block" else self.wall_speed_factor)
            touching = touching or free < 1.0
            self.x += motion[0] * fraction
            self.y += motion[1] * fraction
        if sonars is None:
            sonars = self._sonars_here()
        self._trail.append((self.x, self.y))
        previous, self._distance = self._distance, math.hypot(self.target[0] - self.x, self.target[1] - self.y)
        on_sand = bool(self._sand[self._cell(self.x, self.y)])
        if on_sand:
            reward = self.sand_reward
        else:
            reward = self.approach_reward if self._distance < previous else self.life_penalty
        if touching:
            reward += self.wall_reward
        success = self._distance <= self.target_radius
        terminated = False
        if success:
            reward += self.target_reward
            if self.alternate_targets:
                self.target = self.car_map.start[:2] if self.target == self.car_map.target else self.car_map.target
                self._distance = math.hypot(self.target[0] - self.x, self.target[1] - self.y)
            else:
                terminated = True
        return (
            self._observation(sonars),
            float(reward),
            terminated,
            False,
            self._info(success, on_sand, touching, sonars),
        )

    def render(self) -> np.ndarray | None:
        return self.top_down() if self.render_mode == "rgb_array" else None

    def top_down(self, path: Sequence[tuple[float, float]] | None = None) -> np.ndarray:
        """
        :param path: draw these positions as the trail, the car at the last one heading along the
            last move, and no sonar rays (an episode recorded elsewhere); ``None``: the car's own
        :return: the top-down picture of the world, whatever the ``render_mode``
        """
        if path is not None and len(path) < 2:
            raise ValueError(f"a path needs at least two positions, got {len(path)}")
        width, height = self.car_map.size
        canvas = TopDownCanvas((-0.1, -0.1, width + 0.1, height + 0.1), pixels_per_metre=60, background=(60, 60, 60))
        canvas.rect(0, 0, width, height, (235, 235, 228))
        for polygon in self.car_map.sand:
            canvas.polygon(polygon, (230, 200, 60))
        for cx, cy, half_length, half_width, angle in self.car_map.wall_boxes():
            c, s = math.cos(angle), math.sin(angle)
            corners = [
                (cx + a * c - b * s, cy + a * s + b * c)
                for a, b in (
                    (half_length, half_width),
                    (-half_length, half_width),
                    (-half_length, -half_width),
                    (half_length, -half_width),
                )
            ]
            canvas.polygon(corners, (90, 80, 40))
        canvas.circle(self.car_map.start[:2], 0.08, (60, 160, 60))
        canvas.circle(self.target, self.target_radius, (220, 40, 40), thickness=2)
        canvas.circle(self.target, 0.07, (220, 40, 40))
        if path is None:
            canvas.path(self._trail, (40, 90, 200))
            for hit in self._sonar_hits:
                canvas.line((self.x, self.y), hit, (250, 140, 0), 1)
            pose = (self.x, self.y, self.heading)
        else:
            canvas.path([tuple(point) for point in path], (40, 90, 200))
            (x0, y0), (x1, y1) = path[-2], path[-1]
            pose = (x1, y1, math.atan2(y1 - y0, x1 - x0))
        canvas.robot(pose, 0.14, 0.08, (40, 110, 230))
        return canvas.image

    def close(self) -> None:
        if getattr(self, "client", None) is not None:
            self.client.disconnect()
            self.client = None
