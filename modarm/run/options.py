"""How a sequence is run: one frozen options object (``modarm run``'s options).

:func:`modarm.run_sequence` takes a :class:`RunOptions`; the command line builds one
from its flags.  Checked when the run starts, before anything is energised
(:meth:`RunOptions.check`).
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..checks import shorten
from ..errors import ConfigError

BACKENDS = ("sim", "serial")
MODES = ("fast", "realtime")


@dataclass(frozen=True)
class RunOptions:
    """How a sequence is run.

    Attributes
    ----------
    backend : {"sim", "serial"}
        The simulated arm, or real valves over a serial port.
    mode : {"fast", "realtime"}, optional
        Default fast in simulation, real time on hardware (which refuses fast).
    tick_hz : float, Hz
        The sequencer's ticks (finer than the shortest step, at most 1 kHz).
    model : {"c3", "3d"}, optional
        The simulated arm's model (default: as :func:`modarm.load_arm` chooses).
    dynamics : bool or DynamicsConfig
        Simulate the motion (masses, damping, ISO 6358 pneumatics: the arm file's
        ``dynamics:`` section for True) instead of an equilibrium at every tick.
    json_path : str, optional
        Where the run log is written (also on abort).
    rrd, spawn, connect
        A rerun recording file, a viewer to start, a viewer to stream to.  A viewer
        that cannot be started or reached is an error before the run (HardwareError,
        within a few seconds), never a run whose data went nowhere.
    plots : path, optional
        A folder for the run's figure (valves, pressures, ψ per module, tip rotation,
        the task's scalars against time, step names along the top; needs matplotlib).
    progress : bool, optional
        None (default): a real-time run prints each step as it starts (stdout), a fast
        one shows a bar on stderr when it is a terminal, after a second; False: nothing
        (``--quiet``); True: the bar wherever stderr goes.
    port, protocol, baud
        The serial backend's port, protocol and baud rate (default: the arm file's
        ``hardware:`` section).
    mocap : str, optional
        Live motion capture for the arm file's ``markers`` sensors (a closed loop on the
        serial backend): ``natnet://HOST[:PORT]``, ``natnet+unicast://HOST[:PORT]`` or
        ``replay:PATH[@SPEED][,mapping=MAP.yaml]`` (docs/live-mocap.md).
    """

    backend: str = "sim"
    mode: str | None = None
    tick_hz: float = 100.0
    model: str | None = None
    dynamics: Any = False
    json_path: str | None = None
    rrd: str | None = None
    spawn: bool = False
    connect: str | None = None
    plots: str | Path | None = None
    progress: bool | None = None
    port: str | None = None
    protocol: str | None = None
    baud: int | None = None
    mocap: str | None = None

    @property
    def run_mode(self) -> str:
        """``mode``, or the backend's default."""
        return self.mode or ("fast" if self.backend == "sim" else "realtime")

    @property
    def simulated(self) -> bool:
        return self.backend == "sim"

    @property
    def records(self) -> bool:
        """Whether a rerun sink is wanted (a file, a viewer to start or to reach)."""
        return bool(self.rrd or self.spawn or self.connect)

    def replace(self, **changes) -> "RunOptions":
        """These options with ``changes``."""
        return dataclasses.replace(self, **changes)

    def check(self) -> None:
        """The choices, one-line errors naming the option.

        Raises
        ------
        ConfigError
            An unknown mode or backend, or fast real valves.
        """
        mode = self.run_mode
        if mode not in MODES:
            raise ConfigError(f"unknown mode {shorten(repr(mode))} (known: fast, realtime)",
                              field="mode")
        if self.backend == "serial" and mode == "fast":
            raise ConfigError("real valves run in real time only", field="--fast")
        if self.mocap is not None and self.backend != "serial":
            raise ConfigError("live motion capture feeds a closed loop on the serial backend "
                              "(--backend serial); the simulated arm's markers are simulated",
                              field="--mocap")
        if self.backend not in BACKENDS:
            raise ConfigError(f"unknown backend {shorten(repr(self.backend))} (known: sim, serial)",
                              field="--backend")


__all__ = ["RunOptions", "BACKENDS", "MODES"]
