"""VisualHoming-v0: a wheeled robot with a camera must find its way home around a barrier (PyBullet)."""

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from sb3_selfreflect.envs.actions import FORWARD, TURN_LEFT
from sb3_selfreflect.envs.bullet import direct_client
from sb3_selfreflect.envs.homing.arena import ArenaSpec, build_arena, make_arena
from sb3_selfreflect.envs.homing.diff_drive import DiffDriveRobot, RobotSpec
from sb3_selfreflect.envs.homing.oracle import Motion, geodesic_field, shortest_actions
from sb3_selfreflect.envs.homing.reflex import DEFAULT_REFLEX, Reflex
from sb3_selfreflect.envs.topdown import TopDownCanvas


def shows_home_poster(image: np.ndarray, min_pixels: int = 20) -> bool:
    """
    Whether a camera image shows the home poster: at least ``min_pixels`` of its saturated red
    (nothing else in the arena is that red), so a wall or a barrier in the way counts.

    :param image: (H, W, 3) uint8 camera image
    :param min_pixels: how many red pixels make a sighting
    """
    rgb = np.asarray(image, dtype=np.int32)
    red = (rgb[..., 0] > 100) & (rgb[..., 0] > 3 * rgb[..., 1]) & (rgb[..., 0] > 3 * rgb[..., 2])
    return bool(red.sum() >= min_pixels)


def _wrap(angle: float) -> float:
    return float((angle + np.pi) % (2 * np.pi) - np.pi)


class VisualHomingEnv(gym.Env):
    """
    A small LEGO-NXT-like robot (two driven wheels and a caster, ~0.2 m) with a forward camera
    starts behind a barrier and must reach home, as in the lab of *Self-reflective Deep
    Reinforcement Learning* (§III). The arena's walls are made of coloured panels and has a
    landmark in each corner, so that views differ by place and heading; a red-and-white poster
    hangs on the wall in front of home. PyBullet in DIRECT mode, one client per environment; the
    robot moves kinematically with contact checks every centimetre, so it never passes a wall.

    ## Action Space
    ``Discrete(3)``: 0 forward ``forward_step`` metres, 1 turn left ``turn_angle`` degrees, 2 turn
    right. Loose mechanics: the distance is off by a relative normal error of std
    ``distance_noise``, the heading drifts by std ``drift_noise`` degrees while driving, and a
    turn is off by a relative error of std ``turn_noise``.

    ## Observation Space
    ``Box(0, 255, (image_height, image_width, 3), uint8)``: the camera image (TinyRenderer, no
    shadows), 160×120 by default.

    ## Reactive behaviour
    The robot's reflex (§II-F of the paper, :class:`sb3_selfreflect.envs.homing.reflex.Reflex`): when an action runs it
    into a wall or the barrier, it backs off ``reflex.backoff`` metres and turns ``reflex.turn``
    degrees (to a side chosen by ``reflex.side``) within the same step, with the same loose
    mechanics as the actions. Without it (``reflex=None``) a blocked forward step leaves the robot
    pressed to the obstacle with an unchanged camera image. With it, a robot that meets a wall at a
    slant bumps, turns, drives on and bumps again further along: the paper's "coastal" behaviour.

    ## Rewards
    ``step_reward`` every step, plus ``turn_reward`` for a turn, ``bump_reward`` when the robot
    touches a wall or the barrier (charged to the action that did it; the reflex's own motion costs
    nothing), ``progress_reward`` × (metres of path distance to home gained this step, reflex
    included), and ``goal_reward`` on arriving. Path distance goes around the barrier (it is the
    shortest free path for the robot's footprint). This is the world's own reward, for baselines
    that learn from pixels; the paper's visual reward is ``sb3_selfreflect``'s visual-goal wrapper.

    ## Starting State
    ``start`` of the layout (behind the barrier, facing north) offset by a uniform error of up to
    ``start_noise`` metres in x and y and ``start_heading_noise`` degrees: "roughly the same
    position". ``reset(options={"pose": (x, y, heading)})`` starts from a given pose instead.

    ## Episode End
    Terminated when the robot's centre is within ``goal_radius`` of home, and with
    ``goal_heading_tolerance`` set, its heading within that many degrees of home's (unless
    ``terminate_on_success=False``, for agents that must decide themselves that they are home);
    truncated after 500 steps (``max_episode_steps`` at registration).

    ## Info
    ``pose`` (x, y, heading in radians), ``distance_to_home`` (path distance, metres),
    ``heading_error`` (signed angle from the heading to the bearing of home, radians),
    ``is_success`` (within ``goal_radius``), ``orientation_ok`` (the home poster is inside the
    camera's horizontal field of view), ``collided`` (touched something this step),
    ``reflex`` (0: it did not fire; +1 or −1: it fired this step and turned left or right),
    ``oracle_steps`` (fewest noise-free actions from this episode's start pose to home, for SPL;
    the oracle's path touches nothing, so it never sets the reflex off),
    ``tacho`` (wheel rotation in degrees, left and right, since reset).

    ## Arguments
    The defaults are the paper's world, the one its protocol runs in (``docs/PROTOCOL.md``): a
    1.8 m arena, a 6 cm barrier the camera sees over with a 1.1 m passage, 0.15 m steps, success
    within 0.4 m of home, the reflex on. Other worlds by keyword, e.g. the earlier default
    ``gym.make("VisualHoming-v0", arena_size=2.4, barrier_gap=0.9, barrier_height=0.2,
    forward_step=0.25, goal_radius=0.2)``, or ``layout="zigzag", barrier_gap=0.9, ...``:

    :param layout: ``"barrier"`` (default: a long barrier, passable at one end), ``"block"`` (a short
        barrier right between start and home), ``"open"`` (no barrier) or ``"zigzag"`` (two barriers)
    :param arena_size: side of the square arena, metres (≥ 1.6)
    :param barrier_gap: width of the passage at the end of a barrier, metres
    :param barrier_height: metres; below the camera's 0.11 m the robot sees over it
    :param texture: ``"panels"`` (shaded wall panels) or ``"plain"`` (one colour per wall)
    :param palette_seed: which wall gets which colour
    :param image_width: camera pixels across
    :param image_height: camera pixels down
    :param forward_step: metres per forward action
    :param turn_angle: degrees per turn action
    :param distance_noise: relative std of the forward distance
    :param turn_noise: relative std of a turn
    :param drift_noise: std of the heading drift while driving forward, degrees
    :param start_noise: largest start offset in x and y, metres
    :param start_heading_noise: largest start heading offset, degrees
    :param goal_radius: success radius around home, metres
    :param goal_heading_tolerance: degrees; success also needs the robot to face home's heading
        (the poster) within it, as the paper's visual goal does; ``None``: position only
    :param step_reward: reward of every step
    :param turn_reward: extra reward of a turn
    :param bump_reward: extra reward of a step that touches a wall
    :param progress_reward: reward per metre of path distance gained
    :param goal_reward: reward on arriving home
    :param reflex: the reactive behaviour after a bump (a :class:`Reflex` or its keyword arguments);
        ``None``: none
    :param terminate_on_success: end the episode on arriving home
    :param light_direction: direction of the light (TinyRenderer)
    :param light_ambient: ambient light coefficient
    :param light_diffuse: diffuse light coefficient
    :param render_mode: ``"rgb_array"`` (top-down view with the path) or ``None``
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 5}

    def __init__(
        self,
        layout: str = "barrier",
        arena_size: float = 1.8,
        barrier_gap: float = 1.1,
        barrier_height: float = 0.06,
        texture: str = "panels",
        palette_seed: int = 0,
        image_width: int = 160,
        image_height: int = 120,
        forward_step: float = 0.15,
        turn_angle: float = 45.0,
        distance_noise: float = 0.05,
        turn_noise: float = 0.1,
        drift_noise: float = 2.0,
        start_noise: float = 0.05,
        start_heading_noise: float = 10.0,
        goal_radius: float = 0.4,
        goal_heading_tolerance: float | None = None,
        step_reward: float = -0.01,
        turn_reward: float = -0.01,
        bump_reward: float = -0.1,
        progress_reward: float = 0.2,
        goal_reward: float = 1.0,
        reflex: Reflex | dict[str, Any] | None = DEFAULT_REFLEX,
        terminate_on_success: bool = True,
        light_direction: tuple[float, float, float] = (0.4, -0.3, 1.0),
        light_ambient: float = 0.6,
        light_diffuse: float = 0.4,
        render_mode: str | None = None,
    ) -> None:
        for name, pixels in (("image_width", image_width), ("image_height", image_height)):
            if not isinstance(pixels, int | np.integer) or pixels < 8:
                raise ValueError(f"{name}={pixels!r} must be an integer >= 8 pixels")
        for name, metres in (("forward_step", forward_step), ("goal_radius", goal_radius)):
            if not metres > 0:
                raise ValueError(f"{name}={metres!r} must be > 0 metres")
        if goal_heading_tolerance is not None and not 0 < goal_heading_tolerance <= 180:
            raise ValueError(f"goal_heading_tolerance={goal_heading_tolerance!r} must lie in (0, 180] degrees")
        if not 0 < turn_angle <= 180:
            raise ValueError(f"turn_angle={turn_angle!r} must lie in (0, 180] degrees")
        for name, value in (
            ("distance_noise", distance_noise),
            ("turn_noise", turn_noise),
            ("drift_noise", drift_noise),
            ("start_noise", start_noise),
            ("start_heading_noise", start_heading_noise),
            ("light_ambient", light_ambient),
            ("light_diffuse", light_diffuse),
        ):
            if not value >= 0:
                raise ValueError(f"{name}={value!r} must be >= 0")
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ValueError(f"render_mode={render_mode!r} is not supported; use 'rgb_array' or None")
        self.spec_arena: ArenaSpec = make_arena(
            layout=layout, size=arena_size, barrier_gap=barrier_gap, texture=texture,
            palette_seed=palette_seed, barrier_height=barrier_height,
        )  # fmt: skip
        self.image_size = (image_width, image_height)
        self.motion = Motion(forward_step, np.deg2rad(turn_angle))
        self.distance_noise, self.turn_noise, self.drift_noise = distance_noise, turn_noise, np.deg2rad(drift_noise)
        self.start_noise, self.start_heading_noise = start_noise, np.deg2rad(start_heading_noise)
        self.goal_radius = goal_radius
        self.goal_heading_tolerance = None if goal_heading_tolerance is None else np.deg2rad(goal_heading_tolerance)
        self.step_reward, self.turn_reward, self.bump_reward = step_reward, turn_reward, bump_reward
        self.progress_reward, self.goal_reward = progress_reward, goal_reward
        self.reflex = Reflex.make(reflex)
        self.terminate_on_success = terminate_on_success
        self.lighting: dict[str, Any] = dict(
            light_direction=tuple(light_direction), light_ambient=light_ambient, light_diffuse=light_diffuse
        )
        self.render_mode = render_mode
        self.observation_space = spaces.Box(0, 255, (image_height, image_width, 3), np.uint8)
        self.action_space = spaces.Discrete(3)

        self.client = direct_client()
        build_arena(self.client, self.spec_arena)
        self.robot = DiffDriveRobot(self.client, RobotSpec())
        self.geodesic = geodesic_field(self.spec_arena, self.robot.spec.radius)
        self.solid_rects = self.spec_arena.solid_rects()  # (n, 4): what the reflex's side rules look at
        half_fov = np.arctan(np.tan(np.deg2rad(self.robot.spec.camera_fov) / 2) * image_width / image_height)
        self.half_horizontal_fov = float(half_fov)
        self.oracle_actions: list[int] | None = None
        self._path: list[tuple[float, float]] = []
        self._distance = 0.0
        self.robot.place(*self.spec_arena.start)

    # --- ground truth ---------------------------------------------------------------------------

    def _ground_truth(self, collided: bool, reflex: int = 0) -> dict[str, Any]:
        x, y, heading = self.robot.pose
        home = self.spec_arena.home
        bearing_home = np.arctan2(home[1] - y, home[0] - x)
        poster = (home[0], self.spec_arena.size / 2)
        bearing_poster = np.arctan2(poster[1] - y, poster[0] - x)
        return {
            "pose": (float(x), float(y), float(heading)),
            "distance_to_home": self._distance,
            "heading_error": _wrap(bearing_home - heading),
            "is_success": self._at_home(self.robot.pose),
            "orientation_ok": bool(abs(_wrap(bearing_poster - heading)) <= self.half_horizontal_fov),
            "collided": collided,
            "reflex": reflex,
            "oracle_steps": None if self.oracle_actions is None else len(self.oracle_actions),
            "tacho": tuple(float(t) for t in self.robot.tacho),
        }

    def _at_home(self, pose: np.ndarray) -> bool:
        x, y, heading = self.spec_arena.home
        near = np.hypot(pose[0] - x, pose[1] - y) <= self.goal_radius
        facing = self.goal_heading_tolerance is None or abs(_wrap(pose[2] - heading)) <= self.goal_heading_tolerance
        return bool(near and facing)

    def camera(self) -> np.ndarray:
        """:return: the current camera image, (image_height, image_width, 3) uint8"""
        return self.robot.camera_image(*self.image_size, **self.lighting)

    def goal_views(self, n: int, spread: float = 60.0, distances: tuple[float, ...] = (0.0,)) -> np.ndarray:
        """
        The paper's goal identification: snapshots of home "in different orientation and
        distances", turning in place at each distance.

        :param n: orientations per distance
        :param spread: degrees between the first and the last orientation, centred on home's heading
        :param distances: metres behind home along its heading (negative: in front, toward the poster)
        :return: (n * len(distances), image_height, image_width, 3) uint8, distance-major
        """
        if n < 1 or not distances:
            raise ValueError(f"n={n!r}, distances={distances!r}: at least one goal view")
        saved = self.robot.pose.copy()
        x, y, heading = self.spec_arena.home
        offsets = np.deg2rad(np.linspace(-spread / 2, spread / 2, n)) if n > 1 else np.zeros(1)
        views = []
        for distance in distances:
            for offset in offsets:
                if self.robot.place(x - distance * np.cos(heading), y - distance * np.sin(heading), heading + offset):
                    raise ValueError(f"a goal view {distance} m behind home would touch a wall")
                views.append(self.camera())
        self.robot.place(*saved)
        return np.stack(views)

    # --- gymnasium API --------------------------------------------------------------------------

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        if options and "pose" in options:
            x, y, heading = (float(v) for v in options["pose"])
            pose = (x, y, heading)
            if self.robot.place(*pose):
                raise ValueError(f"reset pose {pose} touches a wall or the barrier")
        else:
            x, y, heading = self.spec_arena.start
            noise = self.np_random.uniform(-1, 1, 3) * [self.start_noise, self.start_noise, self.start_heading_noise]
            pose = (x + float(noise[0]), y + float(noise[1]), heading + float(noise[2]))
            self.robot.place(*pose)
        self.robot.tacho[:] = 0.0
        self.oracle_actions = shortest_actions(
            self.spec_arena, pose, self.motion, self.robot.spec.radius, self.goal_radius, self.goal_heading_tolerance
        )
        self._distance = self.geodesic(pose[:2])
        self._path = [(pose[0], pose[1])]
        return self.camera(), self._ground_truth(False)

    def step(self, action: int) -> tuple[np.ndarray, float, bool, bool, dict]:
        if not self.action_space.contains(action):
            raise ValueError(f"action {action!r} is not in {self.action_space}")
        action = int(action)
        rng = self.np_random
        if action == FORWARD:
            distance = self.motion.forward_step * (1.0 + self.distance_noise * rng.standard_normal())
            turn = self.drift_noise * rng.standard_normal()
        else:
            sign = 1.0 if action == TURN_LEFT else -1.0
            distance, turn = 0.0, sign * self.motion.turn_angle * (1.0 + self.turn_noise * rng.standard_normal())
        collided, _, _ = self.robot.move(distance, turn)
        reflex = self._react() if collided and self.reflex is not None else 0
        previous, self._distance = self._distance, self.geodesic(self.robot.pose[:2])
        self._path.append((float(self.robot.pose[0]), float(self.robot.pose[1])))
        info = self._ground_truth(collided, reflex)
        reward = self.step_reward + (self.turn_reward if action != FORWARD else 0.0)
        reward += (self.bump_reward if collided else 0.0) + self.progress_reward * (previous - self._distance)
        if info["is_success"]:
            reward += self.goal_reward
        terminated = info["is_success"] and self.terminate_on_success
        return self.camera(), float(reward), terminated, False, info

    def _react(self) -> int:
        """The reflex after a bump: back off, choose a side, turn. :return: +1 (left) or −1 (right)"""
        assert self.reflex is not None
        rng = self.np_random
        self.robot.move(-self.reflex.backoff * (1.0 + self.distance_noise * rng.standard_normal()), 0.0)
        sign = self.reflex.turn_sign(rng, self.solid_rects, self.robot.pose)
        self.robot.move(0.0, sign * np.deg2rad(self.reflex.turn) * (1.0 + self.turn_noise * rng.standard_normal()))
        return sign

    def render(self) -> np.ndarray | None:
        return self.top_down() if self.render_mode == "rgb_array" else None

    def top_down(self) -> np.ndarray:
        """:return: the top-down picture of the world, whatever the ``render_mode``"""
        spec = self.spec_arena
        half = spec.size / 2 + 0.06
        canvas = TopDownCanvas((-half, -half, half, half), pixels_per_metre=160)
        canvas.rect(-spec.size / 2, -spec.size / 2, spec.size / 2, spec.size / 2, (190, 185, 170))
        for index, block in enumerate(spec.blocks):
            red, green, blue = (int(255 * c) for c in block.rgba[:3])
            x, y = block.center
            hx, hy = block.half
            canvas.rect(x - hx, y - hy, x + hx, y + hy, (red, green, blue))
            if index in spec.barriers:
                canvas.rect(x - hx, y - hy, x + hx, y + hy, (60, 60, 60), thickness=2)
        canvas.circle(spec.home[:2], self.goal_radius, (40, 160, 60), thickness=2)
        canvas.circle(spec.home[:2], 0.03, (40, 160, 60))
        canvas.path(self._path, (30, 90, 200))
        half_width = self.robot.spec.track / 2 + 0.01
        canvas.robot(self.robot.pose.tolist(), self.robot.spec.chassis_half[0], half_width, (240, 140, 30))
        return canvas.image

    def close(self) -> None:
        if getattr(self, "client", None) is not None:
            self.client.disconnect()
            self.client = None
