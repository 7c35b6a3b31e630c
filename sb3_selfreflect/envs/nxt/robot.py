"""NXTRobotVecEnv: the real LEGO NXT robot (nxt-python link + camera stream) as an SB3 VecEnv."""

import select
import sys
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.vec_env import VecEnv
from stable_baselines3.common.vec_env.base_vec_env import VecEnvIndices, VecEnvObs, VecEnvStepReturn

from sb3_selfreflect.envs.homing.reflex import DEFAULT_REFLEX, Reflex
from sb3_selfreflect.envs.nxt.frame_grabber import LatestFrameGrabber
from sb3_selfreflect.envs.nxt.link import NXTLink, RobotLinkError, SensorError
from sb3_selfreflect.envs.nxt.transition_log import TransitionLog

RESET_WAITS: tuple[str, ...] = ("touch", "enter", "none")
BUMP_SENSORS: tuple[str, ...] = ("touch", "ultrasonic")
# Seconds between two sensor readings while a motion runs (each is one round trip to the brick).
POLL_SECONDS = 0.01


@dataclass(frozen=True)
class ActionSpec:
    """
    What one discrete action does to the two wheels.

    :param left: left motor power, -100 to 100
    :param right: right motor power
    :param seconds: run for this long (robot time, timed by the host: its latency adds to it), or
    :param degrees: run until each wheel turned this far (the brick's tachometer limit), if > 0
    """

    left: int
    right: int
    seconds: float = 0.0
    degrees: int = 0


# Forward 0.25 m (512 wheel degrees), turns 45° (96 degrees each wheel) on an NXT base with 56 mm
# wheels and a 12 cm track (the twin's), indexed by the ids of sb3_selfreflect.envs.actions. By tachometer: a timed
# motion grows with the host's latency, a limit is kept by the brick.
DEFAULT_ACTIONS: tuple[ActionSpec, ...] = (
    ActionSpec(60, 60, degrees=512),  # FORWARD
    ActionSpec(-50, 50, degrees=96),  # TURN_LEFT
    ActionSpec(50, -50, degrees=96),  # TURN_RIGHT
)


@dataclass(frozen=True)
class RobotReflex:
    """
    The robot's reactive behaviour on the brick: the sensor that feels a bump, and the wheel
    motions that carry out a :class:`~sb3_selfreflect.envs.homing.reflex.Reflex` (by tachometer, so that they do not
    depend on the battery).

    :param reflex: back-off, turn and side rule: ``"random"`` (a coin) or ``"freer"`` (after backing
        off the robot turns left and reads the ultrasonic sensor, turns right to read it again, and
        faces the side that read farther); ``"away"`` needs a split bumper the NXT base here does
        not have
    :param sensor: ``"touch"`` (a front bumper) or ``"ultrasonic"`` (looking ahead)
    :param port: its input port, 1–4 (port 1 is the person's touch sensor between episodes)
    :param look_port: the ultrasonic sensor's port, for ``"freer"``
    :param threshold_cm: with the ultrasonic sensor, a reading at or below this is a bump
    :param power: motor power of the reflex's motions, 1–100
    :param wheel_radius: metres (the NXT's 56 mm wheel)
    :param track: metres between the wheels
    """

    reflex: Reflex = DEFAULT_REFLEX
    sensor: str = "touch"
    port: int = 2
    look_port: int = 4
    threshold_cm: int = 8
    power: int = 50
    wheel_radius: float = 0.028
    track: float = 0.12

    def __post_init__(self) -> None:
        if self.reflex.side == "away":
            raise ValueError(
                "side='away' needs a split bumper; the NXT robot's reflex turns to a 'random' or 'freer' side"
            )
        if self.sensor not in BUMP_SENSORS:
            raise ValueError(f"reflex sensor={self.sensor!r} is unknown; expected one of {BUMP_SENSORS}")
        for name in ("port", "look_port"):
            if getattr(self, name) not in (1, 2, 3, 4):
                raise ValueError(f"reflex {name}={getattr(self, name)!r} must be an input port 1-4")
        if self.reflex.side == "freer" and self.sensor == "touch" and self.look_port == self.port:
            raise ValueError(f"look_port={self.look_port} is the bumper's port: the ultrasonic sensor needs its own")
        if not 0 < self.threshold_cm < 255 or not 0 < self.power <= 100:
            raise ValueError(
                f"threshold_cm={self.threshold_cm!r} must lie in (0, 255) and power={self.power!r} in (0, 100]"
            )

    def backoff(self) -> ActionSpec:
        """:return: the motion that backs the robot off (both wheels backwards)"""
        degrees = round(np.rad2deg(self.reflex.backoff / self.wheel_radius))
        return ActionSpec(-self.power, -self.power, degrees=degrees)

    def turn(self, sign: int, times: int = 1) -> ActionSpec:
        """
        :param sign: +1 left, −1 right
        :param times: turn this many times the reflex's angle
        :return: the motion that turns the robot in place
        """
        angle = np.deg2rad(self.reflex.turn) * times
        degrees = round(np.rad2deg(angle * self.track / 2 / self.wheel_radius))
        return ActionSpec(-sign * self.power, sign * self.power, degrees=degrees)


class Goal(Protocol):
    """What turns camera images into the agent's task (``sb3_selfreflect.vision.visual_goal.VisualGoal`` is one)."""

    observation_space: spaces.Box

    def reset(self, image: np.ndarray) -> tuple[np.ndarray, dict[str, Any]]: ...

    def step(self, image: np.ndarray, action: int, bumped: bool) -> tuple[np.ndarray, float, bool, dict[str, Any]]: ...


class _Watchdog:
    """Aborts the link if a step takes too long: the blocked call then fails and the motors are stopped."""

    def __init__(self, seconds: float, abort) -> None:
        self.seconds, self.abort, self.fired = seconds, abort, False
        self._timer: threading.Timer | None = None

    def __enter__(self) -> "_Watchdog":
        self.fired = False
        self._timer = threading.Timer(self.seconds, self._fire)
        self._timer.daemon = True
        self._timer.start()
        return self

    def _fire(self) -> None:
        self.fired = True
        self.abort()

    def __exit__(self, *exc: object) -> None:
        if self._timer is not None:
            self._timer.cancel()


class NXTRobotVecEnv(VecEnv):
    """
    One real robot, camera on board, as an SB3 VecEnv.

    ## Actions and observations
    ``Discrete(len(actions))``, forward / left / right by default (:class:`ActionSpec`: motor
    powers for a duration or a tachometer target). The observation is the camera image
    (``Box(0, 255, image_shape, uint8)``), or what ``goal`` makes of it.

    ## A step
    Motors on, wait, brake; then the first camera frame that arrived after the robot stopped
    (never a stale one); ``info`` has ``frame_age`` (seconds), ``battery_mv``, ``tacho``,
    ``link_events``. Each step takes at least ``control_period`` seconds.

    ## Reactive behaviour
    With ``reflex`` (:class:`RobotReflex`), the bump sensor is read while every action runs; when
    it feels something the motors brake at once (a motor left stalled against a barrier strips its
    gears), the robot backs off and turns to a side (a coin, or the freer one by the ultrasonic
    sensor), and only then is the frame taken.
    ``info["collided"]`` (the goal's reactive cost is charged to that action) and
    ``info["reflex"]`` (+1 left, −1 right, 0: it did not fire) say what happened. A bump sensor
    with no valid reading, or a bumper still pressed after backing off, is a
    :class:`~sb3_selfreflect.envs.nxt.link.SensorError` (the motors stopped first).

    ## Rewards and episode end
    Without a goal the reward is 0 and episodes end at ``max_episode_steps``; with one (e.g. the
    visual goal), its reward, and the episode ends when it says home. Between episodes the robot
    stops and beeps, and a person puts it back: it waits for the touch sensor (or Enter, or
    nothing: ``reset_wait``) up to ``reset_timeout`` seconds. ``info["terminal_observation"]``
    holds the last observation, as SB3 expects.

    ## Safety
    The motors are braked after every action, on :meth:`close`, on any exception (Ctrl-C
    included) and when the link or the camera fails; a watchdog aborts a step that takes longer
    than ``watchdog_seconds``. A failed link is reconnected and the step ends the episode as
    truncated (``info["link_failure"]``), with a real frame taken afterwards: nothing invented.
    Non-integer, NaN or out-of-range actions raise ``ValueError``.

    ## Logging
    With ``log_dir``, every transition (JPEG image, action, reward, DeepNRB if the goal reports
    it, timestamps, frame age, battery, tachometers, link events) is appended to an episode log
    on disk as it happens (:class:`TransitionLog`).

    :param camera_url: the camera stream, e.g. ``http://raspberrypi.local:8000/stream.mjpg``
    :param link: the brick link (default: USB or Bluetooth, motors B and C, touch on port 1)
    :param goal: turns images into observations, rewards and "home"
    :param actions: what each action does
    :param control_period: minimum seconds per step
    :param time_scale: robot seconds per wall-clock second (1 for a real robot; a twin may run faster)
    :param max_episode_steps: step cap (truncation)
    :param reset_wait: ``"touch"``, ``"enter"`` or ``"none"``
    :param reset_timeout: seconds to wait for the person
    :param watchdog_seconds: longest a step may take
    :param frame_timeout: seconds to wait for a fresh frame
    :param image_shape: (H, W, 3) of the camera images
    :param log_dir: folder of the transition log, or None
    :param reflex: the reactive behaviour after a bump, or None
    """

    def __init__(
        self,
        camera_url: str,
        link: NXTLink | None = None,
        goal: Goal | None = None,
        actions: Sequence[ActionSpec] = DEFAULT_ACTIONS,
        control_period: float = 0.0,
        time_scale: float = 1.0,
        max_episode_steps: int = 500,
        reset_wait: str = "touch",
        reset_timeout: float = 120.0,
        watchdog_seconds: float = 10.0,
        frame_timeout: float = 2.0,
        image_shape: tuple[int, int, int] = (120, 160, 3),
        log_dir: str | None = None,
        reflex: RobotReflex | None = None,
    ) -> None:
        if reset_wait not in RESET_WAITS:
            raise ValueError(f"reset_wait={reset_wait!r} is unknown; expected one of {RESET_WAITS}")
        if not time_scale > 0 or not max_episode_steps >= 1:
            raise ValueError(f"time_scale={time_scale!r} must be > 0 and max_episode_steps={max_episode_steps!r} >= 1")
        self.link = NXTLink() if link is None else link
        reset_port = None if self.link.touch_port is None else self.link.touch_port.value + 1
        if reflex is not None and reflex.port == reset_port and reset_wait == "touch":
            raise ValueError(f"the reflex sensor's port {reflex.port} is the reset touch sensor's; give it another")
        self.reflex = reflex
        self._reflex_rng = np.random.default_rng()
        self.goal, self.actions = goal, tuple(actions)
        self.control_period, self.time_scale, self.max_episode_steps = control_period, time_scale, max_episode_steps
        self.reset_wait, self.reset_timeout, self.frame_timeout = reset_wait, reset_timeout, frame_timeout
        self.image_shape = tuple(image_shape)
        images = spaces.Box(0, 255, self.image_shape, np.uint8)
        self.render_mode = None
        super().__init__(1, goal.observation_space if goal is not None else images, spaces.Discrete(len(self.actions)))
        self.log = TransitionLog(log_dir) if log_dir is not None else None
        self.watchdog = _Watchdog(watchdog_seconds, self._abort_link)
        self.grabber = LatestFrameGrabber(camera_url)
        self.last_image: np.ndarray | None = None
        self.episode, self.steps = 0, 0
        self._action: int | None = None
        self._last_observation: np.ndarray | None = None

    # --- VecEnv API -----------------------------------------------------------------------------

    def reset(self) -> VecEnvObs:
        observation, info = self._new_episode()
        self.reset_infos = [info]
        return observation[None]

    def step_async(self, actions: np.ndarray) -> None:
        action = np.asarray(actions).reshape(-1)
        if action.size != 1:
            raise ValueError(f"one robot: expected one action, got {action.size}")
        value = action[0]
        if not np.isfinite(value) or float(value) != int(value) or not 0 <= int(value) < len(self.actions):
            raise ValueError(f"action {value!r} is not one of 0..{len(self.actions) - 1}")
        self._action = int(value)

    def step_wait(self) -> VecEnvStepReturn:
        if self._action is None:
            raise RuntimeError("step_wait() without step_async()")
        action, self._action = self._action, None
        started = time.monotonic()
        info: dict[str, Any] = {}
        bumped, reflex = False, 0
        try:
            with self.watchdog:
                bumped = self._drive(self.actions[action], watch=self.reflex is not None)
                reflex = self._react() if bumped else 0
                image, stamp = self.grabber.frame(newer_than=time.monotonic(), timeout=self.frame_timeout)
                info.update(battery_mv=self.link.battery_mv(), tacho=self.link.tacho())
        except RobotLinkError as error:
            image, stamp = self._recover(error, info)
        except BaseException as error:  # Ctrl-C, camera failure, anything: stop first, then report
            self._emergency_stop(error)
            raise
        self.steps += 1
        self.last_image = image
        info.update(collided=bumped, reflex=reflex, frame_age=time.monotonic() - stamp)
        info["link_events"] = self._drain_events()
        if self.goal is not None:
            observation, reward, home, extra = self.goal.step(image, action, bumped)
            info.update(extra)
        else:
            observation, reward, home = image, 0.0, False
        truncated = bool(info.get("link_failure")) or (self.steps >= self.max_episode_steps and not home)
        done = home or truncated
        self._log(
            "transition",
            image,
            step=self.steps,
            action=action,
            reward=reward,
            done=done,
            truncated=truncated,
            info=info,
        )
        if done:
            info["terminal_observation"] = observation
            info["TimeLimit.truncated"] = truncated
            observation, info["reset_info"] = self._new_episode()
        self._last_observation = observation
        remaining = self.control_period - (time.monotonic() - started)
        if remaining > 0:
            time.sleep(remaining)
        return observation[None], np.array([reward], np.float32), np.array([done]), [info]

    def close(self) -> None:
        try:
            self.link.stop()
        except RobotLinkError:
            pass  # nothing more can be done for a dead link
        finally:
            self.link.close()
            self.grabber.close()
            if self.log is not None:
                self.log.close()

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        return [getattr(self, attr_name)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        setattr(self, attr_name, value)

    def env_method(self, method_name: str, *method_args, indices: VecEnvIndices = None, **method_kwargs) -> list[Any]:
        return [getattr(self, method_name)(*method_args, **method_kwargs)]

    def env_is_wrapped(self, wrapper_class: type, indices: VecEnvIndices = None) -> list[bool]:
        return [False]

    def get_images(self) -> Sequence[np.ndarray | None]:
        return [self.last_image]

    # --- the robot --------------------------------------------------------------------------------

    def _drive(self, spec: ActionSpec, watch: bool = False) -> bool:
        """
        Run the motors for one motion and brake. A motion in degrees is ended by the brick on its
        tachometer limit, so its size does not depend on how fast the host polls; the host only
        waits for the motors to go idle (at most 5 s, robot time). A straight one runs the two
        motors synchronised.

        :param spec: the motion
        :param watch: read the reflex's bump sensor while it runs, and brake at once on a bump
        :return: whether it bumped
        """
        self.link.set_powers(spec.left, spec.right, spec.degrees, synchronized=spec.left == spec.right)
        deadline = time.monotonic() + (5.0 if spec.degrees else spec.seconds) / self.time_scale
        bumped = False
        while True:
            if watch and self._bump_felt():
                bumped = True
                break
            if spec.degrees and not self.link.running():
                break
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                break
            time.sleep(min(remaining, POLL_SECONDS))
        self.link.set_powers(0, 0)
        return bumped

    def _bump_felt(self) -> bool:
        assert self.reflex is not None
        if self.reflex.sensor == "touch":
            return self.link.switch_pressed(self.reflex.port)
        return self.link.ultrasonic_cm(self.reflex.port) <= self.reflex.threshold_cm

    def _react(self) -> int:
        """The reflex after a bump: back off, then turn to a side by its rule. :return: +1 (left) or −1 (right)"""
        assert self.reflex is not None
        reflex = self.reflex
        self._drive(reflex.backoff())
        if reflex.sensor == "touch" and self._bump_felt():
            raise SensorError(
                f"the bumper on port {reflex.port} still reads pressed after backing off "
                f"{reflex.reflex.backoff:g} m: it is stuck or broken"
            )
        if reflex.reflex.side == "freer":
            self._drive(reflex.turn(1))
            left = self.link.ultrasonic_cm(reflex.look_port)
            self._drive(reflex.turn(-1, times=2))
            sign = 1 if left >= self.link.ultrasonic_cm(reflex.look_port) else -1
            if sign > 0:
                self._drive(reflex.turn(1, times=2))
        else:
            sign = 1 if self._reflex_rng.random() < 0.5 else -1
            self._drive(reflex.turn(sign))
        self.link.events.append(f"reflex: backed off and turned {'left' if sign > 0 else 'right'}")
        return sign

    def seed(self, seed: int | None = None) -> Sequence[int | None]:
        """Seed the reflex's coin (the robot itself cannot be seeded). :return: the seeds, as SB3's VecEnv"""
        seeds = super().seed(seed)
        self._reflex_rng = np.random.default_rng(seeds[0])  # SB3 fills in a seed when given None
        return seeds

    def act(self, action: int) -> np.ndarray:
        """One action outside an episode (the exploratory run), reflex included: :return: the frame after it"""
        if self._drive(self.actions[action], watch=self.reflex is not None):
            self._react()
        return self.frame()

    def act_spec(self, spec: ActionSpec) -> np.ndarray:
        """Any motion outside an episode: :return: the frame after it"""
        self._drive(spec)
        return self.frame()

    def frame(self) -> np.ndarray:
        """:return: a fresh camera frame"""
        return self.grabber.frame(newer_than=time.monotonic(), timeout=self.frame_timeout)[0]

    def _abort_link(self) -> None:
        self.link.events.append("watchdog: step too long, link aborted")
        self.link.abort()

    def _recover(self, error: RobotLinkError, info: dict[str, Any]) -> tuple[np.ndarray, float]:
        """After a link failure: reconnect, brake, take a real frame; the step will be truncated."""
        info["link_failure"] = str(error)
        try:
            self.link.stop()  # reconnects first
        except RobotLinkError as again:
            self._emergency_stop(again)
            raise RobotLinkError(f"{again} (after: {error}); the motors may still run: check the robot") from again
        return self.grabber.frame(newer_than=time.monotonic(), timeout=self.frame_timeout)

    def _emergency_stop(self, error: BaseException) -> None:
        self.link.events.append(f"emergency stop: {type(error).__name__}: {error}")
        try:
            self.link.stop()
        except RobotLinkError as failure:
            self.link.events.append(f"emergency stop failed: {failure}")
        self._log(
            "event",
            None,
            what="emergency stop",
            error=f"{type(error).__name__}: {error}",
            link_events=self._drain_events(),
        )

    def _new_episode(self) -> tuple[np.ndarray, dict[str, Any]]:
        """Stop, call for the person, wait, then the first frame of a new episode."""
        try:
            self.link.stop()
            self.link.beep()
            self._wait_for_person()
            image, stamp = self.grabber.frame(newer_than=time.monotonic(), timeout=self.frame_timeout)
        except BaseException as error:
            self._emergency_stop(error)
            raise
        self.episode += 1
        self.steps = 0
        self.last_image = image
        if self.log is not None:
            self.log.start_episode(self.episode)
        info: dict[str, Any] = {"frame_age": time.monotonic() - stamp}
        if self.goal is not None:
            observation, extra = self.goal.reset(image)
            info.update(extra)
        else:
            observation = image
        self._log("reset", image, step=0, info=info, link_events=self._drain_events())
        return observation, info

    def _wait_for_person(self) -> None:
        deadline = time.monotonic() + self.reset_timeout
        if self.reset_wait == "touch":
            while not self.link.touch_pressed():
                if time.monotonic() > deadline:
                    raise TimeoutError(f"nobody pressed the touch sensor within {self.reset_timeout:g} s")
                time.sleep(0.05)
        elif self.reset_wait == "enter":
            print("Put the robot back at the start and press Enter.", flush=True)
            ready, _, _ = select.select([sys.stdin], [], [], self.reset_timeout)
            if not ready:
                raise TimeoutError(f"nobody pressed Enter within {self.reset_timeout:g} s")
            sys.stdin.readline()

    def _drain_events(self) -> list[str]:
        events, self.link.events = self.link.events, []
        return events

    def _log(self, kind: str, image: np.ndarray | None, **fields: Any) -> None:
        if self.log is None:
            return
        info = fields.pop("info", {})
        record = {"kind": kind, **fields}
        logged = ("deep_nrb", "visual_home", "collided", "reflex", "frame_age", "battery_mv", "tacho", "link_failure")
        for key in (*logged, "link_events"):
            if key in info:
                record[key] = info[key]
        if "reward" in record:
            record["reward"] = float(record["reward"])
        self.log.write(record, image)
