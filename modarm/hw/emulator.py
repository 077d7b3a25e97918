"""A valve-bank emulator behind a real pseudo-terminal, for any protocol that has a device.

``DeviceEmulator(protocol)`` opens a pty pair; :attr:`DeviceEmulator.path`
(``/dev/pts/N``) is opened by pyserial exactly like ``/dev/ttyACM0``, so tests and
rehearsals exercise the real serial stack.  What the device does comes from the
protocol's link (``Link.device``, a :class:`~modarm.hw.device.Device`): modarm's own

* ``"firmata"``: a board running StandardFirmata 2.5 (answers the version and
  firmware queries, tracks pin modes and pin levels; a HIGH output pin is an
  energised valve), ``modarm/hw/links/firmata/device.py``;
* ``"modarm"``: a controller speaking ``docs/protocol.md`` (ACK/NAK, a heartbeat
  watchdog that vents on its own, pressure readback from a first-order model),
  ``modarm/hw/links/modarm/device.py``.

This module owns what every device shares: the pty loop, the timeline of what was
received (monotonic time, decoded command, output levels afterwards) and fault
injection (:class:`Faults`).  Run it in a background thread
(:meth:`DeviceEmulator.start`, for tests) or in the foreground
(:meth:`DeviceEmulator.run`, for ``modarm emulate``).
"""
from __future__ import annotations

import errno
import json
import os
import pty
import random
import select
import threading
import time
import tty
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from modarm import plugins
from modarm.checks import write_atomically
from modarm.errors import ConfigError
from modarm.hw.device import Device
from modarm.hw.link import Link, check_options

_TICK_S = 0.002  # select timeout: bounds watchdog, model and delayed-reply jitter

#: ``modarm emulate --record``'s schema (docs/schemas.md)
TIMELINE_SCHEMA = "modarm.emulator_timeline/1"


def device_class(protocol: str) -> type[Device]:
    """The emulated device of the installed link ``protocol``.

    Raises
    ------
    ConfigError
        Unknown protocol (listing the installed ones), or a link that offers no device.
    """
    link = plugins.load(plugins.LINKS, protocol, Link)
    device = link.device
    if device is None:
        raise ConfigError(f"{plugins.where(plugins.LINKS, protocol)} has no emulated device "
                          "(its link sets no 'device'), so it cannot be emulated")
    if not (isinstance(device, type) and issubclass(device, Device)):
        raise ConfigError(f"{plugins.where(plugins.LINKS, protocol)}: its device {device!r} does "
                          "not derive from modarm.hw.device.Device: did you forget to subclass it?")
    return device


@dataclass(frozen=True)
class Faults:
    """Faults the emulator injects (all off by default).

    Parameters
    ----------
    drop_every : int
        Drop every N-th reply (0: never).
    drop_probability : float
        Drop each reply with this probability (seeded).
    corrupt_every : int
        Flip one bit in every N-th reply that was not dropped (0: never).
    corrupt_probability : float
        Flip one bit in each reply with this probability (seeded).
    delay_ms : float, ms
        Send every reply this late.
    disconnect_after : int
        Close the pty right after the N-th command is received (0: never).
    disconnect_after_s : float, s
        Close the pty this long after the host's session started (0: never).
    seed : int
        Seed of the probabilistic faults.
    from_s : float, s
        The reply faults (drop, corrupt, delay) start this long after the session
        started (the host's handshake; 0: from the first reply).
    """

    drop_every: int = 0
    drop_probability: float = 0.0
    corrupt_every: int = 0
    corrupt_probability: float = 0.0
    delay_ms: float = 0.0
    disconnect_after: int = 0
    disconnect_after_s: float = 0.0
    seed: int = 0
    from_s: float = 0.0


@dataclass(frozen=True)
class TimelineEvent:
    """One thing the device received or did.

    ``t`` is ``time.monotonic()`` (s) when the bytes were read; ``command`` the
    decoded command (``SET_PIN_MODE``, ``DIGITAL_PORT``, ``SET``, ``HB`` ...) or a
    device event (``WATCHDOG_VENT``, ``DISCONNECT``, ``BAD_FRAME``); ``outputs``
    the level (0/1) of every output pin/channel after it.
    """

    t: float
    command: str
    args: tuple = ()
    raw: bytes = b""
    outputs: dict[int, int] = field(default_factory=dict)

    def as_dict(self) -> dict:
        """JSON-ready form (raw bytes as hex)."""
        return {"t": self.t, "command": self.command, "args": list(self.args),
                "raw": self.raw.hex(" "), "outputs": {str(k): v for k, v in self.outputs.items()}}


# --------------------------------------------------------------------------- emulator
class DeviceEmulator:
    """A device behind a pseudo-terminal (see the module docstring).

    Parameters
    ----------
    protocol : str
        An installed link whose class offers a device (``firmata``, ``modarm``).
    faults : Faults
    channels : int, optional
        Outputs 0..channels-1 exist (default: the device's ``default_channels``:
        20 firmata pins, an Uno; 16 modarm channels).
    **device_options
        Passed to the device; each takes its own and refuses the rest with a
        ConfigError.  modarm: ``supply_kpa`` (kPa an energised on/off channel
        reaches, 400), ``tau_s`` (s, time constant of its first-order pressure model,
        0.05), ``proportional`` and ``readback`` (features reported in its HELLO
        reply, both True).  firmata: none.
    """

    def __init__(self, protocol: str = "firmata", *, faults: Faults = Faults(),
                 channels: int | None = None, plant=None, **device_options: object):
        device_cls = device_class(protocol)
        check_options(device_cls, device_options, f"the {protocol} emulator")
        self.protocol, self.faults = protocol, faults
        self._device: Device = device_cls(
            device_cls.default_channels if channels is None else channels, **device_options)
        #: the simulated arm behind the valves (:class:`~modarm.hw.device.DevicePlant`)
        self.plant = plant
        self._device.plant = plant
        self._master, self._slave = pty.openpty()
        # Raw on both ends: no echo, no CR/LF translation, no ^C or XON handling.
        tty.setraw(self._master)
        tty.setraw(self._slave)
        os.set_blocking(self._master, False)  # a host that stops reading must not hang us
        self.path = os.ttyname(self._slave)
        self._lock = threading.RLock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._timeline: list[TimelineEvent] = []
        self._received = bytearray()
        self._sent = bytearray()
        self._pending: list[tuple[float, bytes]] = []  # (due time, reply) for delay_ms
        self._rng = random.Random(faults.seed)
        self._replies = 0
        self._commands = 0
        self.connected = True
        self.started_at = time.monotonic()

    # -- observation (thread-safe copies)
    @property
    def timeline(self) -> list[TimelineEvent]:
        with self._lock:
            return list(self._timeline)

    @property
    def received(self) -> bytes:
        """Every byte the host sent, in order."""
        with self._lock:
            return bytes(self._received)

    @property
    def sent(self) -> bytes:
        """Every reply byte actually written to the host (after faults)."""
        with self._lock:
            return bytes(self._sent)

    def outputs(self) -> dict[int, int]:
        """Current level (0/1) of every output pin (firmata) or channel (modarm)."""
        with self._lock:
            return self._device.outputs()

    def vented(self) -> bool:
        """True when no output is energised."""
        return not any(self.outputs().values())

    def pressures_kpa(self) -> dict[int, float]:
        """Modelled pressure per channel, kPa (modarm); empty when the device has no model."""
        with self._lock:
            return self._device.pressures_kpa()

    def wait_until(self, condition: Callable[[], bool], timeout_s: float) -> bool:
        """Poll ``condition`` until it holds or ``timeout_s`` passes; return it."""
        deadline = time.monotonic() + timeout_s
        while not condition():
            if time.monotonic() > deadline:
                return False
            time.sleep(0.002)
        return True

    def write_timeline(self, path: str | Path) -> None:
        """Write the timeline as JSON (``{"schema", "modarm_version", "protocol", "path",
        "started_at", "events": [...]}``, docs/schemas.md).

        Raises
        ------
        OutputError
            It could not be written (the message names the file and why)."""
        from .. import __version__
        doc = {"schema": TIMELINE_SCHEMA, "modarm_version": __version__, "protocol": self.protocol,
               "path": self.path, "started_at": self.started_at,
               "events": [e.as_dict() for e in self.timeline]}
        if self.plant is not None:   # the truth a run can be scored against
            doc["plant"] = {**self.plant.describe(), "truth": self.plant.record()}
        # never half a file: a reader (or a kill during the write) sees the old or the new
        write_atomically(path, json.dumps(doc, indent=1) + "\n", "the timeline")

    # -- running
    def start(self) -> "DeviceEmulator":
        """Serve in a daemon thread; returns self."""
        self._thread = threading.Thread(target=self.run, name=f"emulator {self.path}",
                                        daemon=True)
        self._thread.start()
        return self

    def stop(self, timeout_s: float = 2.0) -> None:
        """Stop serving and release the pty (idempotent)."""
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout_s)
        self._close_pty()

    def __enter__(self) -> "DeviceEmulator":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    def run(self) -> None:
        """Serve until :meth:`stop` (or the fault-injected disconnect)."""
        try:
            while not self._stop.is_set() and self.connected:
                self._serve_once()
        finally:
            if self.connected and self._thread is None:
                self._close_pty()

    def _serve_once(self) -> None:
        try:
            ready, _, _ = select.select([self._master], [], [], _TICK_S)
        except (OSError, ValueError):
            self._disconnect("pty closed")
            return
        now = time.monotonic()
        if ready:
            try:
                data = os.read(self._master, 4096)
            except BlockingIOError:
                data = b""
            except OSError as exc:
                if exc.errno != errno.EIO:  # EIO: no host has the slave open; keep serving
                    raise
                data = b""
            if data:
                self._handle(data, now)
        with self._lock:
            event = self._device.tick(now)
            if event:
                self._record(now, event, (), b"")
            for data in self._device.pushed():   # unasked: a Firmata board's reports
                self._queue_reply(data, now)
        self._flush_due(now)
        if (self.faults.disconnect_after_s and self._device.epoch is not None
                and now - self._device.epoch >= self.faults.disconnect_after_s):
            self._disconnect(f"after {self.faults.disconnect_after_s} s")

    def _handle(self, data: bytes, now: float) -> None:
        with self._lock:
            self._received += data
            for command, args, raw, replies, is_command in self._device.receive(data, now):
                self._record(now, command, args, raw)
                if is_command:
                    self._commands += 1
                if self.faults.disconnect_after and self._commands >= self.faults.disconnect_after:
                    # gone before answering: the N-th command never gets its reply
                    self._disconnect(f"after {self._commands} commands")
                    return
                for reply in replies:
                    self._queue_reply(reply, now)

    def _record(self, now: float, command: str, args: tuple, raw: bytes) -> None:
        self._timeline.append(TimelineEvent(now, command, tuple(args), raw,
                                            self._device.outputs()))

    @property
    def device(self) -> Device:
        return self._device

    def _faulty(self, now: float) -> bool:
        start = self._device.epoch if self._device.epoch is not None else self.started_at
        return now - start >= self.faults.from_s - 1e-9

    def _queue_reply(self, reply: bytes, now: float) -> None:
        f = self.faults
        if f.from_s > 0 and not self._faulty(now):
            self._pending.append((now, reply))
            self._flush_due(now)
            return
        self._replies += 1
        if ((f.drop_every and self._replies % f.drop_every == 0)
                or (f.drop_probability and self._rng.random() < f.drop_probability)):
            return
        if ((f.corrupt_every and self._replies % f.corrupt_every == 0)
                or (f.corrupt_probability and self._rng.random() < f.corrupt_probability)):
            reply = self._corrupt(reply)
        self._pending.append((now + f.delay_ms / 1000.0, reply))
        self._flush_due(now)

    def _corrupt(self, reply: bytes) -> bytes:
        # Keep the first byte ('$' or the Firmata command) and a final '\n' intact so
        # that the framing survives and only the checksum/content reveals the fault.
        last = len(reply) - 1 if reply.endswith(b"\n") else len(reply)
        if last <= 1:
            return reply
        data = bytearray(reply)
        data[self._rng.randrange(1, last)] ^= 1 << self._rng.randrange(7)
        return bytes(data)

    def _flush_due(self, now: float) -> None:
        with self._lock:
            due = [r for t, r in self._pending if t <= now]
            self._pending = [(t, r) for t, r in self._pending if t > now]
            for reply in due:
                try:
                    os.write(self._master, reply)
                    self._sent += reply
                except BlockingIOError:
                    pass  # the host is not reading: a real device would drop it too
                except OSError:
                    self._disconnect("write failed")
                    return

    def _disconnect(self, why: str) -> None:
        """The cable is pulled: outputs drop (gate pull-downs vent), the pty closes."""
        with self._lock:
            if not self.connected:
                return
            self._device.vent()
            self._pending.clear()
            self._record(time.monotonic(), "DISCONNECT", (why,), b"")
            self._close_pty()

    def _close_pty(self) -> None:
        with self._lock:
            self.connected = False
            for fd in (self._master, self._slave):
                try:
                    os.close(fd)
                except OSError:
                    pass
            self._master = self._slave = -1


# --------------------------------------------------------------------------- latency
def measure_command_latency(protocol: str = "firmata", n: int = 50, period_s: float = 0.01,
                            *, busy_wait_s: float = 0.001) -> dict[str, float]:
    """Send ``n`` timed commands through :class:`SerialBackend` to an emulator.

    A minimal real-time loop stands in for the sequencer's: ``time.sleep`` until
    ``busy_wait_s`` before each planned time, then spin, then ``apply``.  What is
    measured is the emulator's receive time minus the planned time, i.e. the
    backend's own overhead plus the pty hop (and this loop's wake-up error).

    Returns
    -------
    dict
        ``median_ms``, ``p95_ms``, ``max_ms`` and ``n``.
    """
    from modarm.hw.serial_backend import SerialBackend  # the backend is a layer above us
    from modarm.plan import ValveCommand, ValveSpec

    class _Counter:
        tx_bytes = 0

        def io(self, t_s, direction, data, note=""):
            self.tx_bytes += len(data) if direction == "tx" else 0

        def message(self, t_s, text):
            pass

    valves = (ValveSpec("V1", ("bench",), 2, 0.4),)
    with DeviceEmulator(protocol) as emulator:
        backend = SerialBackend(emulator.path, protocol=protocol, readback_s=None)
        sink = _Counter()
        backend.open(valves, 0.4, sink)
        try:
            # Firmata has no ACK: let the emulator finish the handshake's messages.
            emulator.wait_until(lambda: len(emulator.received) >= sink.tx_bytes, 1.0)
            first = len(emulator.timeline)
            start = time.monotonic() + 0.02
            planned = [start + k * period_s for k in range(n)]
            for k, t_plan in enumerate(planned):
                pause = t_plan - busy_wait_s - time.monotonic()
                if pause > 0:
                    time.sleep(pause)
                while time.monotonic() < t_plan:
                    pass
                backend.apply(t_plan - start, {"V1": ValveCommand(k % 2 == 0, 0.4)})
            emulator.wait_until(lambda: len(emulator.timeline) >= first + n, 1.0)
        finally:
            backend.close()
        received = [e.t for e in emulator.timeline[first:first + n]]
    if len(received) != n:
        raise RuntimeError(f"emulator saw {len(received)} of {n} commands")
    lat = sorted((r - p) * 1000.0 for r, p in zip(received, planned))
    return {"n": n, "median_ms": lat[n // 2], "p95_ms": lat[min(n - 1, int(0.95 * n))],
            "max_ms": lat[-1]}
