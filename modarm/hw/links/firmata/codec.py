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
    analog message       (E0|pin) <lsb7> <msb7>    host -> board: a PWM pin's duty (mode 0x03);
                                                   board -> host: analog channel ``pin``'s counts
    extended analog      F0 6F <pin> <lsb7> <msb7> F7   a PWM duty on a pin above 15
    report analog        (C0|channel) <0|1>        the board pushes that analog channel's counts
    sampling interval    F0 7A <lsb7> <msb7> F7    ms between the board's analog reports
    capability query     F0 6B F7                 -> F0 6C {<mode> <resolution>}... 7F (per pin) F7
    analog mapping query F0 69 F7                 -> F0 6A <channel or 7F> (per pin) F7

An on/off valve is energised when its pin is HIGH; LOW vents it (normally-closed 3/2
valves, so a board that resets or loses power vents every muscle).  A proportional
valve is a PWM pin (duty 0 vents).

modarm's own sysex (``F0 0D <kind> <ASCII text> F7``, :data:`MODARM_SYSEX`) carries the
inputs StandardFirmata has no message for (an IMU, a length, an emulated plant's truth):

    inputs query         F0 0D 51 F7              ("Q") host -> board
    inputs report        F0 0D 49 <"I0,T0"> F7    ("I") board -> host: its extra inputs
    get readings         F0 0D 47 <"I0,T0"> F7    ("G") host -> board: the newest of these
    reading              F0 0D 52 <"t_us,input,age_us,values..."> F7   ("R") board -> host,
                                                  one per input asked, at once

The text of a reading is one input of the modarm line protocol's ``SENSE`` reply
(``lineproto.SenseReply``: the board's ``micros()`` when it answered, the input, how long
before that it was measured, its values with the same decimals).  The readings are
asked for, not pushed, so that each answer times the board's clock from both sides (the
request's and the reply's host times, as ``SENSE`` does); the analog channels are pushed
(``REPORT_ANALOG``), StandardFirmata's way, and carry no time.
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
ANALOG_MESSAGE = 0xE0
REPORT_ANALOG = 0xC0
SAMPLING_INTERVAL = 0x7A
CAPABILITY_QUERY = 0x6B
CAPABILITY_RESPONSE = 0x6C
ANALOG_MAPPING_QUERY = 0x69
ANALOG_MAPPING_RESPONSE = 0x6A
EXTENDED_ANALOG = 0x6F

MODE_INPUT = 0x00
MODE_OUTPUT = 0x01
MODE_ANALOG = 0x02
MODE_PWM = 0x03

#: modarm's sysex command.  Firmata leaves 0x01..0x0F to user-defined commands (0x00
#: prefixes an extended id), so no Firmata feature takes it and StandardFirmata ignores
#: it; 0x0D is otherwise an arbitrary pick in that range.
MODARM_SYSEX = 0x0D
#: its kinds (the first payload byte, an ASCII letter)
MODARM_QUERY, MODARM_INPUTS, MODARM_GET, MODARM_READING = b"Q", b"I", b"G", b"R"

#: a pin's entry in the analog mapping response when it is not an analog input
NOT_ANALOG = 0x7F
#: the longest sysex StandardFirmata receives (its MAX_DATA_BYTES), command byte included
MAX_SYSEX_TO_BOARD = 64
#: StandardFirmata's PWM resolution (8 bits) and the analog message's 14-bit range
PWM_MAX = 255
MAX_14BIT = 0x3FFF

#: Firmata pin numbers are 7-bit data bytes; ports are the low nibble of 0x90.
MAX_PIN = 127
MAX_PORT = 15


#: the boards modarm knows by their number of digital pins: the PWM pins, and the pin of
#: analog channel 0 with the number of channels (A0.. are also digital pins)
BOARDS = {20: ("an Uno or a Nano", (3, 5, 6, 9, 10, 11), 14, 6),
          70: ("a Mega 2560", (*range(2, 14), 44, 45, 46), 54, 16)}


def board_layout(pins: int) -> tuple[str, tuple[int, ...] | None, dict[int, int]]:
    """``(what, pwm_pins, {analog channel: pin})`` of a board with ``pins`` digital pins;
    ``pwm_pins`` None when modarm does not know the board (the board's capability
    response says)."""
    if pins not in BOARDS:
        return f"a {pins}-pin board", None, {}
    what, pwm, first, n = BOARDS[pins]
    return what, pwm, {ch: first + ch for ch in range(n)}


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
class AnalogMessage:
    """``(E0|pin) lsb7 msb7``: a 14-bit value.  Host to board: the duty of PWM pin
    ``pin`` (0..255); board to host: the counts of analog channel ``pin`` (A<pin>)."""

    pin: int
    value: int


@dataclass(frozen=True)
class ExtendedAnalog:
    """``F0 6F pin lsb7 msb7 F7``: an analog (PWM) write to any pin, also above 15."""

    pin: int
    value: int


@dataclass(frozen=True)
class ReportAnalog:
    """``(C0|channel) 0|1``: stop or start pushing analog channel ``channel``."""

    channel: int
    enable: int


@dataclass(frozen=True)
class SamplingInterval:
    """``F0 7A lsb7 msb7 F7``: ms between the board's analog reports."""

    ms: int


@dataclass(frozen=True)
class CapabilityQuery:
    """``F0 6B F7``."""


@dataclass(frozen=True)
class CapabilityResponse:
    """``F0 6C {mode resolution}... 7F ... F7``: per pin, its modes and their resolution
    in bits (``pins[i]`` is pin ``i``'s ``{mode: bits}``)."""

    pins: tuple[tuple[tuple[int, int], ...], ...]

    def pins_with(self, mode: int) -> tuple[int, ...]:
        return tuple(i for i, modes in enumerate(self.pins) if any(m == mode for m, _ in modes))


@dataclass(frozen=True)
class AnalogMappingQuery:
    """``F0 69 F7``."""


@dataclass(frozen=True)
class AnalogMappingResponse:
    """``F0 6A <channel or 7F per pin> F7``: ``channels[i]`` is the analog channel of pin
    ``i`` or None."""

    channels: tuple[int | None, ...]

    def analog_pins(self) -> dict[int, int]:
        """Analog channel -> pin."""
        return {ch: pin for pin, ch in enumerate(self.channels) if ch is not None}


@dataclass(frozen=True)
class ModarmSysex:
    """modarm's sysex: ``F0 0D <kind> <text> F7`` (module docstring); ``kind`` one of
    :data:`MODARM_QUERY` ... as bytes, ``text`` ASCII."""

    kind: bytes
    text: str = ""


@dataclass(frozen=True)
class Sysex:
    """Any other sysex message (command byte and raw 7-bit payload)."""

    command: int
    payload: bytes


FirmataMessage = Union[VersionQuery, VersionReport, FirmwareQuery, FirmwareReport,
                       SetPinMode, DigitalPortMessage, SetDigitalPinValue, AnalogMessage,
                       ExtendedAnalog, ReportAnalog, SamplingInterval, CapabilityQuery,
                       CapabilityResponse, AnalogMappingQuery, AnalogMappingResponse,
                       ModarmSysex, Sysex]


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


def _14bit(value: int, what: str) -> bytes:
    if not 0 <= value <= MAX_14BIT:
        raise ValueError(f"{what} {value} out of range 0..{MAX_14BIT}")
    return bytes([value & 0x7F, (value >> 7) & 0x7F])


def encode_analog_message(pin: int, value: int) -> bytes:
    """``(E0|pin) lsb7 msb7``: a PWM duty (host) or an analog channel's counts (board);
    ``pin`` 0..15."""
    if not 0 <= pin <= 15:
        raise ValueError(f"analog message pin {pin} out of range 0..15 (use extended analog)")
    return bytes([ANALOG_MESSAGE | pin]) + _14bit(value, "analog value")


def encode_extended_analog(pin: int, value: int) -> bytes:
    """``F0 6F pin lsb7 msb7 F7``."""
    return (bytes([START_SYSEX, EXTENDED_ANALOG, _data_byte(pin, "pin")])
            + _14bit(value, "analog value") + bytes([END_SYSEX]))


def encode_pwm(pin: int, duty: int) -> bytes:
    """A PWM pin's duty 0..255: the analog message for pins 0..15, else extended analog."""
    if not 0 <= duty <= PWM_MAX:
        raise ValueError(f"PWM duty {duty} out of range 0..{PWM_MAX}")
    return encode_analog_message(pin, duty) if pin <= 15 else encode_extended_analog(pin, duty)


def encode_report_analog(channel: int, enable: bool) -> bytes:
    """``(C0|channel) 0|1``; ``channel`` 0..15 (A0..A15)."""
    if not 0 <= channel <= 15:
        raise ValueError(f"analog channel {channel} out of range 0..15")
    return bytes([REPORT_ANALOG | channel, int(bool(enable))])


def encode_sampling_interval(ms: int) -> bytes:
    """``F0 7A lsb7 msb7 F7``: ms between analog reports (1..16383)."""
    if not 1 <= ms <= MAX_14BIT:
        raise ValueError(f"sampling interval {ms} ms out of range 1..{MAX_14BIT}")
    return bytes([START_SYSEX, SAMPLING_INTERVAL]) + _14bit(ms, "interval") + bytes([END_SYSEX])


def encode_capability_query() -> bytes:
    """``F0 6B F7``."""
    return bytes([START_SYSEX, CAPABILITY_QUERY, END_SYSEX])


def encode_capability_response(pins) -> bytes:
    """What a board sends: ``pins[i]`` is pin ``i``'s ``(mode, resolution)`` pairs."""
    body = bytearray([START_SYSEX, CAPABILITY_RESPONSE])
    for modes in pins:
        for mode, bits in modes:
            body += bytes([_data_byte(mode, "mode"), _data_byte(bits, "resolution")])
        body.append(NOT_ANALOG)
    body.append(END_SYSEX)
    return bytes(body)


def encode_analog_mapping_query() -> bytes:
    """``F0 69 F7``."""
    return bytes([START_SYSEX, ANALOG_MAPPING_QUERY, END_SYSEX])


def encode_analog_mapping_response(channels) -> bytes:
    """What a board sends: per pin its analog channel, or None."""
    return bytes([START_SYSEX, ANALOG_MAPPING_RESPONSE,
                  *(NOT_ANALOG if c is None else _data_byte(c, "channel") for c in channels),
                  END_SYSEX])


def encode_modarm(kind: bytes, text: str = "") -> bytes:
    """``F0 0D <kind> <text> F7`` (text 7-bit ASCII, no control bytes)."""
    if kind not in (MODARM_QUERY, MODARM_INPUTS, MODARM_GET, MODARM_READING):
        raise ValueError(f"not a modarm sysex kind: {kind!r}")
    data = text.encode("ascii", "replace")
    if not text.isascii() or any(not 0x20 <= b < 0x7F for b in data):
        raise ValueError(f"modarm sysex text must be printable ASCII, got {text!r}")
    return bytes([START_SYSEX, MODARM_SYSEX]) + kind + data + bytes([END_SYSEX])


def reading_text(t_us: int, name: str, age_us: int, values) -> str:
    """A reading's text, ``t_us,input,age_us,values...`` (one input of a SENSE reply)."""
    from modarm.hw.links.modarm.lineproto import SenseReply
    return ",".join(SenseReply(t_us, ((name, int(age_us), tuple(values)),)).args())


def parse_reading(text: str) -> tuple[int, str, int, tuple[float, ...]]:
    """``(t_us, input, age_us, values)`` of a reading's text; ValueError when malformed
    (not exactly one input with its number of values)."""
    from modarm.hw.links.modarm.lineproto import SenseReply
    reply = SenseReply.from_args(tuple(text.split(",")))
    if len(reply.readings) != 1:
        raise ValueError(f"a reading carries one input, got {len(reply.readings)}")
    name, age, values = reply.readings[0]
    return reply.t_us, name, age, values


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
    if isinstance(message, AnalogMessage):
        return encode_analog_message(message.pin, message.value)
    if isinstance(message, ExtendedAnalog):
        return encode_extended_analog(message.pin, message.value)
    if isinstance(message, ReportAnalog):
        return encode_report_analog(message.channel, message.enable)
    if isinstance(message, SamplingInterval):
        return encode_sampling_interval(message.ms)
    if isinstance(message, CapabilityQuery):
        return encode_capability_query()
    if isinstance(message, CapabilityResponse):
        return encode_capability_response(message.pins)
    if isinstance(message, AnalogMappingQuery):
        return encode_analog_mapping_query()
    if isinstance(message, AnalogMappingResponse):
        return encode_analog_mapping_response(message.channels)
    if isinstance(message, ModarmSysex):
        return encode_modarm(message.kind, message.text)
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

    #: Data bytes that follow each fixed-length command byte
    _LENGTHS = {SET_PIN_MODE: 2, SET_DIGITAL_PIN_VALUE: 2}
    #: ... and each command whose low nibble is a port, pin or channel
    _NIBBLE = {DIGITAL_MESSAGE: 2, ANALOG_MESSAGE: 2, REPORT_ANALOG: 1}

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
        nibble = self._command & 0xF0
        need = self._NIBBLE[nibble] if nibble in self._NIBBLE else self._LENGTHS[self._command]
        if len(self._data) == need:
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
        elif byte == VERSION_REPORT or byte in self._LENGTHS or byte & 0xF0 in self._NIBBLE:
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
        if command & 0xF0 == ANALOG_MESSAGE:
            return AnalogMessage(command & 0x0F, data[0] | (data[1] << 7))
        if command & 0xF0 == REPORT_ANALOG:
            return ReportAnalog(command & 0x0F, data[0])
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
        if command == CAPABILITY_QUERY and not payload:
            return CapabilityQuery()
        if command == ANALOG_MAPPING_QUERY and not payload:
            return AnalogMappingQuery()
        if command == CAPABILITY_RESPONSE:
            pins, modes = [], []
            i = 0
            while i < len(payload):
                if payload[i] == NOT_ANALOG:
                    pins.append(tuple(modes))
                    modes = []
                    i += 1
                elif i + 1 < len(payload):
                    modes.append((payload[i], payload[i + 1]))
                    i += 2
                else:
                    break
            return CapabilityResponse(tuple(pins))
        if command == ANALOG_MAPPING_RESPONSE:
            return AnalogMappingResponse(tuple(None if c == NOT_ANALOG else c for c in payload))
        if command == SAMPLING_INTERVAL and len(payload) == 2:
            return SamplingInterval(payload[0] | (payload[1] << 7))
        if command == EXTENDED_ANALOG and len(payload) >= 2:
            value = sum(b << (7 * k) for k, b in enumerate(payload[1:]))
            return ExtendedAnalog(payload[0], value)
        if command == MODARM_SYSEX and payload[:1] in (MODARM_QUERY, MODARM_INPUTS,
                                                       MODARM_GET, MODARM_READING):
            return ModarmSysex(bytes(payload[:1]), payload[1:].decode("ascii", "replace"))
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
