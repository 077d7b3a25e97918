"""Install a tiny package the way pip leaves one, for plugin tests.

A module on ``sys.path`` beside a ``*.dist-info`` folder whose ``entry_points.txt``
registers its classes; modarm.installed rereads ``sys.path`` on every call, so
nothing but ``sys.path`` (and ``sys.modules`` for the module) needs resetting.
"""
from __future__ import annotations

import importlib
import sys
import textwrap
from pathlib import Path


def install(folder: Path, monkeypatch, module: str, source: str,
            entry_points: dict[str, dict[str, str]], dist: str | None = None) -> Path:
    """Write ``module.py`` and its dist-info into ``folder`` and put it on ``sys.path``.

    ``entry_points`` is group -> {name: "module:Class"}.  Undo with :func:`uninstall`
    (``monkeypatch`` restores ``sys.path`` itself)."""
    dist = dist or module
    (folder / f"{module}.py").write_text(textwrap.dedent(source), encoding="utf-8")
    info = folder / f"{dist.replace('-', '_')}-0.1.dist-info"
    info.mkdir(exist_ok=True)
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {dist}\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text("".join(
        f"[{group}]\n" + "".join(f"{k} = {v}\n" for k, v in names.items())
        for group, names in entry_points.items()))
    sys.modules.pop(module, None)
    monkeypatch.syspath_prepend(str(folder))  # also invalidates the import caches
    return folder


def uninstall(*modules: str) -> None:
    for module in modules:
        sys.modules.pop(module, None)
    importlib.invalidate_caches()
