"""The Python engine: modarm's algorithms as Python loops around CasADi Functions.

It runs on any energy (x, p) -> (U, ∇U, ∇²U): an arm's assembled pieces, one module's
compiled Function, compiled or interpreted.  It is the reference the native engine
(``native.c``) is held to, and what runs where that one does not apply (an interpreted
piece: a first run on a machine, the policy ``off``; a custom evaluator).

Newton's iteration (one call per iteration: the trial point's (U, ∇U, ∇²U) is reused as
the next iterate's when accepted) takes its steps in scaled coordinates (lengths in
units of L, angles in radians) so that one step limit fits all of them.
"""
from __future__ import annotations

import ctypes
import math
from typing import Callable, Sequence

import numpy as np

from .blas import lapack
from .protocol import (DynamicCode, DynamicStep, NewtonCode, NewtonRun, NewtonSettings, StepAttempt,
                       StepSettings)

try:   # numpy's LAPACK gufuncs without np.linalg's per-call error-state context (~2/3 of
    # the call for the small systems solved here); errors are detected from the results
    from numpy.linalg import _umath_linalg as _lapack
    _solve, _cholesky = _lapack.solve1, _lapack.cholesky_lo
except (ImportError, AttributeError):   # pragma: no cover - other numpy builds
    _solve, _cholesky = np.linalg.solve, np.linalg.cholesky

#: solve by Cholesky: numpy.linalg exposes only the LU solve, which takes twice the
#: arithmetic.  UPLO, N, NRHS, A, LDA, B, LDB, INFO
_POSV = lapack("dposv", 8)
#: the Cholesky factorisation alone (the stability test): numpy's gufunc copies the
#: matrix twice around it and zeroes a triangle.  UPLO, N, A, LDA, INFO
_POTRF = lapack("dpotrf", 5)

Evaluate = Callable[[np.ndarray, np.ndarray], tuple[float, np.ndarray, np.ndarray]]


def cholesky_solve(A: np.ndarray, b: np.ndarray) -> np.ndarray | None:
    """A⁻¹ b for a symmetric positive definite A (C-ordered, not modified), or None when
    the Cholesky factorisation fails (A not positive definite) or LAPACK is not found."""
    if _POSV is None or A.dtype != np.float64 or A.ndim != 2:
        return None
    fn, int_t = _POSV
    n = A.shape[0]
    a = np.array(A, order="C")          # overwritten by the factor; A symmetric: no transpose
    x = np.array(b, float)              # overwritten by the solution
    size, one, info = int_t(n), int_t(1), int_t(0)
    fn(b"L", ctypes.byref(size), ctypes.byref(one), a.ctypes.data, ctypes.byref(size),
       x.ctypes.data, ctypes.byref(size), ctypes.byref(info), 1)
    return x if info.value == 0 else None


def _cholesky_ok(A: np.ndarray) -> bool:
    """Whether the Cholesky factorisation of the symmetric ``A`` succeeds with a finite
    factor; ``A`` is overwritten.  OpenBLAS's factorisation does not stop at a NaN pivot
    (NaN <= 0 is false): the factor's diagonal is tested too."""
    fn, int_t = _POTRF
    size, info = int_t(A.shape[0]), int_t(0)
    fn(b"L", ctypes.byref(size), A.ctypes.data, ctypes.byref(size), ctypes.byref(info), 1)
    return info.value == 0 and bool(np.isfinite(A.diagonal()).all())


def positive_definite(Hs: np.ndarray, pd_tol: float, cholesky_min: int, structure=None) -> bool:
    """Cholesky of Hs − ε·I succeeds iff every eigenvalue exceeds ε (a fraction of an
    eigendecomposition's time); ε = ``pd_tol`` · max(1, max |diag Hs|).  ``structure``:
    the Hessian's :class:`~modarm.physics.engine.banded.Envelope`, factorized alone where
    one of its profiles holds Hs.  A failed factorisation leaves NaN on the diagonal;
    callers run inside ``np.errstate(all="ignore")``."""
    eps = pd_tol * max(1.0, float(np.abs(Hs.diagonal()).max()))
    if structure is not None:
        banded = structure.positive_definite(Hs, eps)
        if banded is not None:
            return banded
    shifted = np.array(Hs, float, order="C")
    shifted.flat[::len(Hs) + 1] -= eps
    if _POTRF is not None and len(Hs) >= cholesky_min:
        return _cholesky_ok(shifted)
    try:
        L = _cholesky(shifted)
    except np.linalg.LinAlgError:
        return False
    return bool(np.isfinite(L.diagonal()).all())


def shorter(t: float, U: float, Ut: float, slope: float) -> float:
    """The next trial step of a backtracking line search after ``t`` was rejected: the
    minimiser of the parabola through U (at 0, with the slope) and Ut (at t), kept within
    [0.1 t, 0.5 t]; half of t where Ut is not finite.

    A full Newton step from a state just out of strut contact lands deep in it (the
    contact is not in the Hessian there) and raises U by thousands of N·mm: halving then
    takes three or four evaluations to get back, the parabola one."""
    curv = Ut - U - slope * t          # > 0 for a rejected step (slope < 0)
    if not curv > 0 or not math.isfinite(curv):
        return 0.5 * t
    return min(0.5 * t, max(0.1 * t, -0.5 * slope * t * t / curv))


#: where H is indefinite, Newton's direction is that of H + σ·I, σ this share of H's
#: largest |eigenvalue| beyond its most negative one
SHIFT = 1e-6


def direction(Hs: np.ndarray, gs: np.ndarray, step_limit: float, cholesky_min: int,
              structure=None) -> np.ndarray:
    """Newton direction in scaled coordinates, shifted downhill where H is indefinite
    and limited to ``step_limit``; ``structure``: the Hessian's envelope
    (:class:`~modarm.physics.engine.banded.Envelope`) or None."""
    # near a minimum H is positive definite and a Cholesky solve is the cheapest (the LU
    # solve where it is not: the same step, only slower); otherwise shift the spectrum
    # so that the step still goes downhill.  The Cholesky of the envelope alone where a
    # profile of it holds H (a long arm), else the dense one
    profile = structure.choose(Hs) if structure is not None else None
    if profile is not None:
        dz = structure.solve(Hs, gs, profile)
    else:
        dz = cholesky_solve(Hs, gs) if len(gs) >= cholesky_min else None
    if dz is not None:
        dz = -dz
    else:
        try:
            # on the envelope by its band's LU (native.c's band_lu), else densely
            lu = None if profile is None else structure.lu_solve(Hs, gs, profile)
            dz = -(_solve(Hs, gs) if lu is None else lu)
        except np.linalg.LinAlgError:
            dz = gs * 0.0
    if not gs @ dz < 0:   # False for NaN too (a singular H)
        # shifted until positive definite: on a long arm's envelope by its band (the dense
        # eigendecomposition was a static solve's one n³ cost), else densely
        shifted = None if profile is None else structure.shifted_solve(Hs, gs, profile, SHIFT)
        if shifted is not None:
            dz = -shifted
        else:
            w, v = np.linalg.eigh(Hs)
            shift = max(0.0, -w[0]) + SHIFT * max(1.0, abs(w).max())
            dz = -(v @ ((v.T @ gs) / (w + shift)))
    big = np.abs(dz).max()
    if big > step_limit:
        dz *= step_limit / big
    return dz


def iterate(evaluate: Evaluate, x, U, g, H, p, done: int, settings: NewtonSettings) -> NewtonRun:
    """Newton's iterations ``done + 1 ... max_iter`` from (x, U, g, H)."""
    s, ss = settings.s, settings.ss
    retract, stop, max_iter = settings.retract, settings.stop, settings.max_iter
    limit, chol, structure = settings.step_limit, settings.cholesky_min, settings.structure
    for it in range(done + 1, max_iter + 1):
        gs = g * s
        gmax = np.abs(gs).max()
        if gmax < stop:
            return NewtonRun(NewtonCode.CONVERGED, it - 1, float(gmax), x, U, g, H)
        dx = direction(H * ss, gs, limit, chol, structure) * s
        slope = g @ dx
        slack = 1e-12 * max(1.0, abs(U))
        t = 1.0
        for _ in range(30):
            xt = x + t * dx if retract is None else retract(x + t * dx)
            Ut, gt, Ht = evaluate(xt, p)
            if Ut <= U + 1e-4 * t * slope + slack:   # False for NaN too
                break
            t = shorter(t, U, Ut, slope)
        else:
            return NewtonRun(NewtonCode.LINE_SEARCH_FAILED, it, math.nan, x, U, g, H)
        x, U, g, H = xt, Ut, gt, Ht
    return NewtonRun(NewtonCode.NO_CONVERGENCE, max_iter, math.nan, x, U, g, H)


def secant_guess(xs: Sequence[np.ndarray], ps: Sequence[np.ndarray], target: np.ndarray,
                 scale: np.ndarray, agreement: float) -> np.ndarray | None:
    """A start for a load change continuing the one that led to ``xs[0]`` (simulator
    ticks): the last state change scaled to this step; None when the loads turned (or
    there is no state before).  With a third state on the same line of loads (a valve
    group filling or venting), the parabola through the three instead, where it agrees
    with the line within ``agreement`` (scaled units): a tick's guess is then ~100x
    nearer the answer (measured on the cap opening: median 8e-9 against 1.2e-6)."""
    if len(xs) < 2:
        return None
    x0, p0, x1, p1 = xs[0], ps[0], xs[1], ps[1]
    d0 = p0 - p1
    n0 = float(d0 @ d0)
    if n0 == 0.0:
        return None
    delta = target - p0
    ratio = float(delta @ d0) / n0
    cos = float(delta @ d0) / (np.sqrt(n0 * float(delta @ delta)) or 1.0)
    if cos < 0.99 or not 0.0 < ratio < 2.0:
        return None
    linear = x0 + ratio * (x0 - x1)
    if len(xs) < 3:
        return linear
    # the three states at load positions s2 < -1 < 0 along d0 (start at 0, prev at -1)
    x2, p2 = xs[2], ps[2]
    e = p2 - p0
    s2 = float(e @ d0) / n0
    off = e - s2 * d0
    if not s2 < -1.0 - 1e-9 or float(off @ off) > 1e-4 * float(e @ e):
        return linear
    s1 = ratio
    quadratic = ((s1 + 1.0) * s1 / ((s2 + 1.0) * s2) * x2
                 + (s1 - s2) * s1 / ((-1.0 - s2) * -1.0) * x1
                 + (s1 - s2) * (s1 + 1.0) / (-s2 * 1.0) * x0)
    if float(np.abs((quadratic - linear) / scale).max()) < agreement:
        return quadratic
    return linear


class PythonEngine:
    """:class:`~modarm.physics.engine.protocol.Engine` as Python loops.

    Parameters
    ----------
    evaluate : callable
        (x, p) -> (U, ∇U, ∇²U).
    mapped : callable, optional
        (X, P) -> (U, ∇U, ∇²U) of many rows in one call (a mapped Function:
        :class:`~modarm.physics.newton.MappedFGH`): :meth:`newton_many` then advances
        every row with one call per round; without it, row by row.
    """

    name = "python"

    def __init__(self, evaluate: Evaluate, mapped=None, structure=None):
        self.evaluate = evaluate
        self.mapped = mapped
        self._structure = structure

    @property
    def structure(self):
        """The Hessian's :class:`~modarm.physics.engine.banded.Envelope` or None (given
        as one, or as a callable making it on first use)."""
        s = self._structure
        if callable(s):
            s = self._structure = s()
        return s

    def newton(self, x0, p, settings: NewtonSettings) -> NewtonRun:
        U, g, H = self.evaluate(x0, p)
        return iterate(self.evaluate, x0, U, g, H, p, 0, settings)

    def newton_many(self, X0, P, settings: NewtonSettings) -> list[NewtonRun]:
        if self.mapped is None:
            return [self.newton(X0[i], P[i], settings) for i in range(len(X0))]
        return _newton_lockstep(self.mapped, np.asarray(X0, float), np.asarray(P, float), settings)

    def quasi_static_step(self, xs, ps, target, p1, settings: StepSettings) -> StepAttempt:
        guess = secant_guess(xs, ps, target, settings.newton.s, settings.agreement)
        x0 = xs[0] if guess is None else guess
        retract = settings.newton.retract
        x = np.array(x0, float) if retract is None else retract(np.array(x0, float))
        run = self.newton(x, p1, settings.newton)
        jump = float(np.max(np.abs(run.x - xs[0]) / settings.newton.s))
        return StepAttempt(run, guess, None, jump, bool(settings.admissible(run.x)))

    def dynamic_stepper(self, integrator) -> "PythonDynamics":
        return PythonDynamics(integrator, self.evaluate)


def _newton_lockstep(mapped, X0: np.ndarray, P: np.ndarray, settings: NewtonSettings) -> list[NewtonRun]:
    """The vectorised iteration: the same steps, line searches and tests as
    :func:`iterate`, on every unfinished row at once (one mapped call per round)."""
    k = len(X0)
    s, ss, stop, max_iter = settings.s, settings.ss, settings.stop, settings.max_iter
    U, G, H = mapped(X0, P)
    X = X0.copy()
    out: list[NewtonRun | None] = [None] * k
    it = np.zeros(k, int)
    active = np.arange(k)

    def run(i, code, iters, gmax=math.nan):
        return NewtonRun(code, int(iters), gmax, X[i], float(U[i]), G[i], H[i])
    while len(active):
        gs = G[active] * s
        gmaxes = np.abs(gs).max(axis=1)
        done = gmaxes < stop
        for i, gm in zip(active[done], gmaxes[done]):
            out[i] = run(i, NewtonCode.CONVERGED, it[i], float(gm))
        over = ~done & (it[active] >= max_iter)
        for i in active[over]:
            out[i] = run(i, NewtonCode.NO_CONVERGENCE, max_iter)
        keep = ~done & ~over
        stepping, gs = active[keep], gs[keep]
        if not len(stepping):
            break
        it[stepping] += 1
        dz = _directions(H[stepping] * ss, gs, settings)
        dX = dz * s
        slope = np.einsum("ij,ij->i", G[stepping], dX)
        slack = 1e-12 * np.maximum(1.0, np.abs(U[stepping]))
        t = np.ones(len(stepping))
        pending = np.arange(len(stepping))      # positions in `stepping` still searching
        for _ in range(30):
            rows = stepping[pending]
            Xt = X[rows] + t[pending, None] * dX[pending]
            Ut, Gt, Ht = mapped(Xt, P[rows])
            ok = Ut <= U[rows] + 1e-4 * t[pending] * slope[pending] + slack[pending]   # NaN: False
            acc = rows[ok]
            X[acc], U[acc], G[acc], H[acc] = Xt[ok], Ut[ok], Gt[ok], Ht[ok]
            rejected = ~ok
            t[pending[rejected]] = [shorter(float(ti), float(u0), float(ut), float(sl)) for ti, u0, ut, sl
                                    in zip(t[pending[rejected]], U[rows[rejected]], Ut[rejected],
                                           slope[pending[rejected]])]
            pending = pending[rejected]
            if not len(pending):
                break
        for i in stepping[pending]:   # line search failed
            out[i] = run(i, NewtonCode.LINE_SEARCH_FAILED, it[i])
        failed = set(stepping[pending].tolist())
        active = np.array([i for i in stepping if i not in failed], int)
    return out  # type: ignore[return-value]


def _directions(Hs: np.ndarray, gs: np.ndarray, settings: NewtonSettings) -> np.ndarray:
    """:func:`direction` for a stack of problems (rows of ``gs``)."""
    limit, chol = settings.step_limit, settings.cholesky_min
    try:
        dz = -np.linalg.solve(Hs, gs[..., None])[..., 0]
    except np.linalg.LinAlgError:   # one singular matrix: solve them one by one
        return np.array([direction(h, g, limit, chol) for h, g in zip(Hs, gs)])
    descent = np.array([g @ d < 0 for g, d in zip(gs, dz)])
    out = dz
    for j in np.flatnonzero(~descent):
        out[j] = direction(Hs[j], gs[j], limit, chol)
    big = np.abs(out).max(axis=1)
    limited = big > limit
    out[limited] *= (limit / big[limited])[:, None]
    return out


class PythonDynamics:
    """The variational integrator's step (:mod:`modarm.physics.dynamics`) in Python:
    Newton on the discrete Euler–Lagrange residual, with the step's kinetic and damping
    parts of Newton's matrix made once a step (at the predictor) and the residual, which
    decides the answer, exact."""

    def __init__(self, integrator, evaluate: Evaluate):
        self.integrator, self.evaluate = integrator, evaluate

    def step(self, x0, mu0, geo0, x1, p_mid, h: float, max_iter: int) -> DynamicStep:
        ig = self.integrator
        V0, J0, l0, Jl0 = geo0
        A0 = ig._times_mass(J0).T               # (n, 3N): J0ᵀ M_v
        s, L = ig.s, ig.L
        damped, c = ig.damped, ig.el.c
        evaluate = self.evaluate
        # Newton's matrix: its kinetic and damping parts with the Jacobians at the
        # predictor, made at the first iteration and kept for the step's others (the
        # iterates stay within the predictor's error of it: the iteration converges as
        # fast, and the two products are made once a step instead of once an iteration)
        K0 = None

        def residual(x1):
            geo = ig.geometry(x1)
            V1, J1, l1, Jl1 = geo
            _, g, H = evaluate(0.5 * (x0 + x1), p_mid)
            R = mu0 - A0 @ (V1 - V0) / h - 0.5 * h * g
            extra = None
            if damped:
                # the damping impulse with the length rate over the step and the lengths'
                # Jacobian at its middle (the mean of its ends')
                ldot = (l1 - l0) / h
                cl = c * ldot
                imp = 0.5 * (Jl0.T @ cl + Jl1.T @ cl)
                R = R - 0.5 * h * imp
                extra = imp
            return R, (V1, J1, g, H, extra, Jl1, geo)

        R, parts = residual(x1)
        err = float(np.abs(s * R).max()) / (h * L)
        for it in range(1, max_iter + 1):
            if err < ig.TOL:
                break
            if K0 is None:
                K0 = -(A0 @ parts[1]) / h
                if damped:
                    # the damping's derivative with the element directions held (their
                    # turn within a step is second order)
                    Jl1 = parts[5]
                    K0 = K0 - 0.5 * ((0.5 * (Jl0 + Jl1)).T @ (c[:, None] * Jl1))
            K = K0 - 0.25 * h * parts[3]
            with np.errstate(all="ignore"):     # a singular matrix is caught, not printed
                try:
                    dx = _solve(K, -R)
                except np.linalg.LinAlgError:
                    dx = np.full_like(R, np.nan)
            if not np.all(np.isfinite(dx)):
                return DynamicStep(DynamicCode.SINGULAR, it, err, x1, mu0, parts[6], parts[2])
            # a poor guess cannot fly off: at most a tenth of a strut length (or radian)
            big = float(np.abs(dx / s).max())
            if big > 0.1:
                dx *= 0.1 / big
            # backtracking on the residual: where contact switches on or off inside a
            # step the Newton map can cycle; a shorter step breaks the cycle
            t = 1.0
            for _ in range(12):
                R_t, parts_t = residual(x1 + t * dx)
                err_t = float(np.abs(s * R_t).max()) / (h * L)
                if err_t < (1.0 - 1e-4 * t) * err or err_t < ig.TOL:
                    break
                t *= 0.5
            x1, R, parts, err = x1 + t * dx, R_t, parts_t, err_t
        else:
            return DynamicStep(DynamicCode.NO_CONVERGENCE, max_iter, err, x1, mu0, parts[6], parts[2])
        V1, J1, g, H, extra, _, geo = parts
        mu1 = J1.T @ ig._times_mass(V1 - V0) / h - 0.5 * h * g
        if extra is not None:
            mu1 = mu1 - 0.5 * h * extra
        return DynamicStep(DynamicCode.OK, it, err, x1, mu1, geo, g)


__all__ = ["PythonEngine", "PythonDynamics", "iterate", "secant_guess", "direction", "shorter",
           "positive_definite", "cholesky_solve"]
