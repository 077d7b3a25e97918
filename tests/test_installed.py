"""modarm.installed reads the entry points importlib.metadata reads, in its order.

Both readers run on the same ``sys.path``: this environment as installed, then with
packages laid out the way pip (and older tools) leave them, including the cases where
the order decides (the same distribution twice on the path, two entry points of one
name), the cases the fast reader hands over (a zip on the path, a finder of its own),
and a broken file, which importlib.metadata refuses with a bare TypeError.
"""
from __future__ import annotations

import importlib.metadata
import json
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from modarm import installed
from modarm.errors import ConfigError

GROUPS = ("modarm.modules", "modarm.tasks", "modarm.links", "modarm.families",
          "modarm.muscle_laws", "modarm.sensors", "console_scripts", "pytest11", "nothing.here")


@pytest.fixture
def path_only(monkeypatch):
    """sys.meta_path as a fresh interpreter has it: without a finder of its own that an
    imported package added (dask's importlib_metadata backport adds one, and takes the
    standard finder's find_distributions away)."""
    from importlib.machinery import PathFinder
    monkeypatch.setattr(sys, "meta_path", [f for f in sys.meta_path if f is PathFinder or
                                           getattr(f, "find_distributions", None) is None])
    if not hasattr(PathFinder, "find_distributions"):
        monkeypatch.setattr(PathFinder, "find_distributions", _stdlib_find_distributions,
                            raising=False)


def _stdlib_find_distributions(*args, **kwargs):
    from importlib.metadata import MetadataPathFinder
    return MetadataPathFinder.find_distributions(*args, **kwargs)


def both(group: str) -> tuple[list, list]:
    """(the fast reading, importlib.metadata's), as (name, value, group) triples."""
    fast = installed._read(group)
    assert fast is not None, "the fast reading handed over"
    slow = importlib.metadata.entry_points(group=group)
    return ([(e.name, e.value, e.group) for e in fast],
            [(e.name, e.value, e.group) for e in slow])


def dist(folder: Path, stem: str, text: str | None) -> Path:
    info = folder / stem
    info.mkdir(parents=True)
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {stem.split('-')[0]}\n")
    if text is not None:
        (info / "entry_points.txt").write_text(text, encoding="utf-8")
    return info


def test_this_environment_reads_the_same():
    # in a fresh interpreter, as a command starts: this process has imported packages
    # (dask's importlib_metadata backport) that put a finder of their own on the path,
    # where the fast reading hands over (test_a_finder_of_its_own_hands_over)
    script = (
        "import importlib.metadata, json, sys\n"
        "from modarm import installed\n"
        "out = {}\n"
        f"for g in {list(GROUPS)!r}:\n"
        "    fast = installed._read(g)\n"
        "    slow = importlib.metadata.entry_points(group=g)\n"
        "    out[g] = [None if fast is None else [[e.name, e.value, e.group] for e in fast],\n"
        "              [[e.name, e.value, e.group] for e in slow]]\n"
        "json.dump(out, sys.stdout)\n")
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, check=True)
    found = json.loads(proc.stdout)
    for group in GROUPS:
        fast, slow = found[group]
        assert fast is not None, f"{group}: the fast reading handed over"
        assert fast == slow, group
    assert {"torsion", "contraction", "gripper"} <= {name for name, _, _ in found["modarm.modules"][0]}


def test_laid_out_packages_read_the_same_in_the_same_order(tmp_path, monkeypatch, path_only):
    first, second = tmp_path / "first", tmp_path / "second"
    # the same distribution on two folders of the path: the first one wins
    dist(first, "Lab_Mods-1.0.dist-info",
         "# a comment\n\n[modarm.modules]\nstiff = labmods:Stiff\n  soft=labmods:Soft  \n"
         "[console_scripts]\nlab = labmods:main\n")
    dist(second, "lab.mods-2.0.dist-info", "[modarm.modules]\nshadowed = labmods:Never\n")
    # a later distribution with an entry point of the same name (a dict keeps the last)
    dist(second, "other-0.1.dist-info", "[modarm.modules]\nstiff = other:Stiff\n")
    # an old-style egg-info folder, one without entry points, and an egg-info file
    dist(second, "legacy-0.3.egg-info", "[modarm.tasks]\nold = legacy:Task\n")
    dist(second, "quiet-1.0.dist-info", None)
    (second / "single-1.0.egg-info").write_text("Metadata-Version: 1.0\nName: single\n")
    monkeypatch.syspath_prepend(str(second))
    monkeypatch.syspath_prepend(str(first))
    importlib.invalidate_caches()
    for group in ("modarm.modules", "modarm.tasks", "console_scripts"):
        fast, slow = both(group)
        assert fast == slow
    fast, _ = both("modarm.modules")
    assert fast[:3] == [("stiff", "labmods:Stiff", "modarm.modules"),
                        ("soft", "labmods:Soft", "modarm.modules"),
                        ("stiff", "other:Stiff", "modarm.modules")]
    assert ("shadowed", "labmods:Never", "modarm.modules") not in fast


def test_a_package_installed_meanwhile_is_seen(tmp_path, monkeypatch, path_only):
    monkeypatch.syspath_prepend(str(tmp_path))
    assert [e.name for e in installed.entry_points("modarm.tasks") if e.name == "late"] == []
    dist(tmp_path, "late-1.0.dist-info", "[modarm.tasks]\nlate = late:Task\n")
    assert [e.value for e in installed.entry_points("modarm.tasks") if e.name == "late"] == ["late:Task"]


def test_an_entry_point_loads_what_it_names(tmp_path, monkeypatch, path_only):
    (tmp_path / "labthing.py").write_text("class Outer:\n    class Inner:\n        pass\n")
    dist(tmp_path, "labthing-1.0.dist-info", "[modarm.tasks]\nnested = labthing:Outer.Inner\n"
                                             "module = labthing\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.delitem(sys.modules, "labthing", raising=False)
    eps = {e.name: e for e in installed.entry_points("modarm.tasks")}
    import labthing
    assert eps["nested"].load() is labthing.Outer.Inner
    assert eps["module"].load() is labthing
    assert eps["nested"] == installed.EntryPoint("nested", "labthing:Outer.Inner", "modarm.tasks")
    with pytest.raises(ValueError, match="'not a value!' is not 'module:attribute'"):
        installed.EntryPoint("bad", "not a value!", "modarm.tasks").load()


def test_a_zip_on_the_path_is_read_by_importlib_metadata(tmp_path, monkeypatch, path_only):
    archive = tmp_path / "zipped.zip"
    with zipfile.ZipFile(archive, "w") as z:
        z.writestr("zipped-1.0.dist-info/METADATA", "Metadata-Version: 2.1\nName: zipped\n")
        z.writestr("zipped-1.0.dist-info/entry_points.txt", "[modarm.tasks]\nzipped = zipped:Task\n")
    monkeypatch.syspath_prepend(str(archive))
    assert installed._read("modarm.tasks") is None
    eps = installed.entry_points("modarm.tasks")
    assert ("zipped", "zipped:Task") in [(e.name, e.value) for e in eps]
    assert [(e.name, e.value) for e in eps] == \
        [(e.name, e.value) for e in importlib.metadata.entry_points(group="modarm.tasks")]


def test_a_broken_entry_points_file_is_named_with_its_line(tmp_path, monkeypatch, path_only):
    info = dist(tmp_path, "broken-1.0.dist-info", "[modarm.tasks]\nfine = a:B\nno equals sign here\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    with pytest.raises(ConfigError) as ours:
        installed.entry_points("modarm.tasks")
    assert str(ours.value) == (f"{info / 'entry_points.txt'}:3: 'no equals sign here' is not "
                               f"'name = value' (an installed package's entry points are broken: "
                               f"reinstall it)")
    with pytest.raises(TypeError):         # importlib.metadata refuses it too, less helpfully
        importlib.metadata.entry_points(group="modarm.tasks")


def test_a_finder_of_its_own_hands_over(monkeypatch, path_only):
    class Finder:
        @staticmethod
        def find_spec(*args, **kwargs):
            return None

        @staticmethod
        def find_distributions(context=None):
            return iter(())

    monkeypatch.setattr(sys, "meta_path", [*sys.meta_path, Finder()])
    assert installed._read("modarm.modules") is None
    assert [(e.name, e.value) for e in installed.entry_points("modarm.modules")] == \
        [(e.name, e.value) for e in importlib.metadata.entry_points(group="modarm.modules")]
