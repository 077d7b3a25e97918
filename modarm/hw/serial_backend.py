"""A :class:`~modarm.run.backend.Backend` that drives a real valve bank over serial.

Two wire protocols:

* ``"firmata"``: a board running StandardFirmata (no replies to commands, no
  watchdog); valve channel = digital pin, energised = HIGH;
* ``"modarm"``: a controller speaking ``docs/protocol.md`` (ACK/retry, heartbeat
  watchdog, optional pressure set-points and readback).

The port is opened with :func:`serial.serial_for_url`, so any pyserial URL works
(``/dev/ttyACM0``, ``/dev/pts/5`` from ``modarm emulate``, ``loop://``).  Every byte
written and every reply read goes to ``log.io`` with the run time.
"""
from __future__ import annotations

import math
import time
from typing import Mapping

import serial
import serial.tools.list_ports

from modarm.errors import ConfigError, HardwareError
from modarm.hw import firmata as fm
from modarm.hw import lineproto as lp
from modarm.run.backend import RunSink, ValveCommand, ValveSpec

PROTOCOLS = ("firmata", "modarm")
DEFAULT_BAUD = {"firmata": 57600, "modarm": 115200}
_POLL_S = 0.005       # read timeout of the port = polling slice of every wait
_WRITE_TIMEOUT_S = 0.5
_EPS_MPA = 1e-9       # float slack in limit checks (0.4 vs 0.4000000001)


def list_ports() -> list[tuple[str, str]]:
    """Serial ports pyserial sees, as ``(device, description)``, sorted by device."""
    return sorted((p.device, p.description) for p in serial.tools.list_ports.comports())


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
    baud : int, optional
        Default 57600 for firmata (StandardFirmata's), 115200 for modarm.
    protocol : {"firmata", "modarm"}
    reply_timeout_s : float, s
        modarm: wait for one ACK before retrying.
    retries : int
        modarm: retry budget per command (attempts = 1 + retries).
    watchdog_ms : int, ms
        modarm: the controller vents by itself after this long without a valid frame.
    heartbeat_s : float, s, optional
        modarm: send ``HB`` when nothing was sent for this long (default watchdog/5).
    readback_s : float, s, optional
        modarm: read measured pressures at most this often in :meth:`advance`
        (when the controller supports it; None disables readback).
    handshake_timeout_s : float, s
        firmata: how long to wait for the version report (a real Arduino resets
        when the port opens and its bootloader takes ~2 s).
    write_mode : {"port", "pin"}
        firmata: digital port messages (0x90, default: every StandardFirmata) or
        set-digital-pin messages (0xF5, Firmata 2.5+).
    """

    def __init__(self, port_url: str, baud: int | None = None, protocol: str = "firmata", *,
                 reply_timeout_s: float = 0.05, retries: int = 3,
                 watchdog_ms: int = lp.DEFAULT_WATCHDOG_MS, heartbeat_s: float | None = None,
                 readback_s: float | None = 0.05, handshake_timeout_s: float = 5.0,
                 write_mode: str = "port"):
        if protocol not in PROTOCOLS:
            raise ConfigError(f"unknown serial protocol {protocol!r} (known: "
                              f"{', '.join(PROTOCOLS)})", field="hardware.protocol")
        if write_mode not in ("port", "pin"):
            raise ConfigError(f"write_mode must be 'port' or 'pin', got {write_mode!r}")
        if not lp.MIN_WATCHDOG_MS <= watchdog_ms <= lp.MAX_WATCHDOG_MS:
            raise ConfigError(f"watchdog {watchdog_ms} ms outside {lp.MIN_WATCHDOG_MS}.."
                              f"{lp.MAX_WATCHDOG_MS} ms")
        self.port_url, self.protocol = port_url, protocol
        self.baud = baud or DEFAULT_BAUD[protocol]
        self.reply_timeout_s, self.retries = reply_timeout_s, retries
        self.watchdog_ms = int(watchdog_ms)
        self.heartbeat_s = heartbeat_s if heartbeat_s is not None else watchdog_ms / 5000
        self.readback_s = readback_s
        self.handshake_timeout_s = handshake_timeout_s
        self.write_mode = write_mode
        self._port: serial.SerialBase | None = None
        self._log: RunSink | _NullSink = _NullSink()
        self._valves: dict[str, ValveSpec] = {}
        self._supply_mpa = 0.0
        self._shadow = fm.PortShadow()
        self._session: lp.LineSession | None = None
        self._hello: lp.HelloReply | None = None
        self._pressures_mpa: dict[str, float] = {}
        self._last_read_s = float("-inf")
        self._link_error: str | None = None
        self._vented = True     # nothing sent yet: nothing energised
        # Run time of I/O between the sequencer's calls: the last t_s it gave plus
        # the monotonic time since that call, never earlier than the previous stamp
        # (a call that comes late must not make the log run backwards).  I/O in open(),
        # before the run's first call, is stamped 0.
        self._t_base, self._mono_base, self._last_stamp = 0.0, None, 0.0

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
        self._check_map(valves, supply_mpa)
        self._valves = {v.valve: v for v in valves}
        self._supply_mpa, self._log = float(supply_mpa), log
        self._mark(0.0)
        try:
            self._port = serial.serial_for_url(self.port_url, baudrate=self.baud,
                                               timeout=_POLL_S, write_timeout=_WRITE_TIMEOUT_S)
        except (serial.SerialException, OSError, ValueError) as exc:
            raise HardwareError(f"cannot open serial port {self.port_url!r}: {exc} "
                                "(see `modarm ports` for the ports this machine has)") from exc
        try:
            self._guard(self._handshake, "open")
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
        self._guard(lambda: self._send(targets), "apply")

    def advance(self, t_s: float) -> Mapping[str, object]:
        """Heartbeat when due, read replies/pressures; return telemetry.

        Call this at least every ``heartbeat_s``: the heartbeat deliberately lives
        in the sequencer's loop (not a thread) so that a stalled host stops it
        and the controller's watchdog vents.
        """
        self._mark(t_s)
        self._require_open()
        self._guard(self._poll, "advance")
        return {"pressures_mpa": dict(self._pressures_mpa), "link": "ok"}

    def vent_all(self) -> bool:
        """Every valve to vent now; best effort, never raises.

        Returns False when the vent could not be delivered (the link is gone): the
        valves may still be energised (Firmata has no watchdog of its own)."""
        if self._port is None:
            return self._vented
        if not self._valves:
            return True
        try:
            if self.protocol == "firmata":
                self._write_ports(self._shadow.clear(), "vent all")
            elif self._session is not None:
                self._session.vent_all()
            self._vented = True
        except Exception as exc:  # noqa: BLE001 - the safe path must never raise
            self._vented = False
            self._link_error = self._link_error or str(exc)
            try:
                self._log.message(self._now(), f"vent_all could not reach the device: {exc}")
            except Exception:  # noqa: BLE001
                pass
        return self._vented

    def close(self) -> None:
        """Vent every valve, then release the port.  Idempotent."""
        if self._port is None:
            return
        self.vent_all()
        if self._session is not None:
            self._session.flush_pending()
        try:
            self._port.close()
        except Exception:  # noqa: BLE001 - a vanished port may fail to close
            pass
        self._port, self._session = None, None

    # -- checks (no I/O)
    def _check_map(self, valves: tuple[ValveSpec, ...], supply_mpa: float) -> None:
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
            if self.protocol == "firmata":
                if not 2 <= v.channel <= fm.MAX_PIN:
                    raise ConfigError(f"valve {v.valve}: Firmata pin {v.channel} unusable "
                                      f"(pins 0 and 1 carry the serial link; max "
                                      f"{fm.MAX_PIN})", field=f"valves.{v.valve}.channel")
                if v.proportional:
                    raise ConfigError(f"valve {v.valve} is proportional but Firmata drives "
                                      "on/off valves only (use protocol: modarm)",
                                      field=f"valves.{v.valve}.proportional")
            elif v.channel < 0:
                raise ConfigError(f"valve {v.valve}: channel {v.channel} < 0",
                                  field=f"valves.{v.valve}.channel")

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
            if value > spec.limit_mpa + _EPS_MPA:
                raise ConfigError(f"valve {name}: {what} {value:g} MPa exceeds its limit "
                                  f"{spec.limit_mpa:g} MPa; refused before sending anything")
            targets[name] = value
        return targets

    def _require_open(self) -> None:
        if self._port is None:
            raise HardwareError(f"serial backend on {self.port_url!r} is not open"
                                + (f" (link lost: {self._link_error})" if self._link_error
                                   else ""))

    def _guard(self, action, what: str) -> None:
        """Run ``action``; turn a lost link into one clear HardwareError."""
        try:
            action()
        except lp.LinkLostError as exc:
            self._lost(exc, what)
        except HardwareError:
            raise
        except OSError as exc:  # SerialException, EIO, the port vanished
            self._lost(exc, what)

    def _lost(self, exc: Exception, what: str) -> None:
        self._link_error = str(exc)
        raise HardwareError(f"serial link to {self.port_url!r} lost during {what}: {exc} "
                            "(device unplugged or reset?)") from exc

    def _handshake(self) -> None:
        self._port.reset_input_buffer()  # boot chatter or replies from an earlier run
        if self.protocol == "firmata":
            self._open_firmata()
        else:
            self._open_modarm()

    # -- firmata
    def _open_firmata(self) -> None:
        self._shadow = fm.PortShadow(frozenset(v.channel for v in self._valves.values()))
        parser = fm.FirmataParser(from_host=False)
        deadline = time.monotonic() + self.handshake_timeout_s
        report = None
        while report is None:
            # Re-ask every 0.5 s: queries sent while the bootloader runs are lost.
            self._write(fm.encode_version_query(), "version query")
            ask_again = min(deadline, time.monotonic() + 0.5)
            while report is None and time.monotonic() < ask_again:
                data = self._read_some()
                for msg in parser.feed(data):
                    if isinstance(msg, fm.VersionReport):
                        report = msg
            if report is None and time.monotonic() >= deadline:
                raise HardwareError(
                    f"no Firmata version report from {self.port_url!r} within "
                    f"{self.handshake_timeout_s:g} s: is StandardFirmata loaded and the baud "
                    f"rate {self.baud}?")
        if report.major != 2:
            raise HardwareError(f"board speaks Firmata {report.major}.{report.minor}; "
                                "modarm needs 2.x")
        pins = sorted(self._shadow.pins)
        self._write(b"".join(fm.encode_set_pin_mode(p, fm.MODE_OUTPUT) for p in pins),
                    f"pins {pins} OUTPUT")
        self._write_ports(self._shadow.clear(), "vent all")

    def _write_ports(self, ports: list[int], why: str) -> None:
        data = b"".join(self._shadow.message(p) for p in ports)
        if data:
            self._write(data, f"{why}: " + ", ".join(
                f"port {p}={self._shadow.masks[p]:08b}" for p in ports))

    def _send_firmata(self, targets: dict[str, float]) -> None:
        changed: list[int] = []
        pin_msgs = []
        for name, value in targets.items():
            pin = self._valves[name].channel
            port = self._shadow.set(pin, value > 0)
            if port not in changed:
                changed.append(port)
            pin_msgs.append(fm.encode_set_digital_pin(pin, int(value > 0)))
        note = ", ".join(f"{n} {'on' if v > 0 else 'off'}" for n, v in targets.items())
        if self.write_mode == "pin":
            self._write(b"".join(pin_msgs), note)
        else:
            self._write_ports(sorted(changed), note)

    # -- modarm
    def _open_modarm(self) -> None:
        self._session = lp.LineSession(self._port, reply_timeout_s=self.reply_timeout_s,
                                       retries=self.retries, on_io=self._io)
        self._hello = self._session.hello(self.watchdog_ms)
        top = max((v.channel for v in self._valves.values()), default=-1)
        if top >= self._hello.channels:
            raise ConfigError(f"valve map uses channel {top} but the controller has "
                              f"{self._hello.channels} (0..{self._hello.channels - 1})")
        if not self._hello.proportional:
            for v in self._valves.values():
                if v.proportional:
                    raise ConfigError(f"valve {v.valve} is proportional but the controller "
                                      "has no pressure set-points")
        self._session.vent_all()

    def _send_modarm(self, targets: dict[str, float]) -> None:
        onoff = {self._valves[n].channel: v > 0 for n, v in targets.items()
                 if not self._valves[n].proportional}
        kpa = {self._valves[n].channel: lp.kpa_from_mpa(v) for n, v in targets.items()
               if self._valves[n].proportional}
        if onoff:
            self._session.set_valves(onoff)
        if kpa:
            self._session.set_pressures(kpa)

    def _poll(self) -> None:
        if self.protocol == "firmata":
            data = self._read_some(block=False)
            if data:
                self._io("rx", data, "unsolicited")
            return
        session = self._session
        session.drain()
        now = time.monotonic()
        if (self.readback_s is not None and self._hello.readback
                and now - self._last_read_s >= self.readback_s):
            by_channel = {v.channel: n for n, v in self._valves.items()}
            kpa = session.read_pressures(by_channel)  # also feeds the watchdog
            self._last_read_s = now
            self._pressures_mpa = {by_channel[ch]: p / 1000.0 for ch, p in kpa.items()
                                   if ch in by_channel}
        elif now - session.last_tx_s >= self.heartbeat_s:
            session.heartbeat()

    # -- shared
    def _send(self, targets: dict[str, float]) -> None:
        if not targets:
            return
        if self.protocol == "firmata":
            self._send_firmata(targets)
        else:
            self._send_modarm(targets)

    def _write(self, data: bytes, note: str) -> None:
        self._port.write(data)
        self._io("tx", data, note)

    def _read_some(self, block: bool = True) -> bytes:
        waiting = self._port.in_waiting
        if waiting:
            data = self._port.read(waiting)
        else:
            data = self._port.read(1) if block else b""
        if data and block:
            self._io("rx", data, "firmata reply")
        return data
