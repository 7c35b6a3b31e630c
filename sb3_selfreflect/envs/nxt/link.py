"""
The link to a LEGO NXT brick through nxt-python, made safe for a control loop: strict
one-at-a-time commands, bounded waits, and one exception for every way a link dies.
"""

import contextlib
import socket
import struct
import time
from collections.abc import Callable, Sequence
from functools import partial
from typing import Any, TypeVar

import nxt.brick
import nxt.error
import nxt.locator
import nxt.motor
import nxt.sensor
import nxt.sensor.generic
from nxt.telegram import Opcode, Telegram

T = TypeVar("T")
# How a dead link shows itself through nxt-python: socket and struct errors, not nxt errors.
LINK_FAILURES = (OSError, struct.error, EOFError, nxt.error.ProtocolError, nxt.locator.BrickNotFoundError)


class RobotLinkError(RuntimeError):
    """The link to the NXT brick failed (lost, stalled, or out of step)."""


class SensorError(RuntimeError):
    """A sensor on the brick gives no valid reading (unplugged, broken, or stuck)."""


# A reading the brick marks invalid is tried again, as nxt-python does, for at most this long.
VALID_READING_TRIES, VALID_READING_DELAY = 10, 0.01


class NXTLink:
    """
    A connected brick with two drive motors and an optional touch sensor.

    - :func:`nxt.locator.find` with explicit ``backends`` and ``config=None``: a user's
      ``.nxt-python.conf`` would otherwise silently pick another brick.
    - On the socket backend (``nxt-server`` or the twin): ``TCP_NODELAY`` (Nagle's algorithm adds
      tens of milliseconds a command) and a socket timeout (nxt-python sets none).
    - Motor commands ask for a reply, so that they go strictly one at a time: the stock
      ``nxt-server`` hangs when two telegrams arrive in one read.
    - Any failure is a :class:`RobotLinkError`; after one the byte stream is out of step, so the
      next call reconnects first.

    :param backends: nxt-python backends, e.g. ``("usb", "bluetooth")`` or ``("socket",)``
    :param find_kwargs: more arguments of :func:`nxt.locator.find` (``name``, ``host``,
        ``server_host``, ``server_port``...)
    :param timeout: seconds a reply may take
    :param left_port: motor of the left wheel (``"B"``)
    :param right_port: motor of the right wheel (``"C"``)
    :param touch_port: input port of the touch sensor (1–4), or None
    """

    def __init__(
        self,
        backends: Sequence[str] = ("usb", "bluetooth"),
        find_kwargs: dict[str, Any] | None = None,
        timeout: float = 2.0,
        left_port: str = "B",
        right_port: str = "C",
        touch_port: int | None = 1,
    ) -> None:
        self.backends, self.find_kwargs, self.timeout = list(backends), dict(find_kwargs or {}), timeout
        self.ports = (nxt.motor.Port[left_port], nxt.motor.Port[right_port])
        self.touch_port = None if touch_port is None else nxt.sensor.Port[f"S{touch_port}"]
        self.brick: nxt.brick.Brick | None = None
        # Sensors set up on this connection: input port -> its nxt-python sensor (None: a switch).
        self._sensors: dict[nxt.sensor.Port, nxt.sensor.generic.Ultrasonic | None] = {}
        self.events: list[str] = []

    # --- connection -----------------------------------------------------------------------------

    def connect(self) -> None:
        """Find and connect to the brick (closing any previous connection)."""
        self.close()
        try:
            brick = nxt.locator.find(backends=self.backends, config=None, **self.find_kwargs)
        except LINK_FAILURES as error:
            raise RobotLinkError(f"cannot reach the NXT brick ({type(error).__name__}: {error})") from error
        raw = getattr(brick._sock, "_sock", None)
        if isinstance(raw, socket.socket):
            raw.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            raw.settimeout(self.timeout)
        self.brick = brick
        self._sensors = {}
        self.events.append("connected")

    def abort(self) -> None:
        """
        Cut the connection from another thread (the watchdog): a call blocked on it then fails.
        Socket links only; a USB or Bluetooth call stays bounded by the backend's own timeout.
        """
        raw = getattr(getattr(self.brick, "_sock", None), "_sock", None)
        if isinstance(raw, socket.socket):
            with contextlib.suppress(OSError):
                raw.shutdown(socket.SHUT_RDWR)

    def close(self) -> None:
        """Close the connection (no exception)."""
        brick, self.brick = self.brick, None
        if brick is None:
            return
        try:
            brick.close()
        except LINK_FAILURES:
            # A dead link cannot say goodbye: drop its socket, or Brick.__del__ tries again.
            raw = getattr(brick._sock, "_sock", None)
            if isinstance(raw, socket.socket):
                raw.close()
            brick._sock = None

    def call(self, what: str, fn: Callable[[nxt.brick.Brick], T]) -> T:
        """
        Run ``fn(brick)``, connecting first if needed; translate every link failure.

        :param what: what is being done, for the error message
        """
        if self.brick is None:
            self.connect()
        try:
            return fn(self.brick)
        except LINK_FAILURES as error:
            self.events.append(f"failed: {what}: {type(error).__name__}")
            self.close()  # out of step: reconnect before the next command
            raise RobotLinkError(f"NXT link failed while {what} ({type(error).__name__}: {error})") from error

    # --- commands -------------------------------------------------------------------------------

    def set_powers(self, left: int, right: int, tacho_limit: int = 0, synchronized: bool = False) -> None:
        """
        Run the wheels at these powers (-100 to 100), each for ``tacho_limit`` degrees (0: until
        told): the brick stops a motor on its limit itself, however late the host reads it.

        :param synchronized: the brick's motor synchronisation (turn ratio 0): the two wheels keep
            the same position, so a straight motion stays straight even when the second command
            reaches the brick late (each command is its own telegram)

        Each command asks for a reply (see the class docstring).
        """
        for port, power in zip(self.ports, (left, right)):
            self.call(
                f"setting motor {port.name}",
                partial(self._out_state, port=port, power=power, tacho_limit=tacho_limit, synchronized=synchronized),
            )

    @staticmethod
    def _out_state(
        brick: nxt.brick.Brick, port: nxt.motor.Port, power: int, tacho_limit: int, synchronized: bool
    ) -> None:
        mode = nxt.motor.Mode.ON | nxt.motor.Mode.BRAKE | nxt.motor.Mode.REGULATED
        regulation = nxt.motor.RegulationMode.SYNC if synchronized and power else nxt.motor.RegulationMode.SPEED
        tgram = Telegram(Opcode.DIRECT_SET_OUT_STATE, reply_req=True)
        tgram.add_u8(port.value)
        tgram.add_s8(int(power))
        tgram.add_u8(mode.value)
        tgram.add_u8(regulation.value)
        tgram.add_s8(0)
        tgram.add_u8((nxt.motor.RunState.RUNNING if power else nxt.motor.RunState.IDLE).value)
        tgram.add_u32(int(tacho_limit))
        brick._cmd(tgram)

    def stop(self) -> None:
        """Brake both wheels (reconnecting once if the link is gone)."""
        try:
            self.set_powers(0, 0)
        except RobotLinkError:
            self.set_powers(0, 0)  # on a fresh connection
        self.events.append("motors stopped")

    def tacho(self) -> tuple[int, int]:
        """:return: the two wheels' tachometer counts, degrees"""
        return self._motor_states()[0]

    def running(self) -> bool:
        """:return: whether a wheel's motor still runs (one on a tachometer limit goes idle on the brick)"""
        return self._motor_states()[1]

    def _motor_states(self) -> tuple[tuple[int, int], bool]:
        counts, running = [], False
        for port in self.ports:
            state = self.call(f"reading motor {port.name}", partial(nxt.brick.Brick.get_output_state, port=port))
            counts.append(int(state[7]))
            running |= state[5] == nxt.motor.RunState.RUNNING
        return (counts[0], counts[1]), running

    def touch_pressed(self) -> bool:
        """:return: whether the touch sensor of ``touch_port`` is pressed (False without one)"""
        return False if self.touch_port is None else self.switch_pressed(self.touch_port.value + 1)

    def switch_pressed(self, port: int) -> bool:
        """
        :param port: input port 1–4 of a touch sensor
        :return: whether it is pressed
        :raises SensorError: the brick marks its reading invalid for 0.1 s
        """
        sensor_port = nxt.sensor.Port[f"S{port}"]

        def read(brick: nxt.brick.Brick) -> bool:
            if sensor_port not in self._sensors:
                self._set_input_mode(brick, sensor_port, nxt.sensor.Type.SWITCH, nxt.sensor.Mode.BOOL)
                self._sensors[sensor_port] = None
            for _ in range(VALID_READING_TRIES):
                values = brick.get_input_values(sensor_port)
                if values[1]:
                    return bool(values[7])
                time.sleep(VALID_READING_DELAY)
            raise SensorError(f"the touch sensor on port {port} gives no valid reading: is it plugged in and whole?")

        return self.call(f"reading the touch sensor on port {port}", read)

    def ultrasonic_cm(self, port: int) -> int:
        """
        :param port: input port 1–4 of a LEGO ultrasonic sensor
        :return: the distance it measures, centimetres (255: nothing in range)
        :raises SensorError: it does not answer on its I2C bus
        """
        sensor_port = nxt.sensor.Port[f"S{port}"]

        def read(brick: nxt.brick.Brick) -> int:
            try:
                sensor = self._sensors.get(sensor_port)
                if sensor is None:
                    # Its mode telegram asks for no reply, but the 0.1 s it then waits keeps it from
                    # sharing one read of nxt-server with the next request.
                    sensor = nxt.sensor.generic.Ultrasonic(brick, sensor_port, check_compatible=False)
                    self._sensors[sensor_port] = sensor
                return int(sensor.get_distance())
            except nxt.error.I2CError as error:
                raise SensorError(
                    f"the ultrasonic sensor on port {port} does not answer ({error}): is it plugged in and whole?"
                ) from error

        return self.call(f"reading the ultrasonic sensor on port {port}", read)

    @staticmethod
    def _set_input_mode(
        brick: nxt.brick.Brick, port: nxt.sensor.Port, sensor_type: nxt.sensor.Type, mode: nxt.sensor.Mode
    ) -> None:
        telegram = Telegram(Opcode.DIRECT_SET_IN_MODE, reply_req=True)  # a reply: one at a time
        for value in (port.value, sensor_type.value, mode.value):
            telegram.add_u8(value)
        brick._cmd(telegram)

    def battery_mv(self) -> int:
        """:return: battery voltage, millivolts"""
        return self.call("reading the battery", lambda brick: brick.get_battery_level())

    def beep(self, frequency: int = 880, milliseconds: int = 200) -> None:
        """Play a tone (asks the person to put the robot back); with a reply, like every command here."""
        tone = Telegram(Opcode.DIRECT_PLAY_TONE, reply_req=True)
        tone.add_u16(frequency)
        tone.add_u16(milliseconds)
        self.call("beeping", lambda brick: brick._cmd(tone))
