"""Cost per tick of RerunSink against naive per-scalar ``rr.log``, in one process.

A synthetic 4-module arm (12 vertices, 6 struts, 24 threads, 12 muscles each) and
8 valves at 100 Hz for 15 s of run time, written to an .rrd in a temporary folder.
The state dicts are built before timing, so only the sink is measured.

    .venv/bin/python bench/rerun_sink_bench.py [--repeats 5] [--seconds 15]

Budget: a run must go 20x faster than real time, i.e. 0.5 ms of wall time per
10 ms tick for physics and logging together.  Prints ratios, never gates anything.
"""
from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
import uuid
from pathlib import Path

os.environ.setdefault("CI", "1")  # rerun 0.41: no usage analytics when CI is set

import numpy as np  # noqa: E402
import rerun as rr  # noqa: E402

from modarm.plan import ValveCommand  # noqa: E402
from modarm.run.rerun_sink import RerunSink  # noqa: E402
from modarm.telemetry import (ArmDrawing, ArmTopology, ModuleTelemetry, Scalar,  # noqa: E402
                              TaskTelemetry, Telemetry)

RATE_HZ = 100
MODULES = tuple(f"module_{i + 1}" for i in range(4))
VALVES = tuple(f"V{i + 1}" for i in range(8))


def synthetic_states(seconds: float) -> list[tuple[float, Telemetry]]:
    """Precomputed ticks: (t_s, state) as the simulated backend produces them."""
    rng = np.random.default_rng(0)
    n_vertices = 12 * len(MODULES)
    struts = np.arange(n_vertices).reshape(-1, 2)
    threads = np.concatenate([rng.integers(0, 12, (24, 2)) + 12 * m for m in range(len(MODULES))])
    muscles = np.concatenate([rng.integers(0, 12, (12, 4)) + 12 * m for m in range(len(MODULES))])
    owner = np.repeat(np.arange(len(MODULES)), 12)
    base = rng.normal(scale=40.0, size=(n_vertices, 3)) + owner[:, None] * [0, 0, 110.0]
    topo = ArmTopology(MODULES, struts, threads, muscles, ("g",) * len(muscles), owner)
    ticks = []
    for k in range(int(seconds * RATE_HZ) + 1):
        t = k / RATE_HZ
        w = np.pi * t
        # the simulated backend draws at 25 Hz only: every 4th tick carries the drawing
        drawing = (ArmDrawing(topo, base * (1 + 0.01 * np.sin(w)), np.full(len(muscles), 0.3))
                   if k % 4 == 0 else None)
        ticks.append((t, Telemetry(
            pressures_mpa={v: 0.2 + 0.1 * np.sin(w + i) for i, v in enumerate(VALVES)},
            modules=tuple(ModuleTelemetry(n, 40 + np.sin(w), 110.0) for n in MODULES),
            tip_rotation_deg=80 * np.sin(w), tip_position_mm=np.array([0.0, 0.0, 440.0]),
            task=TaskTelemetry("cap", scalars=(Scalar("cap_angle", "cap angle (deg)", 10 * t),
                                               Scalar("grip_force", "grip force (N)", 2.0))),
            drawing=drawing)))
    return ticks


def drive(sink: RerunSink, ticks: list[tuple[float, dict[str, object]]]) -> None:
    """Feed the ticks like the sequencer: a step with valve changes every second."""
    for k, (t, state) in enumerate(ticks):
        if k % RATE_HZ == 0:
            on = (k // RATE_HZ) % 2 == 0
            sink.step(t, f"step_{k // RATE_HZ}", cycle=0, planned_s=t)
            sink.valves(t, {v: ValveCommand(on, 0.3 * on) for v in VALVES})
        sink.state(t, state)
    sink.close()


def time_sink(ticks, folder: Path) -> tuple[float, dict[str, float]]:
    sink = RerunSink(str(folder / f"{uuid.uuid4().hex}.rrd"))
    t0 = time.perf_counter()
    drive(sink, ticks)
    return time.perf_counter() - t0, dict(sink.timings)


def time_naive(ticks, folder: Path) -> float:
    """Baseline: set_time + one rr.log per scalar per tick (no geometry at all)."""
    rec = rr.RecordingStream("modarm_bench", recording_id=uuid.uuid4())
    rec.save(folder / f"naive_{uuid.uuid4().hex}.rrd")
    t0 = time.perf_counter()
    for t, state in ticks:
        rec.set_time("run_time", duration=t)
        for v, p in state.pressures_mpa.items():
            rec.log(f"plots/pressure/{v}", rr.Scalars(p))
        for m in state.modules:
            rec.log(f"plots/psi/{m.name}", rr.Scalars(m.psi_deg))
            rec.log(f"plots/height/{m.name}", rr.Scalars(m.height_mm))
        rec.log("plots/tip_rotation", rr.Scalars(state.tip_rotation_deg))
        for sc in state.task.scalars:
            rec.log(f"plots/{sc.key}", rr.Scalars(sc.value))
    rec.flush()
    rec.disconnect()
    return time.perf_counter() - t0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--seconds", type=float, default=15.0, help="run time simulated, s")
    args = parser.parse_args()
    ticks = synthetic_states(args.seconds)
    n = len(ticks)
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        time_sink(ticks[:50], folder)  # warm-up: imports, first chunk encoders
        runs = [time_sink(ticks, folder) for _ in range(args.repeats)]
        naive = [time_naive(ticks, folder) for _ in range(args.repeats)]
        size_kib = sum(f.stat().st_size for f in folder.glob("[0-9a-f]*.rrd")) / len(runs) / 1024
    sink_s = statistics.median(r[0] for r in runs)
    naive_s = statistics.median(naive)
    best = min(runs, key=lambda r: abs(r[0] - sink_s))[1]
    print(f"{n} ticks ({args.seconds:g} s at {RATE_HZ} Hz), {len(MODULES)} modules, "
          f"{len(VALVES)} valves, median of {args.repeats}")
    print(f"RerunSink (scalars + 25 Hz geometry): {sink_s * 1e3:8.1f} ms total, "
          f"{sink_s / n * 1e6:6.1f} us/tick, {sink_s / args.seconds * 100:5.2f} % of real time, "
          f"~{size_kib:.0f} KiB per .rrd")
    print(f"naive rr.log per scalar (no geometry): {naive_s * 1e3:8.1f} ms total, "
          f"{naive_s / n * 1e6:6.1f} us/tick")
    print(f"ratio naive / sink: {naive_s / sink_s:.1f}x")
    print("where the sink's time goes (one median run):")
    for key in ("buffer", "flush_scalars", "flush_geometry", "flush_events", "close"):
        print(f"  {key:15s} {best.get(key, 0.0) * 1e3:8.1f} ms")
    print("  (close includes its final flush; 'buffer' is the per-tick work in state())")


if __name__ == "__main__":
    main()
