"""Continuation in pressure: follow a stable branch from 0 to p_max.

Warm-started on a grid (default 0.05 MPa) with a secant predictor and step halving, so
that a jump to another branch is noticed rather than followed; strut contact located
by regula falsi to 1e-4 MPa; a branch that loses stability (fold or pitchfork: the
solver lands on a saddle or far from the prediction even at the smallest step) ends as
``snap``.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from .solver import Equilibrium, Problem, solve

#: a converged state farther than this from the secant prediction (scaled units:
#: strut lengths and radians) is a jump, not a continuation step
JUMP_TOL = 0.02


@dataclass(frozen=True)
class BranchPoint:
    pressure_mpa: float
    eq: Equilibrium
    min_strut_distance_mm: float


@dataclass(frozen=True)
class Branch:
    """A followed branch: the grid points reached and why it ended.

    ``end_reason`` is 'full' (p_max reached), 'contact' (strut axes at the contact
    distance: ``end`` is the located state), 'snap' (stability lost: ``end`` is the
    last stable state, within ``dp_min`` of the loss) or 'failed'.
    """

    points: tuple[BranchPoint, ...]
    end: BranchPoint
    end_reason: str
    solves: int = 0
    notes: tuple[str, ...] = field(default_factory=tuple)


def follow(problem: Problem, x0: np.ndarray, params_at: Callable[[float], np.ndarray],
           distance_of: Callable[[np.ndarray], float], *, pmax: float = 0.4, dp: float = 0.05,
           contact_mm: float = 9.0, dp_min: float = 1e-4) -> Branch:
    """Follow the stable branch through ``x0`` at P = 0 up to ``pmax``.

    Parameters
    ----------
    problem : Problem
        The energy.
    x0 : ndarray
        Start (the rest shape), solved again at P = 0.
    params_at : callable
        Pressure (MPa) -> parameter vector.
    distance_of : callable
        Coordinates -> smallest strut-axis distance, mm.
    pmax, dp, dp_min : float
        Final pressure, grid step, smallest step and contact tolerance, MPa.
    contact_mm : float
        Strut-axis distance at which the struts (with a muscle between) touch, mm.
    """
    solves = 0
    first = solve(problem, x0, params_at(0.0))
    solves += 1
    if not first.ok:
        pt = BranchPoint(0.0, first, distance_of(first.x))
        return Branch((), pt, "failed", solves, (f"no stable state at 0 MPa: {first.message}",))
    cur = BranchPoint(0.0, first, distance_of(first.x))
    points, prev = [cur], None
    n_grid = int(round(pmax / dp))
    grid = [min(pmax, (k + 1) * dp) for k in range(n_grid)]
    if not grid or grid[-1] < pmax - 1e-12:
        grid.append(pmax)
    step = dp
    gi = 0
    while gi < len(grid):
        target = min(grid[gi], cur.pressure_mpa + step)
        pred = cur.eq.x
        if prev is not None and cur.pressure_mpa > prev.pressure_mpa:
            slope = (cur.eq.x - prev.eq.x) / (cur.pressure_mpa - prev.pressure_mpa)
            pred = cur.eq.x + slope * (target - cur.pressure_mpa)
        eq = solve(problem, pred, params_at(target), fallback=False)
        solves += 1
        jump = float(np.max(np.abs((eq.x - pred) / problem.scale)))  # strut lengths, rad
        if not eq.ok or jump > JUMP_TOL:
            if step <= dp_min:
                return Branch(tuple(points), cur, "snap", solves,
                              (f"stability lost above {cur.pressure_mpa:.4f} MPa: "
                               f"{eq.message or f'jump of {jump:.3f}'}",))
            step = max(step / 2, dp_min)
            continue
        new = BranchPoint(target, eq, distance_of(eq.x))
        if new.min_strut_distance_mm <= contact_mm:
            located, n, note = _locate_contact(problem, cur, new, params_at, distance_of,
                                               contact_mm, dp_min)
            return Branch(tuple(points), located, "contact", solves + n, (note,) if note else ())
        prev, cur = cur, new
        if abs(target - grid[gi]) < 1e-12:
            points.append(new)
            gi += 1
        step = min(dp, step * 2)
    return Branch(tuple(points), cur, "full", solves)


def _locate_contact(problem, lo: BranchPoint, hi: BranchPoint, params_at, distance_of,
                    contact_mm: float, tol: float) -> tuple[BranchPoint, int, str]:
    """Illinois regula falsi on d(P) − contact between a free and a touching state.

    Returns the touching end of the final bracket, the solves spent and a note ('' when
    the contact was located to ``tol``)."""
    n = 0
    f_lo, f_hi = lo.min_strut_distance_mm - contact_mm, hi.min_strut_distance_mm - contact_mm
    side = 0
    while hi.pressure_mpa - lo.pressure_mpa > tol:
        p = hi.pressure_mpa - f_hi * (hi.pressure_mpa - lo.pressure_mpa) / (f_hi - f_lo)
        p = min(max(p, lo.pressure_mpa + 0.1 * tol), hi.pressure_mpa - 0.1 * tol)
        start = lo if p - lo.pressure_mpa < hi.pressure_mpa - p else hi
        eq = solve(problem, start.eq.x, params_at(p))
        n += 1
        if not eq.ok:
            return hi, n, (f"contact only bracketed to [{lo.pressure_mpa:.4f}, {hi.pressure_mpa:.4f}] "
                           f"MPa: no stable state at {p:.4f} MPa ({eq.message})")
        mid = BranchPoint(p, eq, distance_of(eq.x))
        f_mid = mid.min_strut_distance_mm - contact_mm
        if f_mid > 0:
            lo, f_lo = mid, f_mid
            if side == -1:
                f_hi /= 2
            side = -1
        else:
            hi, f_hi = mid, f_mid
            if side == 1:
                f_lo /= 2
            side = 1
        if abs(f_mid) < 1e-6:
            return mid, n, ""
    # report the state at contact: the touching end of the final bracket
    return hi, n, ""
