"""Does a first run wait for a compiler?  Each command with an empty cache, then warm.

    .venv/bin/python bench/first_run.py [--bound 10] [--only NAME ...]

For each command (``modarm study``, ``modarm arm``, ``modarm run``, ``modarm inverse``,
``modarm mocap`` and a first ``modarm.solve`` in a new Python process), in a cache
folder of its own that starts empty (``MODARM_CACHE``; the compile policy is the
default, ``background``):

1. the first run, timed as a whole process;
2. wait until the background compile it started has finished;
3. the warm run, timed the same way.

Reported: both walls, their difference against ``--bound`` seconds (issue 22: a first
run within 10 s of its warm run), and whether both runs' JSON agree in every number
(``bench/same_numbers.py``'s comparison, 1e-9 relative; a number below ``ZERO`` in
its unit on both sides is zero to the solver's precision, and the count and size of
such round-off differences is printed instead).  Exit 1 when a first run is
over the bound or an output differs.  Never gates CI (a wall time is not a test).
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "bench"))

from same_numbers import walk  # noqa: E402

MODARM = str(ROOT / ".venv" / "bin" / "modarm")
PYTHON = str(ROOT / ".venv" / "bin" / "python")
SOLVE = ("import json, sys, modarm\n"
         "arm = modarm.load_arm('arms/cap_opener.yaml')\n"
         "r = modarm.solve(arm, {'torsion_1.twist+': 0.4, 'torsion_2.twist+': 0.4})\n"
         "json.dump(r.as_dict(), open(sys.argv[1], 'w'))\n")

#: (name, argv with {json} for the output file)
CASES = [
    ("modarm study", [MODARM, "study", "--quiet", "--json", "{json}"]),
    ("modarm arm", [MODARM, "arm", "arms/cap_opener.yaml", "--pressure", "torsion_1.twist+=0.4",
                    "--json", "{json}"]),
    ("modarm run", [MODARM, "run", "arms/cap_opener.yaml", "sequences/cap_opening.yaml",
                    "--fast", "--quiet", "--json", "{json}"]),
    ("modarm inverse", [MODARM, "inverse", "arms/cap_opener.yaml", "--target",
                        "tip.rotation_deg=90", "--proportional", "--json", "{json}"]),
    ("modarm mocap", [MODARM, "mocap", "torsion_up_down", "--arrangement", "(A11 A21, A12 C22)",
                      "--json", "{json}"]),
    ("modarm.solve (Python)", [PYTHON, "-c", SOLVE, "{json}"]),
]


#: below this (in the number's own unit: deg, mm, N, MPa) a number is zero to the
#: solver's precision: Newton stops at a scaled gradient of 1e-10 N (``newton.GRAD_TOL``
#: / 100), and where the answer is zero its round-off decides the last digits
ZERO = 1e-8


def _near_zero(d) -> bool:
    _, x, y = d
    try:
        return max(abs(float(x)), abs(float(y))) < ZERO
    except (TypeError, ValueError):
        return False


def timed(argv: list[str], out: Path, env: dict) -> tuple[float, dict]:
    args = [a.replace("{json}", str(out)) for a in argv]
    t0 = time.perf_counter()
    proc = subprocess.run(args, cwd=ROOT, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(args)} failed ({proc.returncode}):\n{proc.stderr[-2000:]}")
    return wall, json.loads(out.read_text())


def wait_for_compile(cache: Path) -> float:
    """Seconds until the cache folder's background compile has finished."""
    t0 = time.perf_counter()
    code = ("import sys\nfrom pathlib import Path\n"
            "from modarm.physics.engine.options import EngineOptions\n"
            "from modarm.physics.engine.queue import wait_for_worker\n"
            "sys.exit(0 if wait_for_worker(EngineOptions(cache_dir=Path(sys.argv[1])), 1800) else 1)\n")
    if subprocess.run([PYTHON, "-c", code, str(cache)], cwd=ROOT).returncode != 0:
        raise SystemExit(f"the background compile in {cache} did not finish within 30 min")
    return time.perf_counter() - t0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bound", type=float, default=10.0, help="first run - warm run, s")
    ap.add_argument("--only", nargs="*", help="command names (the start of one) to run")
    a = ap.parse_args()
    cases = [c for c in CASES if not a.only or any(c[0].startswith(o) for o in a.only)]
    bad = 0
    print(f"first run (empty cache, compile in the background) against the warm run, "
          f"bound {a.bound:g} s")
    for name, argv in cases:
        tmp = Path(tempfile.mkdtemp(prefix="modarm-first-"))
        try:
            env = {k: v for k, v in os.environ.items() if not k.startswith("MODARM_")}
            env["MODARM_CACHE"] = str(tmp / "cache")
            first, doc1 = timed(argv, tmp / "first.json", env)
            waited = wait_for_compile(tmp / "cache")
            warm, doc2 = timed(argv, tmp / "warm.json", env)
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
        diff = {"numbers": 0, "differ": [], "only": [], "text": []}
        walk(doc1, doc2, "", 1e-9, diff)
        # a number that is zero to the solver's precision (below ZERO in its unit) comes
        # out as a different round-off whether it was computed interpreted or compiled
        noise = [d for d in diff["differ"] if _near_zero(d)]
        real = [d for d in diff["differ"] if not _near_zero(d)]
        same = not real and not diff["text"] and not diff["only"]
        ok = first - warm <= a.bound and same
        bad += not ok
        zeros = (f"; {len(noise)} zero{'s' if len(noise) != 1 else ''} (|v| < {ZERO:g}) differ in "
                 f"round-off, at most {max(abs(float(x) - float(y)) for _, x, y in noise):.1e}"
                 if noise else "")
        print(f"  {name:22s} first {first:6.2f} s   warm {warm:6.2f} s   first - warm "
              f"{first - warm:5.2f} s   background compile {waited:5.1f} s after   "
              f"same output: {'yes' if same else 'NO'} ({diff['numbers']} numbers{zeros})"
              f"{'' if ok else '   <- MISSED'}")
        for where, x, y in (real + diff["text"] + diff["only"])[:5]:
            print(f"      {where}: {x} | {y}")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
