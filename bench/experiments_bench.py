"""Speed of modarm mocap and modarm calibrate, each beside a baseline in the same run.

    .venv/bin/python bench/experiments_bench.py [--frames 10000] [--repeats 3]

* analysis of a synthetic 10,000-frame recording (the model's own states, random rigid
  motion, markers 23.5 mm out, 0.2 mm noise, 0.5 % of the frames with two markers
  missing): ``modarm.experiments.mocap.analyse`` against a per-frame Python loop over
  the scalar reference ``physics.measure.psi_height_measured`` (complete frames only:
  the baseline cannot estimate missing markers at all).  Target: <= 2 s.
* calibration of 3 parameters (thread.scale, muscle.k, the added torsional stiffness)
  on 17 points (ψ and h/h0, 0 … 0.4 MPa): the one-NLP IPOPT calibration against
  ``scipy.optimize.least_squares`` with finite-difference Jacobians over forward solves
  of the same model (the same data, start and residuals).  Target: <= 2 s.  The first
  calibration in a process also builds the NLP (reported apart); later ones with the
  same models, point count and parameters reuse it (data and start are parameters).
* calibration of the thread hysteresis (``thread.hysteresis_scale`` and ``thread.scale``)
  on 17 points 0 -> 0.4 -> 0 MPa, both branches: the chained NLP against
  ``least_squares`` with finite differences over forward sweeps carrying the threads'
  history.

Medians of ``--repeats`` runs after a warm-up (compiled functions loaded); reports,
never fails.
"""
from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402


def timed(fn, repeats):
    fn()
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        out = fn()
        ts.append(time.perf_counter() - t)
    return statistics.median(ts), out


def bench_analysis(frames: int, repeats: int) -> None:
    from modarm.config.materials import default_materials
    from modarm.experiments import mocap
    from modarm.experiments.module import measured_module
    from modarm.experiments.synthetic import make_recording
    from modarm.physics.arrangements import lookup
    from modarm.physics.measure import psi_height_measured
    mat = default_materials()
    arr = lookup("(A11 A21, A12 C22)")
    m = measured_module(arr, mat)
    t = np.linspace(0.0, 1.0, frames)
    P = np.round(0.4 * np.sin(np.pi * t) ** 2, 4)          # up and down, 1e-4 MPa steps
    rng = np.random.default_rng(0)
    holes = {int(f): ("A11", "B22") for f in rng.choice(frames, frames // 200, replace=False)}
    t0 = time.perf_counter()
    syn = make_recording(m, P, missing=holes, seed=1)
    print(f"recording: {frames} frames made from the model in {time.perf_counter() - t0:.1f} s "
          f"({len(holes)} with two markers missing)")
    rec = syn.recording
    ours, res = timed(lambda: mocap.analyse(rec, materials=mat), repeats)

    def loop():
        out = []
        V = mocap.vertices_from_markers(rec.markers_mm, 23.5)
        for f in range(rec.n_frames):
            if np.isfinite(V[f]).all():
                out.append(psi_height_measured(V[f]))
        return out
    base, _ = timed(loop, repeats)
    err = np.abs(res.psi_deg - syn.psi_deg).max()
    print(f"analysis   modarm {ours:6.3f} s (incl. {res.summary['estimated']} estimated frames)   "
          f"per-frame loop {base:6.3f} s (complete frames only)   {base / ours:5.1f}x   "
          f"target <= 2 s: {'met' if ours <= 2.0 else 'MISSED'}   max |dpsi| {err:.2f} deg")


def bench_calibration(repeats: int) -> None:
    from scipy.optimize import least_squares
    from modarm.config.materials import default_materials
    from modarm.experiments.calibrate import DataSet, calibrate
    from modarm.experiments.module import measured_module, sweep
    from modarm.physics.arrangements import lookup
    mat = default_materials()
    arr = lookup("(A11 A21, A12 C22)")
    m = measured_module(arr, mat)
    truth = {"thread.scale": 1.25, "muscle.k": 1.4, "module.torsion_stiffness_nmm_per_rad": 150.0}
    P = np.linspace(0.0, 0.4, 17)
    sw = sweep(m, P, design=truth)
    rng = np.random.default_rng(3)
    psi = sw.psi_deg + rng.normal(scale=0.2, size=17)
    ratio = sw.height_mm / m.rest.height + rng.normal(scale=0.001, size=17)
    ds = DataSet("bench", arr, P, psi, ratio, ("loading",) * 17)
    names = list(truth)
    from modarm.experiments import calibrate as cal_module
    cal_module._SOLVERS.clear()
    t0 = time.perf_counter()
    calibrate([ds], names, mat)
    cold = time.perf_counter() - t0       # the NLP built (once per process and problem shape)
    ours, fit = timed(lambda: calibrate([ds], names, mat), repeats)
    scale = np.array([1.0, 1.5, 100.0])

    def residuals(x):
        s = sweep(m, P, design=dict(zip(names, x * scale)))
        if not s.ok.all():
            return np.full(34, 1e3)
        return np.concatenate([(s.psi_deg - psi) / 1.0, (s.height_mm / m.rest.height - ratio) / 0.01])

    x0 = np.array([1.0, 1.0, 0.0])

    def scipy_fit():
        return least_squares(residuals, x0, jac="2-point", bounds=([0.02, 0.02, 0.0], [50, 50, 50]),
                             xtol=1e-10, ftol=1e-10)
    base, sol = timed(scipy_fit, repeats)
    theirs = dict(zip(names, sol.x * scale))
    agree = max(abs(fit.values[n] - theirs[n]) / max(abs(theirs[n]), 1e-9) for n in names)
    print(f"calibration modarm {ours:6.3f} s ({fit.iterations} IPOPT iterations; {cold:.3f} s the first time, "
          f"building the NLP)   scipy least_squares "
          f"+ FD over forward solves {base:6.3f} s ({sol.nfev} residual evaluations)   {base / ours:5.1f}x   "
          f"target <= 2 s: {'met' if ours <= 2.0 else 'MISSED'}   same optimum to {agree:.1e} (relative)")
    print("   fitted " + ", ".join(f"{n} = {fit.values[n]:.4g} ± {fit.std_errors[n]:.2g}"
                                    f" (truth {truth[n]:g})" for n in names))


def bench_hysteretic_calibration(repeats: int) -> None:
    """The hysteresis gap and the thread scale on 17 points 0 -> 0.4 -> 0 MPa (both
    branches), the chained NLP against least_squares + FD over forward sweeps that carry
    the threads' history."""
    import tempfile
    from scipy.optimize import least_squares
    from modarm.config.materials import load_materials
    from modarm.experiments.calibrate import DataSet, calibrate
    from modarm.experiments.module import measured_module, sweep
    from modarm.physics.arrangements import lookup
    from modarm.physics.hysteresis import history_for
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "m.yaml"
        path.write_text("thread: {natural_length_mm: 60, table: default, branch: hysteresis}\n"
                        "muscle: {model: tondu_lopez}\n")
        mat = load_materials(path)
    arr = lookup("(A11 A21, A12 C22)")
    truth = {"thread.hysteresis_scale": 0.6, "thread.scale": 1.2}
    P = np.concatenate([np.linspace(0, .4, 9), np.linspace(.35, 0, 8)])

    def forward(design):
        m = measured_module(arr, mat.with_design(design))
        return m, sweep(m, P, history=history_for(m))
    m, sw = forward(truth)
    rng = np.random.default_rng(3)
    psi = sw.psi_deg + rng.normal(scale=0.1, size=17)
    ratio = sw.height_mm / m.rest.height + rng.normal(scale=0.0005, size=17)
    ds = DataSet("bench", arr, P, psi, ratio, ("loading",) * 9 + ("unloading",) * 8)
    names = list(truth)
    ours, fit = timed(lambda: calibrate([ds], names, mat), repeats)

    def residuals(x):
        mm, s = forward(dict(zip(names, x)))
        if not s.ok.all():
            return np.full(34, 1e3)
        return np.concatenate([s.psi_deg - psi, (s.height_mm / mm.rest.height - ratio) / 0.01])

    def scipy_fit():
        return least_squares(residuals, np.array([1.0, 1.0]), jac="2-point",
                             bounds=([0.0, 0.02], [9.0, 50.0]), xtol=1e-10, ftol=1e-10)
    base, sol = timed(scipy_fit, repeats)
    agree = max(abs(fit.values[n] - v) / abs(v) for n, v in zip(names, sol.x))
    print(f"hysteretic calibration modarm {ours:6.3f} s ({fit.iterations} IPOPT iterations)   "
          f"scipy least_squares + FD over forward sweeps {base:6.3f} s ({sol.nfev} residual "
          f"evaluations)   {base / ours:5.1f}x   same optimum to {agree:.1e} (relative)")
    print("   fitted " + ", ".join(f"{n} = {fit.values[n]:.4g} ± {fit.std_errors[n]:.2g}"
                                    f" (truth {truth[n]:g})" for n in names))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=10000)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    from modarm.physics import blas
    blas.set_threads(1)
    bench_analysis(args.frames, args.repeats)
    bench_calibration(args.repeats)
    bench_hysteretic_calibration(args.repeats)


if __name__ == "__main__":
    main()
