"""The twin's telegram parser and brick: malformed input (property tests), and the motor firmware's rules."""

import socket
import struct
import time

import gymnasium as gym
import numpy as np
import nxt.locator
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import sb3_selfreflect.envs  # noqa: F401  (registers the ids)
from sb3_selfreflect.envs.nxt.protocol import CLOSE, HANDSHAKE, ProtocolError, TelegramStream
from sb3_selfreflect.envs.nxt.twin import DigitalTwin, TwinBrick

# (type, opcode, fixed body length) of telegrams nxt-python sends, and the two variable ones.
FIXED = [(0x80, 0x03, 4), (0x80, 0x04, 10), (0x00, 0x04, 10), (0x80, 0x05, 3), (0x00, 0x06, 1), (0x00, 0x07, 1)]
FIXED += [(0x00, 0x0A, 2), (0x00, 0x0B, 0), (0x00, 0x0D, 0), (0x00, 0x0E, 1), (0x00, 0x10, 1), (0x01, 0x9B, 0)]


@st.composite
def telegrams(draw) -> bytes:
    if draw(st.booleans()):
        kind, opcode, length = draw(st.sampled_from(FIXED))
        return bytes((kind, opcode)) + draw(st.binary(min_size=length, max_size=length))
    data = draw(st.binary(max_size=16))
    if draw(st.booleans()):
        return bytes((0x00, 0x0F, draw(st.integers(0, 3)), len(data), draw(st.integers(0, 16)))) + data
    return bytes((0x00, 0x09, draw(st.integers(0, 9)), len(data))) + data


@given(st.binary(max_size=300))
@settings(max_examples=400, deadline=None)
def test_random_bytes_either_parse_or_raise_protocol_error(data: bytes) -> None:
    stream = TelegramStream()
    try:
        messages = stream.feed(data)
    except ProtocolError:
        return
    assert b"".join(messages) == data[: sum(map(len, messages))]


@given(st.lists(telegrams(), max_size=12), st.lists(st.integers(1, 7), min_size=1, max_size=40))
@settings(max_examples=300, deadline=None)
def test_telegrams_are_reassembled_however_they_are_chunked(sent: list[bytes], cuts: list[int]) -> None:
    data = bytes((HANDSHAKE,)) + b"".join(sent) + bytes((CLOSE,))
    stream, received, position, index = TelegramStream(), [], 0, 0
    while position < len(data):
        size = cuts[index % len(cuts)]
        received.extend(stream.feed(data[position : position + size]))
        position, index = position + size, index + 1
    assert received == [bytes((HANDSHAKE,)), *sent, bytes((CLOSE,))]


@pytest.fixture(scope="module")
def brick():
    world = gym.make("VisualHoming-v0").unwrapped
    world.reset(seed=0)
    yield TwinBrick(world, auto_reset=False)
    world.close()


@given(telegrams())
@settings(max_examples=300, deadline=None)
def test_the_brick_answers_any_parsed_telegram_without_crashing(brick, telegram: bytes) -> None:
    answer = brick.handle(telegram)
    assert answer[0] == 0x02 and answer[1] == telegram[1] and len(answer) >= 3


@pytest.mark.slow
def test_server_drops_a_garbage_client_and_serves_the_next() -> None:
    twin = DigitalTwin(nxt_port=0, camera_port=0).start()
    try:
        with socket.create_connection(("127.0.0.1", twin.nxt_port)) as junk:
            junk.sendall(bytes((HANDSHAKE,)))
            assert junk.recv(16) == b"twin"
            junk.sendall(b"\x42\x13\x37garbage")
            junk.settimeout(3)
            assert junk.recv(16) == b"", "the twin closes an out-of-step link"
        deadline = time.monotonic() + 3
        while not twin.protocol_errors and time.monotonic() < deadline:
            time.sleep(0.05)
        assert "does not start a telegram" in twin.protocol_errors[0]
        brick = nxt.locator.find(backends=["socket"], config=None, server_host="127.0.0.1", server_port=twin.nxt_port)
        assert brick.get_battery_level() == 7900
        brick.close()
    finally:
        twin.stop()


def set_out_state(brick: TwinBrick, port: int, power: int, regulation: int, tacho_limit: int) -> None:
    """One SET_OUTPUT_STATE telegram (motor on, brake, regulated), as nxt-python sends it."""
    run_state = 0x20 if power else 0x00
    body = struct.pack("<BbBBbBI", port, power, 0x07, regulation, 0, run_state, tacho_limit)
    assert brick.handle(bytes((0x00, 0x04)) + body)[2] == 0  # status: success


@pytest.mark.parametrize("tick", [0.01, 0.04, 0.3])
def test_a_tachometer_limit_ends_the_motion_on_the_brick_whatever_the_tick(tick: float) -> None:
    world = gym.make("VisualHoming-v0").unwrapped
    world.reset(seed=0, options={"pose": (0.0, -0.5, 0.0)})
    brick = TwinBrick(world, auto_reset=False)
    for port, power in ((1, -50), (2, 50)):  # a left turn in place, 193 degrees each wheel
        set_out_state(brick, port, power, regulation=0x01, tacho_limit=193)
    for _ in range(int(2.0 / tick)):
        brick.advance(tick)
    assert [brick.motors[port].tacho_count for port in (1, 2)] == pytest.approx([-193.0, 193.0], abs=1e-6)
    assert [brick.motors[port].run_state for port in (1, 2)] == [0x00, 0x00], "idle at the limit"
    spec = world.robot.spec
    expected = np.deg2rad(2 * 193.0) * spec.wheel_radius / spec.track  # the wheels' arcs over the track
    assert world.robot.pose[2] == pytest.approx(expected, abs=1e-9)
    assert world.robot.pose[:2] == pytest.approx([0.0, -0.5], abs=1e-9)
    world.close()


def test_a_synchronised_motor_waits_for_its_partner() -> None:
    world = gym.make("VisualHoming-v0").unwrapped
    world.reset(seed=0, options={"pose": (0.0, -0.5, 0.0)})
    brick = TwinBrick(world, auto_reset=False)
    set_out_state(brick, 1, 60, regulation=0x02, tacho_limit=300)
    for _ in range(10):  # the right wheel's command is 0.2 s late
        brick.advance(0.02)
    assert world.robot.pose == pytest.approx([0.0, -0.5, 0.0]) and brick.last_powers == (0, 0)
    set_out_state(brick, 2, 60, regulation=0x02, tacho_limit=300)
    for _ in range(100):
        brick.advance(0.02)
    distance = np.deg2rad(300.0) * world.robot.spec.wheel_radius
    assert world.robot.pose == pytest.approx([distance, -0.5, 0.0], abs=1e-9), "straight, the limit's length"
    world.close()
