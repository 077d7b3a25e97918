"""The entry points of the installed packages, read without importing importlib.metadata.

Every plugin kind (module types, tasks, links, model families, muscle laws, ...) is an
entry-point group.  ``importlib.metadata.entry_points`` answers the same question, but
importing it (email, zipfile, csv, ...) was a large share of a command's start-up, and
each of its calls builds objects for every installed distribution:
:func:`entry_points` reads the same files the same way, and hands over to
importlib.metadata wherever its shortcut does not hold.

What is read, as importlib.metadata (Python 3.11) reads it
-----------------------------------------------------------
For each folder on ``sys.path`` in order, its ``*.dist-info`` and ``*.egg-info``
entries, grouped by distribution name (PEP 503 normalised, ``-`` as ``_``) in the order
the folder lists them; the first of each name on the whole path wins.  Each one's
``entry_points.txt`` (an INI file: ``[group]`` then ``name = value`` lines; blank lines
and ``#`` comments skipped) gives the entry points, in file order.

Handed over to importlib.metadata (the same answer, at its cost)
-----------------------------------------------------------------
- a finder on ``sys.meta_path`` other than the standard path finder that finds
  distributions of its own;
- a ``sys.path`` entry that is not a folder but exists (a zip file), a ``*.egg``
  folder, or one that is not a string;
- a metadata folder whose suffix is not exactly ``.dist-info`` / ``.egg-info`` (its
  name then comes from its METADATA).

An ``entry_points.txt`` line without ``=`` in a section, which importlib.metadata
refuses with a bare ``TypeError``, is a :class:`~modarm.errors.ConfigError` naming the
file and line (a broken package installed beside modarm).

Every call reads the files again, so a package installed while the process runs is
seen (``tests/test_installed.py`` compares both readers on every group installed).
"""
from __future__ import annotations

import os
import re
import sys

from modarm.errors import ConfigError

_SEPARATORS = re.compile(r"[-_.]+")
#: importlib.metadata.EntryPoint.pattern, compiled at the first load
_VALUE = None


def _normalized(name: str) -> str:
    """importlib.metadata's Prepared.normalize: PEP 503, with ``-`` as ``_``."""
    return _SEPARATORS.sub("-", name).lower().replace("-", "_")


class EntryPoint:
    """One entry point: ``name = value`` in ``group`` (``value`` is ``module:attribute``),
    as importlib.metadata's EntryPoint for what modarm uses of it."""

    __slots__ = ("name", "value", "group")

    def __init__(self, name: str, value: str, group: str):
        self.name, self.value, self.group = name, value, group

    def load(self):
        """The object the entry point names (its module imported)."""
        global _VALUE
        import importlib
        if _VALUE is None:
            _VALUE = re.compile(r"(?P<module>[\w.]+)\s*(:\s*(?P<attr>[\w.]+)\s*)?"
                                r"((?P<extras>\[.*\])?\s*$)")
        match = _VALUE.match(self.value)
        if match is None:
            raise ValueError(f"{self.value!r} is not 'module:attribute'")
        obj = importlib.import_module(match.group("module"))
        for attr in filter(None, (match.group("attr") or "").split(".")):
            obj = getattr(obj, attr)
        return obj

    def __eq__(self, other: object) -> bool:
        return isinstance(other, EntryPoint) and (self.name, self.value, self.group) == \
            (other.name, other.value, other.group)

    def __hash__(self) -> int:
        return hash((self.name, self.value, self.group))

    def __repr__(self) -> str:
        return f"EntryPoint(name={self.name!r}, value={self.value!r}, group={self.group!r})"


def entry_points(group: str) -> list:
    """The entry points of ``group`` of every installed distribution, in
    ``importlib.metadata.entry_points(group=group)``'s order (its objects where it
    answered: see the module docstring)."""
    found = _read(group)
    if found is None:
        from importlib.metadata import entry_points as slow
        return list(slow(group=group))
    return found


def _read(group: str) -> list[EntryPoint] | None:
    """The fast reading, or None where it does not hold."""
    from importlib.machinery import PathFinder
    for finder in sys.meta_path:
        if finder is not PathFinder and getattr(finder, "find_distributions", None) is not None:
            return None
    seen: set[str] = set()
    out: list[EntryPoint] = []
    for root in sys.path:
        if not isinstance(root, str):
            return None
        try:
            children = os.listdir(root or ".")
        except OSError:
            if os.path.exists(root):
                return None          # a zip file (or a folder not readable)
            continue
        if os.path.basename(root).lower().endswith(".egg"):
            return None
        by_name: dict[str, list[str]] = {}
        for child in children:
            low = child.lower()
            if low.endswith((".dist-info", ".egg-info")):
                by_name.setdefault(_normalized(low.rpartition(".")[0].partition("-")[0]),
                                   []).append(child)
        for group_children in by_name.values():
            for child in group_children:
                stem, ext = os.path.splitext(child)
                if ext not in (".dist-info", ".egg-info"):
                    return None      # its name would come from its METADATA
                name = _normalized(stem.partition("-")[0])
                if name in seen:
                    continue
                seen.add(name)
                path = os.path.join(root, child, "entry_points.txt")
                try:
                    with open(path, encoding="utf-8") as fh:
                        text = fh.read()
                except (FileNotFoundError, IsADirectoryError, NotADirectoryError, PermissionError):
                    continue
                _parse(path, text, group, out)
    return out


def _parse(path: str, text: str, group: str, out: list[EntryPoint]) -> None:
    """Append ``group``'s entry points in ``text`` (the file ``path``) to ``out``."""
    section = None
    for number, line in enumerate(text.splitlines(), start=1):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        if s.startswith("[") and s.endswith("]"):
            section = s.strip("[]")
            continue
        if section is None:
            continue
        if "=" not in s:
            shown = s if len(s) <= 60 else s[:57] + "..."
            raise ConfigError(f"{path}:{number}: {shown!r} is not 'name = value' (an "
                              f"installed package's entry points are broken: reinstall it)")
        if section == group:
            name, value = s.split("=", 1)
            out.append(EntryPoint(name.strip(), value.strip(), group))


__all__ = ["EntryPoint", "entry_points"]
