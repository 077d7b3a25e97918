"""modarm's own line protocol for custom valve controllers (spec: ``docs/protocol.md``).

One frame per ASCII line::

    $<seq>,<CMD>[,<arg>...]*<CC>\\n

``seq`` is a decimal 0..255 that the reply repeats, ``CC`` two upper-case hex
digits of CRC-8 (polynomial 0x07, init 0x00, no reflection, no final XOR:
"CRC-8/SMBUS", check value ``crc8(b"123456789") == 0xF4``) over every byte
strictly between ``$`` and ``*``.

The encode/parse functions are pure; :class:`LineSession` adds the host side
(sequence numbers, ACK wait, retries) over any object with ``read(n)``,
``write(data)`` and, optionally, ``in_waiting`` (a pyserial ``Serial`` whose read
timeout is short, a few ms: it is the polling slice of every wait).
"""
from __future__ import annotations

import math
import re
import time
from dataclasses import dataclass
from typing import Callable, Iterable, Iterator, Mapping, Protocol

from modarm.errors import HardwareError
from modarm.hw.link import LinkLostError  # raised by LineSession (the one for every link)

#: the newest version this side speaks; a host offers it and negotiates down (docs/protocol.md)
PROTOCOL_VERSION = 2
VERSIONS = (1, 2)
SEQ_MODULO = 256
MAX_LINE = 96  # bytes, '$' to '\n' inclusive; longer lines are discarded whole (version 1)
#: version 2: a SENSE reply may be this long (a version-2 receiver keeps lines up to it)
MAX_LINE_V2 = 192
#: a controller's microsecond clock wraps here (an Arduino's ``micros()``)
CLOCK_MODULO_US = 1 << 32

# Host -> controller commands.
HELLO, SET, PSET, VENT, HB, READ, SENSE = "HELLO", "SET", "PSET", "VENT", "HB", "READ", "SENSE"
COMMANDS = (HELLO, SET, PSET, VENT, HB, READ, SENSE)
# Controller -> host replies.
ACK, NAK = "ACK", "NAK"
# NAK reasons.  Only CRC is transient (the host retries); the rest are refusals.
NAK_CRC, NAK_SYNTAX, NAK_CMD, NAK_ARG, NAK_CHAN, NAK_NOHELLO, NAK_WDT = (
    "CRC", "SYNTAX", "CMD", "ARG", "CHAN", "NOHELLO", "WDT")

DEFAULT_WATCHDOG_MS = 500
MIN_WATCHDOG_MS, MAX_WATCHDOG_MS = 50, 10_000

_TOKEN = re.compile(rb"[A-Za-z0-9.+\-]+")
_COMMAND = re.compile(rb"[A-Z]+")
_SEQ = re.compile(rb"0|[1-9][0-9]{0,2}")
_HEX2 = re.compile(rb"[0-9A-F]{2}")


# --------------------------------------------------------------------------- CRC
def _crc8_table(poly: int) -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ poly) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table.append(crc)
    return tuple(table)


_CRC8_TABLE = _crc8_table(0x07)


def crc8(data: bytes) -> int:
    """CRC-8/SMBUS of ``data``: poly 0x07, init 0x00, MSB first, no final XOR.

    >>> hex(crc8(b"123456789"))
    '0xf4'
    """
    crc = 0
    for byte in data:
        crc = _CRC8_TABLE[crc ^ byte]
    return crc


# --------------------------------------------------------------------------- frames
@dataclass(frozen=True)
class Frame:
    """One decoded line: ``seq`` 0..255, ``command`` (``SET``, ``ACK`` ...) and text args."""

    seq: int
    command: str
    args: tuple[str, ...] = ()


class FrameError(ValueError):
    """A line that is not a valid frame.

    ``reason`` is ``"CRC"`` (well formed, wrong checksum) or ``"SYNTAX"``; ``seq``
    is the sequence number when it could still be read (a NAK can carry it).
    """

    def __init__(self, reason: str, message: str, seq: int | None = None):
        super().__init__(message)
        self.reason, self.seq = reason, seq


def encode_frame(seq: int, command: str, *args: object, max_line: int = MAX_LINE) -> bytes:
    """Bytes of one frame, ``\\n`` included.

    Parameters
    ----------
    seq : int
        0..255.
    command : str
        Upper-case letters (``SET``, ``ACK`` ...).
    *args
        Each ``str(arg)`` must be made of ``A-Z a-z 0-9 . + -``.

    Examples
    --------
    >>> encode_frame(1, "HELLO", 1, 500)
    b'$1,HELLO,1,500*B3\\n'
    """
    if not 0 <= seq < SEQ_MODULO:
        raise ValueError(f"seq {seq} out of range 0..{SEQ_MODULO - 1}")
    fields = [command.encode("ascii"), *(str(a).encode("ascii") for a in args)]
    if not _COMMAND.fullmatch(fields[0]) or not all(_TOKEN.fullmatch(f) for f in fields[1:]):
        raise ValueError(f"bad command or argument in {command} {args} "
                         "(allowed: A-Z a-z 0-9 . + -)")
    body = b",".join([str(seq).encode("ascii"), *fields])
    line = b"$" + body + b"*%02X\n" % crc8(body)
    if len(line) > max_line:
        raise ValueError(f"frame of {len(line)} bytes exceeds {max_line}")
    return line


def parse_frame(line: bytes) -> Frame:
    """Decode one line (with or without its ``\\r\\n``/``\\n``).

    Raises
    ------
    FrameError
        ``reason == "CRC"`` when the checksum does not match, else ``"SYNTAX"``.
    """
    text = line.rstrip(b"\r\n")
    if not text.startswith(b"$") or len(text) < 4 or text[-3:-2] != b"*":
        raise FrameError(NAK_SYNTAX, f"not a $...*CC frame: {line!r}")
    body, check = text[1:-3], text[-2:]
    fields = body.split(b",")
    seq = int(fields[0]) if _SEQ.fullmatch(fields[0]) and int(fields[0]) < SEQ_MODULO else None
    if not _HEX2.fullmatch(check):
        # Upper case only: accepting 'a'-'f' too would let a flip of bit 5 in the
        # checksum ('A' -> 'a') pass unnoticed.
        raise FrameError(NAK_SYNTAX, f"checksum {check!r} is not two upper-case hex digits",
                         seq)
    expected = int(check, 16)
    if crc8(body) != expected:
        raise FrameError(NAK_CRC, f"CRC {crc8(body):02X} != {check.decode('ascii', 'replace')} "
                         f"in {line!r}", seq)
    if seq is None or len(fields) < 2 or not _COMMAND.fullmatch(fields[1]):
        raise FrameError(NAK_SYNTAX, f"bad sequence number or command in {line!r}", seq)
    if not all(_TOKEN.fullmatch(f) for f in fields[2:]):
        raise FrameError(NAK_SYNTAX, f"bad argument in {line!r}", seq)
    return Frame(seq, fields[1].decode(), tuple(f.decode() for f in fields[2:]))


class LineSplitter:
    """Cut a byte stream into lines; drop over-long lines whole.

    A line is everything up to and including ``\\n``.  Bytes before a line's
    ``$`` (line noise) stay in the line so that the parser reports them.
    """

    def __init__(self, max_line: int = MAX_LINE):
        self.max_line = max_line
        self._buf = bytearray()
        self._overflow = False
        self.dropped = 0  # over-long lines thrown away

    def feed(self, data: bytes) -> Iterator[bytes]:
        """Consume ``data``; yield each complete line."""
        self._buf += data
        while (end := self._buf.find(b"\n")) >= 0:
            line = bytes(self._buf[:end + 1])
            del self._buf[:end + 1]
            if self._overflow or len(line) > self.max_line:
                self._overflow = False
                self.dropped += 1
                continue
            yield line
        if len(self._buf) > self.max_line:
            # Keep memory bounded; the rest of this line is dropped at its '\n'.
            self._buf.clear()
            self._overflow = True

    def pending(self) -> bytes:
        """Bytes of an unfinished line (and forget them)."""
        rest = bytes(self._buf)
        self._buf.clear()
        return rest


# --------------------------------------------------------------------------- arguments
def kpa_from_mpa(pressure_mpa: float) -> int:
    """Set-point in whole kPa (the wire unit of ``PSET``)."""
    return int(round(pressure_mpa * 1000.0))


def pairs(args: Iterable[str]) -> list[tuple[str, str]]:
    """``a,b,c,d`` -> ``[(a, b), (c, d)]``; raises ValueError on an odd count."""
    args = list(args)
    if len(args) % 2:
        raise ValueError(f"expected channel/value pairs, got {len(args)} arguments")
    return list(zip(args[0::2], args[1::2]))


@dataclass(frozen=True)
class HelloReply:
    """What a controller says about itself in its ``ACK`` to ``HELLO``.

    ``version`` the protocol version of the session (the lower of the host's and the
    controller's); ``channels`` valid channels are ``0 .. channels-1``; ``proportional``
    it accepts ``PSET``; ``readback`` it answers ``READ`` with measured pressures;
    ``inputs`` (version 2) the sensor inputs it answers ``SENSE`` for (``I0``, ``A2``
    ...; see :mod:`modarm.hw.sensing`).
    """

    version: int
    channels: int
    proportional: bool
    readback: bool
    inputs: tuple[str, ...] = ()

    @classmethod
    def from_args(cls, args: tuple[str, ...]) -> "HelloReply":
        from modarm.hw.sensing import parse_input
        if len(args) < 3 or (args[0] == "1" and len(args) != 3):
            raise ValueError(f"HELLO reply needs version,channels,features; got {args}")
        features = "" if args[2] == "-" else args[2]
        inputs = tuple(args[3:])
        for token in inputs:
            parse_input(token)
        if inputs and "S" not in features:
            raise ValueError(f"HELLO reply lists inputs {','.join(inputs)} without feature S")
        return cls(int(args[0]), int(args[1]), "P" in features, "R" in features, inputs)

    @property
    def senses(self) -> bool:
        return self.version >= 2 and bool(self.inputs)

    def args(self) -> tuple[str, ...]:
        features = ("P" if self.proportional else "") + ("R" if self.readback else "")
        if self.version >= 2 and self.inputs:
            features += "S"
            return (str(self.version), str(self.channels), features, *self.inputs)
        return str(self.version), str(self.channels), features or "-"


@dataclass(frozen=True)
class SenseReply:
    """A ``SENSE`` ACK: the controller's clock when it answered, and per input the
    values and how long before that they were measured.

    Wire form (after ``ACK``): ``<t_us>`` then, per input, ``<input>,<age_us>,<value>...``
    with as many values as the input's kind carries (``I``: 7, ``A``/``L``: 1, ``T``: 4).
    """

    t_us: int
    readings: tuple[tuple[str, int, tuple[float, ...]], ...]

    @classmethod
    def from_args(cls, args: tuple[str, ...]) -> "SenseReply":
        from modarm.hw.sensing import values_of
        if not args:
            raise ValueError("SENSE reply has no controller time")
        t_us = int(args[0])
        if not 0 <= t_us < CLOCK_MODULO_US:
            raise ValueError(f"controller time {t_us} us out of range")
        out, k = [], 1
        while k < len(args):
            name = args[k]
            n = values_of(name)
            if k + 2 + n > len(args):
                raise ValueError(f"input {name} needs its age and {n} values")
            age = int(args[k + 1])
            if age < 0:
                raise ValueError(f"input {name}: negative age {age} us")
            out.append((name, age, tuple(float(v) for v in args[k + 2:k + 2 + n])))
            k += 2 + n
        return cls(t_us, tuple(out))

    def args(self) -> tuple[str, ...]:
        out = [str(self.t_us)]
        for name, age, values in self.readings:
            out += [name, str(int(age)), *(format_value(name, v, i) for i, v in enumerate(values))]
        return tuple(out)


#: decimals per input kind on the wire: quaternion components 5, rates 2 (deg/s),
#: counts 0, lengths 2 (mm), truth 3
_DECIMALS = {"I": (5, 5, 5, 5, 2, 2, 2), "A": (0,), "L": (2,), "T": (3, 3, 3, 3)}
#: the longest a reading of each kind takes in a SENSE reply, with its commas (bytes)
READING_BYTES = {"I": 4 + 11 + 4 * 9 + 3 * 10, "A": 4 + 11 + 7, "L": 4 + 11 + 10,
                 "T": 4 + 11 + 4 * 12}


def format_value(name: str, value: float, index: int = 0) -> str:
    """One value of input ``name`` as its wire token (``nan`` for not-a-number)."""
    if not math.isfinite(value):
        return "nan"
    return f"{value:.{_DECIMALS[name[0]][min(index, len(_DECIMALS[name[0]]) - 1)]}f}"


def sense_groups(inputs: Iterable[str]) -> list[tuple[str, ...]]:
    """The inputs in SENSE requests whose replies fit ``MAX_LINE_V2``."""
    budget = MAX_LINE_V2 - len("$255,ACK,4294967295*CC\n")
    groups, current, used = [], [], 0
    for name in inputs:
        n = READING_BYTES[name[0]]
        if current and used + n > budget:
            groups.append(tuple(current))
            current, used = [], 0
        current.append(name)
        used += n
    if current:
        groups.append(tuple(current))
    return groups


# --------------------------------------------------------------------------- host session
class Port(Protocol):
    """What :class:`LineSession` needs from a serial port."""

    def read(self, size: int = 1) -> bytes: ...

    def write(self, data: bytes) -> int | None: ...


IoCallback = Callable[[str, bytes, str], None]


class NoReplyError(HardwareError):
    """No valid reply after every retry of the budget (``why``: the last attempt's
    ``"timeout"``, ``"corrupted reply"`` ...)."""

    def __init__(self, message: str, why: str = ""):
        super().__init__(message)
        self.why = why


class RefusedError(HardwareError):
    """The controller answered NAK (not a transient CRC error)."""

    def __init__(self, message: str, reason: str):
        super().__init__(message)
        self.reason = reason


@dataclass
class _Outstanding:
    """A request sent without waiting (:meth:`LineSession.send`), not yet answered."""

    command: str
    frame: bytes
    attempt: int      # 0: the first
    sent_s: float     # the latest attempt, clock s


class LineSession:
    """Host side of the protocol: numbering, ACK wait, retries, logging.

    Two ways to ask: :meth:`request` waits for its ACK (a valve command: the next step
    needs it confirmed), :meth:`send` does not (a heartbeat, a pressure reading: nothing
    waits for their answer, so a slow controller must not hold up the next deadline);
    :meth:`service` then takes their answers in (:attr:`answers`), retries them on the
    same budget and raises the same errors.

    Parameters
    ----------
    port : Port
        An open port; its read timeout is the polling slice (keep it a few ms).
    reply_timeout_s : float, s
        How long one attempt waits for its ACK/NAK.
    retries : int
        Extra attempts after the first (the retry budget); a retry reuses the seq,
        so a late ACK of an earlier attempt still completes the request.
    on_io : callable(direction, data, note), optional
        Receives every frame written (``"tx"``) and every line read (``"rx"``).
    clock : callable, s
        Monotonic clock (injectable for tests).
    """

    def __init__(self, port: Port, *, reply_timeout_s: float = 0.05, retries: int = 3,
                 on_io: IoCallback | None = None, clock: Callable[[], float] = time.monotonic,
                 first_seq: int = 0):
        if reply_timeout_s <= 0 or retries < 0:
            raise ValueError("reply_timeout_s must be > 0 and retries >= 0")
        self.port = port
        self.reply_timeout_s, self.retries = reply_timeout_s, retries
        self.on_io = on_io or (lambda direction, data, note: None)
        self.clock = clock
        self._seq = first_seq % SEQ_MODULO
        self._lines = LineSplitter(MAX_LINE_V2)   # a version-2 SENSE reply may be long
        self.last_tx_s = float("-inf")  # monotonic time of the last frame written
        self.retries_used = 0            # total over the session (telemetry)
        #: requests sent by :meth:`send` and not yet answered, by seq
        self.outstanding: dict[int, _Outstanding] = {}
        #: the ACKs of requests sent by :meth:`send`, by seq (the caller pops them)
        self.answers: dict[int, Frame] = {}
        #: when each of :attr:`answers` was asked and read, clock s: ``(sent, received)``;
        #: ``sent`` is None when the answer came after a retry (which attempt it answers
        #: is unknown, so its round trip says nothing about the link)
        self.answer_times: dict[int, tuple[float | None, float]] = {}

    # -- raw I/O
    def _write(self, data: bytes, note: str) -> None:
        try:
            # No flush(): on POSIX pyserial it is tcdrain(), which waits for the far
            # end to read; write() has already handed every byte to the OS.
            self.port.write(data)
        except OSError as exc:  # pyserial's SerialException is an OSError
            raise LinkLostError(f"serial link lost while writing {note}: {exc}") from exc
        self.last_tx_s = self.clock()
        self.on_io("tx", data, note)

    def _read_chunk(self, block: bool) -> bytes:
        try:
            waiting = getattr(self.port, "in_waiting", 0)
            if waiting:
                return self.port.read(waiting)
            return self.port.read(1) if block else b""
        except OSError as exc:
            raise LinkLostError(f"serial link lost while reading: {exc}") from exc

    def drain(self) -> list[Frame]:
        """Read what is waiting without blocking; log it; take in the answers of
        outstanding requests (:meth:`send`); return the valid frames."""
        frames = []
        for line in self._lines.feed(self._read_chunk(block=False)):
            frame = self._log_line(line, "unsolicited")
            if frame is not None:
                self._take_answer(frame)
                frames.append(frame)
        return frames

    def wait_a_little(self) -> None:
        """Block for one polling slice (the port's read timeout) or until a byte comes;
        take in what arrived, as :meth:`drain` does."""
        for line in self._lines.feed(self._read_chunk(block=True)):
            frame = self._log_line(line, "unsolicited")
            if frame is not None:
                self._take_answer(frame)

    def send(self, command: str, *args: object) -> int:
        """Send one command without waiting for its ACK; return its seq.

        Its ACK arrives in :attr:`answers` when :meth:`service` (or a later
        :meth:`request`) reads it."""
        seq = self._seq
        self._seq = (self._seq + 1) % SEQ_MODULO
        frame = encode_frame(seq, command, *args)
        self._write(frame, f"{command} seq={seq}")
        self.outstanding[seq] = _Outstanding(command, frame, 0, self.clock())
        return seq

    def service(self) -> None:
        """Read what arrived (no blocking); retry an outstanding request whose attempt
        timed out, within the budget.

        Raises
        ------
        NoReplyError
            An outstanding request was not acknowledged after ``1 + retries`` attempts.
        RefusedError
            One was refused (NAK other than CRC)."""
        self.drain()
        now = self.clock()
        for seq, req in list(self.outstanding.items()):
            if now - req.sent_s >= self.reply_timeout_s:
                self._retry(seq, req, "timeout")

    def _retry(self, seq: int, req: _Outstanding, why: str) -> None:
        if req.attempt >= self.retries:
            del self.outstanding[seq]
            raise NoReplyError(self._no_reply(req.command, seq, why), why)
        req.attempt += 1
        self.retries_used += 1
        self._write(req.frame, f"{req.command} seq={seq} retry {req.attempt}")
        req.sent_s = self.clock()

    def _take_answer(self, frame: Frame) -> None:
        """A reply to an outstanding request completes it (ACK), retries it (NAK CRC) or
        refuses it (any other NAK)."""
        req = self.outstanding.get(frame.seq)
        if req is None or frame.command not in (ACK, NAK):
            return
        if frame.command == ACK:
            del self.outstanding[frame.seq]
            self.answers[frame.seq] = frame
            self.answer_times[frame.seq] = (req.sent_s if req.attempt == 0 else None,
                                            self.clock())
            return
        reason = frame.args[0] if frame.args else "?"
        if reason == NAK_CRC:
            self._retry(frame.seq, req, "controller saw a bad CRC")
            return
        del self.outstanding[frame.seq]
        raise RefusedError(f"controller refused {req.command} (seq {frame.seq}): NAK {reason}"
                           + _NAK_HINTS.get(reason, ""), reason)

    def _no_reply(self, command: str, seq: int, why: str) -> str:
        return (f"controller did not acknowledge {command} (seq {seq}) after {self.retries + 1} "
                f"attempts of {self.reply_timeout_s * 1000:.0f} ms each (last: {why}); "
                "check the cable, the baud rate and the controller firmware")

    def _log_line(self, line: bytes, context: str) -> Frame | None:
        try:
            frame = parse_frame(line)
        except FrameError as exc:
            self.on_io("rx", line, f"{context}: invalid ({exc.reason}), ignored")
            return None
        self.on_io("rx", line, f"{frame.command} seq={frame.seq}"
                   + (f" {','.join(frame.args)}" if frame.args else ""))
        return frame

    def flush_pending(self) -> None:
        """Log the bytes of an unfinished line (call before closing)."""
        rest = self._lines.pending()
        if rest:
            self.on_io("rx", rest, "incomplete line at close")

    # -- requests
    def request(self, command: str, *args: object) -> Frame:
        """Send one command, wait for its ACK, retry within the budget.

        Returns
        -------
        Frame
            The ACK (its ``args`` carry any reply data).

        Raises
        ------
        RefusedError
            NAK other than CRC.
        NoReplyError
            No valid ACK after ``1 + retries`` attempts.
        LinkLostError
            The port failed.
        """
        seq = self._seq
        self._seq = (self._seq + 1) % SEQ_MODULO
        frame = encode_frame(seq, command, *args)
        why = "no reply"
        for attempt in range(self.retries + 1):
            if attempt:
                self.retries_used += 1
            note = f"{command} seq={seq}" + (f" retry {attempt}" if attempt else "")
            self._write(frame, note)
            reply, why = self._await(seq, command)
            if reply is not None:
                return reply
        raise NoReplyError(self._no_reply(command, seq, why), why)

    def _await(self, seq: int, command: str) -> tuple[Frame | None, str]:
        """Wait for the reply to ``seq``: (ACK frame, "") or (None, why to retry)."""
        deadline = self.clock() + self.reply_timeout_s
        while True:
            for line in self._lines.feed(self._read_chunk(block=True)):
                frame = self._log_line(line, f"awaiting {command} seq={seq}")
                if frame is None:
                    # Likely our own reply, garbled: retrying now is faster than
                    # waiting out the timeout, and every command is idempotent.
                    return None, "corrupted reply"
                if frame.seq != seq or frame.command not in (ACK, NAK):
                    self._take_answer(frame)   # an outstanding request's, or a late one
                    continue
                if frame.command == ACK:
                    return frame, ""
                reason = frame.args[0] if frame.args else "?"
                if reason == NAK_CRC:
                    return None, "controller saw a bad CRC"
                raise RefusedError(f"controller refused {command} (seq {seq}): NAK {reason}"
                                   + _NAK_HINTS.get(reason, ""), reason)
            if self.clock() >= deadline:
                return None, "timeout"

    # -- commands
    def hello(self, watchdog_ms: int = DEFAULT_WATCHDOG_MS,
              version: int = PROTOCOL_VERSION) -> HelloReply:
        """Start a session: the controller vents everything and arms its watchdog.

        Offers ``version``; a controller that refuses it (``NAK,ARG``: a version-1
        controller knows only 1) is offered the next lower one, down to 1, so a newer
        host drives an older controller unchanged."""
        if not MIN_WATCHDOG_MS <= watchdog_ms <= MAX_WATCHDOG_MS:
            raise ValueError(f"watchdog {watchdog_ms} ms outside "
                             f"{MIN_WATCHDOG_MS}..{MAX_WATCHDOG_MS} ms")
        while True:
            try:
                reply = self.request(HELLO, version, int(watchdog_ms))
                break
            except RefusedError as exc:
                if exc.reason != NAK_ARG or version <= min(VERSIONS):
                    raise
                version -= 1
        try:
            hello = HelloReply.from_args(reply.args)
        except ValueError as exc:
            raise HardwareError(f"controller sent a malformed HELLO reply: {exc}") from exc
        if hello.version != version:
            raise HardwareError(f"controller answered HELLO version {version} with version "
                                f"{hello.version}")
        return hello

    def set_valves(self, levels: Mapping[int, bool]) -> None:
        """On/off valves, all channels in one frame (applied together)."""
        self.request(SET, *(x for ch, on in sorted(levels.items()) for x in (ch, int(on))))

    def set_pressures(self, kpa: Mapping[int, int]) -> None:
        """Proportional set-points in whole kPa, all channels in one frame."""
        self.request(PSET, *(x for ch, p in sorted(kpa.items()) for x in (ch, int(p))))

    def vent_all(self) -> None:
        """Every channel to vent."""
        self.request(VENT)

    def heartbeat(self) -> None:
        """Keep the controller's watchdog from venting."""
        self.request(HB)

    def read_pressures(self, channels: Iterable[int] = ()) -> dict[int, float]:
        """Measured pressures, kPa, per channel (all channels when empty)."""
        return pressures_of(self.request(READ, *sorted(channels)))


def pressures_of(reply: Frame) -> dict[int, float]:
    """The measured pressures of a READ's ACK, kPa per channel."""
    try:
        return {int(ch): float(p) for ch, p in pairs(reply.args)}
    except ValueError as exc:
        raise HardwareError(f"controller sent a malformed READ reply {reply.args}: {exc}") \
            from exc


_NAK_HINTS = {
    NAK_WDT: " (its watchdog vented everything: the host was silent longer than the "
             "watchdog timeout)",
    NAK_NOHELLO: " (no HELLO yet: the controller restarted?)",
    NAK_CHAN: " (channel not on this controller: check the valve map)",
    NAK_CMD: " (command not supported by this controller)",
}
