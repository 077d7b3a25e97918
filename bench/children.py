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


def command_line(script: str, doc: str, child, per: str, per_default: int, per_help: str,
                 prefix: str, argv: list[str] | None):
    """The command line both alternating scripts share: ``--rounds``, ``--<per>`` (the
    runs a process makes), ``--python BASE`` and the hidden ``--child OUT``.  As a child:
    runs ``child(OUT, per)`` and returns None.  Otherwise: (the parsed arguments, with
    ``per`` at least 1, and :func:`alternate`'s figures)."""
    import argparse
    ap = argparse.ArgumentParser(description=doc.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=5, help="alternating processes per tree")
    ap.add_argument(f"--{per}", type=int, default=per_default, help=per_help)
    ap.add_argument("--python", help="another interpreter with its own modarm install (the base)")
    ap.add_argument("--child", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    setattr(args, per, max(1, getattr(args, per)))
    if args.child:
        child(Path(args.child), getattr(args, per))
        return None
    return args, alternate(script, args.python, [f"--{per}", str(getattr(args, per))], args.rounds,
                           prefix)
