"""
The NXT direct/system command telegrams as they travel over nxt-python's socket link (the
``nxt-server`` protocol): no length prefix, so a byte stream is split by each opcode's length.
"""

from collections.abc import Callable

# Telegram types (first byte).
DIRECT, SYSTEM, REPLY, NO_REPLY = 0x00, 0x01, 0x02, 0x80
# Socket-link control bytes of nxt-server: handshake (answered with the link type) and close.
HANDSHAKE, CLOSE = 0x98, 0x99

# Direct commands: opcode -> length of the whole telegram, or a function of its first bytes.
_FIXED: dict[int, int] = {
    0x00: 22,  # START_PROGRAM: filename[20]
    0x01: 2,  # STOP_PROGRAM
    0x02: 23,  # PLAY_SOUND_FILE: loop, filename[20]
    0x03: 6,  # PLAY_TONE: frequency u16, duration u16
    0x04: 12,  # SET_OUT_STATE: port, power, mode, regulation, turn ratio, run state, tacho limit u32
    0x05: 5,  # SET_IN_MODE: port, type, mode
    0x06: 3,  # GET_OUT_STATE: port
    0x07: 3,  # GET_IN_VALS: port
    0x08: 3,  # RESET_IN_VAL: port
    0x0A: 4,  # RESET_POSITION: port, relative
    0x0B: 2,  # GET_BATT_LVL
    0x0C: 2,  # STOP_SOUND
    0x0D: 2,  # KEEP_ALIVE
    0x0E: 3,  # LS_GET_STATUS: port
    0x10: 3,  # LS_READ: port
    0x11: 2,  # GET_CURR_PROGRAM
    0x13: 5,  # MESSAGE_READ: remote inbox, local inbox, remove
}
_VARIABLE: dict[int, tuple[int, Callable[[bytes], int]]] = {
    0x09: (4, lambda head: 4 + head[3]),  # MESSAGE_WRITE: inbox, size, data[size]
    0x0F: (5, lambda head: 5 + head[3]),  # LS_WRITE: port, tx length, rx length, data[tx length]
}
_SYSTEM_FIXED: dict[int, int] = {0x88: 2, 0x9B: 2}  # VERSIONS, DEVICEINFO


class ProtocolError(ValueError):
    """Bytes that are not a telegram of the NXT protocol."""


class TelegramStream:
    """
    Split a byte stream into telegrams and link control bytes, however the bytes were chunked.

    ``feed(data)`` returns what became complete; a byte that cannot start a telegram raises
    :class:`ProtocolError` (the stream is then out of step: the link must be closed).
    """

    def __init__(self) -> None:
        self._buffer = bytearray()

    def feed(self, data: bytes) -> list[bytes]:
        """
        :param data: bytes received
        :return: complete telegrams (and single-byte control messages), in order
        """
        self._buffer.extend(data)
        messages = []
        while self._buffer:
            length = self._length(self._buffer)
            if length is None or len(self._buffer) < length:
                break
            messages.append(bytes(self._buffer[:length]))
            del self._buffer[:length]
        return messages

    @staticmethod
    def _length(buffer: bytearray) -> int | None:
        """Length of the message at the head of ``buffer``, or None if more bytes are needed."""
        kind = buffer[0]
        if kind in (HANDSHAKE, CLOSE):
            return 1
        if kind not in (DIRECT, SYSTEM, DIRECT | NO_REPLY, SYSTEM | NO_REPLY):
            raise ProtocolError(f"byte {kind:#04x} does not start a telegram")
        if len(buffer) < 2:
            return None
        opcode = buffer[1]
        if kind & 0x7F == SYSTEM:
            if opcode not in _SYSTEM_FIXED:
                raise ProtocolError(f"unsupported system opcode {opcode:#04x}")
            return _SYSTEM_FIXED[opcode]
        if opcode in _FIXED:
            return _FIXED[opcode]
        if opcode in _VARIABLE:
            head, length = _VARIABLE[opcode]
            return length(bytes(buffer)) if len(buffer) >= head else None
        raise ProtocolError(f"unknown direct opcode {opcode:#04x}")


def wants_reply(telegram: bytes) -> bool:
    """Whether the sender asked for a reply (the 0x80 bit of the type is clear)."""
    return not telegram[0] & NO_REPLY


def reply(opcode: int, payload: bytes = b"", status: int = 0) -> bytes:
    """:return: a reply telegram: type 0x02, the opcode, the status, the payload"""
    return bytes((REPLY, opcode, status)) + payload
