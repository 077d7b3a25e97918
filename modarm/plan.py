"""What a run is made of, in a module of its own: valves, valve commands, plan steps.

The sequence file (``modarm.config.sequence``) produces a plan and the run layer
(``modarm.run``, ``modarm.hw``) consumes it; both import these types from here, so
neither depends on the other.  No I/O, no physics.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Mapping, Sequence

from modarm.errors import ConfigError

#: float slack in limit checks (0.4 vs 0.4000000001), MPa
EPS_MPA = 1e-9


@dataclass(frozen=True)
class ValveSpec:
    """One valve of the arm's valve map.

    Parameters
    ----------
    valve : str
        Valve id as written in the arm YAML (``V1`` ...).
    groups : tuple of str
        ``module_name.group`` names this valve feeds.
    channel : int or None
        Hardware channel (Firmata pin, controller channel); None in simulation only.
    limit_mpa : float
        Highest pressure this valve may ever be commanded to, MPa.
    proportional : bool
        True when the controller accepts pressure set-points, not just on/off.
    """

    valve: str
    groups: tuple[str, ...]
    channel: int | None
    limit_mpa: float
    proportional: bool = False


@dataclass(frozen=True)
class ValveCommand:
    """Desired state of one valve.

    ``energised`` True connects the muscles to supply (a 3/2 normally-closed valve:
    False vents them).  ``pressure_mpa`` is a set-point for proportional valves; for
    on/off valves it is the supply pressure when energised and 0 when vented.
    """

    energised: bool
    pressure_mpa: float


VENT = ValveCommand(False, 0.0)


@dataclass(frozen=True)
class PlanStep:
    """One flattened step: commands issued at ``planned_start_s`` (s from the run start)."""

    name: str
    cycle: int
    planned_start_s: float
    duration_s: float
    commands: Mapping[str, ValveCommand]

    def __iter__(self):  # (name, cycle, planned_start_s, duration_s, commands)
        return iter((self.name, self.cycle, self.planned_start_s, self.duration_s, self.commands))


def plan_duration_s(plan: Sequence[PlanStep]) -> float:
    """End of the last step, s."""
    last = plan[-1]
    return last.planned_start_s + last.duration_s


def check_plan(plan: Sequence[PlanStep], valves: Sequence[ValveSpec]) -> None:
    """Refuse a plan that names unknown valves or exceeds a valve limit (no I/O).

    Raises
    ------
    ConfigError
        Naming the step, the valve and the limit.
    """
    by_id = {v.valve: v for v in valves}
    for step in plan:
        for vid, cmd in step.commands.items():
            where = f"step '{step.name}' at {step.planned_start_s:.3f} s"
            if vid not in by_id:
                raise ConfigError(f"{where}: unknown valve '{vid}' (known: {', '.join(by_id)})")
            v = by_id[vid]
            p = float(cmd.pressure_mpa)
            if not math.isfinite(p) or p < 0:
                raise ConfigError(f"{where}: valve {vid}: pressure {p} MPa must be finite, >= 0")
            if p > v.limit_mpa + EPS_MPA:
                raise ConfigError(f"{where}: valve {vid}: {p} MPa is above its limit "
                                  f"{v.limit_mpa} MPa")
            if not cmd.energised and p > 0:
                raise ConfigError(f"{where}: valve {vid}: vented with a pressure of {p} MPa")
        if not step.duration_s > 0:
            raise ConfigError(f"step '{step.name}': duration {step.duration_s} s must be > 0")


__all__ = ["ValveSpec", "ValveCommand", "VENT", "PlanStep", "plan_duration_s", "check_plan",
           "EPS_MPA"]
