"""The one small interface the sequencer drives: simulated arm or real valves.

A backend never decides timing; the sequencer calls it at planned times.  Every
backend must leave every valve vented after :meth:`Backend.close` and after
:meth:`Backend.vent_all`, whatever happened before.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping, Protocol, runtime_checkable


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


@runtime_checkable
class Backend(Protocol):
    """What the sequencer needs from a simulated or real valve bank."""

    def open(self, valves: tuple[ValveSpec, ...], supply_mpa: float, log: "RunSink") -> None:
        """Connect, vent every valve, be ready.  ``log`` receives every I/O event."""

    def apply(self, t_s: float, commands: Mapping[str, ValveCommand]) -> None:
        """Set the valves named in ``commands`` at run time ``t_s`` (s)."""

    def advance(self, t_s: float) -> Mapping[str, object]:
        """Bring the backend to run time ``t_s`` (s) and return its state (telemetry)."""

    def vent_all(self) -> bool:
        """Vent every valve now (safe state).  Must not raise if the link is gone.

        Returns True when the vent reached the valves (written; acknowledged where the
        protocol acknowledges), False when it could not be delivered: the valves may
        then still be energised and the caller must say so."""

    def close(self) -> None:
        """Vent everything and release the device.  Idempotent."""


class RunSink(Protocol):
    """An observer of a run (the JSON run log, the rerun recording, a console)."""

    def step(self, t_s: float, name: str, cycle: int, planned_s: float) -> None: ...

    def valves(self, t_s: float, commands: Mapping[str, ValveCommand]) -> None: ...

    def io(self, t_s: float, direction: str, data: bytes, note: str = "") -> None: ...

    def state(self, t_s: float, state: Mapping[str, object]) -> None: ...

    def message(self, t_s: float, text: str) -> None: ...

    def close(self) -> None: ...
