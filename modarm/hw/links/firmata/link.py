"""Host side of StandardFirmata: valve channel = digital pin, energised = HIGH; a
proportional valve's channel = a PWM pin, its set-point the duty.

No replies to commands and no watchdog (docs/hardware.md): a board that hangs
with a pin HIGH keeps its valve energised, so no tick requirement either.

Sensors: the board's analog channels (``A0`` ... from its capability and analog-mapping
responses) are pressure transducers, pushed as counts once ``REPORT_ANALOG`` is on (the
arm file's calibration turns them into MPa on the host); a board that answers modarm's
sysex (:data:`~modarm.hw.links.firmata.codec.MODARM_SYSEX`) adds its other inputs (an
IMU, a length), asked for every tick and answered with its ``micros()``.  StandardFirmata itself has only the
analog channels.
"""
from __future__ import annotations

import math
import time
from typing import Mapping

from modarm.checks import shorten
from modarm.errors import ConfigError, HardwareError
from modarm.hw.link import IoCallback, Link, Port
from modarm.hw.links.firmata import codec as fm
from modarm.hw.links.firmata.device import FirmataBoard
from modarm.hw.sensing import DeviceReading, parse_input
from modarm.plan import EPS_MPA, ValveSpec

#: a query sent while the bootloader runs is lost: ask again this often, s
_REASK_S = 0.5
#: how long a tick waits for the answer to its ``G`` (a later answer is taken at the next
#: tick, its readings then older), s; an answer missing this long is asked again
_GET_WAIT_S = 0.004
_GET_AGAIN_S = 0.1


class FirmataLink(Link):
    """A board running StandardFirmata (Firmata 2.x).

    Parameters
    ----------
    handshake_timeout_s : float, s
        How long to wait for the version report (a real Arduino resets when the
        port opens and its bootloader takes ~2 s).
    write_mode : {"port", "pin"}
        Digital port messages (0x90, default: every StandardFirmata) or
        set-digital-pin messages (0xF5, Firmata 2.5+).
    pins : int
        The board's digital pins (default 20: an Uno or a Nano, D0..D13 and A0..A5 as
        D14..D19; a Mega 2560 has 70).  A valve on a pin the board does not have would
        never move; it is refused before the port is opened (arm file:
        ``hardware.options.pins``).
    confirm_timeout_s : float, s
        After a vent, how long to wait for the board's answer to a version query (its
        messages are processed in order, so the answer confirms the vent); none: the
        run says "vent sent (Firmata cannot confirm it)".
    pwm_full_scale_mpa : float, MPa, optional
        The set-point of a proportional valve's PWM pin at full duty (255): a set-point
        ``p`` is sent as the duty ``round(255 p / pwm_full_scale_mpa)``.  Default: the
        supply pressure.  That default is an assumption: a proportional pressure
        regulator whose 0-5 V command input (the PWM pin, RC-filtered) spans 0 to the
        supply; give your regulator's full scale.  A proportional valve whose
        ``limit_mpa`` is above it is refused (its set-points could not be sent).
    sampling_interval_ms : int, ms
        How often the board reports its inputs (``SAMPLING_INTERVAL``), unless the run
        gives its fastest sensor's rate (:meth:`start_sensing`).
    """

    protocol_name = "firmata"
    title = "a StandardFirmata 2.5 board"
    default_baud = 57600          # StandardFirmata's
    supports_proportional = True  # on PWM pins (check_valves)
    device = FirmataBoard
    vent_doubt = "Firmata cannot confirm it"

    def __init__(self, *, handshake_timeout_s: float = 5.0, write_mode: str = "port",
                 pins: int = 20, confirm_timeout_s: float = 0.5,
                 pwm_full_scale_mpa: float | None = None, sampling_interval_ms: int = 10):
        if write_mode not in ("port", "pin"):
            raise ConfigError(f"must be 'port' or 'pin', got {shorten(repr(write_mode))}",
                              field="write_mode")
        if not (math.isfinite(handshake_timeout_s) and 0 < handshake_timeout_s <= 60):
            raise ConfigError(f"must be > 0 and at most 60 s, got {handshake_timeout_s}",
                              field="handshake_timeout_s")
        if not 3 <= pins <= fm.MAX_PIN + 1:
            raise ConfigError(f"must be 3 .. {fm.MAX_PIN + 1} (Firmata numbers pins 0..{fm.MAX_PIN}), "
                              f"got {pins}", field="pins")
        if not (math.isfinite(confirm_timeout_s) and 0 < confirm_timeout_s <= 60):
            raise ConfigError(f"must be > 0 and at most 60 s, got {confirm_timeout_s}",
                              field="confirm_timeout_s")
        if pwm_full_scale_mpa is not None and not (math.isfinite(pwm_full_scale_mpa)
                                                   and pwm_full_scale_mpa > 0):
            raise ConfigError(f"must be > 0 MPa, got {pwm_full_scale_mpa}",
                              field="pwm_full_scale_mpa")
        if not 1 <= sampling_interval_ms <= fm.MAX_14BIT:
            raise ConfigError(f"must be 1 .. {fm.MAX_14BIT} ms, got {sampling_interval_ms}",
                              field="sampling_interval_ms")
        self.pwm_full_scale_mpa = None if pwm_full_scale_mpa is None else float(pwm_full_scale_mpa)
        self.sampling_interval_ms = int(sampling_interval_ms)
        self.handshake_timeout_s, self.write_mode = handshake_timeout_s, write_mode
        self.confirm_timeout_s = float(confirm_timeout_s)
        self.pins = int(pins)
        self._port: Port | None = None
        self._io: IoCallback = lambda direction, data, note: None
        self._pins: dict[str, int] = {}
        self._pwm: dict[str, int] = {}          # proportional valve -> its PWM pin
        self._full_scale = 0.0
        self._shadow = fm.PortShadow()
        #: whether the board answered after the last vent (None: written to since)
        self._vent_answered: bool | None = None
        self._reset_board()

    def _reset_board(self) -> None:
        """Forget what the last board said (a new open asks again)."""
        self._parser = fm.FirmataParser(from_host=False)
        self._board: dict | None = None         # the answers to _query_board
        self._version: tuple[int, int] | None = None
        self._analog_on: set[int] = set()       # analog channels reported
        self._modarm_on: tuple[str, ...] = ()   # modarm inputs read
        self._awaiting: set[str] = set()        # ... not yet in the answer to the last G
        self._get_sent = 0.0
        self._readings: list[DeviceReading] = []
        self._wraps, self._last_us = 0, None

    def check_valves(self, valves: tuple[ValveSpec, ...]) -> None:
        for v in valves:
            if v.channel in (0, 1):
                raise ConfigError(f"valve {v.valve}: Firmata pin {v.channel} unusable (pins 0 "
                                  f"and 1 carry the serial link; use 2..{self.pins - 1})",
                                  field=f"valves.{v.valve}.channel")
            if not 2 <= v.channel < self.pins:
                raise ConfigError(f"valve {v.valve}: pin {v.channel} is not on the board: it has "
                                  f"{self.pins} digital pins (2..{self.pins - 1} for valves); for a "
                                  f"bigger board set hardware.options.pins (a Mega: 70)",
                                  field=f"valves.{v.valve}.channel")
        what, pwm, _ = fm.board_layout(self.pins)
        for v in valves:
            if not v.proportional:
                continue
            if pwm is not None and v.channel not in pwm:
                raise ConfigError(
                    f"valve {v.valve} is proportional but pin {v.channel} has no PWM output on "
                    f"{what} (PWM pins: {', '.join(map(str, pwm))}); on its other pins Firmata "
                    "drives on/off valves only", field=f"valves.{v.valve}.channel")
            if self.pwm_full_scale_mpa is not None:
                self._check_full_scale(v, self.pwm_full_scale_mpa)

    @staticmethod
    def _check_full_scale(v: ValveSpec, full_scale: float) -> None:
        if v.limit_mpa > full_scale + EPS_MPA:
            raise ConfigError(f"valve {v.valve}: its limit {v.limit_mpa:g} MPa is above the PWM "
                              f"full scale {full_scale:g} MPa (pwm_full_scale_mpa, default the "
                              "supply): a set-point above it cannot be sent",
                              field=f"valves.{v.valve}.limit_mpa")

    def open(self, port: Port, valves: tuple[ValveSpec, ...], supply_mpa: float,
             io: IoCallback) -> None:
        self._port, self._io = port, io
        self._vent_answered = None
        self._reset_board()
        self._pwm = {v.valve: v.channel for v in valves if v.proportional}
        self._pins = {v.valve: v.channel for v in valves if not v.proportional}
        self._full_scale = (self.pwm_full_scale_mpa if self.pwm_full_scale_mpa is not None
                            else float(supply_mpa))
        for v in valves:
            if v.proportional:
                self._check_full_scale(v, self._full_scale)
        # Before the handshake: a failed handshake is followed by vent_all, which
        # must know the pins.
        self._shadow = fm.PortShadow(frozenset(self._pins.values()))
        report = self._version_report()
        self._version = (report.major, report.minor)
        if report.major != 2:
            raise HardwareError(f"board speaks Firmata {report.major}.{report.minor}; "
                                "modarm needs 2.x")
        if self._pwm:            # the board says which of its pins have PWM
            board = self._query_board()
            if board["pwm_pins"] is not None:
                for valve, pin in self._pwm.items():
                    if pin not in board["pwm_pins"]:
                        raise ConfigError(
                            f"valve {valve} is proportional but pin {pin} has no PWM output on "
                            f"this board (it reports PWM on "
                            f"{', '.join(map(str, board['pwm_pins'])) or 'no pin'}); on its "
                            "other pins Firmata drives on/off valves only",
                            field=f"valves.{valve}.channel")
        pins = sorted(self._shadow.pins)
        if pins:
            self._write(b"".join(fm.encode_set_pin_mode(p, fm.MODE_OUTPUT) for p in pins),
                        f"pins {pins} OUTPUT")
        pwm = sorted(self._pwm.values())
        if pwm:
            self._write(b"".join(fm.encode_set_pin_mode(p, fm.MODE_PWM) for p in pwm),
                        f"pins {pwm} PWM")
        self._vent_bytes("vent all")

    def duty(self, mpa: float) -> int:
        """The PWM duty (0..255) of a set-point, MPa: ``round(255 p / full scale)``."""
        return min(fm.PWM_MAX, max(0, round(fm.PWM_MAX * mpa / self._full_scale)))

    def write(self, targets: Mapping[str, float]) -> None:
        self._vent_answered = None
        pwm = {n: v for n, v in targets.items() if n in self._pwm}
        targets = {n: v for n, v in targets.items() if n not in self._pwm}
        if pwm:
            self._write(b"".join(fm.encode_pwm(self._pwm[n], self.duty(v)) for n, v in pwm.items()),
                        ", ".join(f"{n} {v:g} MPa (duty {self.duty(v)})" for n, v in pwm.items()))
        if not targets:
            return
        changed: list[int] = []
        pin_msgs = []
        for name, value in targets.items():
            pin = self._pins[name]
            port = self._shadow.set(pin, value > 0)
            if port not in changed:
                changed.append(port)
            pin_msgs.append(fm.encode_set_digital_pin(pin, int(value > 0)))
        note = ", ".join(f"{n} {'on' if v > 0 else 'off'}" for n, v in targets.items())
        if self.write_mode == "pin":
            self._write(b"".join(pin_msgs), note)
        else:
            self._write_ports(sorted(changed), note)

    def poll(self, read_pressures: bool) -> None:
        """Take in what arrived (the analog reports; anything else is logged, not acted
        on) and, with modarm inputs to read, ask for their newest readings (``G``) unless
        the last ask is still unanswered.  No pressure readback: the transducers are
        sensors (:meth:`readings`)."""
        self._take_in()
        if self._modarm_on and (not self._awaiting
                                or time.monotonic() - self._get_sent > _GET_AGAIN_S):
            self._get_sent = time.monotonic()
            self._awaiting = set(self._modarm_on)
            self._write(fm.encode_modarm(fm.MODARM_GET, ",".join(self._modarm_on)),
                        "get readings")
        return None

    def _take_in(self) -> None:
        """Parse what arrived, without waiting; keep the reports as readings."""
        data = self._read_some(block=False)
        if not data:
            return
        received = time.monotonic()
        sensing = bool(self._analog_on or self._modarm_on)
        self._io("rx", data, "reports" if sensing else "unsolicited")
        for msg in self._parser.feed(data):
            if isinstance(msg, fm.AnalogMessage) and msg.pin in self._analog_on:
                self._readings.append(DeviceReading(f"A{msg.pin}", (float(msg.value),), None,
                                                    received))
            elif (isinstance(msg, fm.ModarmSysex) and msg.kind == fm.MODARM_READING
                  and self._modarm_on):
                try:
                    t_us, name, age_us, values = fm.parse_reading(msg.text)
                except ValueError as exc:
                    raise HardwareError(f"board sent a malformed modarm reading "
                                        f"{msg.text!r}: {exc}") from exc
                if name in self._modarm_on:
                    reply_s = self._unwrap(t_us)
                    self._readings.append(DeviceReading(name, values, reply_s - age_us * 1e-6,
                                                        received, self._get_sent, reply_s))
                    self._awaiting.discard(name)

    def _unwrap(self, t_us: int) -> float:
        """The board's ``micros()`` (which wraps at 2**32), unwrapped, s."""
        if self._last_us is not None and t_us < self._last_us - (1 << 31):
            self._wraps += 1
        self._last_us = t_us
        return (self._wraps * (1 << 32) + t_us) * 1e-6

    # -- sensors
    def inputs(self) -> tuple[str, ...]:
        """The board's analog channels (``A0`` ..., its analog-mapping response) and the
        inputs it lists in answer to modarm's sysex (none on StandardFirmata)."""
        board = self._query_board()
        return (*(f"A{ch}" for ch in sorted(board["analog_pins"])), *board["modarm_inputs"])

    def describe(self) -> dict:
        """The Firmata version and, once asked (proportional valves or sensors), the
        firmware, the analog channels' pins, the PWM pins and the modarm inputs."""
        if self._version is None:
            return {}
        doc: dict = {"firmata_version": "%d.%d" % self._version}
        board = self._board
        if board is not None:
            doc["firmware"] = board["firmware"]
            doc["analog_pins"] = {f"A{ch}": pin for ch, pin in sorted(board["analog_pins"].items())}
            doc["pwm_pins"] = None if board["pwm_pins"] is None else list(board["pwm_pins"])
            doc["modarm_inputs"] = list(board["modarm_inputs"])
            doc["modarm_sysex"] = board["modarm_answered"]
        if self._analog_on or self._modarm_on:
            doc["sampling_interval_ms"] = self._interval_ms
        return doc

    def start_sensing(self, inputs, rate_hz: float | None = None) -> None:
        """Turn on the board's reports of ``inputs`` (each in :meth:`inputs`):
        ``SAMPLING_INTERVAL`` (from ``rate_hz``, the fastest sensor's rate, when given;
        else ``sampling_interval_ms``) and ``REPORT_ANALOG`` per analog channel; the
        others are asked for every tick (modarm's ``G``, :meth:`poll`).

        Raises
        ------
        ConfigError
            An analog channel whose pin drives a valve.
        """
        board = self._query_board()
        analog = sorted(parse_input(i)[1] for i in inputs if i.startswith("A"))
        others = tuple(i for i in inputs if not i.startswith("A"))
        valves = {pin: name for name, pin in {**self._pins, **self._pwm}.items()}
        for ch in analog:
            pin = board["analog_pins"].get(ch)
            if pin in valves:
                raise ConfigError(f"input A{ch} is pin {pin}, which drives valve {valves[pin]}: "
                                  "a pin is a valve or a sensor")
        self._interval_ms = (max(1, min(fm.MAX_14BIT, int(1000.0 / rate_hz)))
                             if rate_hz else self.sampling_interval_ms)
        data = fm.encode_sampling_interval(self._interval_ms)
        data += b"".join(fm.encode_report_analog(ch, True) for ch in analog)
        self._analog_on, self._modarm_on, self._awaiting = set(analog), others, set()
        self._write(data, f"report {', '.join(inputs)} every {self._interval_ms} ms")

    def readings(self) -> list:
        """The readings that arrived since the last call (:class:`~modarm.hw.sensing.
        DeviceReading`): an analog channel's counts with no board time (Firmata's analog
        messages carry none), a modarm reading with the board's and its request's host
        time; waits up to a few ms for this tick's answer to ``G``."""
        self._take_in()
        deadline = self._get_sent + _GET_WAIT_S
        while self._awaiting and time.monotonic() < deadline:
            time.sleep(0.0002)
            self._take_in()
        out, self._readings = self._readings, []
        return out

    def _query_board(self) -> dict:
        """Ask the board once for its capabilities, analog mapping, firmware and modarm
        inputs.  The firmware query goes last: a board answers in order, so its report
        means every answer that is coming has come (StandardFirmata does not answer
        modarm's sysex: no inputs of its own)."""
        if self._board is not None:
            return self._board
        self._write(fm.encode_capability_query() + fm.encode_analog_mapping_query()
                    + fm.encode_modarm(fm.MODARM_QUERY) + fm.encode_firmware_query(),
                    "capability, analog mapping, modarm inputs and firmware queries")
        caps = mapping = firmware = None
        modarm: tuple[str, ...] | None = None
        deadline = time.monotonic() + self.handshake_timeout_s
        while firmware is None:
            if time.monotonic() >= deadline:
                raise HardwareError(f"the Firmata board on {self._port.port!r} did not answer "
                                    f"its firmware query within {self.handshake_timeout_s:g} s")
            for msg in self._parser.feed(self._read_some(block=True)):
                if isinstance(msg, fm.CapabilityResponse):
                    caps = msg
                elif isinstance(msg, fm.AnalogMappingResponse):
                    mapping = msg
                elif isinstance(msg, fm.ModarmSysex) and msg.kind == fm.MODARM_INPUTS:
                    try:
                        modarm = tuple(t for t in msg.text.split(",") if t)
                        for t in modarm:
                            parse_input(t)
                    except ValueError as exc:
                        raise HardwareError(f"board listed malformed modarm inputs "
                                            f"{msg.text!r}: {exc}") from exc
                elif isinstance(msg, fm.FirmwareReport):
                    firmware = msg
        analog = mapping.analog_pins() if mapping is not None else {}
        if caps is not None:   # an analog channel is a pin with the ANALOG mode
            analog = {ch: pin for ch, pin in analog.items()
                      if pin in caps.pins_with(fm.MODE_ANALOG)}
        self._board = {
            "firmware": f"{firmware.name} {firmware.major}.{firmware.minor}",
            "analog_pins": analog,
            "pwm_pins": None if caps is None else caps.pins_with(fm.MODE_PWM),
            "modarm_inputs": tuple(i for i in (modarm or ()) if not i.startswith("A")),
            "modarm_answered": modarm is not None}
        return self._board

    def _vent_bytes(self, why: str) -> None:
        """Every on/off pin LOW and every PWM pin at duty 0."""
        self._write_ports(self._shadow.clear(), why)
        pwm = sorted(self._pwm.values())
        if pwm:
            self._write(b"".join(fm.encode_pwm(p, 0) for p in pwm), f"{why}: PWM pins {pwm} duty 0")

    def vent_all(self) -> bool:
        """Every pin LOW (PWM pins duty 0), then a version query: a board answers its
        messages in order, so a report means the vent was processed; no report within
        ``confirm_timeout_s``: False (sent, not confirmed: the board stopped answering).
        A vent with nothing written since the last one repeats its bytes, not the query."""
        self._vent_bytes("vent all")
        if self._vent_answered is None:    # something was written since the last vent
            self._vent_answered = self._board_answers()
        return self._vent_answered

    def _board_answers(self) -> bool:
        parser = fm.FirmataParser(from_host=False)
        self._write(fm.encode_version_query(), "version query: confirms the vent")
        deadline = time.monotonic() + self.confirm_timeout_s
        while time.monotonic() < deadline:
            if any(isinstance(m, fm.VersionReport) for m in parser.feed(self._read_some(block=True))):
                return True
        return False

    def close(self) -> None:
        """Stop the board's reports (best effort) and forget the port."""
        if self._port is not None and self._analog_on:
            try:
                data = b"".join(fm.encode_report_analog(ch, False) for ch in sorted(self._analog_on))
                self._write(data, "stop reporting")
            except Exception:  # noqa: BLE001 - close must not raise
                pass
        self._analog_on, self._modarm_on, self._awaiting = set(), (), set()
        self._port = None

    # -- bytes
    def _version_report(self) -> fm.VersionReport:
        parser = fm.FirmataParser(from_host=False)
        deadline = time.monotonic() + self.handshake_timeout_s
        while True:
            self._write(fm.encode_version_query(), "version query")
            ask_again = min(deadline, time.monotonic() + _REASK_S)
            while time.monotonic() < ask_again:
                for msg in parser.feed(self._read_some(block=True)):
                    if isinstance(msg, fm.VersionReport):
                        return msg
            if time.monotonic() >= deadline:
                raise HardwareError(
                    f"no Firmata version report from {self._port.port!r} within "
                    f"{self.handshake_timeout_s:g} s: is StandardFirmata loaded and the baud "
                    f"rate {self._port.baudrate}?")

    def _write_ports(self, ports: list[int], why: str) -> None:
        data = b"".join(self._shadow.message(p) for p in ports)
        if data:
            self._write(data, f"{why}: " + ", ".join(
                f"port {p}={self._shadow.masks[p]:08b}" for p in ports))

    def _write(self, data: bytes, note: str) -> None:
        self._port.write(data)
        self._io("tx", data, note)

    def _read_some(self, block: bool) -> bytes:
        waiting = self._port.in_waiting
        if waiting:
            data = self._port.read(waiting)
        else:
            data = self._port.read(1) if block else b""
        if data and block:
            self._io("rx", data, "firmata reply")
        return data


__all__ = ["FirmataLink"]
