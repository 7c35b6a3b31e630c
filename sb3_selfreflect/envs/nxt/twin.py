"""
The digital twin: the VisualHoming robot in PyBullet served as a LEGO NXT brick over the
nxt-server TCP protocol, with its camera as an MJPEG stream, so that nxt-python's own client and
``cv2.VideoCapture`` drive it exactly as they would drive the real robot.

    python -m sb3_selfreflect.envs.nxt.twin --nxt-port 2727 --camera-port 8000
"""

import argparse
import contextlib
import dataclasses
import socket
import struct
import threading
import time
from typing import Any

import numpy as np

from sb3_selfreflect.envs.homing.reflex import clearance
from sb3_selfreflect.envs.homing.visual_homing import VisualHomingEnv
from sb3_selfreflect.envs.mjpeg_server import MJPEGServer
from sb3_selfreflect.envs.nxt.protocol import CLOSE, HANDSHAKE, ProtocolError, TelegramStream, reply, wants_reply

# NXT output ports A, B, C = 0, 1, 2; input ports 1-4 = 0-3.
LEFT, RIGHT = 1, 2
TOUCH, BUMPER = 0, 1
MODE_MOTORON = 0x01
RUN_STATE_RUNNING, RUN_STATE_IDLE = 0x20, 0x00
REGULATION_SYNC = 0x02
SENSOR_SWITCH, SENSOR_LOWSPEED_9V = 0x01, 0x0B
_I2C_REGISTERS = {0x00: b"V1.0\0\0\0\0", 0x08: b"LEGO\0\0\0\0", 0x10: b"Sonar\0\0\0", 0x14: b"10E-2m\0"}


@dataclasses.dataclass
class Motor:
    """State of one output port, as GET_OUT_STATE reports it."""

    power: int = 0
    mode: int = 0
    regulation: int = 0
    turn_ratio: int = 0
    run_state: int = RUN_STATE_IDLE
    tacho_limit: int = 0
    tacho_count: float = 0.0
    block_tacho_count: float = 0.0
    rotation_count: float = 0.0
    limit_start: float = 0.0

    @property
    def running(self) -> bool:
        """Whether the motor is on and running (it may still wait for its synchronised partner)."""
        return bool(self.mode & MODE_MOTORON and self.run_state == RUN_STATE_RUNNING)

    @property
    def degrees_to_limit(self) -> float:
        """Wheel degrees left before the tachometer limit (inf: none)."""
        return self.tacho_limit - abs(self.tacho_count - self.limit_start) if self.tacho_limit else float("inf")


class TwinBrick:
    """
    The brick's side: executes telegrams against the simulated robot. Motors B and C drive the
    left and right wheels; a touch sensor on port 1 (the person's "back at the start" button), a
    front bumper (touch) on port 2 and an ultrasonic sensor on port 4 read the simulation. Every
    motor command is recorded in :attr:`commands` (what tests check). Sensor faults for tests:
    :attr:`broken_sensors` (input ports 1–4 that give no valid reading; an ultrasonic one never
    answers on I2C) and :attr:`stuck_sensors` (touch sensors that read pressed whatever happens).

    :param world: the VisualHoming world (its robot is driven by wheel power)
    :param battery_mv: reported battery voltage
    :param auto_reset: a tone is the robot's call for the person: put it back at the start and
        press the touch sensor (so that unattended tests run)
    """

    def __init__(self, world: VisualHomingEnv, battery_mv: int = 7900, auto_reset: bool = True) -> None:
        self.world = world
        self.battery_mv = battery_mv
        self.auto_reset = auto_reset
        self.motors = [Motor() for _ in range(3)]
        self.sensor_modes = [(0, 0)] * 4
        self.touch_pressed = False
        self.broken_sensors: set[int] = set()
        self.stuck_sensors: set[int] = set()
        self.commands: list[dict[str, Any]] = []
        self.lock = threading.RLock()
        self._i2c_request: dict[int, tuple[int, int]] = {}
        self._reset_due: float | None = None
        self._release_due: float | None = None
        self._last_tacho = world.robot.tacho.copy()

    # --- telegrams ------------------------------------------------------------------------------

    def handle(self, telegram: bytes) -> bytes:
        """
        :param telegram: one complete telegram
        :return: the reply (sent only if the telegram asked for one)
        """
        opcode, body = telegram[1], telegram[2:]
        handler = self._HANDLERS.get(opcode)
        if handler is None:
            return reply(opcode, status=0xBE)  # unknown command opcode
        with self.lock:
            try:
                return reply(opcode, handler(self, body))
            except (struct.error, IndexError, ValueError):
                return reply(opcode, status=0xFF)  # bad arguments

    def _set_out_state(self, body: bytes) -> bytes:
        port, power, mode, regulation, turn_ratio, run_state, tacho_limit = struct.unpack("<BbBBbBI", body)
        if port > 2:
            raise ValueError(f"output port {port}")
        motor = self.motors[port]
        motor.power, motor.mode, motor.regulation, motor.turn_ratio = power, mode, regulation, turn_ratio
        motor.run_state, motor.tacho_limit, motor.limit_start = run_state, tacho_limit, motor.tacho_count
        self.commands.append(dict(time=time.monotonic(), port=port, power=power, mode=mode, run_state=run_state))
        return b""

    def _get_out_state(self, body: bytes) -> bytes:
        port = body[0]
        m = self.motors[port]
        return struct.pack(
            "<BbBBbBIiii",
            port,
            m.power,
            m.mode,
            m.regulation,
            m.turn_ratio,
            m.run_state,
            m.tacho_limit,
            round(m.tacho_count),
            round(m.block_tacho_count),
            round(m.rotation_count),
        )

    def _set_in_mode(self, body: bytes) -> bytes:
        port, sensor_type, mode = struct.unpack("<BBB", body)
        self.sensor_modes[port] = (sensor_type, mode)
        return b""

    def _get_in_vals(self, body: bytes) -> bytes:
        port = body[0]
        sensor_type, mode = self.sensor_modes[port]
        pressed = (
            (port == TOUCH and self.touch_pressed)
            or (port == BUMPER and self.world.robot.touching_ahead())
            or port + 1 in self.stuck_sensors
        )
        raw = 183 if pressed else 1023
        valid = port + 1 not in self.broken_sensors
        return struct.pack(
            "<B??BBHHhh", port, valid, False, sensor_type, mode, raw, 1023 - raw, int(pressed), int(pressed)
        )

    def _reset_position(self, body: bytes) -> bytes:
        port, relative = struct.unpack("<B?", body)
        motor = self.motors[port]
        if relative:
            motor.block_tacho_count = 0.0
        else:
            motor.rotation_count = 0.0
        return b""

    def _play_tone(self, body: bytes) -> bytes:
        if self.auto_reset:
            self._reset_due = time.monotonic() + 0.05
        return b""

    def _ls_write(self, body: bytes) -> bytes:
        port, tx_length, rx_length = body[0], body[1], body[2]
        data = body[3 : 3 + tx_length]
        if len(data) >= 2:
            self._i2c_request[port] = (data[1], rx_length)
        return b""

    def _ls_get_status(self, body: bytes) -> bytes:
        # Answered at once: nxt-python polls LS_GET_STATUS back to back, 30 times at most.
        if body[0] + 1 in self.broken_sensors:
            return bytes((0,))  # no bytes ready, ever
        return bytes((self._i2c_request.get(body[0], (0, 0))[1],))

    def _ls_read(self, body: bytes) -> bytes:
        register, size = self._i2c_request.pop(body[0], (0, 0))
        if register == 0x42:
            data = bytes((min(255, round(100 * self.ultrasonic_distance())),))
        else:
            data = _I2C_REGISTERS.get(register, b"")[:size]
        return bytes((len(data),)) + data.ljust(16, b"\0")

    def _battery(self, body: bytes) -> bytes:
        return struct.pack("<H", self.battery_mv)

    def _keep_alive(self, body: bytes) -> bytes:
        return struct.pack("<I", 600_000)

    def _device_info(self, body: bytes) -> bytes:
        return (
            b"TWIN".ljust(15, b"\0")
            + bytes((0x00, 0x16, 0x53, 0x7B, 0x1A, 0x2C, 0x00))
            + bytes(4)
            + struct.pack("<I", 65536)
        )

    def _versions(self, body: bytes) -> bytes:
        return bytes((124, 1, 31, 1))

    def _nothing(self, body: bytes) -> bytes:
        return b""

    _HANDLERS = {
        0x03: _play_tone,
        0x04: _set_out_state,
        0x05: _set_in_mode,
        0x06: _get_out_state,
        0x07: _get_in_vals,
        0x08: _nothing,
        0x0A: _reset_position,
        0x0B: _battery,
        0x0C: _nothing,
        0x0D: _keep_alive,
        0x0E: _ls_get_status,
        0x0F: _ls_write,
        0x10: _ls_read,
        0x88: _versions,
        0x9B: _device_info,
    }

    # --- simulation -----------------------------------------------------------------------------

    def ultrasonic_distance(self) -> float:
        """
        Metres from the front of the robot to the first solid block straight ahead (the sensor's
        2.55 m range). Mounted low, it sees every block, the 6 cm barrier included.
        """
        robot = self.world.robot
        ahead = clearance(self.world.solid_rects, robot.pose, 0.0) - robot.spec.radius
        return float(np.clip(ahead, 0.0, 2.55))

    def advance(self, seconds: float) -> None:
        """
        Drive the simulated wheels for ``seconds`` of simulated time with the motors' powers, as
        the brick's firmware does: a motor stops on its tachometer limit exactly (the motion is
        cut there), and two motors in synchronised regulation move only together.
        """
        # One lock around every PyBullet call: the client is not thread-safe.
        with self.lock:
            now = time.monotonic()
            if self._reset_due is not None and now >= self._reset_due:
                self.world.reset()
                self._last_tacho = self.world.robot.tacho.copy()
                self.touch_pressed, self._reset_due, self._release_due = True, None, now + 0.3
            if self._release_due is not None and now >= self._release_due:
                self.touch_pressed, self._release_due = False, None
            wheels = (self.motors[LEFT], self.motors[RIGHT])
            remaining = seconds
            while remaining > 1e-9:
                powers = self._wheel_powers()
                if not any(powers):
                    break
                # Up to the first tachometer limit, so that no wheel turns past its own.
                speeds = [abs(power) / 100.0 * np.rad2deg(self.world.robot.spec.max_wheel_speed) for power in powers]
                limits = [motor.degrees_to_limit / speed for motor, speed in zip(wheels, speeds) if speed]
                chunk = min([remaining, *limits])
                self.world.robot.drive(*powers, max(chunk, 0.0))
                turned = self.world.robot.tacho - self._last_tacho
                self._last_tacho = self.world.robot.tacho.copy()
                for motor, degrees in zip(wheels, turned):
                    motor.tacho_count += degrees
                    motor.block_tacho_count += degrees
                    motor.rotation_count += degrees
                    if motor.tacho_limit and motor.degrees_to_limit <= 1e-6:
                        motor.power, motor.run_state = 0, RUN_STATE_IDLE
                remaining -= chunk

    def _wheel_powers(self) -> tuple[int, int]:
        """
        The powers reaching the two wheels: a running motor's own, but a synchronised one waits
        for its partner (the firmware keeps the two positions together).
        """
        wheels = (self.motors[LEFT], self.motors[RIGHT])
        synced = [motor.regulation == REGULATION_SYNC for motor in wheels]
        powers = []
        for index, motor in enumerate(wheels):
            partner = wheels[1 - index]
            waits = synced[index] and not (synced[1 - index] and partner.running)
            powers.append(motor.power if motor.running and not waits else 0)
        return powers[0], powers[1]

    @property
    def last_powers(self) -> tuple[int, int]:
        """The powers reaching the left and right wheels now."""
        with self.lock:
            return self._wheel_powers()


class DigitalTwin:
    """
    The twin, running: an NXT brick on TCP ``nxt_port`` (one client at a time, like
    ``nxt-server``) and the camera on HTTP ``camera_port``, both on ``host``.

    Faults for tests: :meth:`drop_link`, :attr:`stalled_replies` and :attr:`stall_seconds`
    (delay the next N replies), :attr:`garbage_replies` (answer the next N requests with junk),
    :attr:`refuse_connections` (close every new connection at once), :meth:`freeze_camera`,
    :meth:`kill_camera` / :meth:`start_camera`. :attr:`received` logs every telegram in order.

    :param host: address to bind (127.0.0.1: this machine only)
    :param nxt_port: brick port (0: any free one)
    :param camera_port: camera port (0: any free one)
    :param time_scale: simulated seconds per real second
    :param fps: camera frames per second (real time)
    :param env_kwargs: keyword arguments of VisualHoming-v0
    :param seed: seed of the world
    """

    def __init__(
        self,
        host: str = "127.0.0.1",
        nxt_port: int = 2727,
        camera_port: int = 8000,
        time_scale: float = 1.0,
        fps: float = 10.0,
        env_kwargs: dict[str, Any] | None = None,
        seed: int = 0,
    ) -> None:
        self.host, self.time_scale, self.fps = host, time_scale, fps
        self.world = VisualHomingEnv(**(env_kwargs or {}))
        self.world.reset(seed=seed)
        self.brick = TwinBrick(self.world)
        self.stall_seconds = 0.0
        self.stalled_replies = 0
        self.garbage_replies = 0
        self.refuse_connections = False
        self.connections = 0
        # Every telegram in the order it arrived: (connection number, opcode, body).
        self.received: list[tuple[int, int, bytes]] = []
        self.protocol_errors: list[str] = []
        self._camera_port = camera_port
        self.camera: MJPEGServer | None = None
        self._running = threading.Event()
        self._client: socket.socket | None = None
        self._listener = socket.create_server((host, nxt_port))
        self.nxt_port = self._listener.getsockname()[1]
        self._threads: list[threading.Thread] = []

    @property
    def camera_url(self) -> str:
        """Address of the MJPEG stream."""
        return f"http://{self.host}:{self._camera_port}/stream.mjpg"

    def start(self) -> "DigitalTwin":
        """Serve the brick and the camera, and run the simulation, in background threads."""
        self._running.set()
        self.start_camera()
        for target, name in ((self._accept_loop, "twin-nxt"), (self._simulate, "twin-sim")):
            thread = threading.Thread(target=target, name=name, daemon=True)
            thread.start()
            self._threads.append(thread)
        return self

    def stop(self) -> None:
        """Stop everything and release the ports."""
        self._running.clear()
        self.drop_link()
        self._listener.close()
        self.kill_camera()
        for thread in self._threads:
            thread.join(timeout=5)
        self.world.close()

    # --- faults ---------------------------------------------------------------------------------

    def drop_link(self) -> None:
        """Cut the current client's connection, as a lost Bluetooth link would."""
        client, self._client = self._client, None
        if client is not None:
            with contextlib.suppress(OSError):
                client.shutdown(socket.SHUT_RDWR)
            client.close()

    def freeze_camera(self, frozen: bool = True) -> None:
        """Stop (or resume) sending camera frames."""
        if self.camera is not None:
            self.camera.frozen = frozen

    def kill_camera(self) -> None:
        """Shut the camera server down."""
        camera, self.camera = self.camera, None
        if camera is not None:
            camera.stop()

    def start_camera(self) -> None:
        """(Re)start the camera server on its port."""
        if self.camera is None:
            self.camera = MJPEGServer(self.host, self._camera_port).start()
            self._camera_port = self.camera.port

    # --- serving --------------------------------------------------------------------------------

    def _accept_loop(self) -> None:
        self._listener.settimeout(0.2)
        while self._running.is_set():
            try:
                client, _ = self._listener.accept()
            except (TimeoutError, OSError):
                continue
            if self.refuse_connections:  # a brick out of reach: the link comes up and dies at once
                client.close()
                continue
            client.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            self._client = client
            self.connections += 1
            self._serve(client, self.connections)

    def _serve(self, client: socket.socket, connection: int) -> None:
        stream = TelegramStream()
        client.settimeout(0.2)
        try:
            while self._running.is_set() and self._client is client:
                try:
                    data = client.recv(1024)
                except TimeoutError:
                    continue
                if not data:
                    return
                for message in stream.feed(data):
                    if message[0] == HANDSHAKE:
                        client.sendall(b"twin")
                    elif message[0] == CLOSE:
                        return
                    else:
                        self.received.append((connection, message[1], message[2:]))
                        answer = self.brick.handle(message)
                        if wants_reply(message):
                            self._send_reply(client, answer)
        except ProtocolError as error:
            self.protocol_errors.append(str(error))  # an out-of-step stream: drop the client
        except OSError:
            return
        finally:
            client.close()
            if self._client is client:
                self._client = None

    def _send_reply(self, client: socket.socket, answer: bytes) -> None:
        if self.stalled_replies:
            self.stalled_replies -= 1
            time.sleep(self.stall_seconds)
        if self.garbage_replies:
            self.garbage_replies -= 1
            answer = bytes(range(0xFF, 0xFF - max(3, len(answer)), -1))  # not a reply: its type byte is 0xff
        client.sendall(answer)

    def _simulate(self) -> None:
        tick, frame_every = 0.01, max(1, round(1.0 / (self.fps * 0.01)))
        count, next_tick = 0, time.monotonic()
        while self._running.is_set():
            self.brick.advance(tick * self.time_scale)
            # Behind schedule (a loaded machine), the physics catches up first and the camera skips
            # frames: the robot's tachometer deadlines are in real time.
            behind = time.monotonic() - next_tick > tick * frame_every
            if count % frame_every == 0 and self.camera is not None and not behind:
                with self.brick.lock:
                    image = self.world.camera()
                camera = self.camera
                if camera is not None:
                    camera.publish(image)
            count += 1
            next_tick += tick
            time.sleep(max(0.0, next_tick - time.monotonic()))


def main(argv: list[str] | None = None) -> None:
    """Run the twin until Ctrl-C."""
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--host", default="127.0.0.1", help="address to bind (default: this machine only)")
    parser.add_argument("--nxt-port", type=int, default=2727)
    parser.add_argument("--camera-port", type=int, default=8000)
    parser.add_argument("--time-scale", type=float, default=1.0, help="simulated seconds per real second")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    twin = DigitalTwin(args.host, args.nxt_port, args.camera_port, args.time_scale, seed=args.seed).start()
    try:  # the announcement inside: a Ctrl-C right after it still stops the twin cleanly
        print(f"NXT brick on {args.host}:{twin.nxt_port}, camera at {twin.camera_url}; Ctrl-C stops", flush=True)
        while True:
            time.sleep(1)
    except KeyboardInterrupt:
        pass
    finally:
        twin.stop()


if __name__ == "__main__":
    main()
