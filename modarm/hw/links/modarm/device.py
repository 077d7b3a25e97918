"""An emulated controller speaking docs/protocol.md (``modarm emulate --protocol modarm``).

ACK/NAK, a heartbeat watchdog that vents on its own, pressure readback from a
first-order model of each channel's muscle, and (version 2) sensor frames: with a plant
behind it (``modarm emulate --plant ARM.yaml``, :class:`modarm.hw.device.DevicePlant`)
its valves drive the simulated arm and ``SENSE`` answers with the arm's sensors; its
clock may run offset and fast (``clock_offset_s``, ``clock_drift_ppm``).
"""
from __future__ import annotations

import math
from typing import Iterator

from modarm.hw.device import Device, DeviceEvent
from modarm.hw.links.modarm import lineproto as lp


class ModarmController(Device):
    """A controller speaking docs/protocol.md, with a first-order pressure model.

    Parameters
    ----------
    channels : int
        Channels ``0 .. channels-1`` (default 16).
    supply_kpa : float, kPa
        Pressure an energised on/off channel reaches; set-points are clipped to it.
    tau_s : float, s
        Time constant of the first-order pressure model.
    proportional, readback : bool
        Features reported in the HELLO reply (``P``: accepts PSET, ``R``: answers READ).
    protocol_version : int
        The newest version it speaks (2; 1 emulates a version-1 controller: no sensor
        frames, and a HELLO offering 2 is refused with ``NAK,ARG``).
    clock_offset_s, clock_drift_ppm : float
        Its clock reads ``clock_offset_s`` at start and runs this much fast (ppm).
    """

    default_channels = 16

    def __init__(self, channels: int = default_channels, *, supply_kpa: float = 400.0,
                 tau_s: float = 0.05, proportional: bool = True, readback: bool = True,
                 protocol_version: int = lp.PROTOCOL_VERSION, clock_offset_s: float = 0.0,
                 clock_drift_ppm: float = 0.0):
        super().__init__(channels)
        if protocol_version not in lp.VERSIONS:
            from modarm.errors import ConfigError
            raise ConfigError(f"versions {', '.join(map(str, lp.VERSIONS))} exist, got "
                              f"{protocol_version}", field="protocol_version")
        self.max_version = protocol_version
        self.features = (proportional, readback)
        self.hello = lp.HelloReply(1, channels, proportional, readback)
        self.supply_kpa, self.tau_s = supply_kpa, tau_s
        self.clock_offset_s, self.clock_drift = clock_offset_s, clock_drift_ppm * 1e-6
        self.setpoints = {ch: 0.0 for ch in range(channels)}   # kPa
        self.pressures = {ch: 0.0 for ch in range(channels)}   # kPa, modelled
        self.session = False      # a HELLO was accepted and not tripped since
        self.tripped = False      # the watchdog vented; needs a new HELLO
        self.watchdog_s = lp.DEFAULT_WATCHDOG_MS / 1000
        self.last_valid = 0.0
        self._last_tick: float | None = None
        self._lines = lp.LineSplitter(lp.MAX_LINE if protocol_version < 2 else lp.MAX_LINE_V2)

    def outputs(self) -> dict[int, int]:
        return {ch: int(sp > 0) for ch, sp in self.setpoints.items()}

    def vent(self) -> None:
        for ch in self.setpoints:
            self.setpoints[ch] = 0.0

    def pressures_kpa(self) -> dict[int, float]:
        if self.plant is not None:
            return self.plant.pressures_kpa()
        return dict(self.pressures)

    def clock_s(self, now: float) -> float:
        """The controller's own clock at host monotonic ``now``, s."""
        return self.clock_offset_s + (now - self.created) * (1.0 + self.clock_drift)

    def receive(self, data: bytes, now: float) -> Iterator[DeviceEvent]:
        """One event per line; an invalid line is ``BAD_FRAME`` (NAK when its seq reads)."""
        for line in self._lines.feed(data):
            try:
                frame = lp.parse_frame(line)
            except lp.FrameError as exc:
                replies = [] if exc.seq is None else [lp.encode_frame(exc.seq, lp.NAK, exc.reason)]
                yield DeviceEvent("BAD_FRAME", (exc.reason,), line, replies, is_command=False)
                continue
            self.last_valid = now  # any valid frame feeds the watchdog
            reply = self._execute(frame, now)
            if self.plant is not None and frame.command in (lp.SET, lp.PSET, lp.VENT):
                self.plant.command(now, dict(self.setpoints))
            yield DeviceEvent(frame.command, frame.args, line,
                              [lp.encode_frame(frame.seq, *reply, max_line=lp.MAX_LINE_V2)])

    def _execute(self, frame: lp.Frame, now: float = 0.0) -> tuple:
        """Reply (command, *args) to one valid frame; state changes only when valid."""
        cmd, args = frame.command, frame.args
        if cmd == lp.HELLO:
            try:
                version, watchdog_ms = int(args[0]), int(args[1])
            except (IndexError, ValueError):
                return lp.NAK, lp.NAK_ARG
            if not 1 <= version <= self.max_version or not (
                    lp.MIN_WATCHDOG_MS <= watchdog_ms <= lp.MAX_WATCHDOG_MS):
                return lp.NAK, lp.NAK_ARG
            self.vent()
            self.watchdog_s, self.session, self.tripped = watchdog_ms / 1000, True, False
            inputs = self.plant.inputs() if self.plant is not None and version >= 2 else ()
            self.hello = lp.HelloReply(version, self.channels, *self.features, inputs)
            self.start_session(now)
            return (lp.ACK, *self.hello.args())
        if cmd == lp.SENSE:
            if self.hello.version < 2 or not self.session:
                return lp.NAK, (lp.NAK_CMD if self.hello.version < 2 else
                                lp.NAK_WDT if self.tripped else lp.NAK_NOHELLO)
            have = self.hello.inputs
            wanted = list(args) or list(have)
            if any(a not in have for a in wanted):
                return lp.NAK, lp.NAK_ARG
            # a tick that is due happens before the answer (a real arm moves on its own
            # time, not at the emulator loop's next wake-up)
            if self.plant is not None:
                self.plant.step(now, dict(self.setpoints), asked=True)
            return (lp.ACK, *self._sense(wanted, now))
        if cmd == lp.VENT:
            self.vent()
            return (lp.ACK,)
        if cmd == lp.READ:
            if not self.hello.readback:
                return lp.NAK, lp.NAK_CMD
            try:
                channels = [int(a) for a in args] or sorted(self.pressures)
            except ValueError:
                return lp.NAK, lp.NAK_ARG
            if any(ch not in self.pressures for ch in channels):
                return lp.NAK, lp.NAK_CHAN
            return (lp.ACK, *(x for ch in channels for x in (ch, f"{self.pressures[ch]:.1f}")))
        if cmd not in (lp.SET, lp.PSET, lp.HB):
            return lp.NAK, lp.NAK_CMD
        if cmd == lp.PSET and not self.hello.proportional:
            return lp.NAK, lp.NAK_CMD
        if not self.session:
            return lp.NAK, (lp.NAK_WDT if self.tripped else lp.NAK_NOHELLO)
        if cmd == lp.HB:
            return (lp.ACK,)
        try:
            values = [(int(ch), float(v)) for ch, v in lp.pairs(args)]
        except ValueError:
            return lp.NAK, lp.NAK_ARG
        if not values:
            return lp.NAK, lp.NAK_ARG
        if any(ch not in self.setpoints for ch, _ in values):
            return lp.NAK, lp.NAK_CHAN
        if cmd == lp.SET and any(v not in (0.0, 1.0) for _, v in values):
            return lp.NAK, lp.NAK_ARG
        if cmd == lp.PSET and any(v < 0 or not math.isfinite(v) for _, v in values):
            return lp.NAK, lp.NAK_ARG
        for ch, v in values:  # all checked first, so a frame applies whole or not at all
            self.setpoints[ch] = v * self.supply_kpa if cmd == lp.SET else min(v, self.supply_kpa)
        return (lp.ACK,)

    def _sense(self, wanted: list[str], now: float) -> tuple[str, ...]:
        t = self.clock_s(now)
        t_us = int(t * 1e6) % lp.CLOCK_MODULO_US
        latest = self.plant.latest(now) if self.plant is not None else {}
        readings = []
        for name in wanted:
            if name in latest:
                sampled, values = latest[name]
                # both on the controller's microsecond clock, so that t_us - age_us is the
                # same for every answer that repeats this sample
                sample_us = int(self.clock_s(min(sampled, now)) * 1e6) % lp.CLOCK_MODULO_US
                age_us = (t_us - sample_us) % lp.CLOCK_MODULO_US
                readings.append((name, age_us, values))
        return lp.SenseReply(t_us, tuple(readings)).args()

    def tick(self, now: float) -> str | None:
        if self.plant is not None:
            self.plant.step(now, {ch: sp for ch, sp in self.setpoints.items()})
        if self._last_tick is not None:
            gain = 1.0 - math.exp(-(now - self._last_tick) / self.tau_s)
            for ch, sp in self.setpoints.items():
                self.pressures[ch] += (sp - self.pressures[ch]) * gain
        self._last_tick = now
        if self.session and now - self.last_valid > self.watchdog_s:
            self.vent()
            self.session, self.tripped = False, True
            return "WATCHDOG_VENT"
        return None


__all__ = ["ModarmController"]
