"""The closed loop's YAML: an arm file's ``sensors:``, a step's ``control:``, a sequence's
``estimator:`` and ``plant:``, read by their plugins' schemas and checked against the
arm (every error at the file's line, naming the field).  See docs/control.md."""
from __future__ import annotations

import dataclasses
from typing import Any, Mapping

from ..control.controllers import load_controller
from ..control.estimators import load_estimator
from ..control.model import check_quantity, unit_of
from ..control.sensors import load_sensor_type
from ..control.steps import ControlCommon, ControlPlan, ControlStep, PlantSpec, parse_target
from ..errors import ConfigError
from ..locations import error_at
from ..plan import ValveCommand
from .loader import Deferred, load_deferred


def load_sensors(spec, sensors: Mapping[str, Deferred] | None, modules, valves) -> list:
    """An arm file's ``sensors:`` as (name, class, params), each checked to sit where the
    arm has a place (a module, a valve)."""
    out = []
    for name, node in (sensors or {}).items():
        here = f"sensors.{name}"
        kind = _scalar_key(node, "type")
        if kind is None:
            raise error_at(spec, here, "a sensor names its type (pressure, imu, markers, length)")
        try:
            cls = load_sensor_type(kind)
        except ConfigError as exc:
            raise error_at(spec, f"{here}.type", exc.detail) from None
        params = load_deferred(node, cls.Params)
        try:
            cls(name, params).check(modules, valves)
        except ConfigError as exc:
            raise error_at(params, exc.field or "", exc.detail) from None
        wired = getattr(params, "input", "")
        if wired and wired[0] != cls.input_kind:
            kind = (f"an {cls.input_kind}<n> input" if cls.input_kind
                    else "no controller input (it is read by motion capture)")
            raise error_at(params, "input", f"a sensor of type {kind_name(cls)} takes {kind}, "
                           f"got {wired!r}")
        out.append((name, cls, params))
    taken: dict[str, str] = {}
    for name, cls, params in out:
        wired = getattr(params, "input", "")
        if wired in taken:
            raise error_at(params, "input", f"input {wired} is taken by sensor '{taken[wired]}'")
        if wired:
            taken[wired] = name
    return out


def kind_name(cls) -> str:
    return cls.type_name or cls.__name__


def _scalar_key(node: Deferred, key: str) -> str | None:
    """The scalar value of ``key`` in a deferred mapping (before its schema is known)."""
    for k, v in getattr(node.node, "value", []) or []:
        if getattr(k, "value", None) == key and isinstance(getattr(v, "value", None), str):
            return v.value
    return None


_MERGED: dict[type, type] = {}


def _step_schema(params_cls: type) -> type:
    """``control:``'s schema for a controller: the common keys and its own options."""
    if params_cls not in _MERGED:
        bases = (ControlCommon, params_cls)

        def validate(self, ctx):
            for b in bases:
                if hasattr(b, "__validate__"):
                    b.__validate__(self, ctx)
        _MERGED[params_cls] = dataclasses.make_dataclass(
            f"Control_{params_cls.__name__}", [], bases=(params_cls, ControlCommon), frozen=True,
            namespace={"__validate__": validate})
    return _MERGED[params_cls]


def parse_control_step(spec, here: str, node: Deferred, arm, index: int, name: str,
                       step_valves: Mapping[str, ValveCommand], in_force: Mapping[str, ValveCommand],
                       sensors: list) -> ControlStep:
    """A step's ``control:`` (``here``: the step's field path)."""
    where_ = f"{here}.control"
    kind = _scalar_key(node, "controller")
    if kind is None:
        raise error_at(spec, where_, "a control step names its controller (e.g. pid, inverse_pi)")
    try:
        cls = load_controller(kind)
    except ConfigError as exc:
        raise error_at(spec, f"{where_}.controller", exc.detail) from None
    values = load_deferred(node, _step_schema(cls.Params))
    own = {f.name: getattr(values, f.name) for f in dataclasses.fields(cls.Params)}
    params = cls.Params(**own)
    try:
        target = parse_target(values.target)
    except ConfigError as exc:
        raise error_at(values, "target", exc.detail) from None
    modules = [m.name for m in arm.modules]
    try:
        quantity = check_quantity(values.quantity, modules)
    except ConfigError as exc:
        raise error_at(values, "quantity", exc.detail) from None
    if cls.quantities is not None and quantity not in cls.quantities:
        raise error_at(values, "quantity", f"controller {kind} controls "
                       f"{', '.join(cls.quantities)} only, not {quantity}")
    known = list(arm.spec.valves)
    for k, v in enumerate(values.valves):
        if v not in arm.spec.valves:
            raise error_at(values, f"valves[{k}]", f"unknown valve '{v}' (known: {', '.join(known)})")
        if v in step_valves:
            raise error_at(values, f"valves[{k}]", f"valve {v} is driven by the controller and "
                           f"also set by the step's valves:")
    if values.source == "sensed":
        need = {"rotation_deg": ("imu", "at", "tip"), "height_mm": ("length", "module", "tip")}
        want = need.get(quantity)
        if want is None or not any(c.type_name == want[0] and getattr(p, want[1]) == want[2]
                                   for _, c, p in sensors):
            what = f"a {want[0]} sensor at the tip" if want else "a sensor reading it"
            raise error_at(values, "source", f"{quantity} sensed needs {what} in the arm file's "
                           f"sensors: (or source: estimate)")
    fixed = {v: c for v, c in {**in_force, **step_valves}.items() if v not in values.valves}
    return ControlStep(index, name, where_, cls, params, quantity, unit_of(quantity), target,
                       list(values.valves), values.source, values.pwm, values.abort_error,
                       values.abort_after_s, values.max_unconverged, fixed, values.pressure_loop)


def control_plan(spec, steps: list[ControlStep], arm, estimator: Mapping[str, Deferred] | None,
                 plant: PlantSpec | None) -> ControlPlan | None:
    """The sequence's control (None without control steps), its estimator and plant
    checked against the arm file's sensors."""
    sensors = arm.sensors
    if estimator:
        if len(estimator) != 1:
            raise error_at(spec, "estimator", f"expected one estimator (e.g. energy: {{}}), got "
                           f"{len(estimator)}")
        (ename, enode), = estimator.items()
        try:
            ecls = load_estimator(ename)
        except ConfigError as exc:
            raise error_at(spec, f"estimator.{ename}", exc.detail) from None
        eparams = load_deferred(enode, ecls.Params)
    else:
        ename, ecls = "energy", load_estimator("energy")
        eparams = ecls.Params()
    given = plant is not None
    plant = plant if given else PlantSpec()
    names = [n for n, _, _ in sensors]
    if plant is not None:
        for k, f in enumerate(plant.faults):
            if f.sensor not in names:
                raise error_at(plant, f"faults[{k}].sensor", f"unknown sensor '{f.sensor}' "
                               f"(the arm's: {', '.join(names) or 'none'})")
    if not steps:   # an open-loop sequence may still have a plant (its loads, on the sim)
        return ControlPlan([], ecls, eparams, plant, sensors) if given else None
    if ename == "energy" and not any(c.depends_on_state for _, c, _ in sensors):
        first = steps[0]
        raise error_at(spec, first.where.rsplit(".", 1)[0], "a control step with the energy "
                       "estimator needs a sensor of the arm's state (imu, markers or length) in "
                       "the arm file's sensors:")
    return ControlPlan(steps, ecls, eparams, plant, sensors)


__all__ = ["load_sensors", "parse_control_step", "control_plan"]
