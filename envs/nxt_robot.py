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

from envs.frame_grabber import LatestFrameGrabber
from envs.nxt_link import NXTLink, RobotLinkError
from envs.transition_log import TransitionLog

RESET_WAITS: tuple[str, ...] = ("touch", "enter", "none")


@dataclass(frozen=True)
class ActionSpec:
    """
    What one discrete action does to the two wheels.

    :param left: left motor power, -100 to 100
    :param right: right motor power
    :param seconds: run for this long (robot time), or
    :param degrees: run until the wheels turned this far (tachometer), if > 0
    """

    left: int
    right: int
    seconds: float = 0.0
    degrees: int = 0


# Forward ~0.25 m, turns ~45° on an NXT base with 56 mm wheels and a 12 cm track (the twin's),
# indexed by the ids of envs.actions.
DEFAULT_ACTIONS: tuple[ActionSpec, ...] = (
    ActionSpec(60, 60, 0.84),  # FORWARD
    ActionSpec(-50, 50, 0.19),  # TURN_LEFT
    ActionSpec(50, -50, 0.19),  # TURN_RIGHT
)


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
    ) -> None:
        if reset_wait not in RESET_WAITS:
            raise ValueError(f"reset_wait={reset_wait!r} is unknown; expected one of {RESET_WAITS}")
        if not time_scale > 0 or not max_episode_steps >= 1:
            raise ValueError(f"time_scale={time_scale!r} must be > 0 and max_episode_steps={max_episode_steps!r} >= 1")
        self.link = NXTLink() if link is None else link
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
        try:
            with self.watchdog:
                image, stamp = self._act(self.actions[action])
                info.update(battery_mv=self.link.battery_mv(), tacho=self.link.tacho())
        except RobotLinkError as error:
            image, stamp = self._recover(error, info)
        except BaseException as error:  # Ctrl-C, camera failure, anything: stop first, then report
            self._emergency_stop(error)
            raise
        self.steps += 1
        self.last_image = image
        info.update(frame_age=time.monotonic() - stamp, link_events=self._drain_events())
        if self.goal is not None:
            observation, reward, home, extra = self.goal.step(image, action, False)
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

    def _act(self, spec: ActionSpec) -> tuple[np.ndarray, float]:
        """Run the motors for one action, brake, and take the first frame after the stop."""
        self.link.set_powers(spec.left, spec.right, spec.degrees)
        if spec.degrees:
            start = np.array(self.link.tacho())
            deadline = time.monotonic() + 5.0 / self.time_scale
            while np.abs(np.array(self.link.tacho()) - start).max() < spec.degrees and time.monotonic() < deadline:
                time.sleep(0.01)
        else:
            time.sleep(spec.seconds / self.time_scale)
        self.link.set_powers(0, 0)
        stopped = time.monotonic()
        return self.grabber.frame(newer_than=stopped, timeout=self.frame_timeout)

    def act(self, action: int) -> np.ndarray:
        """One action outside an episode (goal views, exploration): :return: the frame after it"""
        return self.act_spec(self.actions[action])

    def act_spec(self, spec: ActionSpec) -> np.ndarray:
        """Any motion outside an episode: :return: the frame after it"""
        return self._act(spec)[0]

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
        for key in ("deep_nrb", "visual_home", "frame_age", "battery_mv", "tacho", "link_failure", "link_events"):
            if key in info:
                record[key] = info[key]
        if "reward" in record:
            record["reward"] = float(record["reward"])
        self.log.write(record, image)
