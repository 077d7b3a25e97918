"""The two small interfaces a run is made of: the backend it drives and the sinks it feeds.

A backend never decides timing; the sequencer calls it at planned times.  Every
backend must leave every valve vented after :meth:`Backend.close` and after
:meth:`Backend.vent_all`, whatever happened before.  Sinks are observers: they receive
steps, valve commands, I/O, typed :class:`~modarm.telemetry.Telemetry` and messages,
and never feed anything back.
"""
from __future__ import annotations

from typing import Mapping, Protocol, runtime_checkable

from modarm.plan import ValveCommand, ValveSpec
from modarm.telemetry import Telemetry


@runtime_checkable
class Backend(Protocol):
    """What the sequencer needs from a simulated or real valve bank."""

    def open(self, valves: tuple[ValveSpec, ...], supply_mpa: float, log: "RunSink") -> None:
        """Connect, vent every valve, be ready.  ``log`` receives every I/O event."""

    def apply(self, t_s: float, commands: Mapping[str, ValveCommand]) -> None:
        """Set the valves named in ``commands`` at run time ``t_s`` (s)."""

    def advance(self, t_s: float) -> Telemetry | None:
        """Bring the backend to run time ``t_s`` (s) and return its state."""

    def vent_all(self) -> bool:
        """Vent every valve now (safe state).  Must not raise if the link is gone.

        Returns True when the vent reached the valves (written; acknowledged where the
        protocol acknowledges), False when it could not be delivered: the valves may
        then still be energised and the caller must say so."""

    def close(self) -> None:
        """Vent everything and release the device.  Idempotent."""


class RunSink(Protocol):
    """An observer of a run (the JSON run log, the rerun recording, a console).

    A sink may say with a class attribute ``draws = False`` that it never reads the
    telemetry's 3D shapes (:attr:`Telemetry.drawing` and the task's ``shapes``): when no
    sink of a run reads them, the simulated backend does not compute them (a few per cent
    of a simulated tick).  A sink without the attribute is given them."""

    def step(self, t_s: float, name: str, cycle: int, planned_s: float) -> None: ...

    def valves(self, t_s: float, commands: Mapping[str, ValveCommand]) -> None: ...

    def io(self, t_s: float, direction: str, data: bytes, note: str = "") -> None: ...

    def state(self, t_s: float, state: Telemetry) -> None: ...

    def message(self, t_s: float, text: str) -> None: ...

    def abort(self, t_s: float, reason: str) -> None:
        """The run stopped early for ``reason`` (called before :meth:`close`)."""

    def close(self) -> None: ...


class NullSink:
    """A sink that keeps nothing (a base for sinks that want only some events; a subclass
    that draws the arm sets ``draws = True``)."""

    draws = False

    def step(self, t_s: float, name: str, cycle: int, planned_s: float) -> None:
        pass

    def valves(self, t_s: float, commands: Mapping[str, ValveCommand]) -> None:
        pass

    def io(self, t_s: float, direction: str, data: bytes, note: str = "") -> None:
        pass

    def state(self, t_s: float, state: Telemetry) -> None:
        pass

    def message(self, t_s: float, text: str) -> None:
        pass

    def abort(self, t_s: float, reason: str) -> None:
        pass

    def close(self) -> None:
        pass


def wants_drawing(sinks) -> bool:
    """Whether any of ``sinks`` reads the 3D shapes (see :class:`RunSink`)."""
    return any(getattr(sink, "draws", True) for sink in sinks)


__all__ = ["wants_drawing", "Backend", "RunSink", "NullSink", "ValveCommand", "ValveSpec"]
