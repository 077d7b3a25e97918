"""``modarm study``'s wall against what any Python process with numpy costs here.

    .venv/bin/python bench/study_floor.py [--rounds 11] [--python BASE_PYTHON]

Fresh processes, alternating (one of each per round, medians): an interpreter that does
nothing (``python -c pass``), one that imports numpy, one that imports numpy and
casadi, and the whole ``python -m modarm study --quiet --json ...`` of this tree (and of
``--python``'s install, e.g. 1c72b79's ``.venv``).  Issue 22 asks the study's wall at
most 0.6x of 1c72b79's; the report sets that bound beside the floor a study cannot go
under while it imports numpy (every modarm command does) and beside the one with
casadi (the study's energies are CasADi functions).  Never fails: it reports.
"""
from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
import time

NUMPY, CASADI = "python -c 'import numpy'", "python -c 'import numpy, casadi'"


def wall(argv: list[str], cwd: str) -> float:
    t0 = time.perf_counter()
    proc = subprocess.run(argv, cwd=cwd, capture_output=True, text=True)
    t = time.perf_counter() - t0
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(argv)} failed ({proc.returncode}): {proc.stderr[-500:]}")
    return t


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=11)
    ap.add_argument("--python", help="another interpreter with its own modarm install (the base)")
    a = ap.parse_args()
    py = sys.executable
    with tempfile.TemporaryDirectory(prefix="modarm-floor-") as tmp:
        cases = {
            "python -c pass": [py, "-c", "pass"],
            NUMPY: [py, "-c", "import numpy"],
            CASADI: [py, "-c", "import numpy, casadi"],
            "modarm study (this tree)": [py, "-m", "modarm", "study", "--quiet", "--json",
                                         f"{tmp}/a.json"],
        }
        if a.python:
            cases["modarm study (base)"] = [a.python, "-m", "modarm", "study", "--quiet", "--json",
                                            f"{tmp}/b.json"]
        for argv in cases.values():      # warm the file cache
            wall(argv, tmp)
        times: dict[str, list[float]] = {k: [] for k in cases}
        for _ in range(max(1, a.rounds)):
            for name, argv in cases.items():
                times[name].append(wall(argv, tmp))
    med = {k: statistics.median(v) for k, v in times.items()}
    print(f"fresh processes, {a.rounds} alternating rounds (medians of the wall)")
    for name, t in med.items():
        print(f"  {name:34s} {t:6.3f} s")
    if "modarm study (base)" in med:
        base = med["modarm study (base)"]
        print(f"  study, this tree / base: {med['modarm study (this tree)'] / base:.2f}x;   "
              f"issue 22's bound, 0.6x of the base: {0.6 * base:.3f} s, against the floor of "
              f"numpy {med[NUMPY]:.3f} s and of numpy with casadi {med[CASADI]:.3f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
