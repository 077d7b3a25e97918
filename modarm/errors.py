"""One root for every error modarm raises on purpose.

The CLI turns any :class:`ModarmError` into a one-line message on stderr and exit
status 2 (bad input) or 1 (a run that failed: solver, hardware).  Subclasses follow
the built-ins so that callers using modarm as a library can catch them naturally.
"""
from __future__ import annotations


class ModarmError(Exception):
    """Base class of every error modarm raises deliberately."""

    exit_status = 1


class ConfigError(ModarmError, ValueError):
    """Bad user input: a file, a field or a command-line value.

    ``str(err)`` is one line of the form ``file:line: field.path: what is wrong``.
    """

    exit_status = 2

    def __init__(self, message: str, *, file: str | None = None, line: int | None = None,
                 field: str | None = None):
        self.file, self.line, self.field, self.detail = file, line, field, message
        where = ""
        if file is not None:
            where = f"{file}:{line}: " if line is not None else f"{file}: "
        what = f"{field}: " if field else ""
        super().__init__(f"{where}{what}{message}")


class SolverError(ModarmError, RuntimeError):
    """The equilibrium solver could not verify a stable equilibrium."""


class LoadPathError(SolverError):
    """Loads applied quasi-statically reach no stable equilibrium part of the way.

    ``fraction`` is how far along the load path the last verified state is (0..1), and
    ``last`` that state (an ArmState), for a caller that wants to say what happens there.
    """

    def __init__(self, message: str, *, fraction: float, last=None):
        self.fraction, self.last, self.detail = fraction, last, message
        super().__init__(message)


class HardwareError(ModarmError, RuntimeError):
    """A backend or device failed (lost link, missing replies, refused command)."""


class AbortedRun(ModarmError):
    """A run stopped early (Ctrl-C, SIGTERM, a fault); valves were vented."""
