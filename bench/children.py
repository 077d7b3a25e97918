"""A bench script's measuring child: a fresh process of another (or this) interpreter.

The scripts that alternate two trees (``sink_share.py``, ``native_share.py``) run
themselves with ``--child OUT ...`` under each tree's interpreter; the child writes its
figures as JSON to ``OUT``.
"""
from __future__ import annotations

import json
import os
import subprocess
import tempfile
from pathlib import Path


def measure(script: str, python: str, args: list[str], prefix: str):
    """The figures ``python script --child OUT *args`` writes, run in a temporary folder
    with one BLAS thread and no usage analytics; None (and a line saying why) when it
    failed."""
    with tempfile.TemporaryDirectory(prefix=prefix) as tmp:
        out = Path(tmp) / "figures.json"
        env = dict(os.environ, OPENBLAS_NUM_THREADS="1", CI="1", PYTHONDONTWRITEBYTECODE="1")
        proc = subprocess.run([python, script, "--child", str(out), *args], cwd=tmp, env=env,
                              capture_output=True, text=True)
        if proc.returncode != 0 or not out.exists():
            tail = (proc.stderr.strip().splitlines() or ["no output"])[-1]
            print(f"  ({python}: exit {proc.returncode}: {tail})")
            return None
        return json.loads(out.read_text())


def alternate(script: str, base_python: str | None, args: list[str], rounds: int,
              prefix: str) -> dict[str, list]:
    """``rounds`` rounds of one child of this interpreter (``"this tree"``) and, with
    ``base_python``, one of it (``"base"``), A B A B: each label's figures, concatenated
    (a failed child adds none)."""
    import sys
    trees = {"this tree": sys.executable}
    if base_python:
        trees["base"] = base_python
    rows: dict[str, list] = {k: [] for k in trees}
    for _ in range(max(1, rounds)):
        for label, py in trees.items():
            rows[label] += measure(script, py, args, prefix) or []
    return rows
