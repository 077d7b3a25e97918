"""Run a measurement on an earlier commit of modarm beside today's, in the same run.

``baseline_tree(commit)`` extracts the commit's tree (``git archive``) into a temporary
folder, with its plugin folder ``modules/`` reachable as ``modarm_modules`` as an
install would make it; ``run_snippet(code, tree)`` runs Python code in a fresh process
with that tree ahead of the installed modarm on the path (``tree=None``: today's code).
The entry points of the installed package name the same plugin modules, which then
resolve to the baseline's.  Measurements alternate between the two, so a slow phase of
the machine hits both alike; the caller reports medians and their ratio.
"""
from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
#: the last commit before the architecture issue (#8): the reference for its targets
ISSUE8_BASELINE = "7778cae"


def baseline_tree(commit: str) -> Path:
    """The source tree of ``commit`` in a temporary folder (removed at exit)."""
    folder = Path(tempfile.mkdtemp(prefix=f"modarm-{commit}-"))
    archive = subprocess.run(["git", "-C", str(ROOT), "archive", commit], check=True,
                             capture_output=True).stdout
    subprocess.run(["tar", "-x", "-C", str(folder)], input=archive, check=True)
    (folder / "modarm_modules").symlink_to(folder / "modules")
    compile_tree(folder)
    import atexit
    import shutil
    atexit.register(shutil.rmtree, folder, True)
    return folder


def compile_tree(folder: Path) -> None:
    """Bytecode for a tree's sources, as an installed package has it (``make`` writes it
    for today's tree): the snippets run with PYTHONDONTWRITEBYTECODE, so without it
    every process would compile the sources again (~0.1 s of each command)."""
    subprocess.run([sys.executable, "-m", "compileall", "-q", *(str(folder / d) for d in
                    ("modarm", "modules", "tasks") if (folder / d).is_dir())],
                   check=True, capture_output=True)


def run_snippet(code: str, tree: Path | None, timeout: float = 600.0) -> dict:
    """Run ``code`` (which prints one JSON object as its last line) and return it."""
    env = dict(os.environ, CI="1", PYTHONDONTWRITEBYTECODE="1")
    if tree is not None:
        env["PYTHONPATH"] = str(tree) + os.pathsep + env.get("PYTHONPATH", "")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                         timeout=timeout, cwd=str(tree or ROOT))
    if out.returncode != 0:
        raise RuntimeError(f"snippet failed ({'baseline' if tree else 'today'}):\n{out.stderr[-2000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def alternate(today: str, baseline: str, tree: Path, rounds: int) -> tuple[list[dict], list[dict]]:
    """``rounds`` runs of each snippet, alternating (baseline first)."""
    new, old = [], []
    for _ in range(rounds):
        old.append(run_snippet(baseline, tree))
        new.append(run_snippet(today, None))
    return new, old


def median(rows: list[dict], key: str) -> float:
    return statistics.median(r[key] for r in rows)
