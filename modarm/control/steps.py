"""Control steps and the simulated plant's disturbances, as a sequence file gives them.

A step that controls::

    - name: hold
      duration_s: 6
      valves: {V3: on, V4: on}        # the other valves keep timed states
      control:
        controller: inverse_pi        # a modarm.controllers plugin
        quantity: rotation_deg        # rotation_deg | height_mm | <module>.twist_deg
        target: 60                    # a constant, [[t_s, value], ...] or {sine: {...}}
        valves: [V1, V2]              # driven: the first by positive effort, the second by negative
        kp: 0.002                     # the controller's own options
        ki: 0.02

and a simulation-only ``plant:`` section (the controller is not told)::

    plant:
      seed: 1                         # the sensors' noise
      materials: paper                # the plant on other materials than the model
      loads:
        - {at_s: 2.0, torque_nmm: -250}              # a step
        - {from_s: 5, to_s: 6, force_n: 1.0}         # a ramp (held after to_s)
      faults:
        - {sensor: tip_imu, stops_at_s: 3.0}         # or nan_at_s
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Literal, Mapping

from ..errors import ConfigError
from ..plan import ValveCommand
from .controllers import PressureLoopParams, PwmParams


# ------------------------------------------------------------------------ targets
@dataclass(frozen=True)
class Target:
    """A target over a step's time ``t`` (s from the step's start): a constant, linear
    between breakpoints (held beyond), or a sine ``offset + amplitude·sin(2πt/period)``."""

    kind: Literal["constant", "breakpoints", "sine"]
    value: float = 0.0
    points: tuple[tuple[float, float], ...] = ()
    offset: float = 0.0
    amplitude: float = 0.0
    period_s: float = 1.0

    def at(self, t: float) -> float:
        if self.kind == "constant":
            return self.value
        if self.kind == "sine":
            return self.offset + self.amplitude * math.sin(2 * math.pi * t / self.period_s)
        pts = self.points
        if t <= pts[0][0]:
            return pts[0][1]
        for (t0, v0), (t1, v1) in zip(pts, pts[1:]):
            if t <= t1:
                return v0 + (v1 - v0) * (t - t0) / (t1 - t0) if t1 > t0 else v1
        return pts[-1][1]

    def range(self) -> tuple[float, float]:
        """Lowest and highest value over any time."""
        if self.kind == "constant":
            return self.value, self.value
        if self.kind == "sine":
            a = abs(self.amplitude)
            return self.offset - a, self.offset + a
        vs = [v for _, v in self.points]
        return min(vs), max(vs)


def parse_target(value: Any) -> Target:
    """A step's ``target:`` (ConfigError with what was expected)."""
    def num(v, what):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise ConfigError(f"{what} must be a finite number, got {v!r}")
        return float(v)
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        return Target("constant", num(value, "target"))
    if isinstance(value, list):
        if len(value) < 2:
            raise ConfigError("breakpoints need at least two [t_s, value] pairs")
        pts = []
        for i, p in enumerate(value):
            if not (isinstance(p, list) and len(p) == 2):
                raise ConfigError(f"breakpoint {i}: expected [t_s, value], got {p!r}")
            pts.append((num(p[0], f"breakpoint {i} t_s"), num(p[1], f"breakpoint {i} value")))
        if any(b[0] < a[0] for a, b in zip(pts, pts[1:])):
            raise ConfigError("breakpoints' times must not decrease")
        return Target("breakpoints", points=tuple(pts))
    if isinstance(value, dict) and list(value) == ["sine"] and isinstance(value["sine"], dict):
        s = value["sine"]
        unknown = set(s) - {"offset", "amplitude", "period_s"}
        if unknown or "period_s" not in s:
            raise ConfigError("sine: {offset, amplitude, period_s} (period_s required)"
                              + (f"; unknown {', '.join(sorted(unknown))}" if unknown else ""))
        period = num(s["period_s"], "sine.period_s")
        if period <= 0:
            raise ConfigError(f"sine.period_s must be > 0, got {period}")
        return Target("sine", offset=num(s.get("offset", 0.0), "sine.offset"),
                      amplitude=num(s.get("amplitude", 0.0), "sine.amplitude"), period_s=period)
    raise ConfigError(f"expected a number, [[t_s, value], ...] or {{sine: {{offset, amplitude, "
                      f"period_s}}}}, got {value!r}")


# ------------------------------------------------------------------ step schema
@dataclass(frozen=True)
class ControlCommon:
    """The keys of a ``control:`` every controller has (its own options beside them)."""

    controller: str = ""
    target: Any = None
    quantity: str = "rotation_deg"
    #: the valves it drives: [positive] or [positive, negative]
    valves: list[str] = field(default_factory=list)
    #: what the law sees: the estimator's value, a sensor's, or the plant's (simulation)
    source: Literal["estimate", "sensed", "truth"] = "estimate"
    pwm: PwmParams = field(default_factory=PwmParams)
    #: proportional valves with a pressure sensor: the inner pressure loop (a cascade)
    pressure_loop: PressureLoopParams = field(default_factory=PressureLoopParams)
    #: abort when |error| stays above this (the quantity's unit) for abort_after_s
    abort_error: float | None = None
    abort_after_s: float = 0.5
    #: abort when the estimator has not converged this many ticks in a row
    max_unconverged: int = 10

    def __validate__(self, ctx):
        if not self.controller:
            ctx.error("controller", "a control step names its controller (e.g. pid, inverse_pi)")
        if self.target is None:
            ctx.error("target", "a control step needs a target")
        if not 1 <= len(self.valves) <= 2 or len(set(self.valves)) != len(self.valves):
            ctx.error("valves", "one valve (driven by positive effort) or two (the second by "
                                "negative effort)")
        if self.abort_error is not None and not self.abort_error > 0:
            ctx.error("abort_error", f"must be > 0, got {self.abort_error}")
        if not self.abort_after_s >= 0:
            ctx.error("abort_after_s", f"must be >= 0, got {self.abort_after_s}")
        if not self.max_unconverged >= 1:
            ctx.error("max_unconverged", f"must be >= 1, got {self.max_unconverged}")


@dataclass
class ControlStep:
    """A control step, checked against the arm (config/control.py builds it).

    Attributes
    ----------
    index : int
        The step's place in the plan.
    name, where : str
        Its name and field path (``steps[1].control``).
    controller_cls : type, params
        The controller plugin and its options.
    quantity, unit : str
    target : Target
    valves : list of str
    source : str
    pwm : PwmParams
    abort_error, abort_after_s, max_unconverged
    fixed : mapping of valve -> ValveCommand
        Every other valve's command in force during the step.
    pressure_loop : PressureLoopParams
    """

    index: int
    name: str
    where: str
    controller_cls: type
    params: Any
    quantity: str
    unit: str
    target: Target
    valves: list[str]
    source: str
    pwm: PwmParams
    abort_error: float | None
    abort_after_s: float
    max_unconverged: int
    fixed: Mapping[str, ValveCommand]
    pressure_loop: PressureLoopParams = field(default_factory=PressureLoopParams)
    cycle: int = 0


# ------------------------------------------------------------------------- plant
@dataclass(frozen=True)
class LoadEvent:
    """A tip load the plant adds: a step at ``at_s``, or a ramp from ``from_s`` to
    ``to_s`` (held after)."""

    at_s: float | None = None
    from_s: float | None = None
    to_s: float | None = None
    #: about the axis, N·mm (positive with twist+)
    torque_nmm: float = 0.0
    #: along the axis, N (positive pulling the tip away from the base)
    force_n: float = 0.0

    def __validate__(self, ctx):
        step = self.at_s is not None
        ramp = self.from_s is not None or self.to_s is not None
        if step == ramp:
            ctx.error("at_s", "a load is a step (at_s) or a ramp (from_s, to_s)")
        if ramp and (self.from_s is None or self.to_s is None or not self.to_s > self.from_s):
            ctx.error("to_s", "a ramp needs from_s < to_s")
        for name in ("torque_nmm", "force_n"):
            if not math.isfinite(getattr(self, name)):
                ctx.error(name, f"must be finite, got {getattr(self, name)}")

    def share(self, t: float) -> float:
        if self.at_s is not None:
            return 1.0 if t >= self.at_s - 1e-9 else 0.0
        return min(max((t - self.from_s) / (self.to_s - self.from_s), 0.0), 1.0)


@dataclass(frozen=True)
class FaultSpec:
    sensor: str
    stops_at_s: float | None = None
    nan_at_s: float | None = None
    freezes_at_s: float | None = None

    def __validate__(self, ctx):
        if self.stops_at_s is None and self.nan_at_s is None and self.freezes_at_s is None:
            ctx.error("sensor", "a fault says stops_at_s, nan_at_s or freezes_at_s")


@dataclass(frozen=True)
class PlantSpec:
    """``plant:`` (simulation only)."""

    #: the sensors' random generator
    seed: int = 0
    #: the plant's materials (a file relative to the sequence, or a preset: paper); the
    #: controller's model keeps the arm file's
    materials: str | None = None
    loads: list[LoadEvent] = field(default_factory=list)
    faults: list[FaultSpec] = field(default_factory=list)

    def tip_loads(self, t: float) -> tuple[float, float]:
        """(torque N·mm, force N) the plant adds at run time ``t``."""
        tq = sum(e.torque_nmm * e.share(t) for e in self.loads)
        f = sum(e.force_n * e.share(t) for e in self.loads)
        return tq, f


@dataclass
class ControlPlan:
    """A sequence's control: its steps, its estimator and its plant."""

    steps: list[ControlStep]
    estimator_cls: type
    estimator_params: Any
    plant: PlantSpec
    sensors: list                    # (name, sensor class, params) from the arm file

    def step_at(self, index: int) -> ControlStep | None:
        for s in self.steps:
            if s.index == index:
                return s
        return None


__all__ = ["Target", "parse_target", "ControlCommon", "ControlStep", "LoadEvent", "FaultSpec",
           "PlantSpec", "ControlPlan"]
