"""The subset of Firmata 2.x that StandardFirmata understands and modarm needs.

Pure functions: no I/O, no ``serial`` import, so the host side (:mod:`.link`) and the
emulated board (:mod:`.device`) use exactly the same byte values.

Messages used (Firmata protocol 2.x, all values exact)::

    version query        F9                       host -> board
    version report       F9 <major> <minor>        board -> host (StandardFirmata 2.5: F9 02 05)
    firmware query       F0 79 F7                 host -> board (sysex)
    firmware report      F0 79 <major> <minor> <name as 7-bit LSB,MSB pairs> F7
    set pin mode         F4 <pin> <mode>          mode 0x01 = OUTPUT
    digital port message (90|port) <bits 0-6> <bit 7>   writes all 8 pins of a port
    set digital pin      F5 <pin> <0|1>           writes one pin (Firmata 2.5+)

A valve is energised when its pin is HIGH; LOW vents it (normally-closed 3/2
valves, so a board that resets or loses power vents every muscle).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Iterable, Iterator, Union

VERSION_REPORT = 0xF9
START_SYSEX = 0xF0
END_SYSEX = 0xF7
REPORT_FIRMWARE = 0x79
SET_PIN_MODE = 0xF4
SET_DIGITAL_PIN_VALUE = 0xF5
DIGITAL_MESSAGE = 0x90

MODE_INPUT = 0x00
MODE_OUTPUT = 0x01

#: Firmata pin numbers are 7-bit data bytes; ports are the low nibble of 0x90.
MAX_PIN = 127
MAX_PORT = 15


# --------------------------------------------------------------------------- messages
@dataclass(frozen=True)
class VersionQuery:
    """Host asks for the protocol version (``F9``)."""


@dataclass(frozen=True)
class VersionReport:
    """Protocol version of the board (``F9 major minor``)."""

    major: int
    minor: int


@dataclass(frozen=True)
class FirmwareQuery:
    """Host asks for firmware name and version (``F0 79 F7``)."""


@dataclass(frozen=True)
class FirmwareReport:
    """Firmware name and version (``F0 79 major minor name... F7``)."""

    major: int
    minor: int
    name: str


@dataclass(frozen=True)
class SetPinMode:
    """``F4 pin mode``."""

    pin: int
    mode: int


@dataclass(frozen=True)
class DigitalPortMessage:
    """``(90|port) lsb7 msb1``: levels of the 8 pins ``8*port .. 8*port+7``.

    ``mask`` bit ``i`` is the level of pin ``8*port + i``.
    """

    port: int
    mask: int


@dataclass(frozen=True)
class SetDigitalPinValue:
    """``F5 pin value``."""

    pin: int
    value: int


@dataclass(frozen=True)
class Sysex:
    """Any other sysex message (command byte and raw 7-bit payload)."""

    command: int
    payload: bytes


FirmataMessage = Union[VersionQuery, VersionReport, FirmwareQuery, FirmwareReport,
                       SetPinMode, DigitalPortMessage, SetDigitalPinValue, Sysex]


# --------------------------------------------------------------------------- encoding
def _data_byte(value: int, what: str) -> int:
    if not 0 <= value <= 0x7F:
        raise ValueError(f"{what} {value} does not fit a 7-bit Firmata data byte (0..127)")
    return value


def encode_version_query() -> bytes:
    """``F9``."""
    return bytes([VERSION_REPORT])


def encode_version_report(major: int, minor: int) -> bytes:
    """``F9 major minor`` (what a board sends)."""
    return bytes([VERSION_REPORT, _data_byte(major, "major"), _data_byte(minor, "minor")])


def encode_firmware_query() -> bytes:
    """``F0 79 F7``."""
    return bytes([START_SYSEX, REPORT_FIRMWARE, END_SYSEX])


def encode_firmware_report(major: int, minor: int, name: str) -> bytes:
    """``F0 79 major minor <name as LSB,MSB 7-bit pairs> F7`` (what a board sends)."""
    body = bytearray([START_SYSEX, REPORT_FIRMWARE, _data_byte(major, "major"),
                      _data_byte(minor, "minor")])
    for ch in name.encode("ascii"):
        body += bytes([ch & 0x7F, (ch >> 7) & 0x7F])
    body.append(END_SYSEX)
    return bytes(body)


def encode_set_pin_mode(pin: int, mode: int = MODE_OUTPUT) -> bytes:
    """``F4 pin mode``; ``mode`` 0x01 is OUTPUT."""
    return bytes([SET_PIN_MODE, _data_byte(pin, "pin"), _data_byte(mode, "mode")])


def encode_digital_port(port: int, mask: int) -> bytes:
    """``(90|port) lsb7 msb1``: write the 8 pins of ``port`` at once.

    Parameters
    ----------
    port : int
        0..15; port ``p`` holds pins ``8p .. 8p+7``.
    mask : int
        0..255; bit ``i`` is the level of pin ``8p + i``.
    """
    if not 0 <= port <= MAX_PORT:
        raise ValueError(f"port {port} out of range 0..{MAX_PORT}")
    if not 0 <= mask <= 0xFF:
        raise ValueError(f"port mask {mask} out of range 0..255")
    return bytes([DIGITAL_MESSAGE | port, mask & 0x7F, (mask >> 7) & 0x01])


def encode_set_digital_pin(pin: int, value: int) -> bytes:
    """``F5 pin value``: write one pin (value 0 or 1)."""
    if value not in (0, 1):
        raise ValueError(f"pin value must be 0 or 1, got {value}")
    return bytes([SET_DIGITAL_PIN_VALUE, _data_byte(pin, "pin"), value])


def encode(message: FirmataMessage) -> bytes:
    """Bytes of any message this module knows (inverse of :class:`FirmataParser`)."""
    if isinstance(message, VersionQuery):
        return encode_version_query()
    if isinstance(message, VersionReport):
        return encode_version_report(message.major, message.minor)
    if isinstance(message, FirmwareQuery):
        return encode_firmware_query()
    if isinstance(message, FirmwareReport):
        return encode_firmware_report(message.major, message.minor, message.name)
    if isinstance(message, SetPinMode):
        return encode_set_pin_mode(message.pin, message.mode)
    if isinstance(message, DigitalPortMessage):
        return encode_digital_port(message.port, message.mask)
    if isinstance(message, SetDigitalPinValue):
        return encode_set_digital_pin(message.pin, message.value)
    if isinstance(message, Sysex):
        return bytes([START_SYSEX, _data_byte(message.command, "sysex command"),
                      *message.payload, END_SYSEX])
    raise TypeError(f"not a Firmata message: {message!r}")


# --------------------------------------------------------------------------- decoding
class FirmataParser:
    """Incremental decoder for a Firmata byte stream (either direction).

    Feed it whatever bytes arrive; it yields complete messages and silently skips
    bytes it cannot place (a data byte with no command, a command it does not
    know), exactly as a board resynchronises on the next command byte.

    Parameters
    ----------
    from_host : bool
        True to decode what a host sends (the board's side: ``F9`` alone is a
        version query), False to decode what a board sends (``F9`` takes two data
        bytes: a version report).

    Examples
    --------
    >>> list(FirmataParser(from_host=False).feed(bytes([0xF9, 2, 5])))
    [VersionReport(major=2, minor=5)]
    >>> list(FirmataParser(from_host=True).feed(bytes([0xF9])))
    [VersionQuery()]
    """

    #: Data bytes that follow each fixed-length command byte (high nibble for 0x90).
    _LENGTHS = {DIGITAL_MESSAGE: 2, SET_PIN_MODE: 2, SET_DIGITAL_PIN_VALUE: 2}

    def __init__(self, *, from_host: bool):
        # 0xF9 is a bare query host->board but carries two bytes board->host, and
        # a board must answer the query at once: so the direction decides.
        self.from_host = from_host
        self._command: int | None = None
        self._data = bytearray()
        self._sysex: bytearray | None = None
        self.skipped = 0  # bytes dropped while resynchronising (telemetry)

    def feed(self, data: bytes | Iterable[int]) -> Iterator[FirmataMessage]:
        """Consume ``data``; yield every message it completes."""
        for byte in data:
            yield from self._byte(byte)

    def _byte(self, byte: int) -> Iterator[FirmataMessage]:
        if self._sysex is not None:
            if byte == END_SYSEX:
                yield self._decode_sysex(bytes(self._sysex))
                self._sysex = None
            elif byte & 0x80:  # a command inside sysex: the sysex was truncated
                self.skipped += len(self._sysex) + 1
                self._sysex = None
                yield from self._byte(byte)
            else:
                self._sysex.append(byte)
            return
        if byte & 0x80:
            yield from self._command_byte(byte)
            return
        if self._command is None:
            self.skipped += 1
            return
        self._data.append(byte)
        if self._command == VERSION_REPORT:
            if len(self._data) == 2:
                yield VersionReport(self._data[0], self._data[1])
                self._reset()
            return
        base = self._command & 0xF0 if self._command & 0xF0 == DIGITAL_MESSAGE else self._command
        if len(self._data) == self._LENGTHS[base]:
            yield self._decode_fixed(self._command, bytes(self._data))
            self._reset()

    def _command_byte(self, byte: int) -> Iterator[FirmataMessage]:
        if self._command is not None:  # the previous command was cut short
            self.skipped += 1 + len(self._data)
        self._reset()
        if byte == START_SYSEX:
            self._sysex = bytearray()
        elif byte == VERSION_REPORT and self.from_host:
            yield VersionQuery()
        elif byte == VERSION_REPORT or byte in self._LENGTHS or byte & 0xF0 == DIGITAL_MESSAGE:
            self._command = byte
        else:
            self.skipped += 1

    def _reset(self) -> None:
        self._command = None
        self._data.clear()

    @staticmethod
    def _decode_fixed(command: int, data: bytes) -> FirmataMessage:
        if command & 0xF0 == DIGITAL_MESSAGE:
            return DigitalPortMessage(command & 0x0F, (data[0] & 0x7F) | ((data[1] & 0x01) << 7))
        if command == SET_PIN_MODE:
            return SetPinMode(data[0], data[1])
        return SetDigitalPinValue(data[0], data[1])

    @staticmethod
    def _decode_sysex(body: bytes) -> FirmataMessage:
        if not body:
            return Sysex(0, b"")
        command, payload = body[0], body[1:]
        if command == REPORT_FIRMWARE:
            if not payload:
                return FirmwareQuery()
            if len(payload) >= 2:
                name_bytes = payload[2:]
                chars = bytes((name_bytes[i] | (name_bytes[i + 1] << 7)) & 0xFF
                              for i in range(0, len(name_bytes) - 1, 2))
                return FirmwareReport(payload[0], payload[1], chars.decode("ascii", "replace"))
        return Sysex(command, payload)


def decode(data: bytes, *, from_host: bool) -> list[FirmataMessage]:
    """All complete messages in ``data`` (see :class:`FirmataParser` for ``from_host``)."""
    return list(FirmataParser(from_host=from_host).feed(data))


# --------------------------------------------------------------------------- port shadow
@dataclass
class PortShadow:
    """What the host believes every digital port holds.

    Firmata's digital message writes all 8 pins of a port at once, so changing one
    valve must resend the levels of its 7 neighbours: the shadow supplies them.
    Only pins the host owns (``pins``) are ever set HIGH; the others stay 0.
    """

    pins: frozenset[int] = frozenset()
    masks: dict[int, int] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for pin in self.pins:
            if not 0 <= pin <= MAX_PIN:
                raise ValueError(f"pin {pin} out of range 0..{MAX_PIN}")
        self.pins = frozenset(self.pins)
        for port in self.ports():
            self.masks.setdefault(port, 0)

    def ports(self) -> list[int]:
        """Ports that hold at least one owned pin, ascending."""
        return sorted({pin // 8 for pin in self.pins})

    def level(self, pin: int) -> int:
        """Shadowed level (0/1) of ``pin``."""
        return (self.masks.get(pin // 8, 0) >> (pin % 8)) & 1

    def set(self, pin: int, level: bool) -> int:
        """Set ``pin`` in the shadow; return its port (nothing is sent)."""
        if pin not in self.pins:
            raise ValueError(f"pin {pin} is not owned by this shadow (owned: {sorted(self.pins)})")
        port, bit = divmod(pin, 8)
        if level:
            self.masks[port] |= 1 << bit
        else:
            self.masks[port] &= ~(1 << bit) & 0xFF
        return port

    def message(self, port: int) -> bytes:
        """The digital port message that writes the shadowed ``port``."""
        return encode_digital_port(port, self.masks.get(port, 0))

    def clear(self) -> list[int]:
        """All owned pins LOW in the shadow; return the ports to resend."""
        for port in self.ports():
            self.masks[port] = 0
        return self.ports()
