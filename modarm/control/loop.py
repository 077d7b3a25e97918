"""The control loop a run drives once per tick: readings in, estimate, law, valves out.

The sequencer calls :meth:`ControlLoop.begin` when a plan step starts and
:meth:`ControlLoop.tick` after every backend tick; the loop takes the readings that
have arrived (from any source with ``take()``), updates the estimator, and during a
control step runs the step's controller and returns the valve commands to send.  It
watches the run's safety (any of these raises :class:`ControlFault`, which the
sequencer turns into the usual abort: every valve vented, the log complete, exit 1):

* a sensor silent for three of its periods (nothing usable arrived: a reading older on
  arrival than its sensor's latency plus one of its periods plus the estimator's
  ``max_late_ms`` is dropped and counted, never used);
* a noisy sensor frozen (:attr:`~modarm.control.sensors.Sensor.frozen_readings`
  readings in a row with the very same values);
* a reading that is NaN (or infinite);
* the estimator not converging ``max_unconverged`` ticks in a row;
* the tracking error beyond ``abort_error`` for longer than ``abort_after_s``.

It keeps the run log's ``control`` (one entry per control step,
:func:`modarm.control.results.step_entry`) and ``signals`` (columns at the control
rate), and adds the signals to the tick's telemetry as scalars (``control/...``) for
the rerun recording and ``--plots``.
"""
from __future__ import annotations

import collections
import math
import time
from typing import Callable, Mapping

from ..errors import ModarmError
from ..plan import ValveCommand
from ..telemetry import Scalar, Telemetry
from .controllers import ValveDrive
from .estimators import Estimate, Estimator
from .model import ControlModel, unit_of
from .results import age_quantiles, step_entry
from .sensors import Reading
from .steps import ControlPlan, ControlStep


class ControlFault(ModarmError, RuntimeError):
    """The closed loop cannot go on safely (a silent sensor, NaN, a lost estimate, an
    error beyond its bound)."""


#: a sensor is silent after this many of its periods without a reading
SILENT_PERIODS = 3
#: a reading older on arrival than its sensor's latency and one of its periods by more
#: than this is dropped (s), unless the estimator says otherwise (``max_late_ms``)
MAX_LATE_S = 0.010
#: readings whose ages a step keeps for its quantiles (the newest)
KEEP_AGES = 20000


class ControlLoop:
    """One run's closed loop (module docstring).

    Parameters
    ----------
    plan : ControlPlan
    model : ControlModel
        The controller's model, its sensors bound to it.
    estimator : Estimator
        Started on ``model``.
    readings : object with ``take() -> list[Reading]``
        Where the readings arrive from (the simulated sensors, a device).
    truth : callable, optional
        ``() -> (quantities, torque_nmm, force_n)`` of the simulated plant, for the log's
        ``truth`` column (None on hardware).
    progress : callable, optional
        ``() -> progress(done, total)`` (or None): one per controller that tabulates
        before the run (``inverse_pi``'s inverse statics).
    """

    def __init__(self, plan: ControlPlan, model: ControlModel, estimator: Estimator, readings,
                 truth: Callable[[], tuple] | None = None, progress=None) -> None:
        self.plan, self.model, self.estimator = plan, model, estimator
        self.source, self.truth = readings, truth
        self.latest: dict[str, Reading] = {}
        self.received: dict[str, float] = {}
        self.commanded: dict[str, ValveCommand] = {v.valve: ValveCommand(False, 0.0)
                                                  for v in model.valves}
        self.controllers = {}
        for s in plan.steps:
            c = s.controller_cls(s.params)
            c.prepare(model, s, progress() if progress is not None else None)
            self.controllers[s.index] = c
        self.step: ControlStep | None = None
        self.entries: list[dict] = []
        self.columns: dict[str, list] = {"t_s": [], "step": [], "target": [], "truth": [],
                                         "sensed": [], "estimate": [], "estimated_load": []}
        #: a plant behind a port reports its truth with its own time (the run time it was
        #: measured at): a column of its own, to compare runs at the plant's times
        self._truth_time = getattr(readings, "truth_time", None)
        if self._truth_time is not None:
            self.columns["truth_t_s"] = []
        for v in model.spec:
            self.columns[v] = []
        #: per control tick: the wall time of the readings, estimate, law and drive, and
        #: the thread's CPU time for them (what neighbours cannot steal), s
        self.compute_s: list[float] = []
        self.compute_cpu_s: list[float] = []
        self.estimate: Estimate | None = None
        self._sensors = {s.name: s for s in model.sensors}
        self._pressure_of = {s.params.valve: s.name for s in model.sensors
                             if s.type_name == "pressure"}
        late_ms = getattr(estimator.params, "max_late_ms", None)
        self.max_late_s = MAX_LATE_S if late_ms is None else 1e-3 * late_ms
        #: readings dropped as too late, per sensor (the run); the ages of those used
        self.dropped: dict[str, int] = {s: 0 for s in self._sensors}
        self._late: dict[str, float] = {}
        self._same: dict[str, int] = {}
        self._prev: dict[str, tuple] = {}
        #: the ages of the readings used in this step (the newest ``KEEP_AGES``), their
        #: count and the oldest: bounded, a step may last hours
        self.ages_s: collections.deque = collections.deque(maxlen=KEEP_AGES)
        self._n_ages, self._oldest = 0, 0.0
        #: the run's real time, s (set by a real-time sequencer; None: the ticks' times)
        self.clock: Callable[[], float] | None = None
        self._unconverged = 0
        self._t_started = 0.0
        self._outside_since: float | None = None
        self._t = 0.0

    # -------------------------------------------------------------- the sequencer
    def begin(self, t_s: float, index: int, commands: Mapping[str, ValveCommand], cycle: int = 0) -> None:
        """Plan step ``index`` starts at ``t_s`` with its timed ``commands``."""
        self._finish(t_s)
        self.commanded.update(commands)
        step = self.plan.step_at(index)
        self.step = step
        if step is None:
            return
        step.cycle = cycle
        self._t_started = t_s
        self._outside_since = None
        self.drive = ValveDrive(self.model, step.valves, step.pwm, t_s, self.commanded,
                                step.pressure_loop)
        self.law = self.controllers[index]
        self.law.start(t_s, self.drive.current_effort(), self.drive.effort_range)
        self._rows0 = len(self.columns["t_s"])
        self.ages_s.clear()
        self._n_ages, self._oldest, self._dropped0 = 0, 0.0, dict(self.dropped)
        self._saturated = 0
        self._last_t = t_s

    def tick(self, t_s: float, state: Telemetry | None) -> tuple[dict[str, ValveCommand], Telemetry | None]:
        """After the backend's tick at ``t_s``: the commands to send, and the telemetry
        with the control scalars added."""
        self._t = t_s
        c0, u0 = time.perf_counter(), time.thread_time()
        for r in self.source.take():
            sensor = self._sensors.get(r.sensor)
            age = r.received_s - r.t_s
            if sensor is not None and age - self._normal_age(sensor) > self.max_late_s + 1e-9:
                self.dropped[r.sensor] += 1        # late but valid: counted, never used
                self._late[r.sensor] = age
                continue
            self.ages_s.append(age)
            self._n_ages += 1
            self._oldest = max(self._oldest, age)
            self.latest[r.sensor] = r
            self.received[r.sensor] = r.received_s
            if not all(math.isfinite(v) for v in r.value):
                raise ControlFault(f"sensor '{r.sensor}' read {', '.join(map(str, r.value))} "
                                   f"at t = {r.t_s:.3f} s")
            if sensor is not None and sensor.frozen_readings and sensor.params.noise > 0:
                same = self._same[r.sensor] = (self._same.get(r.sensor, 0) + 1
                                               if self._prev.get(r.sensor) == r.value else 0)
                self._prev[r.sensor] = r.value
                if same + 1 >= sensor.frozen_readings:
                    raise ControlFault(f"sensor '{r.sensor}' frozen: {same + 1} readings in a row "
                                       f"read exactly {', '.join(f'{v:g}' for v in r.value)} "
                                       f"(to t = {r.t_s:.3f} s), though its noise is "
                                       f"{sensor.params.noise:g}")
        pressures = {v: (c.pressure_mpa if c.energised else 0.0) for v, c in self.commanded.items()}
        est = self.estimator.update(t_s, self.latest, pressures)
        self.estimate = est
        step = self.step
        if step is None:
            return {}, state
        self._check_sensors(t_s if self.clock is None else max(t_s, self.clock()))
        self._unconverged = 0 if est.converged else self._unconverged + 1
        if self._unconverged >= step.max_unconverged:
            raise ControlFault(f"the {self.estimator.name} estimator has not converged for "
                               f"{self._unconverged} ticks (residual {est.residual:.3g})")
        target = step.target.at(t_s - self._t_started)
        value = self._value(step, est)
        dt = t_s - self._last_t
        effort, saturated = self.law.step(t_s, dt, target, value, est, self._rate(step))
        if not math.isfinite(effort):
            raise ControlFault(f"controller {step.controller_cls.name} gave effort {effort}")
        commands = self.drive.command(t_s, effort, self._sensed_pressures())
        self.compute_s.append(time.perf_counter() - c0)
        self.compute_cpu_s.append(time.thread_time() - u0)
        self.commanded.update(commands)
        self._saturated += bool(saturated)
        self._last_t = t_s
        truth_q = self.truth()[0] if self.truth is not None else None
        true_value = truth_q[step.quantity] if truth_q is not None else math.nan
        self._check_error(t_s, target, true_value if truth_q is not None else value)
        self._record(t_s, step, target, true_value, self._sensed(step), est)
        if state is not None:
            state = state.with_scalars(self._scalars(step, target, true_value, est))
        return commands, state

    def close(self) -> None:
        """The run ended (or aborted): the last control step's entry."""
        self._finish(self._t)

    # ---------------------------------------------------------------- the parts
    def _value(self, step: ControlStep, est: Estimate) -> float:
        if step.source == "estimate":
            return est.quantities[step.quantity]
        if step.source == "truth":
            return self.truth()[0][step.quantity]
        return self._sensed(step)

    def _sensed(self, step: ControlStep) -> float:
        """The quantity as a sensor reads it (NaN where none does)."""
        for s in self.model.sensors:
            r = self.latest.get(s.name)
            if r is None:
                continue
            if step.quantity == "rotation_deg" and s.type_name == "imu" and s.params.at == "tip":
                return r.value[0]
            if step.quantity == "height_mm" and s.type_name == "length" and s.params.module == "tip":
                return r.value[0]
        return math.nan

    def _sensed_pressures(self) -> dict[str, float]:
        """The valves' latest sensed pressures, MPa (those with a pressure sensor)."""
        out = {}
        for v, name in self._pressure_of.items():
            r = self.latest.get(name)
            if r is not None:
                out[v] = r.value[0]
        return out

    def _rate(self, step: ControlStep) -> float:
        """The quantity's rate as a sensor measures it (the tip IMU's angular rate), NaN
        where none does."""
        if step.quantity != "rotation_deg":
            return math.nan
        for s in self.model.sensors:
            r = self.latest.get(s.name)
            if r is not None and s.type_name == "imu" and s.params.at == "tip":
                return r.value[1]
        return math.nan

    @staticmethod
    def _normal_age(sensor) -> float:
        """How old a reading may be on arrival without being late, s: its sensor's latency
        plus one of its periods (a host asks at its own phase, not the sensor's)."""
        return 1e-3 * sensor.params.latency_ms + sensor.period_s

    def _check_sensors(self, t_s: float) -> None:
        for s in self.model.sensors:
            last = self.received.get(s.name, 0.0)
            if t_s - last >= SILENT_PERIODS * s.period_s - 1e-9:
                late = ""
                if s.name in self._late:
                    n = self.dropped[s.name]
                    late = (f"; {n} reading{'s' if n != 1 else ''} came too late and "
                            f"{'were' if n != 1 else 'was'} dropped, "
                            f"the last {1e3 * self._late[s.name]:.1f} ms after it was measured "
                            f"(accepted: its latency {s.params.latency_ms:g} ms, one "
                            f"{1e3 * s.period_s:g} ms period and {1e3 * self.max_late_s:g} ms)")
                raise ControlFault(f"sensor '{s.name}' silent since t = {last:.3f} s "
                                   f"({SILENT_PERIODS} of its {1e3 * s.period_s:g} ms periods)"
                                   + late)

    def _check_error(self, t_s: float, target: float, value: float) -> None:
        step = self.step
        if step.abort_error is None or not math.isfinite(value):
            return
        if abs(value - target) > step.abort_error:
            if self._outside_since is None:
                self._outside_since = t_s
            elif t_s - self._outside_since >= step.abort_after_s - 1e-9:
                raise ControlFault(f"{step.quantity} off its target by {value - target:+.2f} "
                                   f"{unit_of(step.quantity)} for {t_s - self._outside_since:.2f} s "
                                   f"(bound {step.abort_error:g} for {step.abort_after_s:g} s)")
        else:
            self._outside_since = None

    def _record(self, t_s, step, target, truth, sensed, est) -> None:
        col = self.columns
        col["t_s"].append(t_s)
        col["step"].append(step.name)
        col["target"].append(target)
        col["truth"].append(truth)
        if self._truth_time is not None:
            col["truth_t_s"].append(self._truth_time())
        col["sensed"].append(sensed)
        col["estimate"].append(est.quantities[step.quantity])
        col["estimated_load"].append(est.torque_nmm)
        for v, c in self.commanded.items():
            col[v].append(c.pressure_mpa if c.energised else 0.0)

    def _scalars(self, step, target, truth, est) -> tuple[Scalar, ...]:
        unit = unit_of(step.quantity)
        q = step.quantity.replace(".", "_")
        out = [Scalar(f"control/{q}/target", f"target ({unit})", target),
               Scalar(f"control/{q}/truth", f"truth ({unit})", truth),
               Scalar(f"control/{q}/sensed", f"sensed ({unit})", self._sensed(step)),
               Scalar(f"control/{q}/estimate", f"estimate ({unit})", est.quantities[step.quantity]),
               Scalar("control/estimated_load", "estimated tip torque (N·mm)", est.torque_nmm)]
        for v in step.valves:
            c = self.commanded[v]
            out.append(Scalar(f"control/command/{v}", f"{v} command (MPa)",
                              c.pressure_mpa if c.energised else 0.0))
        return tuple(out)

    def _finish(self, t_s: float) -> None:
        step = self.step
        if step is None:
            return
        self.step = None
        rows = slice(self._rows0, len(self.columns["t_s"]))
        entry = step_entry(step, self.columns, rows, self.drive, t_s - self._t_started,
                           self._saturated)
        entry["readings"] = {
            "age": {**age_quantiles(self.ages_s), "n": self._n_ages,
                    "max_ms": 1e3 * self._oldest if self._n_ages else None},
            "dropped_late": {n: c - self._dropped0.get(n, 0) for n, c in self.dropped.items()}}
        self.entries.append(entry)

    # ----------------------------------------------------------------- results
    def control_section(self) -> list[dict]:
        return list(self.entries)

    def signals_section(self) -> dict:
        return {k: list(v) for k, v in self.columns.items()}


__all__ = ["ControlLoop", "ControlFault", "SILENT_PERIODS"]
