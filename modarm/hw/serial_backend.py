"""A :class:`~modarm.run.backend.Backend` that drives a real valve bank over serial.

The wire protocol is a plugin (:class:`~modarm.hw.link.Link`, entry-point group
``modarm.links``), looked up by name: modarm ships ``firmata`` (StandardFirmata) and
``modarm`` (docs/protocol.md); ``modarm.plugins.names(LINKS)`` lists what is
installed.  This class holds what every protocol shares: the port, the run-time
stamps of every byte, the safety rules and the lost-link messages.

Safety rules, the same for every link:

* a valve map the link cannot drive is refused before the port opens
  (:meth:`SerialBackend.check_config`);
* a command for an unmapped valve or above a valve's ``limit_mpa`` is refused before
  any byte of it (or of the other valves in the same call) is sent;
* every valve is vented at open, on :meth:`~SerialBackend.close` and on every abort;
  :meth:`~SerialBackend.vent_all` never raises and returns False when the vent could
  not be delivered.

The port is opened with :func:`serial.serial_for_url`, so any pyserial URL works
(``/dev/ttyACM0``, ``/dev/pts/5`` from ``modarm emulate``, ``loop://``).  Every byte
written and every reply read goes to ``log.io`` with the run time.
"""
from __future__ import annotations

import collections
import math
import time
from typing import Callable, Mapping

import serial
import serial.tools.list_ports

from modarm import checks, plugins
from modarm.errors import ConfigError, HardwareError
from modarm.hw.link import Link, LinkLostError, TickRequirement, check_options
from modarm.hw.sensing import ClockSync, DeviceReading
from modarm.plan import EPS_MPA, ValveCommand, ValveSpec
from modarm.run.backend import RunSink
from modarm.telemetry import Telemetry

_POLL_S = 0.005       # read timeout of the port = polling slice of every wait
_KEEP_TRIPS = 20000   # round trips kept for the run log's quantiles (the newest)
_WRITE_TIMEOUT_S = 0.5


def list_ports() -> list[tuple[str, str]]:
    """Serial ports pyserial sees, as ``(device, description)``, sorted by device."""
    return sorted((p.device, p.description) for p in serial.tools.list_ports.comports())


def load_link(protocol: str) -> type[Link]:
    """The installed link class named ``protocol``, checked to be a complete Link.

    Raises
    ------
    ConfigError
        Unknown name (listing the installed ones), an import that fails, a class not
        derived from :class:`~modarm.hw.link.Link`, or one that leaves a method of it
        unimplemented.
    """
    cls = plugins.load(plugins.LINKS, protocol, Link)
    missing = sorted(getattr(cls, "__abstractmethods__", ()))
    if missing:
        raise ConfigError(f"{plugins.where(plugins.LINKS, protocol)} does not implement "
                          f"{', '.join(missing)}")
    return cls


class _NullSink:
    """Stands in for a log before :meth:`SerialBackend.open`."""

    def io(self, t_s: float, direction: str, data: bytes, note: str = "") -> None:
        pass

    def message(self, t_s: float, text: str) -> None:
        pass


class SerialBackend:
    """Real valves over a serial link (see the module docstring).

    Parameters
    ----------
    port_url : str
        Device path or pyserial URL.
    baud : int, Bd, optional
        Default (None): the link's ``default_baud`` (57600 for firmata,
        StandardFirmata's; 115200 for modarm); else ``MIN_BAUD .. MAX_BAUD``
        (:mod:`modarm.checks`).
    protocol : str
        Name of an installed link (``modarm.plugins.names(modarm.plugins.LINKS)``).
    readback_s : float, s, optional
        Read measured pressures at most this often in :meth:`advance`, when the link's
        device can measure (None disables readback; a device that cannot measure
        ignores it).
    **link_options
        Passed to the link class; each protocol takes its own and refuses the rest
        with a ConfigError.  firmata: ``handshake_timeout_s``, ``write_mode``, ``pins``,
        ``confirm_timeout_s``, ``pwm_full_scale_mpa``, ``sampling_interval_ms``;
        modarm: ``reply_timeout_s``, ``retries``, ``watchdog_ms``, ``heartbeat_s``,
        ``protocol_version``, ``sense_wait_s``
        (see :class:`~modarm.hw.links.firmata.FirmataLink`,
        :class:`~modarm.hw.links.modarm.ModarmLink`).  They are the link's: read them
        there (``backend.link.heartbeat_s``).

    Attributes
    ----------
    link : Link
        The protocol's link (configured, not yet open).
    max_tick_period_s : float or None, s
        Ticks (:meth:`advance` calls) must come more often than this for the link to
        keep its device alive (see :meth:`tick_requirement`); None when the link does
        not care.
    """

    def __init__(self, port_url: str, baud: int | None = None, protocol: str = "firmata", *,
                 readback_s: float | None = 0.05, **link_options: object):
        link_cls = load_link(protocol)
        check_options(link_cls, link_options, plugins.where(plugins.LINKS, protocol))
        self.port_url, self.protocol = port_url, protocol
        self.link: Link = link_cls(**link_options)
        # 0 is a baud rate too (refused), not "the default"
        self.baud = link_cls.default_baud if baud is None else checks.baud(baud, "baud")
        self.readback_s = readback_s
        self._port: serial.SerialBase | None = None
        self._log: RunSink | _NullSink = _NullSink()
        self._valves: dict[str, ValveSpec] = {}
        self._supply_mpa = 0.0
        self._pressures_mpa: dict[str, float] = {}
        self._last_read_s = float("-inf")
        self._link_error: str | None = None
        self._vented = True     # nothing sent yet: nothing energised
        self._unconfirmed = False   # the last vent was sent but not confirmed
        # Run time of I/O between the sequencer's calls: the last t_s it gave plus
        # the monotonic time since that call, never earlier than the previous stamp
        # (a call that comes late must not make the log run backwards).  I/O in open(),
        # before the run's first call, is stamped 0.
        self._t_base, self._mono_base, self._last_stamp = 0.0, None, 0.0
        #: sensing (:meth:`sense`): input -> the sensor it feeds; the controller's clock
        self._wanted: dict[str, str] = {}
        self._optional: set[str] = set()
        self.clock = ClockSync()
        self._readings: list[DeviceReading] = []
        self._reading_inputs: list[str] = []
        #: the link's round trips of the sensor exchanges, s (the newest ``_KEEP_TRIPS``;
        #: a run of hours must not grow without bound), their count and the longest
        self.round_trips_s: collections.deque = collections.deque(maxlen=_KEEP_TRIPS)
        self._trips, self._longest_trip = 0, 0.0

    # -- what the run layer checks before it starts (no I/O)
    @property
    def max_tick_period_s(self) -> float | None:
        return self.link.max_tick_period_s

    def tick_requirement(self) -> tuple[float, str] | None:
        """``(max_period_s, message)`` when the link needs regular ticks, else None.

        Ticks must come more often than every ``max_period_s`` (s); ``message`` is the
        run layer's refusal of a slower rate, without the rate, e.g. "the modarm
        protocol needs a tick at least every 0.1 s (its heartbeat keeps the
        controller's watchdog from venting)": the run layer adds ", got 5 Hz" and
        names no protocol.  The link's own :meth:`Link.tick_requirement` gives the
        period and the reason in brackets.
        """
        req: TickRequirement | None = self.link.tick_requirement()
        if req is None:
            return None
        return req.max_period_s, (f"the {self.protocol} protocol needs a tick at least every "
                                  f"{req.max_period_s:g} s ({req.reason})")

    def tick_refusal(self, tick_hz: float) -> str | None:
        """Why ticks at ``tick_hz`` (Hz) are too slow for this link, or None if they are not.

        The whole sentence, e.g. "the modarm protocol needs a tick at least every 0.1 s
        (its heartbeat keeps the controller's watchdog from venting), got 5 Hz".
        """
        need = self.tick_requirement()
        if need is None or 1.0 / tick_hz < need[0]:
            return None
        return f"{need[1]}, got {tick_hz:g} Hz"

    def check_config(self, valves: tuple[ValveSpec, ...], supply_mpa: float) -> None:
        """Refuse a valve map or supply this backend cannot drive; opens nothing.

        :meth:`open` calls it first.  Checks what every protocol needs (finite supply,
        one channel per valve, none shared), then the link's own rules
        (:meth:`Link.check_valves`), then that proportional valves have a link that
        can drive them.

        Raises
        ------
        ConfigError
            One line, with ``field`` = ``valves.<id>.channel`` (or ``.proportional``).
        """
        if not math.isfinite(supply_mpa) or supply_mpa < 0:
            raise ConfigError(f"supply pressure {supply_mpa} MPa must be finite and >= 0")
        seen: dict[int, str] = {}
        for v in valves:
            if v.channel is None:
                raise ConfigError(f"valve {v.valve} has no channel: the serial backend needs "
                                  "one per valve", field=f"valves.{v.valve}.channel")
            if v.channel in seen:
                raise ConfigError(f"valves {seen[v.channel]} and {v.valve} share channel "
                                  f"{v.channel}", field=f"valves.{v.valve}.channel")
            seen[v.channel] = v.valve
        self.link.check_valves(tuple(valves))
        if not self.link.supports_proportional:
            for v in valves:
                if v.proportional:
                    raise ConfigError(f"valve {v.valve} is proportional but the {self.protocol} "
                                      "protocol drives on/off valves only",
                                      field=f"valves.{v.valve}.proportional")

    # -- sensors
    def sense(self, inputs: Mapping[str, str], optional: tuple[str, ...] = ()) -> None:
        """Before :meth:`open`: read these controller inputs (input -> the sensor it feeds,
        for messages) every tick.  :meth:`open` refuses, before any valve is energised,
        a controller that does not report one of them; ``optional`` inputs (the plant's
        truth) are read when the controller has them."""
        self._wanted = dict(inputs)
        self._optional = set(optional)

    def take_readings(self) -> list[DeviceReading]:
        """The readings that arrived since the last call, each with its host time
        (``host_s``: the controller's time of measurement on the host's monotonic clock,
        from :attr:`clock`; the arrival when the protocol has no timestamps)."""
        out, self._readings = self._readings, []
        return out

    def run_time(self, mono_s: float) -> float:
        """Run time of a host monotonic time (the sequencer's last tick as reference)."""
        if self._mono_base is None:
            return 0.0
        return self._t_base + (mono_s - self._mono_base)

    def link_report(self) -> dict:
        """What the run log keeps of the link: the device's description, the clock
        estimate, the round trips of the sensor exchanges."""
        from modarm.hw.sensing import quantiles_ms
        doc = {"protocol": self.protocol, "port": self.port_url, **self.link.describe()}
        if self._wanted:
            doc["inputs_read"] = sorted(self._reading_inputs)
            doc["clock"] = {"exchanges": self.clock.samples,
                            "offset_ms": (1e3 * self.clock.offset_s()
                                          if self.clock.h_ref is not None else None),
                            "drift_ppm": self.clock.drift_ppm}
            doc["round_trip"] = {**quantiles_ms(self.round_trips_s), "n": self._trips,
                                 "max_ms": 1e3 * self._longest_trip}
        return doc

    def _start_sensing(self) -> None:
        have = self.link.inputs()
        missing = [(i, n) for i, n in self._wanted.items() if have is None or i not in have]
        if missing:
            i, n = missing[0]
            desc = self.link.describe()
            if have is None:
                why = (f"the controller speaks protocol version {desc.get('protocol_version')}, "
                       "which has no sensor frames" if desc.get("protocol_version") else
                       f"the {self.protocol} link reads no sensors")
            else:
                why = f"the controller reports {', '.join(have) or 'no inputs'}"
            raise ConfigError(f"sensor '{n}' needs input {i}, which the controller on "
                              f"{self.port_url} does not have ({why})")
        self._reading_inputs = [i for i in self._wanted] + [
            i for i in sorted(self._optional) if have and i in have and i not in self._wanted]
        self.link.start_sensing(tuple(self._reading_inputs))

    def _take_in(self, readings) -> None:
        """Feed the clock with each exchange once; put every reading on the host clock."""
        from dataclasses import replace
        seen = set()   # the readings of one reply share its exchange
        for r in readings:
            key = (r.sent_s, r.reply_s, r.received_s)
            if r.reply_s is None or key in seen:
                continue
            seen.add(key)
            self.clock.add(r.sent_s, r.reply_s, r.received_s)
            if r.sent_s is not None:
                trip = r.received_s - r.sent_s
                self.round_trips_s.append(trip)
                self._trips += 1
                self._longest_trip = max(self._longest_trip, trip)
        for r in readings:
            host = (min(self.clock.to_host(r.device_s), r.received_s)
                    if r.device_s is not None and self.clock.h_ref is not None else r.received_s)
            self._readings.append(replace(r, host_s=host))

    # -- time and logging
    def _mark(self, t_s: float) -> None:
        self._t_base, self._mono_base = t_s, time.monotonic()

    def _now(self) -> float:
        if self._mono_base is None:
            return 0.0
        self._last_stamp = max(self._last_stamp, self._t_base + (time.monotonic() - self._mono_base))
        return self._last_stamp

    def _io(self, direction: str, data: bytes, note: str) -> None:
        self._log.io(self._now(), direction, bytes(data), note)

    # -- Backend protocol
    def open(self, valves: tuple[ValveSpec, ...], supply_mpa: float, log: RunSink) -> None:
        """Check the valve map, connect, handshake, vent every valve."""
        valves = tuple(valves)
        self.check_config(valves, supply_mpa)
        self._valves = {v.valve: v for v in valves}
        self._supply_mpa, self._log = float(supply_mpa), log
        self._mark(0.0)
        try:
            self._port = serial.serial_for_url(self.port_url, baudrate=self.baud,
                                               timeout=_POLL_S, write_timeout=_WRITE_TIMEOUT_S)
        except (serial.SerialException, OSError, ValueError) as exc:
            raise HardwareError(f"cannot open serial port {self.port_url!r}: {exc} "
                                "(see `modarm ports` for the ports this machine has)") from exc

        def handshake() -> None:
            self._port.reset_input_buffer()  # boot chatter or replies from an earlier run
            self.link.open(self._port, valves, self._supply_mpa, self._io)
            if self._wanted:
                self._start_sensing()

        try:
            self._guard(handshake, "open")
        except BaseException:
            self.close()
            raise
        self._log.message(self._now(), f"serial {self.protocol} link up on {self.port_url} "
                                       f"at {self.baud} Bd; {len(valves)} valves vented")

    def apply(self, t_s: float, commands: Mapping[str, ValveCommand]) -> None:
        """Refuse any bad command (before any byte), then set the valves together."""
        self._mark(t_s)
        self._require_open()
        targets = self._check_commands(commands)
        if targets:
            self._guard(lambda: self.link.write(targets), "apply")

    def advance(self, t_s: float) -> Telemetry:
        """Service the link (heartbeat when due, replies, readback); return telemetry.

        Call this more often than :attr:`max_tick_period_s`: a heartbeat deliberately
        lives in the sequencer's loop (not a thread) so that a stalled host stops it
        and the controller's watchdog vents.
        """
        self._mark(t_s)
        self._require_open()
        now = time.monotonic()
        due = self.readback_s is not None and now - self._last_read_s >= self.readback_s

        def service() -> None:
            measured = self.link.poll(due)
            if measured is not None:
                self._last_read_s = now
                self._pressures_mpa = dict(measured)
            if self._wanted:
                self._take_in(self.link.readings())

        self._guard(service, "advance")
        return Telemetry(pressures_mpa=dict(self._pressures_mpa), link="ok")

    def vent_all(self) -> bool:
        """Every valve to vent now; best effort, never raises.

        Returns False when the vent could not be delivered (the link is gone): the
        valves may still be energised (Firmata has no watchdog of its own).  A vent
        delivered that the device could not confirm returns True and sets
        :attr:`vent_doubt`."""
        if self._port is None:
            return self._vented
        if not self._valves:
            return True
        try:
            self._unconfirmed = self.link.vent_all() is False
            self._vented = True
        except Exception as exc:  # noqa: BLE001 - the safe path must never raise
            self._vented = False
            self._link_error = self._link_error or str(exc)
            try:
                self._log.message(self._now(), f"vent_all could not reach the device: {exc}")
            except Exception:  # noqa: BLE001
                pass
        return self._vented

    @property
    def vent_doubt(self) -> str | None:
        """Why the last vent, delivered, is not certain (``Firmata cannot confirm it``:
        the board did not answer after it), or None when it was confirmed."""
        return self.link.vent_doubt if self._vented and self._unconfirmed else None

    def close(self) -> None:
        """Vent every valve, then release the port.  Idempotent."""
        if self._port is None:
            return
        self.vent_all()
        try:
            self.link.close()
        except Exception:  # noqa: BLE001 - a broken link must not keep the port open
            pass
        try:
            self._port.close()
        except Exception:  # noqa: BLE001 - a vanished port may fail to close
            pass
        self._port = None

    # -- checks (no I/O)
    def _check_commands(self, commands: Mapping[str, ValveCommand]) -> dict[str, float]:
        """Validated target per valve: 0 vent, else MPa (supply for on/off valves)."""
        targets: dict[str, float] = {}
        for name, cmd in commands.items():
            spec = self._valves.get(name)
            if spec is None:
                raise ConfigError(f"valve {name!r} is not in the valve map (known: "
                                  f"{', '.join(sorted(self._valves)) or 'none'})")
            if not cmd.energised:
                targets[name] = 0.0
                continue
            value = cmd.pressure_mpa if spec.proportional else self._supply_mpa
            what = "set-point" if spec.proportional else "supply pressure (on/off valve)"
            if not math.isfinite(value) or value < 0:
                raise ConfigError(f"valve {name}: {what} {value} MPa is not a pressure")
            if value > spec.limit_mpa + EPS_MPA:
                raise ConfigError(f"valve {name}: {what} {value:g} MPa exceeds its limit "
                                  f"{spec.limit_mpa:g} MPa; refused before sending anything")
            targets[name] = value
        return targets

    def _require_open(self) -> None:
        if self._port is None:
            raise HardwareError(f"serial backend on {self.port_url!r} is not open"
                                + (f" (link lost: {self._link_error})" if self._link_error
                                   else ""))

    def _guard(self, action: Callable[[], None], what: str) -> None:
        """Run ``action``; turn a lost link into one clear HardwareError."""
        try:
            action()
        except LinkLostError as exc:
            self._lost(exc, what)
        except HardwareError:
            raise
        except OSError as exc:  # SerialException, EIO, the port vanished
            self._lost(exc, what)

    def _lost(self, exc: Exception, what: str) -> None:
        self._link_error = str(exc)
        raise HardwareError(f"serial link to {self.port_url!r} lost during {what}: {exc} "
                            "(device unplugged or reset?)") from exc


__all__ = ["SerialBackend", "list_ports", "load_link"]
