"""Tasks are plugins: the environment a simulated run acts on (the bottle cap today).

A task is a class registered under the entry-point group ``modarm.tasks``; the
built-in ``bottle_cap`` is registered exactly like a lab's own, from the package
``modarm_tasks`` (folder ``tasks/``).  A sequence file names it in its ``task:``
section (``task: {bottle_cap: {diameter_mm: 40, ...}}``); its ``Params`` dataclass is
the schema of that section, read by the strict loader (file:line errors).

At every tick of the simulated backend the task decides how the arm is solved (an
object in the hand, a torque the object resists with, a spring while it sticks)
through a :class:`SimContext`, and reports typed
:class:`~modarm.telemetry.TaskTelemetry`: plotted scalars, its run-log summary, a
cumulative quantity summarised per cycle, shapes to draw.  It never imports a drawing
or logging library.  See docs/sequences.md, "Writing your own task".
"""
from __future__ import annotations

import dataclasses
from typing import Any, ClassVar, Mapping, Protocol

from . import plugins
from .errors import ConfigError
from .telemetry import TaskTelemetry


class SimContext(Protocol):
    """What a task sees of the simulated arm during a run."""

    #: the arm being simulated (:class:`modarm.arm.Arm`)
    arm: Any
    #: the state reported at the previous tick (an ArmState)
    last: Any

    def solve(self, pressures: Mapping[str, float], loads: Any = ...) -> Any:
        """The arm under ``pressures`` (MPa by ``module.group``) and ``loads`` (a
        :class:`modarm.arm.loads.Loads`: ``torque_nmm``, ``extra``, ``hold_stiffness``,
        ``hold_angle_deg``, ``hold_lateral`` ...; default gravity only), reached
        quasi-statically from the last state solved.  Returns an ArmState; raises
        SolverError."""

    def message(self, t_s: float, text: str) -> None:
        """Put a line in the run's messages."""

    def module_index(self, name: str) -> int:
        """Index (base to tip) of the module called ``name``."""


class Task:
    """Base class of every task (built-in or a lab's own).

    Subclasses set ``task_name``, ``Params`` (a frozen dataclass) and ``log_key`` (the
    run-log key of :meth:`summary`), and implement :meth:`advance` and
    :meth:`telemetry`.
    """

    task_name: ClassVar[str] = ""
    Params: ClassVar[type]
    #: key of the task's summary in the run log (e.g. ``cap``)
    log_key: ClassVar[str] = ""
    #: run-log names of the per-cycle gain and end value of ``TaskTelemetry.progress``
    progress_keys: ClassVar[tuple[str, str] | None] = None

    def __init__(self, params: Any):
        self.params = params

    def check(self, arm) -> None:
        """Check the task against the arm it will act on (a LoadedArm: module names and
        types), raising ``modarm.locations.error_at(self.params, field, message)``
        so that the error names the sequence file's line.  Default: nothing to check."""

    def open(self, sim: SimContext) -> None:
        """The run starts: ``sim.last`` is the arm at rest under gravity."""

    def advance(self, t_s: float, pressures: Mapping[str, float], sim: SimContext) -> Any:
        """Solve the arm at run time ``t_s`` under the muscle pressures (MPa by
        ``module.group``) as the task's environment acts on it; return the ArmState."""
        raise NotImplementedError

    def telemetry(self, t_s: float, state: Any) -> TaskTelemetry:
        """What the task reports at this tick (its ``shapes`` are left empty: the
        backend asks :meth:`shapes` only on the ticks it draws)."""
        raise NotImplementedError

    def shapes(self, state: Any) -> tuple:
        """What to draw beside the arm (:class:`~modarm.telemetry.Lines`, ``Points``),
        base frame, mm.  Default: nothing."""
        return ()

    def describe(self) -> str:
        """One line saying what the task is (printed by the demo)."""
        return self.task_name

    def summary(self) -> Mapping[str, object] | None:
        """The run-log entry at the end (JSON values)."""
        return None

    def outcome(self) -> str:
        """A few words on how the run went for the task (the end of ``modarm run``'s
        summary line); default none."""
        return ""

    def succeeded(self) -> bool | None:
        """Whether the task was achieved (the demo's exit status); None: no goal."""
        return None


def available_tasks() -> dict[str, Any]:
    """Entry points of the group ``modarm.tasks``: name -> EntryPoint."""
    return plugins.available(plugins.TASKS)


def load_task(name: str) -> type[Task]:
    """The task class registered as ``name``.

    Raises
    ------
    ConfigError
        Unknown task (the message lists the available ones), an import that fails, a
        class not derived from :class:`Task`, or a Params that is not a frozen dataclass.
    """
    cls, where = plugins.load_described(plugins.TASKS, name, Task)
    params = getattr(cls, "Params", None)
    if not dataclasses.is_dataclass(params) or not params.__dataclass_params__.frozen:
        raise ConfigError(f"{where} needs a frozen Params dataclass (the schema of its "
                          f"section in the sequence file)")
    if cls.advance is Task.advance or cls.telemetry is Task.telemetry:
        raise ConfigError(f"{where} does not implement advance() and telemetry()")
    if not cls.log_key:
        raise ConfigError(f"{where} has no log_key (its key in the run log)")
    return cls


__all__ = ["Task", "SimContext", "available_tasks", "load_task"]
