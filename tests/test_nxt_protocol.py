"""The twin's telegram parser and brick against malformed input (property tests)."""

import socket
import time

import gymnasium as gym
import nxt.locator
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import envs  # noqa: F401  (registers the ids)
from envs.nxt.protocol import CLOSE, HANDSHAKE, ProtocolError, TelegramStream
from envs.nxt.twin import DigitalTwin, TwinBrick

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
