"""An emulated controller speaking docs/protocol.md (``modarm emulate --protocol modarm``).

ACK/NAK, a heartbeat watchdog that vents on its own, and pressure readback from a
first-order model of each channel's muscle.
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
    """

    default_channels = 16

    def __init__(self, channels: int = default_channels, *, supply_kpa: float = 400.0,
                 tau_s: float = 0.05, proportional: bool = True, readback: bool = True):
        super().__init__(channels)
        self.hello = lp.HelloReply(lp.PROTOCOL_VERSION, channels, proportional, readback)
        self.supply_kpa, self.tau_s = supply_kpa, tau_s
        self.setpoints = {ch: 0.0 for ch in range(channels)}   # kPa
        self.pressures = {ch: 0.0 for ch in range(channels)}   # kPa, modelled
        self.session = False      # a HELLO was accepted and not tripped since
        self.tripped = False      # the watchdog vented; needs a new HELLO
        self.watchdog_s = lp.DEFAULT_WATCHDOG_MS / 1000
        self.last_valid = 0.0
        self._last_tick: float | None = None
        self._lines = lp.LineSplitter()

    def outputs(self) -> dict[int, int]:
        return {ch: int(sp > 0) for ch, sp in self.setpoints.items()}

    def vent(self) -> None:
        for ch in self.setpoints:
            self.setpoints[ch] = 0.0

    def pressures_kpa(self) -> dict[int, float]:
        return dict(self.pressures)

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
            reply = self._execute(frame)
            yield DeviceEvent(frame.command, frame.args, line, [lp.encode_frame(frame.seq, *reply)])

    def _execute(self, frame: lp.Frame) -> tuple:
        """Reply (command, *args) to one valid frame; state changes only when valid."""
        cmd, args = frame.command, frame.args
        if cmd == lp.HELLO:
            try:
                version, watchdog_ms = int(args[0]), int(args[1])
            except (IndexError, ValueError):
                return lp.NAK, lp.NAK_ARG
            if version != lp.PROTOCOL_VERSION or not (
                    lp.MIN_WATCHDOG_MS <= watchdog_ms <= lp.MAX_WATCHDOG_MS):
                return lp.NAK, lp.NAK_ARG
            self.vent()
            self.watchdog_s, self.session, self.tripped = watchdog_ms / 1000, True, False
            return (lp.ACK, *self.hello.args())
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

    def tick(self, now: float) -> str | None:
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
