"""Controllers: a control law from a target and a measured value to valve pressures.

A controller plugin (entry-point group ``modarm.controllers``, base :class:`Controller`)
sees the target, the controlled quantity's value (sensed or estimated) and the
:class:`~modarm.control.estimators.Estimate`; it returns an *effort* in MPa: positive
drives the step's first valve, negative its second (the antagonist, when the step names
one).  :class:`ValveDrive` turns the effort into valve commands: a proportional valve
gets the pressure itself, clipped to ``[0, min(limit, supply)]`` (never above its
limit, whatever the law asks); an on/off valve is driven by PWM (duty = pressure /
supply, latched per period; minimum on and off times; at most ``max_switch_hz``
switches per second, by a period of at least 2 / max_switch_hz).  A proportional valve
with a pressure sensor may be driven by an inner pressure loop
(:class:`PressureLoopParams`, off by default).

Built-ins: ``pid`` (PID with conditional-integration anti-windup and a bumpless start;
by default a derivative on the tip IMU's rate, :func:`default_kd`) and ``inverse_pi``
(the inverse statics of :mod:`modarm.inverse` as feedforward from the target and the
estimated tip torque, tabulated before the run, plus PI and the same derivative).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import ClassVar, Mapping, Sequence

import numpy as np

from ..errors import ConfigError
from ..plan import EPS_MPA, ValveCommand
from ..plugins import Kind, load

CONTROLLERS = Kind("modarm.controllers", "controller", "modarm.control.controllers.Controller")


@dataclass(frozen=True)
class PwmParams:
    """PWM of on/off valves."""

    #: the PWM period, s (lengthened to 2 / max_switch_hz where that is longer)
    period_s: float = 0.1
    #: shortest time a valve stays energised / vented once switched, s
    min_on_s: float = 0.02
    min_off_s: float = 0.02
    #: switches per second at most (a solenoid valve's rated switching frequency)
    max_switch_hz: float = 20.0

    def __validate__(self, ctx):
        for name in ("period_s", "max_switch_hz"):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) > 0):
                ctx.error(name, f"must be > 0, got {getattr(self, name)}")
        for name in ("min_on_s", "min_off_s"):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) >= 0):
                ctx.error(name, f"must be >= 0, got {getattr(self, name)}")

    @property
    def period(self) -> float:
        return max(self.period_s, 2.0 / self.max_switch_hz)


class _Pwm:
    def __init__(self, pwm: PwmParams, t0: float, on: bool) -> None:
        self.T, self.p = pwm.period, pwm
        self.start = t0 - self.T          # the first tick starts a period
        self.duty = 0.0
        self.on, self.switched = on, -math.inf

    def at(self, t: float, duty: float) -> bool:
        if t >= self.start + self.T - 1e-9:
            self.start = t
            on_s = duty * self.T
            # a pulse shorter than the valve's minimum is rounded to none or the minimum
            if on_s < self.p.min_on_s:
                on_s = self.p.min_on_s if on_s >= 0.5 * self.p.min_on_s else 0.0
            if self.T - on_s < self.p.min_off_s:
                on_s = self.T if self.T - on_s < 0.5 * self.p.min_off_s else self.T - self.p.min_off_s
            self.duty = on_s / self.T
        want = (t - self.start) < self.duty * self.T - 1e-9
        held = self.p.min_on_s if self.on else self.p.min_off_s
        if want != self.on and t - self.switched >= held - 1e-9:
            self.on, self.switched = want, t
        return self.on


@dataclass(frozen=True)
class PressureLoopParams:
    """The inner pressure loop of proportional valves with a pressure sensor (a cascade):
    the law's effort is a pressure *demand* d per valve, and the valve is commanded
    ``d + kp (d − p_sensed)`` within ``[0, min(limit, supply)]``.  A valve fills
    through its restriction towards its set-point, slowly near it; commanding beyond the
    demand while the sensed pressure lags fills it faster (up to the valve's limit,
    never above), and below it vents faster.  ``kp: 0`` (the default) commands the
    demand itself, and is the default: whether the loop is stable depends on the valve
    (one that reaches its set-point within a control tick alternates unless kp < 1),
    which the defaults do not assume (docs/control.md gives what kp 0.5–3 do on the
    simulated cap opener)."""

    #: MPa commanded per MPa of the demand not yet reached (0: off)
    kp: float = 0.0

    def __validate__(self, ctx):
        if not (math.isfinite(self.kp) and 0 <= self.kp <= 20):
            ctx.error("kp", f"must be a number in 0 .. 20, got {self.kp}")


#: the least the pressure loop commands a valve whose demand is above zero, MPa: above
#: its demand the loop vents faster by a low set-point, but keeps the valve energised
#: (a demand is not a vent, nor a switch of the valve)
PRESSURE_FLOOR_MPA = 0.001


class ValveDrive:
    """A step's valves driven from an effort (see the module docstring).

    Parameters
    ----------
    model : ControlModel
    valves : sequence of str
        ``[positive]`` or ``[positive, negative]``.
    pwm : PwmParams
    t0 : float, s
    current : mapping of valve -> ValveCommand
        The commands in force when the step starts.
    pressure_loop : PressureLoopParams, optional
        The inner pressure loop of the proportional valves with a sensed pressure (None:
        its defaults; ``PressureLoopParams(kp=0)``: none, the demand is commanded).
    """

    def __init__(self, model, valves: Sequence[str], pwm: PwmParams, t0: float,
                 current: Mapping[str, ValveCommand],
                 pressure_loop: PressureLoopParams | None = None) -> None:
        self.model, self.valves = model, list(valves)
        self.pressure_kp = (pressure_loop if pressure_loop is not None else PressureLoopParams()).kp
        self.limits = [model.limit(v) for v in self.valves]
        self.proportional = [model.spec[v].proportional for v in self.valves]
        self.supply = model.supply_mpa
        self.last: dict[str, ValveCommand] = {v: current.get(v, ValveCommand(False, 0.0))
                                             for v in self.valves}
        self.pwm = {v: _Pwm(pwm, t0, self.last[v].energised)
                    for v, prop in zip(self.valves, self.proportional) if not prop}
        self.on_time = {v: 0.0 for v in self.valves}
        self.pressure_time = {v: 0.0 for v in self.valves}
        self.switches = {v: 0 for v in self.valves}
        self._t = t0

    @property
    def effort_range(self) -> tuple[float, float]:
        """Lowest and highest effort, MPa."""
        return (-self.limits[1] if len(self.valves) > 1 else 0.0), self.limits[0]

    def current_effort(self) -> float:
        p = [c.pressure_mpa if c.energised else 0.0 for c in self.last.values()]
        return p[0] - (p[1] if len(p) > 1 else 0.0)

    def command(self, t: float, effort: float,
                sensed: Mapping[str, float] | None = None) -> dict[str, ValveCommand]:
        """The valves' commands for ``effort`` (MPa) at ``t``: only those that change.
        ``sensed``: the valves' sensed pressures (MPa), for the pressure loop."""
        dt = t - self._t
        self._t = t
        for v, c in self.last.items():   # time-weighted over the tick just ended
            self.on_time[v] += dt * c.energised
            self.pressure_time[v] += dt * (c.pressure_mpa if c.energised else 0.0)
        want = [max(effort, 0.0), max(-effort, 0.0)][:len(self.valves)]
        out: dict[str, ValveCommand] = {}
        for v, p, lim, prop in zip(self.valves, want, self.limits, self.proportional):
            if prop and self.pressure_kp > 0 and p > EPS_MPA and sensed and v in sensed:
                # the cascade: beyond the demand while the pressure lags it (kept
                # energised: a demand is never a vent)
                p = max(p + self.pressure_kp * (p - sensed[v]), min(p, PRESSURE_FLOOR_MPA))
            p = min(max(p, 0.0), lim)          # never above the valve's limit
            if prop:
                cmd = ValveCommand(True, p) if p > EPS_MPA else ValveCommand(False, 0.0)
            else:
                on = self.pwm[v].at(t, p / self.supply if self.supply > 0 else 0.0)
                cmd = ValveCommand(on, self.supply if on else 0.0)
            old = self.last[v]
            if cmd.energised != old.energised:
                self.switches[v] += 1
            if cmd != old:
                out[v] = cmd
                self.last[v] = cmd
        return out

    def duty(self, elapsed: float) -> dict[str, float]:
        """Per valve: the share of the time energised (on/off) or the mean pressure over
        the limit (proportional)."""
        if elapsed <= 0:
            return {v: 0.0 for v in self.valves}
        return {v: (self.pressure_time[v] / lim / elapsed if prop else self.on_time[v] / elapsed)
                for v, lim, prop in zip(self.valves, self.limits, self.proportional)}


class Controller:
    """Base class of a control law (register it under ``modarm.controllers``)."""

    name: ClassVar[str] = ""
    Params: ClassVar[type]
    #: the quantities it can control (None: any)
    quantities: ClassVar[tuple[str, ...] | None] = None

    def __init__(self, params=None) -> None:
        self.params = params if params is not None else self.Params()

    def prepare(self, model, step, progress=None) -> None:
        """Before the run (may be slow: tables of the model); ``progress(done, total)``
        is told how far (or None)."""

    def start(self, t_s: float, effort_mpa: float, effort_range: tuple[float, float]) -> None:
        """The step begins with ``effort_mpa`` in force (for a bumpless start)."""

    def step(self, t_s: float, dt: float, target: float, value: float, estimate,
             rate: float = math.nan) -> tuple[float, bool]:
        """The effort (MPa) and whether the law saturated; ``rate``: the quantity's rate
        where a sensor measures it (an IMU's angular rate, unit/s), else NaN."""
        raise NotImplementedError

    def _kd(self) -> float:
        """The derivative gain in force: set by prepare (default_kd); unprepared, the
        given one or none."""
        kd = getattr(self, "kd", None)
        if kd is None:
            kd = self.params.kd if self.params.kd is not None else 0.0
        return kd


#: the derivative's default gain, MPa·s per unit: damping of the cap opener's 4–5 Hz
#: twist mode from the tip IMU's rate (docs/control.md: twice this, or a 20 ms low-pass
#: on the rate, and the valves' and the IMU's lag turn the damping into ringing)
KD_DEFAULT = 1.0e-4


def default_kd(kd: float | None, model, step) -> float:
    """``kd`` as given, or (None) :data:`KD_DEFAULT` where all of these hold, else 0:

    * the plant has the arm's inertia (``model.dynamic_plant``: simulated in motion) —
      a quasi-static plant has no mode to damp, its rate is the equilibrium's jump with
      the pressure, and a derivative through the valve chatters; behind a serial port
      modarm does not know the plant (give kd for your rig);
    * a sensor measures the quantity's rate (the tip IMU's, for ``rotation_deg``): a
      difference of noisy values is no rate to damp by;
    * every driven valve is proportional: a PWM period is a lag longer than the mode's
      quarter period, and a derivative through it excites the mode."""
    if kd is not None:
        return kd
    sensed = step.quantity == "rotation_deg" and any(
        s.type_name == "imu" and getattr(s.params, "at", None) == "tip" for s in model.sensors)
    proportional = all(model.spec[v].proportional for v in step.valves)
    return KD_DEFAULT if getattr(model, "dynamic_plant", None) and sensed and proportional else 0.0


def _check_gains(params, ctx) -> None:
    for name in ("kp", "ki", "kd", "d_filter_s"):
        v = getattr(params, name)
        if name == "kd" and v is None:
            continue
        if not (math.isfinite(v) and v >= 0):
            ctx.error(name, f"must be a finite number >= 0, got {v}")


@dataclass(frozen=True)
class PidParams:
    #: proportional gain, MPa per unit of the quantity (deg, mm)
    kp: float = 0.002
    #: integral gain, MPa per unit·s
    ki: float = 0.1
    #: derivative gain, MPa·s per unit (on the measurement: the sensed rate where a
    #: sensor gives one, the value's difference otherwise; low-passed over d_filter_s);
    #: None: KD_DEFAULT on a plant in motion where the tip IMU measures the rate of
    #: rotation_deg and the driven valves are proportional, else 0 (default_kd)
    kd: float | None = None
    #: the derivative's low-pass time constant, s (0: none)
    d_filter_s: float = 0.0

    def __validate__(self, ctx):
        _check_gains(self, ctx)


class _PiCore:
    """PI(D) with conditional integration: the integral does not grow while the output
    is saturated in the direction the error pushes (anti-windup)."""

    def __init__(self, kp: float, ki: float, kd: float = 0.0, d_filter_s: float = 0.0):
        self.kp, self.ki, self.kd, self.tf = kp, ki, kd, d_filter_s
        self.integral, self.d, self.prev = 0.0, 0.0, None
        self.lo, self.hi = -math.inf, math.inf

    def reset(self, effort0: float, feedforward: float, lo: float, hi: float) -> None:
        self.lo, self.hi = lo, hi
        # bumpless: the integral carries what is in force beyond the feedforward
        self.integral = (effort0 - feedforward) / self.ki if self.ki > 0 else 0.0
        self.d, self.prev = 0.0, None

    def __call__(self, dt: float, error: float, value: float, feedforward: float,
                 rate: float = math.nan) -> tuple[float, bool]:
        # the derivative on the measurement (no kick when the target steps): the sensed
        # rate where there is one, else the value's difference; low-passed
        if self.kd > 0 and dt > 0:
            if math.isfinite(rate):
                raw = -rate
            elif self.prev is not None:
                raw = -(value - self.prev) / dt
            else:
                raw = 0.0
            a = dt / (self.tf + dt)
            self.d += a * (raw - self.d)
        self.prev = value
        rest = feedforward + self.kp * error + self.kd * self.d
        trial = self.integral + error * dt
        if self.ki > 0:
            # the integral grows only until the output reaches its limit (and is never
            # pulled back by that clamp below where it was): no wind-up
            if rest + self.ki * trial > self.hi and error > 0:
                trial = min(trial, max(self.integral, (self.hi - rest) / self.ki))
            elif rest + self.ki * trial < self.lo and error < 0:
                trial = max(trial, min(self.integral, (self.lo - rest) / self.ki))
        self.integral = trial
        u_free = rest + self.ki * self.integral
        sat = u_free > self.hi + 1e-12 or u_free < self.lo - 1e-12
        return min(max(u_free, self.lo), self.hi), sat or u_free >= self.hi or u_free <= self.lo


class PidController(Controller):
    """PID on any quantity (module docstring)."""

    name = "pid"
    Params = PidParams

    def prepare(self, model, step, progress=None) -> None:
        self.kd = default_kd(self.params.kd, model, step)

    def start(self, t_s, effort_mpa, effort_range) -> None:
        p = self.params
        self.core = _PiCore(p.kp, p.ki, self._kd(), p.d_filter_s)
        self.core.reset(effort_mpa, 0.0, *effort_range)

    def step(self, t_s, dt, target, value, estimate, rate=math.nan):
        return self.core(dt, target - value, value, 0.0, rate)


#: the tip torques a controller's statics are tabulated at by default, N·mm (clamped
#: beyond): the cap opener's working range, -500 … +200 N·mm
TORQUE_GRID_NMM = (-500.0, -400.0, -300.0, -200.0, -100.0, 0.0, 100.0, 200.0)


@dataclass(frozen=True)
class InversePiParams:
    #: proportional gain, MPa per unit of the quantity (deg)
    kp: float = 0.002
    #: integral gain, MPa per unit·s
    ki: float = 0.05
    #: damping: MPa per unit/s of the measured rate (the IMU's), low-passed over d_filter_s
    #: (s, 0: none); None: as pid's (default_kd)
    kd: float | None = None
    d_filter_s: float = 0.0
    #: the tip torques the feedforward is tabulated at, N·mm (clamped beyond)
    torque_grid_nmm: list[float] = field(default_factory=lambda: list(TORQUE_GRID_NMM))
    #: the targets' spacing, in the quantity's unit, over the step's range and this margin
    target_spacing: float = 10.0

    def __validate__(self, ctx):
        _check_gains(self, ctx)
        g = self.torque_grid_nmm
        if len(g) < 2 or any(b <= a for a, b in zip(g, g[1:])):
            ctx.error("torque_grid_nmm", "needs at least two torques, increasing")
        if not self.target_spacing > 0:
            ctx.error("target_spacing", f"must be > 0, got {self.target_spacing}")


class InversePiController(Controller):
    """The inverse statics' pressures for the target under the estimated tip torque
    (tabulated, :func:`feedforward_table`), plus PI on the remaining error."""

    name = "inverse_pi"
    Params = InversePiParams
    quantities = ("rotation_deg",)

    def prepare(self, model, step, progress=None) -> None:
        lo, hi = step.target.range()
        s = self.params.target_spacing
        a, b = s * math.floor(lo / s) - s, s * math.ceil(hi / s) + s
        targets = list(np.arange(a, b + 0.5 * s, s))
        self.table = feedforward_table(model, step.valves, step.fixed, targets,
                                       self.params.torque_grid_nmm, progress)
        self.kd = default_kd(self.params.kd, model, step)

    def start(self, t_s, effort_mpa, effort_range) -> None:
        self.range = effort_range
        p = self.params
        self.core = _PiCore(p.kp, p.ki, self._kd(), p.d_filter_s)
        self._first = True
        self._effort0 = effort_mpa

    def step(self, t_s, dt, target, value, estimate, rate=math.nan):
        ff = self.table(target, estimate.torque_nmm if estimate is not None else 0.0)
        if self._first:
            self.core.reset(self._effort0, ff, *self.range)
            self._first = False
        return self.core(dt, target - value, value, ff, rate)


class FeedforwardTable:
    """The effort (MPa) the inverse statics give on a grid of targets × tip torques;
    bilinear between, clamped beyond."""

    def __init__(self, targets: Sequence[float], torques: Sequence[float], effort: np.ndarray):
        self.targets, self.torques = np.asarray(targets, float), np.asarray(torques, float)
        self.effort = np.asarray(effort, float)

    def __call__(self, target: float, torque: float) -> float:
        i, a = _cell(self.targets, target)
        j, b = _cell(self.torques, torque)
        E = self.effort
        return float((1 - a) * ((1 - b) * E[i, j] + b * E[i, j + 1])
                     + a * ((1 - b) * E[i + 1, j] + b * E[i + 1, j + 1]))


def _cell(grid: np.ndarray, v: float) -> tuple[int, float]:
    v = min(max(float(v), grid[0]), grid[-1])
    i = min(int(np.searchsorted(grid, v, side="right")) - 1, len(grid) - 2)
    return i, (v - grid[i]) / (grid[i + 1] - grid[i])


_TABLES: dict = {}


def arm_fingerprint(arm) -> str:
    """What an arm's statics depend on, as one digest: its model family and mounting, its
    modules (type, name, parameters, materials), interfaces, base and contact, and its
    parameter vector.  Two arms built from the same file (and materials) share it, so
    that a table is computed once per process, not once per run."""
    import hashlib
    cached = getattr(arm, "_fingerprint", None)
    if cached is not None:
        return cached
    parts = [type(arm.model).__qualname__, repr(arm.mounting), repr(arm.interfaces),
             repr(arm.base), repr(arm.payload_kg), repr(arm.contact_mm),
             repr(arm.contact_stiffness), repr(sorted(arm.limits_mpa.items()))]
    for m in arm.modules:
        parts += [type(m).__module__, type(m).__qualname__, m.name, repr(m.params),
                  repr(m.materials)]
    h = hashlib.sha256("\x00".join(parts).encode())
    h.update(np.ascontiguousarray(arm._indices["base"], dtype=float).tobytes())
    digest = h.hexdigest()
    try:
        arm._fingerprint = digest
    except AttributeError:
        pass
    return digest


def feedforward_table(model, valves: Sequence[str], fixed: Mapping[str, ValveCommand],
                      targets: Sequence[float], torques: Sequence[float],
                      progress=None) -> FeedforwardTable:
    """The inverse statics (:func:`modarm.inverse.solve.inverse_statics`, every free
    valve as proportional: an on/off valve makes the pressure by its PWM duty) of the tip
    rotation at every target × torque, with the step's other valves as ``fixed``.  A
    target out of reach gives the nearest pressures found (the valves' limits)."""
    from ..arm.loads import Loads
    from ..inverse.solve import inverse_statics
    key = (arm_fingerprint(model.arm), tuple(model.valves), model.supply_mpa, tuple(valves),
           tuple(sorted((k, v) for k, v in fixed.items())), tuple(targets), tuple(torques))
    if key in _TABLES:
        return _TABLES[key]
    E = np.zeros((len(targets), len(torques)))
    others = {v: c for v, c in fixed.items() if v not in valves}
    for j, tq in enumerate(torques):
        for i, tg in enumerate(targets):
            r = inverse_statics(model.arm, model.valves, model.supply_mpa,
                                {"tip.rotation_deg": float(tg)}, model.loads.replace(torque_nmm=float(tq)),
                                fixed=others, use=list(valves), proportional=True)
            c = [r.valves[v] for v in valves]
            p = [x.pressure_mpa if x.energised else 0.0 for x in c]
            E[i, j] = p[0] - (p[1] if len(p) > 1 else 0.0)
            if progress is not None:
                progress(j * len(targets) + i + 1, len(targets) * len(torques))
    out = _TABLES[key] = FeedforwardTable(targets, torques, E)
    return out


@dataclass(frozen=True)
class MpcParams:
    #: the prediction horizon, s, in steps of dt_s
    horizon_s: float = 0.3
    dt_s: float = 0.03
    #: the valves' pressure lag in the prediction (first order), s: an assumption for a
    #: small valve and 1-2 m of tube (the ISO 6358 model of --dynamics fills in ~0.1 s)
    tau_s: float = 0.05
    #: weight of a change of the effort, per MPa² (the error's weight is 1 per unit²)
    move_weight: float = 2.0e4
    #: the tip torques the statics are tabulated at, N·mm, and the targets' spacing
    torque_grid_nmm: list[float] = field(default_factory=lambda: list(TORQUE_GRID_NMM))
    target_spacing: float = 10.0

    def __validate__(self, ctx):
        for name in ("horizon_s", "dt_s", "tau_s", "move_weight", "target_spacing"):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) > 0):
                ctx.error(name, f"must be > 0, got {getattr(self, name)}")
        if not 1 <= self.horizon_s / self.dt_s <= 100:
            ctx.error("horizon_s", f"horizon_s / dt_s must be 1 .. 100 steps, got "
                                   f"{self.horizon_s / self.dt_s:g}")
        g = self.torque_grid_nmm
        if len(g) < 2 or any(b <= a for a, b in zip(g, g[1:])):
            ctx.error("torque_grid_nmm", "needs at least two torques, increasing")


class MpcController(Controller):
    """A short-horizon optimal control over the quasi-static model with the valves'
    pneumatic lag, solved as a QP (CasADi's ``qrqp``) at every tick.

    The prediction: the effort in force p (MPa) follows the command u with the lag
    ``tau_s``, p_{k+1} = p_k + (Δt/τ)(u_k − p_k) (its start p_0 tracked from the commands
    given); the rotation is the estimate's plus the statics' slope G = ∂θ/∂p at the
    target and the estimated tip torque (the inverse statics' table, as ``inverse_pi``
    uses: 1 / ∂p/∂θ), θ_k = θ̂ + G (p_k − p_0).  Minimised: Σ (θ_k − r_k)² +
    ``move_weight`` Σ (u_k − u_{k−1})² over the horizon, with the target r previewed and
    u within the valves' bounds; the first u is applied.  Anchored at the estimate every
    tick, it has no steady offset while the estimate is right (at rest p = u and the cost
    is least at θ̂ = r)."""

    name = "mpc"
    Params = MpcParams
    quantities = ("rotation_deg",)

    def prepare(self, model, step, progress=None) -> None:
        import casadi as ca
        lo, hi = step.target.range()
        s = self.params.target_spacing
        a, b = s * math.floor(lo / s) - s, s * math.ceil(hi / s) + s
        self.table = feedforward_table(model, step.valves, step.fixed, list(np.arange(a, b + 0.5 * s, s)),
                                       self.params.torque_grid_nmm, progress)
        self.target = step.target
        self.n = n = max(1, int(round(self.params.horizon_s / self.params.dt_s)))
        a_ = min(self.params.dt_s / self.params.tau_s, 1.0)
        # p = Φ p0 + Γ u over the horizon (p_1 .. p_n)
        self.phi = np.array([(1 - a_) ** (k + 1) for k in range(n)])
        self.gamma = np.array([[a_ * (1 - a_) ** (k - j) if j <= k else 0.0 for j in range(n)]
                               for k in range(n)])
        D = np.eye(n) - np.eye(n, k=-1)
        self.DtD = D.T @ D
        self.qp = ca.conic("mpc", "qrqp", {"h": ca.Sparsity.dense(n, n), "a": ca.Sparsity(0, n)},
                           {"print_iter": False, "print_header": False, "print_info": False,
                            "error_on_fail": False})

    def start(self, t_s, effort_mpa, effort_range) -> None:
        self.t0, self.range = t_s, effort_range
        self.p = self.u = float(effort_mpa)
        self._t = t_s

    def _slope(self, target: float, torque: float) -> float:
        """∂θ/∂p (deg/MPa) of the statics at ``target`` under ``torque``."""
        h = 0.5 * self.params.target_spacing
        dp = self.table(target + h, torque) - self.table(target - h, torque)
        return 2 * h / dp if abs(dp) > 1e-9 else 0.0

    def step(self, t_s, dt, target, value, estimate, rate=math.nan):
        p = self.params
        if dt > 0:   # the effort in force, by the prediction's own lag
            self.p += min(dt / p.tau_s, 1.0) * (self.u - self.p)
        torque = estimate.torque_nmm if estimate is not None else 0.0
        G = self._slope(target, torque)
        r = np.array([self.target.at(t_s - self.t0 + (k + 1) * p.dt_s) for k in range(self.n)])
        # θ = value + G (Φ p0 + Γ u − p0): the error e = c + G Γ u
        c = value + G * (self.phi * self.p - self.p) - r
        M = G * self.gamma
        e0 = np.zeros(self.n)
        e0[0] = self.u
        H = 2 * (M.T @ M + p.move_weight * self.DtD)
        g = 2 * (M.T @ c - p.move_weight * e0)
        lo, hi = self.range
        sol = self.qp(h=H, g=g, lbx=lo, ubx=hi)
        u = float(np.asarray(sol["x"]).ravel()[0])
        if not math.isfinite(u):
            u = self.u
        self.u = min(max(u, lo), hi)
        return self.u, self.u <= lo + 1e-9 or self.u >= hi - 1e-9


def load_controller(name: str) -> type[Controller]:
    """The controller class registered as ``name`` (``modarm.controllers``)."""
    return load(CONTROLLERS, name, Controller)


__all__ = ["CONTROLLERS", "PwmParams", "PressureLoopParams", "ValveDrive", "Controller",
           "PidController", "PidParams",
           "InversePiController", "InversePiParams", "MpcController", "MpcParams",
           "FeedforwardTable", "feedforward_table", "KD_DEFAULT", "default_kd",
           "load_controller"]
