"""The time series of a run, for plots without rerun (``modarm run --plots DIR``).

:class:`TraceSink` is a :class:`~modarm.run.backend.RunSink` that keeps, per tick, the
valve states, the pressures, ψ per module, the tip rotation and the scalars of the
task (the cap angle, the grip force), plus the step starts; :meth:`TraceSink.trace`
returns them as a :class:`RunTrace` of plain arrays (what :func:`modarm.plots.run_figures`
draws).  A long run is thinned: past ``max_samples`` ticks every other sample is
dropped and the stride doubles, so memory stays bounded on a week-long hardware run.
"""
from __future__ import annotations

import re
from dataclasses import dataclass, field
from typing import Mapping

import numpy as np

from modarm.plan import ValveCommand
from modarm.run.backend import NullSink
from modarm.telemetry import Telemetry


@dataclass(frozen=True)
class RunTrace:
    """A run as arrays (units: s, MPa, deg).

    Attributes
    ----------
    t_s : (N,) ndarray
        Tick times, s from the run start.
    valves : dict of str to (N,) ndarray
        0 vented / 1 energised, per valve id (the last command at each tick).
    pressures_mpa : dict of str to (N,) ndarray
        Per valve: simulated muscle pressure or the controller's readback (NaN where
        the tick had none).
    psi_deg : dict of str to (N,) ndarray
        Per module (simulated arms).
    tip_rotation_deg : (N,) ndarray or None
        The tip's rotation from the resting pose, as ``modarm arm`` reports it.
    scalars : dict of str to (label, (N,) ndarray)
        The task's scalars by plot key (``cap_angle``: "cap angle (deg)") and others.
    steps : list of (t_s, name, cycle)
        Step starts.
    """

    t_s: np.ndarray
    valves: dict[str, np.ndarray]
    pressures_mpa: dict[str, np.ndarray]
    psi_deg: dict[str, np.ndarray]
    tip_rotation_deg: np.ndarray | None
    scalars: dict[str, tuple[str, np.ndarray]]
    steps: list[tuple[float, str, int]] = field(default_factory=list)


class TraceSink(NullSink):
    """Keeps a run's time series (see the module docstring).

    Parameters
    ----------
    max_samples : int
        Ticks kept at most (then thinned by two); 20 000 draws a smooth figure.
    """

    def __init__(self, max_samples: int = 20_000) -> None:
        self.max_samples = max(int(max_samples), 100)
        self._stride = 1
        self._count = 0
        self._rows: list[dict] = []
        self._valve_state: dict[str, float] = {}
        self._labels: dict[str, str] = {}
        self.steps: list[tuple[float, str, int]] = []

    def step(self, t_s: float, name: str, cycle: int, planned_s: float) -> None:
        self.steps.append((float(t_s), name, int(cycle)))

    def valves(self, t_s: float, commands: Mapping[str, ValveCommand]) -> None:
        for vid, cmd in commands.items():
            self._valve_state[vid] = 1.0 if cmd.energised else 0.0

    def state(self, t_s: float, state: Telemetry) -> None:
        self._count += 1
        if (self._count - 1) % self._stride:
            return
        scalars = state.scalars + (state.task.scalars if state.task is not None else ())
        for sc in scalars:
            self._labels.setdefault(sc.key, sc.label)
        self._rows.append({
            "t": float(t_s), "valves": dict(self._valve_state),
            "pressures": {k: float(v) for k, v in state.pressures_mpa.items()},
            "psi": {m.name: float(m.psi_deg) for m in state.modules},
            "tip": None if state.tip_rotation_deg is None else float(state.tip_rotation_deg),
            "scalars": {sc.key: float(sc.value) for sc in scalars}})
        if len(self._rows) > self.max_samples:
            self._rows = self._rows[::2]
            self._stride *= 2

    def trace(self) -> RunTrace:
        """The run so far as arrays."""
        rows = self._rows
        t = np.array([r["t"] for r in rows], float)

        def columns(key: str, ordered: bool = False) -> dict[str, np.ndarray]:
            names = list(dict.fromkeys(n for r in rows for n in r[key]))
            if ordered:   # valves V1, V2, ..., V10 whatever order they were first used in
                names.sort(key=lambda n: [int(p) if p.isdigit() else p
                                          for p in re.split(r"(\d+)", n)])
            return {n: np.array([r[key].get(n, np.nan) for r in rows], float) for n in names}

        tips = [r["tip"] for r in rows]
        tip = None if all(v is None for v in tips) else np.array(
            [np.nan if v is None else v for v in tips], float)
        valves = {k: np.nan_to_num(v, nan=0.0) for k, v in columns("valves", True).items()}
        scalars = {k: (self._labels.get(k, k), v) for k, v in columns("scalars").items()}
        return RunTrace(t, valves, columns("pressures", True), columns("psi"), tip, scalars,
                        list(self.steps))


__all__ = ["RunTrace", "TraceSink"]
