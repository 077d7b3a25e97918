"""How much of a simulated run is the native kernel's call, and what that bounds.

    .venv/bin/python bench/native_share.py [--rounds 5] [--runs 4] [--python BASE_PYTHON]

Each fresh process runs the C3 cap opening (``modarm run arms/cap_opener.yaml
sequences/cap_opening.yaml --fast --quiet --json ...``), quasi-static and with
``--dynamics``, ``--runs`` times each after one warm-up of each, and times every call of
the native kernel's quasi-static step (``modarm_follow_first``) and dynamic step
(``modarm_dyn_step``): a wrapper around the ctypes function, so a call's figure includes
its argument conversion and about one ``perf_counter`` (well under a microsecond).  The
run's own figure is the run log's ``wall_s`` (the run's loop, not the start-up).

Reported per tree (medians over all runs): the run's wall, the time inside the native
calls and their share.  With ``--python`` (another tree's interpreter, e.g. 1c72b79's
``.venv``; the two alternate, A B A B) also the **ceiling**: the base's run wall over
this tree's native time.  It is the ratio a run would reach if everything around the
native call (the sequencer, the valves, the task plugin, the run log, the results)
took no time at all, the native call as it is; issue 22 asks 2x of the base for both
runs.  Never fails: it reports.
"""
from __future__ import annotations

import ctypes
import json
import os
import statistics
import sys
import time
from pathlib import Path

import children  # bench/children.py (a script's folder is on its path)

#: the kernel's entry points a simulated tick calls (the rest run once per solve or less)
TIMED = ("modarm_follow_first", "modarm_dyn_step")
KINDS = ("quasi-static", "dynamic")


def child(out: Path, runs: int) -> None:
    """``runs`` runs of each kind in this interpreter's modarm, after a warm-up of each."""
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    os.environ.setdefault("CI", "1")
    spent = {"s": 0.0, "calls": 0}
    plain_getattr = ctypes.CDLL.__getattr__

    class Timed:
        """A ctypes function, each call timed (attributes such as argtypes go to it)."""

        def __init__(self, fn) -> None:
            object.__setattr__(self, "_fn", fn)

        def __call__(self, *args):
            t0 = time.perf_counter()
            r = self._fn(*args)
            spent["s"] += time.perf_counter() - t0
            spent["calls"] += 1
            return r

        def __getattr__(self, name):
            return getattr(self._fn, name)

        def __setattr__(self, name, value):
            setattr(self._fn, name, value)

    def getattr_(lib, name):
        fn = plain_getattr(lib, name)
        if name in TIMED:
            fn = Timed(fn)
            setattr(lib, name, fn)
        return fn

    ctypes.CDLL.__getattr__ = getattr_
    import modarm
    from modarm.cli import main

    tree = Path(modarm.__file__).resolve().parents[1]
    tmp = out.parent

    def run(kind: str) -> dict:
        argv = ["run", str(tree / "arms" / "cap_opener.yaml"), str(tree / "sequences" / "cap_opening.yaml"),
                "--fast", "--quiet", "--json", str(tmp / "run.json")]
        if kind == "dynamic":
            argv.append("--dynamics")
        spent["s"], spent["calls"] = 0.0, 0
        try:
            main(argv)
        except SystemExit:
            pass
        wall = float(json.loads((tmp / "run.json").read_text())["wall_s"])
        return {"kind": kind, "wall_s": wall, "native_s": spent["s"], "calls": spent["calls"]}

    for kind in KINDS:
        run(kind)
    rows = [run(kind) for _ in range(runs) for kind in KINDS]
    out.write_text(json.dumps(rows))


def main(argv: list[str] | None = None) -> int:
    parsed = children.command_line(__file__, __doc__, child, "runs", 4,
                                   "runs of each kind a process", "modarm-native-", argv)
    if parsed is None:
        return 0
    args, rows = parsed
    print(f"the native kernel's share of a simulated run, C3 cap opening: {args.runs} runs of "
          f"each kind in each of {args.rounds} alternating processes a tree (medians)")
    med: dict[tuple[str, str], dict] = {}
    for kind in KINDS:
        for label, rs in rows.items():
            rs = [r for r in rs if r["kind"] == kind]
            if not rs:
                print(f"  {kind:12s} {label:10s} failed")
                continue
            m = med[kind, label] = {k: statistics.median(r[k] for r in rs)
                                    for k in ("wall_s", "native_s", "calls")}
            print(f"  {kind:12s} {label:10s} run {1e3 * m['wall_s']:8.1f} ms   in the native calls "
                  f"{1e3 * m['native_s']:8.1f} ms ({m['native_s'] / m['wall_s']:4.0%}, "
                  f"{m['calls']:.0f} calls, {1e6 * m['native_s'] / m['calls']:.1f} us each)")
        if (kind, "base") in med and (kind, "this tree") in med:
            base, today = med[kind, "base"], med[kind, "this tree"]
            print(f"  {kind:12s} run, base / this tree: {base['wall_s'] / today['wall_s']:.2f}x;   "
                  f"ceiling with no time outside the native call (base run / this tree's native "
                  f"time): {base['wall_s'] / today['native_s']:.2f}x   (issue 22 asks >= 2x)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
