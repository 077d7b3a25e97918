"""The sequence YAML file: timed valve steps, repeats, an optional task, flattened to a plan.

Loaded by the one strict loader (file:line errors naming the field path), then
checked against the arm's valve map: valve ids or ``module.group`` names, ``on`` /
``off`` or a pressure in MPa (proportional valves only, never above ``limit_mpa``).
See ``docs/sequences.md`` for the format.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..errors import ConfigError
from ..plan import EPS_MPA as _EPS_MPA
from ..plan import PlanStep, ValveCommand, ValveSpec, plan_duration_s
from ..tasks import Task, load_task
from ..control.steps import PlantSpec
from ..shipped import resolve as resolve_shipped
from .arm_file import LoadedArm, load_arm, shipped_file
from ..checks import MAX_PLAN_STEPS, MAX_RUN_S, range_text
from .loader import Deferred, check, error_at, load_deferred, load_file, positive


#: a step's duration: > 0, at most a week (modarm.checks.MAX_RUN_S)
_DURATION = check(lambda v: 0 < v <= MAX_RUN_S, range_text(0, MAX_RUN_S, "s (7 days)", lo_open=True))


@dataclass(frozen=True)
class StepSpec:
    """One timed step (``duration_s`` + ``valves``) or a block (``steps`` + ``repeat``)."""

    name: str = ""
    duration_s: float | None = field(default=None, metadata={"check": _DURATION})
    #: valve id or ``module.group`` -> on/off/true/false or a pressure, MPa
    valves: dict[str, Any] = field(default_factory=dict)
    #: bounded by the step count it flattens to (counted before anything is expanded)
    repeat: int | None = field(default=None, metadata={"check": positive()})
    steps: list[StepSpec] | None = None
    #: where the tip should go instead of valve states (:func:`parse_target_step`)
    target: dict[str, Any] | None = None
    #: a closed-loop step: controller, target and options (modarm/config/control.py)
    control: Deferred | None = None

    def __validate__(self, ctx):
        if self.steps is None:
            if self.duration_s is None:
                ctx.error("duration_s", "a step needs duration_s (s), or steps: [...] for a block")
            if self.repeat is not None:
                ctx.error("repeat", "repeat needs steps: [...] (the steps to repeat)")
        else:
            if self.duration_s is not None or self.valves:
                ctx.error("steps", "a block has steps (and repeat), not duration_s or valves")
            if self.target is not None:
                ctx.error("target", "a block has steps, not a target (give it to a step)")
            if self.control is not None:
                ctx.error("control", "a block has steps, not a control (give it to a step)")
        if self.target is not None and self.control is not None:
            ctx.error("control", "a step has a target (open loop) or a control (closed loop), "
                                 "not both")
            if not self.steps:
                ctx.error("steps", "a block needs at least one step")


#: the longest lateness bound a sequence may set, ms (a minute: beyond it "real time" means nothing)
MAX_LATENESS_MS = 60_000.0


@dataclass(frozen=True)
class RealtimeSpec:
    """``realtime:`` in a sequence file: how a real-time run keeps to its plan."""

    #: a step whose valve commands are applied (acknowledged, on a link that acknowledges)
    #: later than this after its planned time aborts the run, vented; later than half of
    #: it is warned about, ms
    max_lateness_ms: float = field(default=50.0, metadata={"check": check(
        lambda v: 0 < v <= MAX_LATENESS_MS, range_text(0, MAX_LATENESS_MS, "ms", lo_open=True))})


@dataclass(frozen=True)
class SequenceFile:
    steps: list[StepSpec]
    #: arm YAML, relative to this file; `modarm run ARM SEQ` overrides it
    arm: str | None = None
    description: str = ""
    #: valve states at t = 0 (all others vented)
    initial: dict[str, Any] = field(default_factory=dict)
    #: time the initial state is held before the first step, s
    settle_s: float = field(default=1.0, metadata={"check": check(
        lambda v: 0 <= v <= MAX_RUN_S, range_text(0, MAX_RUN_S, "s (7 days)"))})
    #: the simulated environment: one task plugin by name, with its own params
    task: dict[str, Deferred] | None = None
    #: how a real-time run keeps to its plan (``max_lateness_ms``)
    realtime: RealtimeSpec = field(default_factory=RealtimeSpec)
    #: the closed loop's estimator, one plugin by name with its options (default energy)
    estimator: dict[str, Deferred] | None = None
    #: simulation only: what the plant does that the controller is not told
    plant: PlantSpec | None = None

    def __validate__(self, ctx):
        if not self.steps:
            ctx.error("steps", "a sequence needs at least one step")
        if self.task is not None and len(self.task) != 1:
            ctx.error("task", f"expected one task (e.g. bottle_cap: {{...}}), got {len(self.task)}")


@dataclass
class LoadedSequence:
    """A sequence file with its arm, its plan (checked) and its task (if any)."""

    spec: SequenceFile
    path: str
    arm: LoadedArm
    plan: list[PlanStep]
    task: Task | None = None
    #: target steps (:class:`TargetSpec`; resolved to commands by
    #: :func:`modarm.inverse.steps.resolve_targets`), the run log's entries for them, and
    #: the model they were resolved in (None: not yet resolved, the plan has only the
    #: steps' own valves)
    targets: list = field(default_factory=list)
    resolved: list = field(default_factory=list)
    resolved_model: str | None = None
    #: the closed loop (:class:`~modarm.control.steps.ControlPlan`; None: open loop)
    control: Any = None

    @property
    def duration_s(self) -> float:
        return plan_duration_s(self.plan)

    @property
    def valves(self) -> tuple[ValveSpec, ...]:
        return valve_specs(self.arm)

    @property
    def max_lateness_s(self) -> float:
        """The real-time bound on a step's lateness, s (``realtime.max_lateness_ms``)."""
        return self.spec.realtime.max_lateness_ms / 1000.0


def valve_specs(arm: LoadedArm) -> tuple[ValveSpec, ...]:
    """The arm's valve map as the backends see it."""
    return tuple(ValveSpec(vid, tuple(v.groups), v.channel, v.limit_mpa, v.proportional)
                 for vid, v in arm.spec.valves.items())


def load_sequence(path: str, arm_path_override: str | None = None) -> LoadedSequence:
    """Read a sequence file, load its arm and flatten the steps to a checked plan.

    Parameters
    ----------
    path : str
        Sequence YAML, or the name of a sequence shipped with modarm (``cap_opening``).
    arm_path_override : str, optional
        Arm YAML (or a shipped arm's name) to use instead of the file's ``arm:`` (as
        given on the command line).

    Raises
    ------
    ConfigError
        ``file:line: field.path: message`` for anything wrong.
    """
    path = shipped_file("sequences", path, "sequence")
    spec = load_file(path, SequenceFile)
    if arm_path_override is not None:
        arm_path = arm_path_override
    elif spec.arm is not None:
        p = Path(spec.arm)
        arm_path = str(p if p.is_absolute() else Path(path).parent / p)
        if not Path(arm_path).is_file() and Path(resolve_shipped("arms", spec.arm)).is_file():
            arm_path = resolve_shipped("arms", spec.arm)    # `arm: cap_opener`, a shipped arm
        if not Path(arm_path).is_file():
            raise error_at(spec, "arm", f"arm file '{arm_path}' not found")
    else:
        raise error_at(spec, "arm", "no arm given: put `arm: path/to/arm.yaml` in the sequence "
                       "or run `modarm run ARM.yaml SEQ.yaml`")
    arm = load_arm(arm_path)
    task = _load_task(spec, arm)
    plan: list[PlanStep] = []
    initial = _commands(spec, "initial", spec.initial, arm)
    _count(spec, spec.steps, "steps", {})   # before expanding anything (nested aliases)
    t = 0.0
    if initial or spec.settle_s > 0:
        plan.append(PlanStep("initial", 0, 0.0, spec.settle_s, initial))
        t = spec.settle_s
    pending: list = []
    _flatten(spec, spec.steps, "steps", 0, arm, plan, [t], pending)
    n_flat = len(plan)
    # Zero-length "initial" (settle_s: 0) has its commands issued with the first step.
    if plan[0].name == "initial" and plan[0].duration_s == 0:
        first = plan.pop(0)
        if plan:
            plan[0] = PlanStep(plan[0].name, plan[0].cycle, 0.0, plan[0].duration_s,
                               {**first.commands, **plan[0].commands})
    shift = n_flat - len(plan)
    targets = [parse_target_step(spec, here, step.target, arm, index - shift,
                                 plan[index - shift].commands)
               for index, here, step in pending if step.target is not None]
    controls = []
    for index, here, step in pending:
        if step.control is not None:
            from .control import parse_control_step
            k = index - shift
            in_force: dict[str, ValveCommand] = {}
            for earlier in plan[:k]:
                in_force.update(earlier.commands)
            controls.append(parse_control_step(spec, here, step.control, arm, k, plan[k].name,
                                               plan[k].commands, in_force, arm.sensors))
    control = None
    if controls or spec.estimator or spec.plant is not None:
        # the closed loop's plugins are imported by a sequence that has one (or names
        # its estimator or plant), not by every open-loop sequence
        from .control import control_plan
        control = control_plan(spec, controls, arm, spec.estimator, spec.plant)
    return LoadedSequence(spec, path, arm, plan, task, targets, control=control)


def _load_task(spec: SequenceFile, arm: LoadedArm) -> Task | None:
    """The task plugin named in ``task:``, its params read by its own schema and checked
    against the arm (errors at the sequence file's lines)."""
    if spec.task is None:
        return None
    (name, node), = spec.task.items()
    try:
        cls = load_task(name)
    except ConfigError as exc:
        raise error_at(spec, f"task.{name}", exc.detail) from None
    params = load_deferred(node, cls.Params)
    task = cls(params)
    task.check(arm)
    return task


def _count(spec: SequenceFile, steps: list[StepSpec], path: str, memo: dict[int, tuple]) -> tuple:
    """(steps, seconds) the list flattens to, counted without expanding it: a block
    shared through an alias is counted once (``memo``), so five nested blocks of ten
    aliases are 50 counts, not 10^5 expansions.  A total beyond MAX_PLAN_STEPS steps or
    MAX_RUN_S seconds is refused at the block that makes it so."""
    n_steps, seconds = 0, 0.0
    for i, step in enumerate(steps):
        here = f"{path}[{i}]"
        if step.steps is None:
            n, d = 1, float(step.duration_s)
        else:
            key = id(step)
            if key not in memo:
                inner = _count(spec, step.steps, f"{here}.steps", memo)
                memo[key] = (inner[0] * (step.repeat or 1), inner[1] * (step.repeat or 1))
            n, d = memo[key]
        n_steps, seconds = n_steps + n, seconds + d
        if n_steps > MAX_PLAN_STEPS:
            where_ = f"{here}.repeat" if step.repeat else here
            raise error_at(spec, where_, f"the sequence flattens to more than {MAX_PLAN_STEPS} "
                           f"steps; split it into several runs")
        if seconds + spec.settle_s > MAX_RUN_S:
            raise error_at(spec, here, f"the sequence lasts more than {MAX_RUN_S:g} s (7 days) "
                           f"by here; split it into several runs")
    return n_steps, seconds


def _flatten(spec: SequenceFile, steps: list[StepSpec], path: str, cycle: int,
             arm: LoadedArm, plan: list[PlanStep], clock: list[float],
             pending: list | None = None) -> None:
    for i, step in enumerate(steps):
        here = f"{path}[{i}]"
        if step.steps is None:
            commands = _commands(spec, f"{here}.valves", step.valves, arm)
            name = step.name or f"step {len(plan) + 1}"
            # Times as i·duration sums accumulate float error; round to the ns.
            plan.append(PlanStep(name, cycle, round(clock[0], 9), float(step.duration_s), commands))
            if (step.target is not None or step.control is not None) and pending is not None:
                pending.append((len(plan) - 1, here, step))
            clock[0] += float(step.duration_s)
        else:   # counted by _count first: the plan is bounded
            for k in range(step.repeat or 1):
                inner = k + 1 if step.repeat is not None else cycle
                _flatten(spec, step.steps, f"{here}.steps", inner, arm, plan, clock, pending)


def _commands(spec: SequenceFile, path: str, valves: dict[str, Any],
              arm: LoadedArm) -> dict[str, ValveCommand]:
    out: dict[str, ValveCommand] = {}
    known = list(arm.spec.valves)
    for key, value in valves.items():
        here = f"{path}.{key}"
        vid = key if key in arm.spec.valves else arm.group_valve.get(key)
        if vid is None:
            groups = ", ".join(arm.group_valve)
            hint = f" or a group ({groups})" if "." in key else ""
            raise error_at(spec, here, f"unknown valve '{key}' (known: {', '.join(known)}){hint}")
        if vid in out:
            raise error_at(spec, here, f"valve {vid} is set twice in one step ('{key}' "
                           f"feeds {vid})")
        out[vid] = _command(spec, here, vid, value, arm)
    return out


def _command(spec: SequenceFile, here: str, vid: str, value: Any, arm: LoadedArm) -> ValveCommand:
    valve = arm.spec.valves[vid]
    supply = arm.spec.supply_mpa
    if isinstance(value, str) and value.lower() in ("on", "off"):
        value = value.lower() == "on"
    if isinstance(value, bool):
        if not value:
            return ValveCommand(False, 0.0)
        if valve.proportional:
            return ValveCommand(True, min(supply, valve.limit_mpa))
        if supply > valve.limit_mpa + _EPS_MPA:
            raise error_at(spec, here, f"on/off valve {vid} would reach the supply {supply} MPa, "
                           f"above its limit {valve.limit_mpa} MPa")
        return ValveCommand(True, supply)
    if isinstance(value, (int, float)):
        p = float(value)
        if not math.isfinite(p) or p < 0:
            raise error_at(spec, here, f"pressure must be a finite number >= 0 MPa, got {value}")
        if p > valve.limit_mpa + _EPS_MPA:
            raise error_at(spec, here, f"{p} MPa is above the limit of valve {vid} "
                           f"({valve.limit_mpa} MPa)")
        if p == 0:
            return ValveCommand(False, 0.0)
        if not valve.proportional:
            raise error_at(spec, here, f"valve {vid} is on/off: use on or off, not a pressure "
                           f"(set `proportional: true` in the arm file for a proportional valve)")
        return ValveCommand(True, p)
    shown = "a mapping" if isinstance(value, dict) else "a list" if isinstance(value, list) \
        else "null" if value is None else repr(value)
    raise error_at(spec, here, f"expected on, off or a pressure in MPa, got {shown}")


# ---------------------------------------------------------------- target steps
#: what a step's ``target:`` may aim at (the inverse statics' names: modarm.inverse.targets)
ROTATION, POSITION = "tip.rotation_deg", "tip.position_mm"
#: keys a step's ``target:`` may hold
TARGET_STEP_KEYS = (ROTATION, POSITION, "tolerance_deg", "tolerance_mm", "use", "torque_nmm",
                    "force_n")


@dataclass(frozen=True)
class TargetSpec:
    """A step's ``target:``, checked against the file (its numbers, its valves).

    A step that names where the tip should go instead of valve states::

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

    Resolved to valve commands by :func:`modarm.inverse.steps.resolve_targets` (how:
    docs/inverse.md) before anything runs; a target out of reach is a ``file:line:
    steps[i].target: ...`` error saying how close the arm gets.

    Attributes
    ----------
    index : int
        The step's place in the plan.
    where : str
        Its field path (``steps[1]``), for messages at the file's line.
    rotation_deg : float or None
    position_mm : (3,) tuple or None
    tolerances : mapping
        ``tolerance_deg`` and/or ``tolerance_mm`` where the step gives them.
    use : tuple of str or None
        The valve ids it may set (None: all the step does not list).
    torque_nmm, force_n : float
    fixed : mapping of valve id -> ValveCommand
        The commands of the valves the step lists itself.
    """

    index: int
    where: str
    rotation_deg: float | None
    position_mm: tuple[float, float, float] | None
    tolerances: dict[str, float]
    use: tuple[str, ...] | None
    torque_nmm: float
    force_n: float
    fixed: dict[str, ValveCommand]


def _target_number(spec, where: str, value: Any, what: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise error_at(spec, where, f"{what} must be a finite number, got {value!r}")
    return float(value)


def parse_target_step(spec, here: str, target: Any, arm: LoadedArm, index: int,
                      fixed=None) -> TargetSpec:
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
        rot = _target_number(spec, f"{where}.{ROTATION}", rot, ROTATION)
    pos = target.get(POSITION)
    if pos is not None:
        if not isinstance(pos, list) or len(pos) != 3:
            raise error_at(spec, f"{where}.{POSITION}", f"expected [x, y, z] in mm, got {pos!r}")
        pos = tuple(_target_number(spec, f"{where}.{POSITION}", v, POSITION) for v in pos)
    if rot is None and pos is None:
        raise error_at(spec, where, f"a target needs {ROTATION} and/or {POSITION}")
    tolerances = {}
    for key in ("tolerance_deg", "tolerance_mm"):
        if key in target:
            tolerances[key] = _target_number(spec, f"{where}.{key}", target[key], key)
            if not tolerances[key] > 0:
                raise error_at(spec, f"{where}.{key}", f"must be > 0, got {target[key]}")
    loads = {key: _target_number(spec, f"{where}.{key}", target.get(key, 0.0), key)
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
    fixed = dict(fixed or {})
    if use is not None:
        both = [v for v in use if v in fixed]
        if both:
            raise error_at(spec, f"{where}.use", f"valve {both[0]} is set by the step's valves "
                           f"and listed in use: the solve cannot change it")
    return TargetSpec(index, here, rot, pos, tolerances, use, loads["torque_nmm"],
                      loads["force_n"], fixed)
