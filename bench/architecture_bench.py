"""The architecture issue's speed targets, against the code before it, in the same run.

    .venv/bin/python bench/architecture_bench.py [--rounds 5]

Measured, each in fresh processes alternating with the baseline commit
(``bench/baseline.py``, ``ISSUE8_BASELINE``):

* the study sweep after start-up (``run_study`` with the graph already built), median of
  5 sweeps per process: target <= 60 ms;
* ``modarm study`` wall time, the whole command: target <= 0.35 s;
* the simulated cap opening (``sequences/cap_opening.yaml``, fast mode) without rerun
  (a run log only) and with rerun (a recording file and the 3D drawing), the median
  wall time of 5 (3 with rerun) runs per process, and their least CPU time (this shared
  machine's neighbours steal wall time in bursts): targets >= 60x and >= 40x real time.

Both sides run with one BLAS thread (as the CLI does).  Ratios are baseline / today.
Never fails: it reports.

The targets are judged two ways.  As set, in absolute numbers on this machine.  And as
the speed-ups they asked of the baseline, from the issue's own figures of the code it
was filed against (``RATIO_TARGETS``): the baseline runs in the same process, so the
ratio does not depend on how fast this shared machine happens to be (on 2026-12-18 it
ran the baseline's sweep in ~270 ms where the issue measured ~135 ms).
"""
from __future__ import annotations

import argparse
import textwrap

from baseline import ISSUE8_BASELINE, ROOT, alternate, baseline_tree, compile_tree, median

#: the speed-up each target asks of the baseline, from the issue's figures for it: the
#: sweep ~135 ms -> 60 ms; a simulated tick ~340 us without rerun (1751 ticks: 29.4x
#: real time) -> 60x, ~500 us with it (20.0x) -> 40x.  The issue gave no figure for the
#: whole `modarm study`; the baseline's first measurement here, on a quiet day (0.66 -
#: 0.72 s, README *Speed*), gives at most 0.72 / 0.35.  ``STRICT``: the same from the
#: slowest baseline measured here on a quiet day (21x and 16x real time; the sweep
#: 162 ms): what the targets ask at the least favourable reading.
RATIO_TARGETS = {"sweep": 135 / 60, "cli": 0.72 / 0.35, "plain": 60 / 29.4, "rerun": 40 / 20.0}
STRICT = {"sweep": 162 / 60, "cli": 0.72 / 0.35, "plain": 60 / 21.0, "rerun": 40 / 16.0}


def judged(key: str, ratio: float) -> str:
    need, strict = RATIO_TARGETS[key], STRICT[key]
    return (f"as a speed-up: {ratio:.2f}x, asked {need:.2f}x: {'met' if ratio >= need else 'MISSED'}"
            f" (strictest reading {strict:.2f}x: {'met' if ratio >= strict else 'missed'})")


PIN = textwrap.dedent("""
    import ctypes, glob, os, numpy as np, json, statistics, time, tempfile
    for lib in glob.glob(os.path.join(os.path.dirname(np.__file__) + ".libs", "*openblas*")):
        h = ctypes.CDLL(lib)
        for n in ("scipy_openblas_set_num_threads64_", "openblas_set_num_threads"):
            if hasattr(h, n):
                getattr(h, n)(1)
""")

STUDY_TODAY = PIN + textwrap.dedent("""
    from modarm.config.materials import default_materials
    from modarm.study import StudyConfig, run_study, study_energy
    cfg = StudyConfig(default_materials()); E = study_energy(cfg)
    run_study(cfg, energy=E)
    ts = []
    for _ in range(5):
        t = time.perf_counter(); run_study(cfg, energy=E); ts.append(time.perf_counter() - t)
    print(json.dumps({"sweep_s": statistics.median(ts)}))
""")
STUDY_BASE = STUDY_TODAY   # the same API before and after

CLI_STUDY = textwrap.dedent("""
    import json, subprocess, sys, time
    t = time.perf_counter()
    subprocess.run([sys.executable, "-m", "modarm.cli", "study"], check=True, capture_output=True)
    print(json.dumps({"wall_s": time.perf_counter() - t}))
""")

SIM_TODAY = PIN + textwrap.dedent("""
    from modarm.api import load_sequence, make_sim_backend
    from modarm.run.runlog import RunLog
    from modarm.run.rerun_sink import RerunSink
    from modarm.run.sequencer import Sequencer
    seq = load_sequence("sequences/cap_opening.yaml")
    def go(rerun):
        be = make_sim_backend(seq, geometry=rerun)
        sinks = [RunLog()] + ([RerunSink(tempfile.mktemp(suffix=".rrd"))] if rerun else [])
        t, c = time.perf_counter(), time.process_time()
        Sequencer(seq.plan, be, sinks, "fast", valves=seq.valves, supply_mpa=0.4).run()
        return time.perf_counter() - t, time.process_time() - c
    go(False)
    plain = [go(False) for _ in range(5)]
    rr = [go(True) for _ in range(3)]
    print(json.dumps({"plain_s": statistics.median(w for w, _ in plain),
                      "rerun_s": statistics.median(w for w, _ in rr),
                      "plain_cpu_s": min(c for _, c in plain), "rerun_cpu_s": min(c for _, c in rr)}))
""")
SIM_BASE = PIN + textwrap.dedent("""
    from modarm.config.sequence import load_sequence, valve_specs
    from modarm.run.cli import make_sim_backend
    from modarm.run.runlog import RunLog
    from modarm.run.rerun_sink import RerunSink
    from modarm.run.sequencer import Sequencer
    seq = load_sequence("sequences/cap_opening.yaml")
    def go(rerun):
        be = make_sim_backend(seq, geometry=rerun)
        sinks = [RunLog()] + ([RerunSink(tempfile.mktemp(suffix=".rrd"))] if rerun else [])
        t, c = time.perf_counter(), time.process_time()
        Sequencer(seq.plan, be, sinks, "fast", valves=valve_specs(seq.arm), supply_mpa=0.4).run()
        return time.perf_counter() - t, time.process_time() - c
    go(False)
    plain = [go(False) for _ in range(5)]
    rr = [go(True) for _ in range(3)]
    print(json.dumps({"plain_s": statistics.median(w for w, _ in plain),
                      "rerun_s": statistics.median(w for w, _ in rr),
                      "plain_cpu_s": min(c for _, c in plain), "rerun_cpu_s": min(c for _, c in rr)}))
""")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--rounds", type=int, default=5)
    args = ap.parse_args()
    tree = baseline_tree(ISSUE8_BASELINE)
    compile_tree(ROOT)        # both trees with bytecode, as installed packages have it
    run_s = 17.5
    print(f"baseline: commit {ISSUE8_BASELINE} (before the architecture issue); {args.rounds} "
          f"alternating rounds, medians")
    new, old = alternate(STUDY_TODAY, STUDY_BASE, tree, args.rounds)
    n, o = median(new, "sweep_s"), median(old, "sweep_s")
    print(f"study sweep after start-up   today {1e3 * n:7.1f} ms   baseline {1e3 * o:7.1f} ms   "
          f"{o / n:5.2f}x faster   target <= 60 ms: {'met' if n <= 0.060 else 'MISSED'}; "
          f"{judged('sweep', o / n)}")
    new, old = alternate(CLI_STUDY, CLI_STUDY, tree, args.rounds)
    n, o = median(new, "wall_s"), median(old, "wall_s")
    print(f"`modarm study` wall          today {n:7.3f} s    baseline {o:7.3f} s    "
          f"{o / n:5.2f}x faster   target <= 0.35 s: {'met' if n <= 0.35 else 'MISSED'}; "
          f"{judged('cli', o / n)}")
    new, old = alternate(SIM_TODAY, SIM_BASE, tree, args.rounds)
    for key, label, target in (("plain", "without rerun", 60), ("rerun", "with rerun", 40)):
        n, o = median(new, f"{key}_s"), median(old, f"{key}_s")
        nc, oc = median(new, f"{key}_cpu_s"), median(old, f"{key}_cpu_s")
        print(f"cap opening {label:<14}   today {run_s / n:6.1f}x real time   baseline "
              f"{run_s / o:6.1f}x   {o / n:5.2f}x faster   (CPU time, least of each process: "
              f"{run_s / nc:.1f}x / {run_s / oc:.1f}x, {oc / nc:.2f}x)   target >= {target}x: "
              f"{'met' if run_s / n >= target else 'MISSED'}; {judged(key, o / n)}")


if __name__ == "__main__":
    main()
