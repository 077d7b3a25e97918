"""The simulated arm behind an emulated controller (``modarm emulate --plant ARM.yaml``).

A :class:`Plant` is what the emulated device's valves drive: the arm of an arm file
simulated by the simulated backend (:class:`~modarm.run.sim.SimBackend`, quasi-static
or with its dynamics), in real time on the device's clock.  Its inputs read the arm
file's sensors (the same :class:`~modarm.control.sensors.SimulatedSensors` as an
in-process run: seeded noise, bias, latency, dropouts), converted to what the wire
carries (an IMU's rotation as a quaternion about the arm axis, a pressure as ADC counts
through the sensor's calibration); ``T0`` carries the truth (tip rotation, height and
the plant's own tip loads), which a real controller never has.

Each session (the host's HELLO or handshake) starts the plant afresh at rest, and its
clock starts at 0 again when the session's first valve is energised (the host's first
step), so that the ``plant:`` loads, sensor faults and noise of a sequence happen at the
same run times as in process.  :meth:`Plant.record` is the true state at every tick.
"""
from __future__ import annotations

import array
import collections
import dataclasses
import math
import threading
from typing import Mapping, Sequence

from ..control.model import Quantities
from ..control.sensors import SensorFault, SimulatedSensors
from ..control.steps import PlantSpec
from ..plan import ValveCommand, ValveSpec
from ..run.sim import SimBackend
from .wiring import TRUTH_INPUT, inputs_of

#: the 10-bit ADC's range an analog input reports (counts)
ADC_MAX = 1023


class _Quiet:
    """The plant's own run sink: it keeps nothing (the host logs the run)."""

    def step(self, *a) -> None: ...
    def valves(self, *a) -> None: ...
    def io(self, *a, **k) -> None: ...
    def state(self, *a) -> None: ...
    def message(self, *a) -> None: ...
    def abort(self, *a) -> None: ...
    def close(self) -> None: ...


def wire_values(sensor, value: Sequence[float]) -> tuple[float, ...]:
    """A simulated reading in its input's wire units (:mod:`modarm.hw.sensing`)."""
    kind = sensor.input_kind
    if kind == "I":
        rot, rate = float(value[0]), float(value[1])
        half = math.radians(rot) / 2.0
        return (math.cos(half), 0.0, 0.0, math.sin(half), 0.0, 0.0, rate)
    if kind == "A":
        p = sensor.params
        mpa = float(value[0])
        if not math.isfinite(mpa):
            return (math.nan,)
        return (float(min(max(round(p.zero_counts + mpa * p.counts_per_mpa), 0), ADC_MAX)),)
    return tuple(float(v) for v in value)


class Plant:
    """The arm of ``loaded`` (a :class:`~modarm.config.arm_file.LoadedArm`), built as
    ``arm``, behind a device's channels (the arm file's valve map).

    Parameters
    ----------
    loaded : LoadedArm
    arm : Arm
        ``loaded`` built (on the plant's materials, in its model).
    valves : tuple of ValveSpec
        The arm file's valve map (channels).
    spec : PlantSpec, optional
        A sequence's ``plant:`` (the sensors' seed, tip loads, sensor faults).
    tick_hz : float, Hz
        The plant's ticks (the simulated backend's).
    dynamics : DynamicsConfig, optional
        Simulate with the arm's dynamics (None: quasi-static).
    faults : sequence of SensorFault
        Further sensor faults (``modarm emulate --sensor-silent/--sensor-freeze``).
    """

    def __init__(self, loaded, arm, valves: Sequence[ValveSpec], spec: PlantSpec | None = None,
                 *, tick_hz: float = 100.0, dynamics=None, faults: Sequence[SensorFault] = ()):
        self.loaded, self.arm = loaded, arm
        self.valves = tuple(valves)
        self.by_channel = {v.channel: v for v in self.valves if v.channel is not None}
        self.supply_mpa = float(loaded.spec.supply_mpa)
        self.spec = spec if spec is not None else PlantSpec()
        self.tick_hz, self.dynamics = float(tick_hz), dynamics
        self.faults = [SensorFault(f.sensor, f.stops_at_s, f.nan_at_s,
                                   getattr(f, "freezes_at_s", None)) for f in self.spec.faults]
        self.faults += list(faults)
        self.wiring = inputs_of(loaded.sensors)             # sensor name -> input
        # measured without latency: the device holds each reading back for its sensor's
        # latency when asked (at any time, not only at the plant's ticks)
        self.sensors = [cls(name, dataclasses.replace(params, latency_ms=0.0))
                        for name, cls, params in loaded.sensors if name in self.wiring]
        self._latency_s = {self.wiring[name]: 1e-3 * params.latency_ms
                           for name, _, params in loaded.sensors if name in self.wiring}
        for s in self.sensors:
            s.bind(arm)
        self._by_name = {s.name: s for s in self.sensors}
        self.quantities = Quantities(arm)
        self.backend: SimBackend | None = None
        self.epoch: float | None = None
        self._lock = threading.Lock()
        self._latest: dict[str, tuple[float, tuple[float, ...]]] = {}
        self._queued: dict[str, collections.deque] = {}
        # the truth, tick by tick, as packed doubles (a run of hours stays tens of MB)
        self._records = array.array("d")
        self._width = 6 + len(self.valves)
        self._sessions = 0

    # ---------------------------------------------------------------- DevicePlant
    def inputs(self) -> tuple[str, ...]:
        return (*self.wiring.values(), TRUTH_INPUT)

    def start(self, now: float, running: bool = False) -> None:
        """A session starts: the arm at rest, every valve vented, the clock at 0 (again
        at the first energised valve: ``running``)."""
        be = SimBackend(self.arm, self.loaded.group_valve, None, tick_hz=self.tick_hz,
                        geometry=False, dynamics=self.dynamics)
        be.open(self.valves, self.supply_mpa, _Quiet())
        be.sensing = SimulatedSensors(self.sensors, self.spec.seed, self.faults)
        spec = self.spec

        def disturbance(t_s, loads):
            tq, f = spec.tip_loads(t_s)
            return loads.replace(torque_nmm=loads.torque_nmm + tq,
                                 force_n=loads.force_n + f) if tq or f else loads
        be.disturbance = disturbance
        with self._lock:
            self.backend, self.epoch = be, now
            self._next_s = self._last_t = 0.0
            self._commands: dict[str, ValveCommand] = {}
            self._latest = {}
            self._queued = {i: collections.deque() for i in self._latency_s}
            self._running = running
            if not running:
                self._sessions += 1

    def step(self, now: float, setpoints_kpa: Mapping[int, float], asked: bool = False) -> None:
        """The device's valves at host time ``now``: tick the arm when a tick is due.

        The ticks are on the plant's grid (``k / tick_hz`` from the clock's zero, the
        session's first energised valve, which is the host's first step give or take the
        link's latency).  When the host asks for readings (``asked``) within half a tick
        of a grid time, that tick is computed first, after the valve commands the host
        sent before asking, as an in-process run orders them; without an ask a tick
        happens half a tick after its time, on the plant's own clock (a silent host does
        not stop the arm)."""
        be = self.backend
        if be is None:
            return
        if not self._running and any(sp > 0 for sp in setpoints_kpa.values()):
            self.start(now, running=True)      # the host's first step: the clock's zero
            be = self.backend
        t = now - self.epoch
        period = 1.0 / self.tick_hz
        if t + 1e-9 < self._next_s + (-0.5 if asked else 0.5) * period:
            return
        # the tick's own time on the plant's grid (as an in-process run's ticks), unless
        # the machine was so slow that a whole tick was missed: then catch up in one
        t = self._next_s if t - self._next_s < period else t
        self._next_s = t + period
        self._last_t = t
        self._apply(t, setpoints_kpa)
        be.advance(t)
        sensing = be.sensing
        measured = []
        for r in sensing.take():
            s = self._by_name[r.sensor]
            measured.append((self.wiring[r.sensor], (self.epoch + r.t_s, wire_values(s, r.value))))
        latest = {}
        x = be.last.x
        rot = self.quantities.value("rotation_deg", x)
        height = self.quantities.value("height_mm", x)
        tq, f = self.spec.tip_loads(t)
        latest[TRUTH_INPUT] = (self.epoch + t, (rot, height, tq, f))
        pressures = [be.valves[v.valve].p for v in self.valves]
        with self._lock:
            self._latest.update(latest)
            for i, reading in measured:
                self._queued[i].append(reading)
            # a reading reaches the device its sensor's latency after it was measured,
            # on the plant's grid (as in process)
            for i, queue in self._queued.items():
                lat = self._latency_s[i]
                while queue and queue[0][0] + lat <= self.epoch + t + 1e-9:
                    self._latest[i] = queue.popleft()
            self._records.extend((self._sessions, t, rot, height, tq, f, *pressures))

    def command(self, now: float, setpoints_kpa: Mapping[int, float]) -> None:
        """The device's valves changed at host time ``now``: they act from then on (not
        from the next tick), as a valve does."""
        be = self.backend
        if be is None:
            return
        if not self._running and any(sp > 0 for sp in setpoints_kpa.values()):
            self.start(now, running=True)      # the host's first step: the clock's zero
        self._apply(max(now - self.epoch, self._last_t), setpoints_kpa)

    def _apply(self, t: float, setpoints_kpa: Mapping[int, float]) -> None:
        changed = {}
        for ch, sp in setpoints_kpa.items():
            v = self.by_channel.get(ch)
            if v is None:
                continue
            if sp <= 0:
                cmd = ValveCommand(False, 0.0)
            elif v.proportional:
                cmd = ValveCommand(True, min(sp / 1000.0, v.limit_mpa))
            else:
                cmd = ValveCommand(True, min(self.supply_mpa, v.limit_mpa))
            if self._commands.get(v.valve) != cmd:
                changed[v.valve] = self._commands[v.valve] = cmd
        if changed:
            self.backend.apply(t, changed)

    def latest(self, now: float) -> dict[str, tuple[float, tuple[float, ...]]]:
        """Per input, the newest reading that has reached the device (its latency passed
        at the last tick)."""
        with self._lock:
            return dict(self._latest)

    def pressures_kpa(self) -> dict[int, float]:
        be = self.backend
        if be is None:
            return {ch: 0.0 for ch in self.by_channel}
        return {v.channel: 1000.0 * be.valves[v.valve].p for v in self.valves
                if v.channel is not None}

    # ------------------------------------------------------------------ record
    def record(self) -> dict:
        """The true state at every tick: ``{"columns": [...], "rows": [...]}`` (session,
        plant time s, tip rotation deg, tip height mm, tip torque N·mm, tip force N, each
        valve's pressure MPa)."""
        with self._lock:
            flat = self._records.tolist()
        w = self._width
        rows = [flat[k:k + w] for k in range(0, len(flat), w)]
        cols = ["session", "t_s", "rotation_deg", "height_mm", "torque_nmm", "force_n",
                *(f"{v.valve}_mpa" for v in self.valves)]
        return {"columns": cols, "rows": rows}

    def describe(self) -> dict:
        return {"arm": str(self.loaded.path), "tick_hz": self.tick_hz,
                "dynamics": self.dynamics is not None, "seed": self.spec.seed,
                "inputs": {n: i for n, i in self.wiring.items()}}


__all__ = ["Plant", "wire_values", "ADC_MAX"]
