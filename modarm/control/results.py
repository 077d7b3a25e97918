"""What a control step achieved: the run log's ``control`` entries.

Errors are over the step, of the plant's true value where the run is simulated (the
``truth`` column) and of the sensed value otherwise (``error_of`` says which).  The
settling band is ±2 % of the step's target range or ±1 (deg, mm), whichever is larger;
``settling_s`` is from the step's start to the last sample outside it (0: never
outside, None: still outside at the end).
"""
from __future__ import annotations

import math

import numpy as np

#: the settling band: this share of the target's range, at least SETTLE_MIN (deg, mm)
SETTLE_FRACTION, SETTLE_MIN = 0.02, 1.0


def _finite(v) -> float | None:
    v = float(v)
    return v if math.isfinite(v) else None


def age_quantiles(ages_s) -> dict:
    """``{"n", "p50_ms", "p95_ms", "max_ms"}`` of the readings' ages (measured to
    received), ms; None where there are none."""
    v = sorted(ages_s)
    n = len(v)
    if n == 0:
        return {"n": 0, "p50_ms": None, "p95_ms": None, "max_ms": None}
    return {"n": n, "p50_ms": 1e3 * v[n // 2], "p95_ms": 1e3 * v[min(n - 1, int(0.95 * n))],
            "max_ms": 1e3 * v[-1]}


def step_entry(step, columns: dict, rows: slice, drive, elapsed_s: float, saturated: int) -> dict:
    """The ``control[]`` entry of one control step from its rows of the signals."""
    t = np.asarray(columns["t_s"][rows], float)
    target = np.asarray(columns["target"][rows], float)
    truth = np.asarray(columns["truth"][rows], float)
    sensed = np.asarray(columns["sensed"][rows], float)
    use_truth = len(truth) > 0 and bool(np.all(np.isfinite(truth)))
    value = truth if use_truth else sensed
    entry = {"step": step.name, "cycle": step.cycle, "controller": step.controller_cls.name,
             "quantity": step.quantity, "unit": step.unit,
             "error_of": "truth" if use_truth else "sensed",
             "rms_error": None, "max_error": None, "settling_s": None, "final_error": None,
             "saturated_fraction": saturated / len(t) if len(t) else None,
             "duty": drive.duty(elapsed_s), "switches": dict(drive.switches)}
    err = value - target
    ok = np.isfinite(err)
    if ok.any():
        e = err[ok]
        entry["rms_error"] = float(np.sqrt(np.mean(e ** 2)))
        entry["max_error"] = float(np.max(np.abs(e)))
        entry["final_error"] = _finite(err[-1])
        lo, hi = step.target.range()
        band = max(SETTLE_FRACTION * (hi - lo), SETTLE_MIN)
        outside = np.flatnonzero(~(np.abs(err) <= band))
        if len(outside) == 0:
            entry["settling_s"] = 0.0
        elif outside[-1] < len(t) - 1:
            entry["settling_s"] = round(float(t[outside[-1] + 1] - t[0]), 9)
    return entry


def recovery(signals: dict, after_s: float, band: float, step: str | None = None) -> dict:
    """After a disturbance at ``after_s``: how long until the true value is back within
    ``band`` of the target for good (``back_within_s``, None: never), the largest error
    after it, and the RMS error over the rest."""
    t = np.asarray(signals["t_s"], float)
    keep = t >= after_s - 1e-9
    if step is not None:
        keep &= np.asarray(signals["step"]) == step
    err = (np.asarray(signals["truth"], float) - np.asarray(signals["target"], float))[keep]
    t = t[keep]
    if len(t) == 0:
        return {"back_within_s": None, "max_error": None, "rms_error": None}
    outside = np.flatnonzero(np.abs(err) > band)
    back = 0.0 if len(outside) == 0 else (None if outside[-1] == len(t) - 1
                                          else float(t[outside[-1] + 1] - after_s))
    return {"back_within_s": back, "max_error": float(np.max(np.abs(err))),
            "rms_error": float(np.sqrt(np.mean(err ** 2)))}


def rms_over(signals: dict, from_s: float, to_s: float | None = None) -> float:
    """RMS of truth − target over ``from_s`` .. ``to_s`` (s of the run)."""
    t = np.asarray(signals["t_s"], float)
    keep = t >= from_s - 1e-9
    if to_s is not None:
        keep &= t <= to_s + 1e-9
    err = (np.asarray(signals["truth"], float) - np.asarray(signals["target"], float))[keep]
    return float(np.sqrt(np.mean(err ** 2)))


__all__ = ["step_entry", "recovery", "rms_over", "SETTLE_FRACTION", "SETTLE_MIN"]
