"""NXTRobotVecEnv against the digital twin on loopback: nxt-python's client, cv2.VideoCapture, faults."""

import os
import signal
import socket
import struct
import subprocess
import sys
import threading
import time

import cv2
import gymnasium as gym
import numpy as np
import nxt.locator
import nxt.motor
import nxt.sensor
import nxt.sensor.generic
import pytest
import torch as th
from stable_baselines3.common.callbacks import StopTrainingOnMaxEpisodes

import sb3_selfreflect.envs  # noqa: F401  (registers the ids)
from sb3_selfreflect import SelfReflectAC, SelfReflectionCallback
from sb3_selfreflect.envs.homing.reflex import Reflex
from sb3_selfreflect.envs.nxt.frame_grabber import CameraError
from sb3_selfreflect.envs.nxt.link import NXTLink, RobotLinkError, SensorError
from sb3_selfreflect.envs.nxt.robot import NXTRobotVecEnv, RobotReflex
from sb3_selfreflect.envs.nxt.transition_log import read_log
from sb3_selfreflect.envs.nxt.twin import DigitalTwin
from sb3_selfreflect.vision.features import DeepNRBFeatures
from sb3_selfreflect.vision.home_test import HomeTest
from sb3_selfreflect.vision.simulated import FeatureFit, fit_features
from sb3_selfreflect.vision.visual_goal import VisualGoal

SCALE = 4.0  # the twin runs four times faster than real time
SET_OUT_STATE, GET_IN_VALS = 0x04, 0x07  # direct-command opcodes
pytestmark = pytest.mark.slow


@pytest.fixture
def twin():
    running = DigitalTwin(nxt_port=0, camera_port=0, time_scale=SCALE).start()
    yield running
    running.stop()


def link_to(twin: DigitalTwin, timeout: float = 1.0) -> NXTLink:
    return NXTLink(("socket",), dict(server_host="127.0.0.1", server_port=twin.nxt_port), timeout=timeout)


def robot(twin: DigitalTwin, tmp_path, **kwargs) -> NXTRobotVecEnv:
    defaults = dict(time_scale=SCALE, max_episode_steps=6, reset_timeout=10, log_dir=str(tmp_path / "log"))
    return NXTRobotVecEnv(twin.camera_url, link_to(twin), **{**defaults, **kwargs})


def motors_stopped(twin: DigitalTwin) -> bool:
    last = {c["port"]: c["power"] for c in twin.brick.commands}
    return twin.brick.last_powers == (0, 0) and last.get(1) == 0 and last.get(2) == 0


def transitions(tmp_path) -> list[dict]:
    return [r for r in read_log(tmp_path / "log") if r["kind"] == "transition"]


def when(condition, action, timeout: float = 10.0) -> threading.Thread:
    """In a thread: once ``condition()`` holds, call ``action()`` (an event, not a fixed delay)."""

    def watch() -> None:
        if eventually(condition, timeout):
            action()

    thread = threading.Thread(target=watch, daemon=True)
    thread.start()
    return thread


def eventually(condition, timeout: float = 5.0) -> bool:
    """Poll ``condition`` until it holds or ``timeout`` seconds pass (no fixed sleeps)."""
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.01)
    return True


def telegrams(twin: DigitalTwin, since: int = 0) -> list[tuple[int, int, int | None]]:
    """(connection, opcode, motor power of a SET_OUT_STATE) of every telegram the twin got since ``since``."""
    return [
        (connection, opcode, struct.unpack("<b", body[1:2])[0] if opcode == SET_OUT_STATE else None)
        for connection, opcode, body in twin.received[since:]
    ]


STOP = [(SET_OUT_STATE, 0), (SET_OUT_STATE, 0)]  # both wheels braked


def test_nxt_python_client_drives_the_twin(twin) -> None:
    brick = nxt.locator.find(backends=["socket"], config=None, server_host="127.0.0.1", server_port=twin.nxt_port)
    assert brick.get_battery_level() == 7900 and brick.get_device_info()[0] == "TWIN"
    left, right = brick.get_motor(nxt.motor.Port.B), brick.get_motor(nxt.motor.Port.C)
    start = twin.world.robot.pose.copy()
    left.run(80)
    right.run(80)
    assert eventually(lambda: min(left.get_tacho().tacho_count, right.get_tacho().tacho_count) > 100)
    left.brake()
    right.brake()
    assert np.hypot(*(twin.world.robot.pose[:2] - start[:2])) > 0.05, "the wheels moved the robot"
    touch = brick.get_sensor(nxt.sensor.Port.S1, nxt.sensor.generic.Touch)
    assert touch.is_pressed() is False
    ultrasonic = brick.get_sensor(nxt.sensor.Port.S4, nxt.sensor.generic.Ultrasonic)
    assert 10 < ultrasonic.get_distance() < 255
    capture = cv2.VideoCapture(twin.camera_url, cv2.CAP_FFMPEG)
    ok, frame = capture.read()
    capture.release()
    brick.close()
    assert ok and frame.shape == (120, 160, 3)


def test_link_commands_ask_for_replies_and_tachos_come_back(twin) -> None:
    link = link_to(twin)
    link.set_powers(50, -50)
    # Both wheels past 20°: a poll between the two motors' updates can see one a step behind.
    assert eventually(lambda: (lambda left, right: left > 20 and right < -20)(*link.tacho()))
    link.stop()
    left, right = link.tacho()
    assert right < -20 < 20 < left, "a spin: the wheels turn opposite ways"
    assert motors_stopped(twin)
    raw = link.brick._sock._sock
    assert raw.getsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY) and raw.gettimeout() == 1.0
    link.close()


def test_an_episode_runs_and_every_transition_is_logged(twin, tmp_path) -> None:
    env = robot(twin, tmp_path)
    observation = env.reset()
    assert observation.shape == (1, 120, 160, 3) and observation.dtype == np.uint8
    ends = []
    for step in range(8):
        observation, _, done, info = env.step(np.array([step % 3]))
        ends.append(bool(done[0]))
        assert 0 <= info[0]["frame_age"] < 1.0 and info[0]["battery_mv"] == 7900
    assert ends == [False] * 5 + [True, False, False]
    assert env.episode == 2 and motors_stopped(twin)
    env.close()
    log = read_log(tmp_path / "log")
    first = [("reset", 1, 0), *[("transition", 1, s) for s in range(1, 7)]]
    assert [(r["kind"], r["episode"], r["step"]) for r in log] == [
        *first,
        ("reset", 2, 0),
        ("transition", 2, 1),
        ("transition", 2, 2),
    ]
    assert all((tmp_path / "log" / r["image"]).exists() for r in log)
    assert [r["action"] for r in log if r["kind"] == "transition"] == [s % 3 for s in range(8)]


def test_bad_actions_are_rejected(twin, tmp_path) -> None:
    env = robot(twin, tmp_path)
    env.reset()
    for action in (np.nan, np.inf, 3, -1, 1.5):
        with pytest.raises(ValueError, match=r"is not one of 0\.\.2"):
            env.step_async(np.array([action]))
    env.close()


def test_selfreflect_ac_updates_online_through_the_robot_and_logs_every_step(twin, tmp_path) -> None:
    world = gym.make("VisualHoming-v0", terminate_on_success=False).unwrapped  # the twin's arena, its own client
    features = fit_features(world, FeatureFit(exploration_images=120, feature_kwargs=dict(epochs=300)), seed=0)
    world.close()
    env = robot(twin, tmp_path, goal=VisualGoal(features), max_episode_steps=5)
    model = SelfReflectAC("BlendedPolicy", env, seed=0, actor_learning_rate=0.05)
    before = [p.detach().clone() for p in model.policy.actor_parameters()]
    model.learn(500, callback=[SelfReflectionCallback(), StopTrainingOnMaxEpisodes(3)])
    assert len(model.episode_history) == 3
    after = model.policy.actor_parameters()
    assert any(not th.equal(a, b) for a, b in zip(after, before)) and all(th.isfinite(a).all() for a in after)
    logged = transitions(tmp_path)
    assert len(logged) == model.num_timesteps == sum(e.length for e in model.episode_history)
    assert all("deep_nrb" in r and "reward" in r for r in logged)
    assert motors_stopped(twin)
    env.close()


def test_dropped_link_truncates_the_step_and_stops_the_motors(twin, tmp_path) -> None:
    env = robot(twin, tmp_path)
    env.reset()
    env.step(np.array([0]))
    twin.drop_link()
    _, _, done, info = env.step(np.array([0]))
    assert done[0] and info[0]["TimeLimit.truncated"] and "NXT link failed" in info[0]["link_failure"]
    assert twin.connections >= 2 and motors_stopped(twin)
    env.step(np.array([1]))  # the next episode goes on, on the new connection
    env.close()
    assert [r["step"] for r in transitions(tmp_path)] == [1, 2, 1]


def test_after_a_dropped_link_the_first_command_is_the_stop(twin, tmp_path) -> None:
    env = robot(twin, tmp_path)
    env.reset()
    env.step(np.array([0]))
    twin.drop_link()
    dropped, since = twin.connections, len(twin.received)
    env.step(np.array([0]))
    on_new_link = [(opcode, power) for connection, opcode, power in telegrams(twin, since) if connection > dropped]
    assert on_new_link[:2] == STOP, on_new_link[:4]
    env.close()


def test_a_failed_reconnect_is_one_clear_error_and_is_logged(twin, tmp_path) -> None:
    env = robot(twin, tmp_path)
    env.reset()
    env.step(np.array([0]))
    twin.refuse_connections = True
    twin.drop_link()
    with pytest.raises(RobotLinkError, match="the motors may still run: check the robot"):
        env.step(np.array([0]))
    log = read_log(tmp_path / "log")
    assert log[-1]["kind"] == "event" and log[-1]["what"] == "emergency stop"
    assert any("emergency stop failed" in event for event in log[-1]["link_events"])
    env.close()


def test_reset_timeout_stops_the_motors_first_and_names_the_wait(twin, tmp_path) -> None:
    twin.brick.auto_reset = False  # nobody comes to press the touch sensor
    env = robot(twin, tmp_path, reset_timeout=0.5)
    with pytest.raises(TimeoutError, match=r"touch sensor within 0\.5 s"):
        env.reset()
    got = [(opcode, power) for _, opcode, power in telegrams(twin)]
    polls = [i for i, (opcode, _) in enumerate(got) if opcode == GET_IN_VALS]
    assert polls and got[polls[-1] + 1 :] == STOP, got[-4:]
    log = read_log(tmp_path / "log")
    assert [r["kind"] for r in log] == ["event"] and "TimeoutError" in log[0]["error"]
    env.close()


def test_stalled_replies_time_out_reconnect_and_stop(twin, tmp_path) -> None:
    env = robot(twin, tmp_path)
    env.reset()
    twin.stall_seconds, twin.stalled_replies = 2.0, 1
    started = time.monotonic()
    _, _, done, info = env.step(np.array([0]))
    assert done[0] and "TimeoutError" in info[0]["link_failure"] and time.monotonic() - started < 6
    assert motors_stopped(twin)
    env.close()
    assert len(transitions(tmp_path)) == 1


def test_garbage_replies_are_a_link_failure(twin, tmp_path) -> None:
    env = robot(twin, tmp_path)
    env.reset()
    twin.garbage_replies = 1
    _, _, done, info = env.step(np.array([2]))
    assert done[0] and "ProtocolError" in info[0]["link_failure"]
    assert motors_stopped(twin)
    env.close()


def motions(twin: DigitalTwin, since: int = 0) -> list[tuple[int, int]]:
    """The (left, right) wheel powers of each motor command pair the twin got since command ``since``."""
    commands = twin.brick.commands[since:]
    assert [c["port"] for c in commands] == [1, 2] * (len(commands) // 2), "each command sets both wheels"
    return [(left["power"], right["power"]) for left, right in zip(commands[::2], commands[1::2])]


def facing_the_north_wall(twin: DigitalTwin, gap: float) -> None:
    """Put the twin's robot ``gap`` metres short of the north wall, facing it."""
    with twin.brick.lock:
        robot = twin.world.robot
        y = twin.world.spec_arena.size / 2 - robot.spec.radius - gap
        assert not robot.place(0.0, y, np.pi / 2)


def test_the_reflex_backs_off_and_turns_before_the_next_action(twin, tmp_path) -> None:
    env = robot(twin, tmp_path, reflex=RobotReflex())
    env.seed(0)
    env.reset()
    facing_the_north_wall(twin, 0.6)  # one free forward step first
    since = len(twin.brick.commands)
    _, _, _, info = env.step(np.array([0]))
    assert not info[0]["collided"] and info[0]["reflex"] == 0
    assert motions(twin, since) == [(60, 60), (0, 0)], "a free step: forward, brake"
    facing_the_north_wall(twin, 0.1)
    since = len(twin.brick.commands)
    _, _, _, info = env.step(np.array([0]))
    sign = info[0]["reflex"]
    assert info[0]["collided"] and sign in (1, -1)
    # Forward until the bumper closed, brake; back off, brake; turn, brake: all before the next action.
    assert motions(twin, since) == [(60, 60), (0, 0), (-50, -50), (0, 0), (-50 * sign, 50 * sign), (0, 0)]
    assert motors_stopped(twin) and any("reflex" in event for event in info[0]["link_events"])
    _, y, heading = twin.world.robot.pose
    wall_gap = twin.world.spec_arena.size / 2 - twin.world.robot.spec.radius - y
    assert 0.04 < wall_gap < 0.08, "backed off about 5 cm from the wall"
    turned = (heading - np.pi / 2 + np.pi) % (2 * np.pi) - np.pi
    # The brick ends each motion on its tachometer limit: 90 degrees whatever the host's latency.
    assert np.rad2deg(sign * turned) == pytest.approx(90.0, abs=1.0), "then turned 90 degrees"
    since = len(twin.brick.commands)
    _, _, _, info = env.step(np.array([1]))  # the next action starts from there
    assert motions(twin, since) == [(-50, 50), (0, 0)] and not info[0]["collided"]
    env.close()
    logged = transitions(tmp_path)
    expected = [(0, False, 0), (0, True, sign), (1, False, 0)]
    assert [(r["action"], r["collided"], r["reflex"]) for r in logged] == expected


def test_the_reflex_is_charged_to_the_action_that_set_it_off(twin, tmp_path) -> None:
    class Goal:
        observation_space = gym.spaces.Box(0, 255, (120, 160, 3), np.uint8)
        bumps: list[bool] = []

        def reset(self, image):
            return image, {}

        def step(self, image, action, bumped):
            self.bumps.append(bumped)
            return image, -1.0 if bumped else 0.0, False, {}

    goal = Goal()
    env = robot(twin, tmp_path, goal=goal, reflex=RobotReflex())
    env.reset()
    facing_the_north_wall(twin, 0.05)
    _, reward, _, info = env.step(np.array([0]))
    assert goal.bumps == [True] and reward[0] == -1.0 and info[0]["collided"]
    env.close()


def test_the_freer_side_reflex_looks_both_ways_with_the_ultrasonic(twin, tmp_path) -> None:
    env = robot(twin, tmp_path, reflex=RobotReflex(Reflex(side="freer")))
    env.reset()
    with twin.brick.lock:  # facing the east wall, 0.6 m below the north wall: the south is freer
        half, radius = twin.world.spec_arena.size / 2, twin.world.robot.spec.radius
        assert not twin.world.robot.place(half - radius - 0.05, 0.6, 0.0)
    since = len(twin.brick.commands)
    _, _, _, info = env.step(np.array([0]))
    assert info[0]["collided"] and info[0]["reflex"] == -1
    # Back off; look left, then right (a turn twice the angle) and stay there: right is freer.
    assert motions(twin, since) == [(60, 60), (0, 0), (-50, -50), (0, 0), (-50, 50), (0, 0), (50, -50), (0, 0)]
    heading = (twin.world.robot.pose[2] + np.pi) % (2 * np.pi) - np.pi
    assert heading == pytest.approx(-np.pi / 2, abs=np.deg2rad(20)), "facing south"
    assert motors_stopped(twin)
    env.close()


def test_an_ultrasonic_reflex_fires_at_its_threshold(twin, tmp_path) -> None:
    env = robot(twin, tmp_path, reflex=RobotReflex(sensor="ultrasonic", port=4, threshold_cm=10))
    env.reset()
    facing_the_north_wall(twin, 0.3)
    fired = []
    for _ in range(3):
        _, _, _, info = env.step(np.array([0]))
        fired.append(info[0]["collided"])
        if fired[-1]:
            break
    assert fired[-1] and not any(fired[:-1]), fired
    with twin.brick.lock:
        assert twin.brick.ultrasonic_distance() > 0.1, "it backed off and turned away"
    assert motors_stopped(twin)
    env.close()


@pytest.mark.parametrize(
    ("reflex", "fault", "message"),
    [
        (RobotReflex(), "broken", "touch sensor on port 2 gives no valid reading"),
        (RobotReflex(), "stuck", "bumper on port 2 still reads pressed after backing off"),
        (RobotReflex(sensor="ultrasonic", port=4), "broken", "ultrasonic sensor on port 4 does not answer"),
    ],
)
def test_a_broken_bump_sensor_is_a_clear_error_and_stops_the_motors(twin, tmp_path, reflex, fault, message) -> None:
    env = robot(twin, tmp_path, reflex=reflex)
    env.reset()
    getattr(twin.brick, f"{fault}_sensors").add(reflex.port)
    with pytest.raises(SensorError, match=message):
        env.step(np.array([0]))
    assert motors_stopped(twin)
    log = read_log(tmp_path / "log")
    assert log[-1]["kind"] == "event" and "SensorError" in log[-1]["error"]
    env.close()


def test_a_reflex_it_cannot_carry_out_is_refused(twin) -> None:
    with pytest.raises(ValueError, match="side='away' needs a split bumper"):
        RobotReflex(reflex=Reflex(side="away"))
    with pytest.raises(ValueError, match="look_port=2 is the bumper's port"):
        RobotReflex(reflex=Reflex(side="freer"), look_port=2)
    with pytest.raises(ValueError, match="sensor='sonar'"):
        RobotReflex(sensor="sonar")
    with pytest.raises(ValueError, match="port 1 is the reset touch sensor"):
        NXTRobotVecEnv(twin.camera_url, link_to(twin), reflex=RobotReflex(port=1))


def test_frozen_camera_is_a_clear_error_and_stops_the_motors(twin, tmp_path) -> None:
    env = robot(twin, tmp_path, frame_timeout=1.0)
    env.reset()
    env.step(np.array([0]))
    twin.freeze_camera()
    # A frame already on its way (the stream and the decoder buffer one or two) may still come fresh
    # after the freeze; within three steps the camera's silence is the error.
    with pytest.raises(CameraError, match="no fresh frame"):
        for _ in range(3):
            env.step(np.array([0]))
    assert motors_stopped(twin)
    kinds = [r["kind"] for r in read_log(tmp_path / "log")]
    assert kinds[:2] == ["reset", "transition"] and kinds[-1] == "event" and len(kinds) <= 5
    assert "CameraError" in read_log(tmp_path / "log")[-1]["error"]
    twin.freeze_camera(False)
    env.close()


def test_camera_server_restart_is_survived(twin, tmp_path) -> None:
    env = robot(twin, tmp_path, frame_timeout=4.0)
    env.reset()
    env.step(np.array([0]))
    twin.kill_camera()
    # Back once the grabber has seen it gone (and is retrying): the step waits for a fresh frame.
    reconnects = env.grabber.reconnects
    restart = when(lambda: env.grabber.reconnects > reconnects, twin.start_camera)
    _, _, done, _ = env.step(np.array([1]))
    restart.join(timeout=10)
    assert not done[0] and env.grabber.reconnects >= 1
    env.step(np.array([0]))
    assert motors_stopped(twin)
    env.close()
    assert [r["step"] for r in transitions(tmp_path)] == [1, 2, 3]


def test_ctrl_c_mid_episode_stops_the_motors_and_keeps_the_log(twin, tmp_path) -> None:
    env = robot(twin, tmp_path)
    env.reset()
    env.step(np.array([0]))
    env.step(np.array([0]))
    # Ctrl-C while the motors run: once the twin has received the next drive command.
    since = len(twin.received)

    def driving() -> bool:
        return any(opcode == SET_OUT_STATE and power for _, opcode, power in telegrams(twin, since))

    when(driving, lambda: os.kill(os.getpid(), signal.SIGINT))
    with pytest.raises(KeyboardInterrupt):
        for _ in range(50):
            env.step(np.array([0]))
    assert motors_stopped(twin)
    got = [(opcode, power) for _, opcode, power in telegrams(twin)]
    last_drive = max(i for i, (opcode, power) in enumerate(got) if opcode == SET_OUT_STATE and power)
    # The host reads the motors' state while a motion runs; the next motor command is the brake.
    commands = [(opcode, power) for opcode, power in got[last_drive + 1 :] if opcode == SET_OUT_STATE]
    assert commands[:2] == [(SET_OUT_STATE, 0)] * 2, "the brake comes first"
    log = read_log(tmp_path / "log")
    assert log[-1]["kind"] == "event" and "KeyboardInterrupt" in log[-1]["error"]
    assert [r["step"] for r in log if r["kind"] == "transition"] == list(range(1, len(transitions(tmp_path)) + 1))
    env.close()


def test_watchdog_aborts_a_stalled_step(twin, tmp_path) -> None:
    link = link_to(twin, timeout=30.0)  # the socket would wait 30 s: the watchdog must act first
    env = NXTRobotVecEnv(twin.camera_url, link, time_scale=SCALE, watchdog_seconds=1.0, reset_timeout=10)
    env.reset()
    twin.stall_seconds, twin.stalled_replies = 3.0, 1
    started = time.monotonic()
    _, _, done, info = env.step(np.array([0]))
    # Well before the socket's own 30 s (the twin answers the new connection once its stall is over).
    assert done[0] and time.monotonic() - started < 10
    assert info[0]["link_events"][0] == "watchdog: step too long, link aborted"
    assert "NXT link failed" in info[0]["link_failure"]
    assert motors_stopped(twin)
    env.close()


def test_dead_brick_is_one_clear_exception() -> None:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    link = NXTLink(("socket",), dict(server_host="127.0.0.1", server_port=port))
    with pytest.raises(RobotLinkError, match="cannot reach the NXT brick"):
        link.connect()


def test_twin_runs_from_the_command_line() -> None:
    ports = []
    for _ in range(2):
        with socket.socket() as probe:
            probe.bind(("127.0.0.1", 0))
            ports.append(probe.getsockname()[1])
    process = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "sb3_selfreflect.envs.nxt.twin",
            "--nxt-port",
            str(ports[0]),
            "--camera-port",
            str(ports[1]),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        line = process.stdout.readline()
        assert f"127.0.0.1:{ports[0]}" in line and f"http://127.0.0.1:{ports[1]}/stream.mjpg" in line
        brick = nxt.locator.find(backends=["socket"], config=None, server_host="127.0.0.1", server_port=ports[0])
        assert brick.get_battery_level() == 7900
        brick.close()
    finally:
        process.send_signal(signal.SIGINT)
        assert process.wait(timeout=20) == 0


def test_robot_protocol_commands_against_the_twin(twin, tmp_path) -> None:
    common = ["--camera-url", twin.camera_url, "--server-port", str(twin.nxt_port), "--time-scale", str(SCALE)]

    def run(*args: str, stdin: str = "") -> subprocess.CompletedProcess:
        command = [sys.executable, "-m", "sb3_selfreflect", "robot", *args]
        return subprocess.run(
            command, cwd=tmp_path, input=stdin, capture_output=True, text=True, timeout=300, check=False
        )

    views = run("goal-views", *common, "--n", "3", "--out", "goal_views.npz")
    assert views.returncode == 0, views.stderr[-1500:]
    home_views = run("home-views", *common, "--places", "2", "--n", "3", "--out", "home_views.npz", stdin="\n\n")
    assert home_views.returncode == 0, home_views.stderr[-1500:]
    assert home_views.stdout.count("home view ") == 2 and "of 31: put the robot" in home_views.stdout
    assert np.load(tmp_path / "home_views.npz")["images"].shape == (6, 120, 160, 3)
    explore = run("explore", *common, "--steps", "30", "--out", "exploration.npz")
    assert explore.returncode == 0, explore.stderr[-1500:]
    assert np.load(tmp_path / "goal_views.npz")["images"].shape == (3, 120, 160, 3)
    assert np.load(tmp_path / "exploration.npz")["images"].shape == (31, 120, 160, 3)
    # The robot stands where the exploratory run left it: the near misses are not views of home.
    near = run("near-misses", *common, "--places", "2", "--n", "3", "--out", "near.npz", stdin="\n\n")
    assert near.returncode == 0, near.stderr[-1500:]
    assert near.stdout.count("near miss ") == 2 and np.load(tmp_path / "near.npz")["images"].shape == (6, 120, 160, 3)
    fit = run(
        "fit-features", "--goal-views", "goal_views.npz", "--exploration", "exploration.npz", "--out", "features.npz"
    )
    assert fit.returncode == 0, fit.stderr[-1500:]
    lone = run(
        "fit-features",
        "--goal-views",
        "goal_views.npz",
        "--exploration",
        "exploration.npz",
        "--out",
        "f.npz",
        "--near-misses",
        "near.npz",
    )
    assert lone.returncode == 2 and "go together" in lone.stderr
    views_alone = run(
        "fit-features", "--goal-views", "goal_views.npz", "--exploration", "exploration.npz", "--out", "f.npz",
        "--home-views", "home_views.npz",
    )  # fmt: skip
    assert views_alone.returncode == 2 and "--home-views needs --near-misses" in views_alone.stderr
    calibrated = run(
        "fit-features", "--goal-views", "goal_views.npz", "--exploration", "exploration.npz", "--out", "features.npz",
        "--near-misses", "near.npz", "--home-views", "home_views.npz", "--home-test", "home_test.npz",
    )  # fmt: skip
    assert calibrated.returncode == 0, calibrated.stderr[-1500:]
    features = DeepNRBFeatures.load(tmp_path / "features.npz")
    home = HomeTest.load(tmp_path / "home_test.npz")
    assert home.views is not None
    np.testing.assert_array_equal(home.views, features.codes(np.load(tmp_path / "home_views.npz")["images"]))
    near_views = np.load(tmp_path / "near.npz")["images"]
    assert home.threshold >= 0.97 and not home.is_home(features, near_views).any()  # no near miss is home
    train = run(
        "train", *common, "--features", "features.npz", "--home-test", "home_test.npz",
        "--episodes", "2", "--max-episode-steps", "4", "--out", "run",
    )  # fmt: skip
    assert train.returncode == 0, train.stderr[-1500:]
    assert (tmp_path / "run/model.zip").exists() and not list((tmp_path / "run").glob(".*tmp*"))
    loaded = SelfReflectAC.load(tmp_path / "run/model.zip")
    assert len(loaded.episode_history) == 2
    assert len(transitions(tmp_path / "run")) == loaded.num_timesteps
    assert motors_stopped(twin)
    broken = run("train", *common, "--features", "missing.npz", "--episodes", "1", "--out", "run2")
    assert broken.returncode == 2 and "missing.npz" in broken.stderr and "Traceback" not in broken.stderr


def test_near_miss_views_are_taken_where_the_operator_puts_the_robot(twin, tmp_path) -> None:
    from sb3_selfreflect.experiments.robot import near_miss_prompts, record_at_places
    from sb3_selfreflect.vision.home_test import near_miss_poses

    world = twin.world
    home = world.spec_arena.home
    places = [p for p in near_miss_poses(home, (home[0], world.spec_arena.size / 2), (0.55,), 8, (0.0,))]
    with twin.brick.lock:
        places = [p for p in places if not world.robot.place(*p)][:2]
    prompts: list[str] = []

    def operator(prompt: str) -> None:  # carries the twin's robot to the next place, as a person would
        prompts.append(prompt)
        with twin.brick.lock:  # the twin's simulation drives the same PyBullet client
            twin.world.robot.place(*places[len(prompts) - 1])

    env = robot(twin, tmp_path)
    try:
        views = record_at_places(env, near_miss_prompts(len(places)), n=1, wait=operator)
    finally:
        env.close()
    assert len(prompts) == 2 and "near miss 1 of 2" in prompts[0] and "facing the poster" in prompts[0]
    assert views.shape == (2, 120, 160, 3)
    for view, place in zip(views, places):  # each view is the camera at its place, through the stream's JPEG
        with twin.brick.lock:
            world.robot.place(*place)
            expected = world.camera()
        assert np.abs(view.astype(int) - expected.astype(int)).mean() < 6
    assert not np.array_equal(views[0], views[1])


def test_home_view_prompts_name_each_place_of_the_home_views_once() -> None:
    from sb3_selfreflect.experiments.robot import home_view_prompts
    from sb3_selfreflect.vision.home_test import HOME_VIEWS

    prompts = home_view_prompts()
    places = {place for group in HOME_VIEWS for place in group.places}
    assert len(prompts) == len(places) == 31  # the finer turns near the wall stand at places of the first set
    assert prompts[0].startswith("home view 1 of 31: put the robot 0.00 m to the left of home and -0.15 m ahead")
    assert any("0.20 m to the right of home and 0.10 m ahead of it" in p for p in prompts)
    assert all(p.endswith("facing the poster") for p in prompts)
