"""Target steps in a sequence file: a step that names where the tip should go instead of
valve states, resolved to valve commands when the sequence is loaded.

::

    - {name: turn, duration_s: 0.5, target: {tip.rotation_deg: 90}}
    - name: reach
      duration_s: 1.0
      valves: {V4: on}                 # set as given (and not changed by the solve)
      target:
        tip.rotation_deg: 45           # from the resting pose, deg
        tip.position_mm: [0, 0, 420]   # base frame, mm
        tolerance_deg: 0.5             # default 0.1
        tolerance_mm: 1.0              # default 0.5
        use: [V1, V2, V3]              # the valves it may set (default: all the step does not list)
        torque_nmm: 0                  # tip loads to solve under (default none: no task load)
        force_n: 0

How a step is resolved (the state it starts from, the loads, which valves change):
:mod:`modarm.inverse.steps` and docs/inverse.md.  A target out of reach is a
``file:line: steps[i].target: ...`` error saying how close the arm gets, before
anything runs; the resolved commands are checked against every limit like any other
step's, and written in the run log (``resolved``).
"""
from __future__ import annotations

import dataclasses
import math
from typing import Any

from ..errors import ConfigError
from ..inverse.steps import TargetStep, UnresolvedTarget, resolve_plan
from ..inverse.targets import POSITION, ROTATION, Targets
from ..plan import ValveSpec, check_plan
from .loader import error_at

#: keys a step's ``target:`` may hold
TARGET_STEP_KEYS = (ROTATION, POSITION, "tolerance_deg", "tolerance_mm", "use", "torque_nmm",
                    "force_n")


def _number(spec, where: str, value: Any, what: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise error_at(spec, where, f"{what} must be a finite number, got {value!r}")
    return float(value)


def parse_target_step(spec, here: str, target: Any, arm, index: int, fixed=None) -> TargetStep:
    """A step's ``target:`` mapping, checked (errors at the file's lines); ``fixed``: the
    commands of the valves the step lists itself."""
    where = f"{here}.target"
    if not isinstance(target, dict) or not target:
        raise error_at(spec, where, f"expected a mapping with {ROTATION} and/or {POSITION}, "
                       f"got {target!r}")
    for key in target:
        if key not in TARGET_STEP_KEYS:
            raise error_at(spec, f"{where}.{key}", f"unknown key '{key}' (known: "
                           f"{', '.join(TARGET_STEP_KEYS)})")
    rot = target.get(ROTATION)
    if rot is not None:
        rot = _number(spec, f"{where}.{ROTATION}", rot, ROTATION)
    pos = target.get(POSITION)
    if pos is not None:
        if not isinstance(pos, list) or len(pos) != 3:
            raise error_at(spec, f"{where}.{POSITION}", f"expected [x, y, z] in mm, got {pos!r}")
        pos = tuple(_number(spec, f"{where}.{POSITION}", v, POSITION) for v in pos)
    if rot is None and pos is None:
        raise error_at(spec, where, f"a target needs {ROTATION} and/or {POSITION}")
    tolerances = {}
    for key in ("tolerance_deg", "tolerance_mm"):
        if key in target:
            tolerances[key] = _number(spec, f"{where}.{key}", target[key], key)
            if not tolerances[key] > 0:
                raise error_at(spec, f"{where}.{key}", f"must be > 0, got {target[key]}")
    loads = {key: _number(spec, f"{where}.{key}", target.get(key, 0.0), key)
             for key in ("torque_nmm", "force_n")}
    use = target.get("use")
    if use is not None:
        if not isinstance(use, list) or not use:
            raise error_at(spec, f"{where}.use", f"expected a list of valves, got {use!r}")
        names = []
        for k, key in enumerate(use):
            vid = key if key in arm.spec.valves else arm.group_valve.get(key)
            if vid is None:
                raise error_at(spec, f"{where}.use[{k}]", f"unknown valve '{key}' (known: "
                               f"{', '.join(arm.spec.valves)})")
            names.append(vid)
        use = tuple(names)
    try:
        targets = Targets(rot, pos, **tolerances)
    except ConfigError as exc:
        raise error_at(spec, where, exc.detail) from None
    fixed = dict(fixed or {})
    if use is not None:
        both = [v for v in use if v in fixed]
        if both:
            raise error_at(spec, f"{where}.use", f"valve {both[0]} is set by the step's valves "
                           f"and listed in use: the solve cannot change it")
    return TargetStep(index, here, targets, use, loads["torque_nmm"], loads["force_n"], fixed)


def _valve_specs(arm) -> tuple[ValveSpec, ...]:
    return tuple(ValveSpec(vid, tuple(v.groups), v.channel, v.limit_mpa, v.proportional)
                 for vid, v in arm.spec.valves.items())


def resolve_targets(seq, pending: list | None = None, shift: int = 0, model: str | None = None):
    """``seq`` with its target steps resolved in ``model`` (``c3``, ``3d``; None: as the
    arm file implies): a new LoadedSequence whose plan has their commands, ``targets``
    the steps (for a later re-resolution in another model), ``resolved`` the run log's
    entries.

    ``pending``: ``(plan index, field path, StepSpec)`` as the flattening found them;
    ``shift``: how far the plan moved since (a zero-length initial step merged away).

    Raises
    ------
    ConfigError
        ``file:line: steps[i].target: ...``: a bad target, one out of reach (how close it
        gets), or resolved commands that break a valve's limit.
    """
    spec, loaded = seq.spec, seq.arm
    if pending is not None:
        steps = [parse_target_step(spec, here, step.target, loaded, index - shift,
                                   seq.plan[index - shift].commands)
                 for index, here, step in pending]
    else:
        steps = list(seq.targets)
    if not steps:
        return seq
    arm = loaded.build(model)
    valves = _valve_specs(loaded)
    try:
        plan, entries = resolve_plan(arm, valves, loaded.spec.supply_mpa, seq.plan, steps)
    except UnresolvedTarget as exc:
        raise error_at(spec, f"{exc.step.where}.target" if exc.step else "steps",
                       exc.detail) from None
    for step in steps:
        try:
            check_plan([plan[step.index]], valves)
        except ConfigError as exc:
            raise error_at(spec, f"{step.where}.target", f"resolved to {exc.detail}") from None
    family = "3d" if arm.family == "full3d" else "c3"
    return dataclasses.replace(seq, plan=plan, targets=steps, resolved=entries,
                               resolved_model=family)


def resolved_for(seq, model: str | None):
    """``seq`` resolved in ``model`` (the one a run simulates): itself when it has no
    target steps or was resolved in that model already."""
    if not getattr(seq, "targets", None):
        return seq
    family = "3d" if seq.arm.build(model).family == "full3d" else "c3"
    if family == seq.resolved_model:
        return seq
    return resolve_targets(seq, model=model)


__all__ = ["parse_target_step", "resolve_targets", "resolved_for", "TARGET_STEP_KEYS"]
