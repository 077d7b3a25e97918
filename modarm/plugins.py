"""One registry for every kind of plugin: module types, tasks and serial links.

Each kind is an entry-point group (``pyproject.toml``)::

    [project.entry-points."modarm.modules"]   # module types (modarm.module.ModuleType)
    [project.entry-points."modarm.tasks"]     # simulated tasks (modarm.tasks.Task)
    [project.entry-points."modarm.links"]     # serial protocols (modarm.hw.link.Link)

modarm's own plugins are registered exactly like a lab's, so core code never names a
plugin: it asks the registry.  Errors list what is installed and say when a class
does not derive from the kind's base class.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Iterator, Sequence

from modarm.errors import ConfigError
from modarm.installed import entry_points

if TYPE_CHECKING:
    from modarm.installed import EntryPoint


@dataclass(frozen=True)
class Kind:
    """A kind of plugin: its entry-point group and how messages call it."""

    group: str
    what: str          # "module type", "task", "serial protocol"
    base: str          # dotted name of the base class, for messages


MODULES = Kind("modarm.modules", "module type", "modarm.module.ModuleType")
TASKS = Kind("modarm.tasks", "task", "modarm.tasks.Task")
LINKS = Kind("modarm.links", "serial protocol", "modarm.hw.link.Link")


def available(kind: Kind) -> dict[str, EntryPoint]:
    """Installed plugins of ``kind``: name -> entry point (rescanned on every call, so a
    package installed while the process runs is seen; :mod:`modarm.installed`)."""
    return {ep.name: ep for ep in entry_points(kind.group)}


def names(kind: Kind) -> list[str]:
    """Sorted names of the installed plugins of ``kind``."""
    return sorted(available(kind))


class InstalledNames(Sequence[str]):
    """:func:`names` of ``kind``, scanned when first read: an argparse ``choices`` that
    costs nothing to a command which never reads it (see :func:`lazy_choices`)."""

    def __init__(self, kind: Kind):
        self.kind = kind
        self._names: list[str] | None = None

    def _get(self) -> list[str]:
        if self._names is None:
            self._names = names(self.kind)
        return self._names

    def __getitem__(self, i):
        return self._get()[i]

    def __len__(self) -> int:
        return len(self._get())

    def __contains__(self, name: object) -> bool:
        return name in self._get()

    def __iter__(self) -> Iterator[str]:
        return iter(self._get())


def lazy_choices(action):
    """An argparse option added with ``choices=InstalledNames(...)`` and a placeholder
    ``metavar`` (argparse formats the option once when it is added, which would read the
    choices): the metavar removed again, so that help and usage show the choices,
    scanned only then."""
    action.metavar = None
    return action


def load(kind: Kind, name: str, base: type) -> type:
    """The class registered as ``name``, checked to derive from ``base``.

    Raises
    ------
    ConfigError
        Unknown name (the message lists the installed ones), an import that fails, or
        a class that does not derive from ``base``.
    """
    return load_described(kind, name, base)[0]


def load_described(kind: Kind, name: str, base: type) -> tuple[type, str]:
    """:func:`load`, with :func:`where`'s ``kind 'name' (pkg:Class)`` from the same scan
    of the installed packages (for the caller's own checks of the class)."""
    eps = available(kind)
    if name not in eps:
        known = ", ".join(sorted(eps)) or "none installed"
        raise ConfigError(f"unknown {kind.what} '{name}' (available: {known})")
    try:
        cls = eps[name].load()
    except Exception as exc:  # a broken third-party plugin must not crash the CLI
        raise ConfigError(f"{kind.what} '{name}' failed to load from {eps[name].value}: {exc}") from None
    if not (isinstance(cls, type) and issubclass(cls, base)):
        raise ConfigError(f"{kind.what} '{name}' ({eps[name].value}) does not derive from "
                          f"{kind.base}: did you forget to subclass it?")
    return cls, f"{kind.what} '{name}' ({eps[name].value})"


def where(kind: Kind, name: str) -> str:
    """``kind 'name' (pkg:Class)`` for messages about a plugin that loaded."""
    ep = available(kind).get(name)
    return f"{kind.what} '{name}'" + (f" ({ep.value})" if ep is not None else "")


__all__ = ["Kind", "MODULES", "TASKS", "LINKS", "available", "names", "InstalledNames", "lazy_choices",
           "load", "load_described", "where"]
