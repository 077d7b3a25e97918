"""The .rrd's share of a simulated tick, measured inside one process.

    .venv/bin/python bench/sink_share.py [--rounds 5] [--pairs 4] [--python BASE_PYTHON]

Each fresh process runs the C3 cap opening (``modarm run arms/cap_opener.yaml
sequences/cap_opening.yaml --fast --quiet --json ...``) ``--pairs`` times without and with
``--rrd`` in turn, after one warm-up run of each (the rerun SDK imported, compiled
functions loaded).  The .rrd's share of a tick is ``1 - wall(without) / wall(with)`` of
each adjacent pair (``wall_s`` of the run log: the run's loop, not the start-up): what
writing the recording adds to the run, its telemetry read at the sink's rates (a sink
that reads nothing costs nothing), the sink's work and the SDK's on the run's thread.
Two runs in one process, next to each other, differ far less than two processes do:
``make bench``'s rows with and without the .rrd cannot resolve a share of a few percent.

Beside it, the time spent in :class:`modarm.run.rerun_sink.RerunSink`'s own methods on
the run's thread, a tick (``state``, ``step``, ``valves``, ... and not ``close``): it
includes telemetry the sink reads and computes lazily, which an older commit computed
in the simulator for every tick whatever read it, so it is shown, not compared.

With ``--python`` the other interpreter's install (e.g. an earlier commit's ``.venv``)
runs the same processes, the two alternating, A B A B; the report gives each tree's
median share and their ratio (issue 22: the share at most half of 1c72b79's).  Never
fails: it reports.
"""
from __future__ import annotations

import json
import os
import statistics
import sys
import time
from pathlib import Path

import children  # bench/children.py (a script's folder is on its path)

#: the sink's methods the sequencer calls during a run (close comes after the last tick)
DURING = ("step", "state", "valves", "message", "io", "confirmed", "abort")
#: issue 22's bound: today's share over 1c72b79's
TARGET = 0.5


def child(out: Path, pairs: int) -> None:
    """``pairs`` runs without and with the .rrd in this interpreter's modarm, after a
    warm-up of each; writes their figures to ``out``."""
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    os.environ.setdefault("CI", "1")     # rerun: no usage analytics
    import modarm
    from modarm.run import rerun_sink

    tree = Path(modarm.__file__).resolve().parents[1]
    spent = {"during": 0.0, "states": 0}
    cls = rerun_sink.RerunSink

    def timed(name, fn):
        def wrapper(self, *args, **kwargs):
            t0 = time.perf_counter()
            try:
                return fn(self, *args, **kwargs)
            finally:
                spent["during"] += time.perf_counter() - t0
                spent["states"] += name == "state"
        return wrapper

    for name in DURING:
        fn = cls.__dict__.get(name)
        if fn is not None:
            setattr(cls, name, timed(name, fn))
    from modarm.cli import main
    tmp = out.parent

    def run(rrd: bool) -> tuple[float, float, int]:
        argv = ["run", str(tree / "arms" / "cap_opener.yaml"), str(tree / "sequences" / "cap_opening.yaml"),
                "--fast", "--quiet", "--json", str(tmp / "run.json")]
        if rrd:
            argv += ["--rrd", str(tmp / "run.rrd")]
        spent["during"], spent["states"] = 0.0, 0
        try:
            main(argv)
        except SystemExit:
            pass
        return float(json.loads((tmp / "run.json").read_text())["wall_s"]), spent["during"], spent["states"]

    run(False)
    run(True)
    rows = []
    for _ in range(pairs):
        plain = run(False)[0]
        with_rrd, sink, states = run(True)
        rows.append({"plain_s": plain, "rrd_s": with_rrd, "sink_s": sink, "states": states})
    out.write_text(json.dumps(rows))


def main(argv: list[str] | None = None) -> int:
    parsed = children.command_line(__file__, __doc__, child, "pairs", 4,
                                   "runs without and with the .rrd a process", "modarm-sink-", argv)
    if parsed is None:
        return 0
    args, rows = parsed
    print(f"the .rrd's share of a tick, C3 cap opening: 1 - wall without / wall with, {args.pairs} "
          f"adjacent pairs in each of {args.rounds} alternating processes a tree (medians)")
    shares = {}
    for label, rs in rows.items():
        if not rs:
            print(f"  {label:10s} failed")
            continue
        each = [1.0 - r["plain_s"] / r["rrd_s"] for r in rs]
        share = shares[label] = statistics.median(each)
        sink = statistics.median(r["sink_s"] / max(1, r["states"]) for r in rs)
        tick = statistics.median(r["rrd_s"] / max(1, r["states"]) for r in rs)
        print(f"  {label:10s} share {share:6.1%}   tick with the .rrd {1e3 * tick:.4f} ms, in the "
              f"sink's methods {1e3 * sink:.4f} ms   quartiles of the share "
              f"{_quartiles(each)}")
    if len(shares) == 2:
        b = shares["base"]
        if b <= 0:
            print(f"  share, this tree / base: not measured (the base's share {b:.1%} is not above 0)")
        else:
            ratio = shares["this tree"] / b
            verdict = "met" if ratio <= TARGET else "not met"
            print(f"  share, this tree / base: {ratio:.2f}x   (target <= {TARGET}x: {verdict})")
    return 0


def _quartiles(values: list[float]) -> str:
    if len(values) < 4:
        return ", ".join(f"{v:.1%}" for v in values)
    q = statistics.quantiles(values, n=4)
    return f"{q[0]:.1%} .. {q[2]:.1%}"


if __name__ == "__main__":
    sys.exit(main())
