"""The dynamic co-simulation's speed (issue 13), against the quasi-static one in the same
process.

    .venv/bin/python bench/dynamics_bench.py [--rounds 3]

The simulated cap opening (``sequences/cap_opening.yaml``, C3 model, 4 modules, fast
mode, run log only) quasi-statically (an equilibrium per 10 ms tick, first-order valve
lag) and with ``--dynamics`` (masses, damping, ISO 6358 pneumatics, 2 ms steps), both
warm (the compiled functions loaded), medians of alternating runs in fresh processes
(one BLAS thread, as the CLI).  Target: the dynamic run >= 5x real time.  Also the
steps, Newton evaluations per step and the time per step, which say where the time goes.

Never fails: it reports.
"""
from __future__ import annotations

import argparse
import textwrap

from baseline import median, run_snippet

SNIPPET = textwrap.dedent("""
    import json, statistics, time
    from modarm.physics import blas
    blas.set_threads(1)
    from modarm.api import load_sequence, make_sim_backend, run_sequence
    seq = load_sequence("sequences/cap_opening.yaml")
    arm = seq.arm.build("c3")
    out = {}
    run_sequence(seq, arm=arm, progress=False)               # warm: compiled functions loaded
    run_sequence(seq, arm=arm, progress=False, dynamics=True)
    qs, dy = [], []
    for _ in range(2):
        t = time.perf_counter(); log_q = run_sequence(seq, arm=arm, progress=False)
        qs.append(time.perf_counter() - t)
        t = time.perf_counter(); log_d = run_sequence(seq, arm=arm, progress=False, dynamics=True)
        dy.append(time.perf_counter() - t)
    out["quasi_s"], out["dynamic_s"] = statistics.median(qs), statistics.median(dy)
    out["quasi_outcome"], out["dynamic_outcome"] = log_q.outcome, log_d.outcome
    # where a dynamic tick's time goes: steps and Newton evaluations
    be = make_sim_backend(seq, arm=arm, dynamics=True)
    from modarm.run.sequencer import Sequencer
    from modarm.run.runlog import RunLog
    t = time.perf_counter()
    Sequencer(seq.plan, be, [RunLog()], "fast", valves=seq.valves,
              supply_mpa=seq.arm.spec.supply_mpa).run()
    wall = time.perf_counter() - t
    integ = be.dyn.integrator
    out["steps"], out["evaluations"], out["wall_s"] = integ.steps, integ.iterations, wall
    out["timings"] = {k: float(v) for k, v in be.timings.items()}
    print(json.dumps(out))
""")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--rounds", type=int, default=3)
    args = ap.parse_args()
    rows = [run_snippet(SNIPPET, None) for _ in range(args.rounds)]
    run_s = 17.5
    q, d = median(rows, "quasi_s"), median(rows, "dynamic_s")
    print(f"cap opening, C3, 4 modules   quasi-static {run_s / q:6.1f}x real time ({q:.2f} s)   "
          f"dynamic {run_s / d:5.1f}x ({d:.2f} s)   dynamic/quasi-static time {d / q:4.1f}x   "
          f"target dynamic >= 5x: {'met' if run_s / d >= 5 else 'MISSED'}")
    print(f"  outcomes: quasi-static: {rows[0]['quasi_outcome']}; dynamic: {rows[0]['dynamic_outcome']}")
    r = rows[-1]
    per_step = r["timings"].get("solve", r["wall_s"]) / r["steps"]
    print(f"  dynamic run: {r['steps']} steps of 2 ms, {r['evaluations'] / r['steps']:.2f} Newton "
          f"iterations per step, {1e3 * per_step:.3f} ms per step in the solve; tick timings (s): "
          + ", ".join(f"{k} {v:.2f}" for k, v in r["timings"].items()))


if __name__ == "__main__":
    main()
