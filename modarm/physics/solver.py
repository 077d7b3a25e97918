"""Equilibrium solver: fast warm-started Newton on ∇U, safe fallback, verified answer.

Every result is checked before it is called an equilibrium: the scaled gradient norm
must be small and the Hessian positive definite.  A saddle (Newton converges to those
happily, see shared/notes.md) is reported as ``status='saddle'``, never as ``'ok'``.
"""
from __future__ import annotations

import functools
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

GRAD_TOL = 1e-8       # scaled gradient norm (N) accepted as stationary
PD_TOL = 1e-9         # smallest eigenvalue of the scaled Hessian (N·mm) for "positive definite"


@dataclass(frozen=True)
class Problem:
    """A smooth energy to minimise.

    Attributes
    ----------
    fgh : casadi.Function or None
        (x, p) -> (U, ∇U, ∇²U), one compiled call.  None when ``evaluator`` is given.
    scale : ndarray (n,)
        Characteristic size of each coordinate (mm for lengths, 1 for radians); the
        scaled gradient ``scale * ∇U / L_ref`` is in N for every component.
    length_ref : float
        Reference length (mm), e.g. the strut length.
    f : casadi.Function or None
        (x, p) -> U, used by the IPOPT fallback.
    evaluator : callable or None
        (x, p) -> (U, ∇U, ∇²U) as numpy, for energies assembled from several compiled
        pieces (the arm); replaces ``fgh``.
    stop_tol : float
        Newton stops once the scaled gradient norm (N) is below this; the answer is
        then verified against :data:`GRAD_TOL`.  The default, 100× tighter, is for
        symmetry checks to 1e-6°; a simulator can stop nearer the verification bound.
    """

    fgh: ca.Function | None
    scale: np.ndarray
    length_ref: float
    f: ca.Function | None = None
    evaluator: object = None
    stop_tol: float = GRAD_TOL * 0.01
    _ipopt: dict = field(default_factory=dict, compare=False, repr=False)  # caches


@dataclass(frozen=True)
class Equilibrium:
    """A verified solver answer.

    Attributes
    ----------
    x : ndarray
        Coordinates (mm and rad).
    energy : float
        U at ``x``, N·mm.
    grad_norm : float
        ‖scale ⊙ ∇U‖∞ / L_ref, N.
    min_eig : float
        Smallest eigenvalue of the scaled Hessian diag(s) H diag(s) / L_ref², N/mm
        (computed on first use; the status was decided by a Cholesky test).
    iterations : int
        Newton iterations (plus fallback iterations).
    status : str
        'ok' (stable equilibrium), 'saddle' (stationary, not a minimum) or 'failed'.
    method : str
        'newton' or 'ipopt'.
    message : str
        Why it stopped.
    """

    x: np.ndarray
    energy: float
    grad_norm: float
    hessian_scaled: np.ndarray = field(repr=False, compare=False)
    iterations: int
    status: str
    method: str
    message: str = ""

    @property
    def ok(self) -> bool:
        return self.status == "ok"

    @functools.cached_property
    def min_eig(self) -> float:
        return float(np.linalg.eigvalsh(self.hessian_scaled)[0])


class _Evaluator:
    """Calls ``fgh`` through CasADi's buffer interface: a few µs of overhead per call
    instead of tens (the DM conversions dominate an 8-variable energy otherwise)."""

    def __init__(self, fgh: ca.Function):
        n, m = fgh.size1_in(0), fgh.size1_in(1)
        self.x, self.p = np.zeros(n), np.zeros(m)
        self.U, self.g, self.H = np.zeros(1), np.zeros(n), np.zeros((n, n))
        self.buf, self.call = fgh.buffer()
        self.buf.set_arg(0, memoryview(self.x))
        self.buf.set_arg(1, memoryview(self.p))
        for k, out in enumerate((self.U, self.g, self.H)):
            self.buf.set_res(k, memoryview(out))

    def __call__(self, x, p):
        self.x[:] = x
        self.p[:] = p
        self.call()
        return float(self.U[0]), self.g.copy(), self.H.copy()  # H is symmetric: order-free


def _eval(problem: Problem, x, p):
    if problem.evaluator is not None:
        return problem.evaluator(x, p)
    ev = problem._ipopt.get("evaluator")
    if ev is None:
        ev = problem._ipopt["evaluator"] = _Evaluator(problem.fgh)
    return ev(x, p)


def _positive_definite(Hs: np.ndarray, eye: np.ndarray) -> bool:
    """Cholesky of Hs − ε·I succeeds iff every eigenvalue exceeds ε (5 µs, not 30 for
    an eigendecomposition)."""
    eps = PD_TOL * max(1.0, float(np.abs(Hs.diagonal()).max()))
    try:
        np.linalg.cholesky(Hs - eps * eye)
        return True
    except np.linalg.LinAlgError:
        return False


def _scaling(problem: Problem) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(s, s sᵀ / L², I), cached on the problem."""
    cached = problem._ipopt.get("scaling")
    if cached is None:
        s = problem.scale
        cached = problem._ipopt["scaling"] = (s, np.outer(s, s) / problem.length_ref ** 2,
                                              np.eye(len(s)))
    return cached


def _verify(problem: Problem, x, U, g, H, iterations, method, message) -> Equilibrium:
    s, ss_l2, eye = _scaling(problem)
    gn = float(np.abs(s * g).max()) / problem.length_ref
    Hs = H * ss_l2
    if not (np.isfinite(gn) and np.isfinite(U) and np.isfinite(Hs).all()):
        status, message = "failed", message or "non-finite energy"
    elif gn > GRAD_TOL:
        status = "failed"
        message = message or f"gradient norm {gn:.2e} N above {GRAD_TOL:g}"
    elif not _positive_definite(Hs, eye):
        status = "saddle"
        message = (f"stationary but not a minimum: smallest Hessian eigenvalue "
                   f"{float(np.linalg.eigvalsh(Hs)[0]):.3e}")
    else:
        status, message = "ok", ""
    return Equilibrium(x, U, gn, Hs, iterations, status, method, message)


def newton(problem: Problem, x0, p, max_iter: int = 60) -> Equilibrium:
    """Damped Newton with Hessian modification and Armijo backtracking on U.

    One compiled call per iteration: the trial point's (U, ∇U, ∇²U) is reused as the
    next iterate's when accepted.  Steps are taken in scaled coordinates (lengths in
    units of L, angles in radians) so that one step limit fits all of them.
    """
    s = problem.scale
    ss = problem._ipopt.get("ss")
    if ss is None:
        ss = problem._ipopt["ss"] = np.outer(s, s)
    stop = problem.stop_tol * problem.length_ref
    x = np.array(x0, float)
    U, g, H = _eval(problem, x, p)
    for it in range(1, max_iter + 1):
        gs = g * s
        if np.abs(gs).max() < stop:
            return _verify(problem, x, U, g, H, it - 1, "newton", "")
        # near a minimum H is positive definite and a plain solve is the cheapest;
        # otherwise shift the spectrum so that the step still goes downhill
        Hs = H * ss
        try:
            dz = -np.linalg.solve(Hs, gs)
        except np.linalg.LinAlgError:
            dz = gs * 0.0
        if not gs @ dz < 0:
            w, v = np.linalg.eigh(Hs)
            shift = max(0.0, -w[0]) + 1e-6 * max(1.0, abs(w).max())
            dz = -(v @ ((v.T @ gs) / (w + shift)))
        big = np.abs(dz).max()   # limit the step to 0.3 L / 0.3 rad: a poor start cannot fly off
        if big > 0.3:
            dz *= 0.3 / big
        dx = dz * s
        slope = g @ dx
        slack = 1e-12 * max(1.0, abs(U))
        t = 1.0
        for _ in range(30):
            xt = x + t * dx
            Ut, gt, Ht = _eval(problem, xt, p)
            if Ut <= U + 1e-4 * t * slope + slack:   # False for NaN too
                break
            t *= 0.5
        else:
            return _verify(problem, x, U, g, H, it, "newton", "line search failed")
        x, U, g, H = xt, Ut, gt, Ht
    return _verify(problem, x, U, g, H, max_iter, "newton", f"no convergence in {max_iter} iterations")


def ipopt(problem: Problem, x0, p) -> Equilibrium:
    """Minimise U with IPOPT (exact Hessian), then polish with Newton and verify."""
    if problem.f is None:
        raise ValueError("this problem has no energy Function for the IPOPT fallback")
    solver = problem._ipopt.get("solver")
    if solver is None:
        n = problem.f.size1_in(0)
        np_ = problem.f.size1_in(1)
        x = ca.MX.sym("x", n)
        pp = ca.MX.sym("p", np_)
        nlp = {"x": x, "p": pp, "f": problem.f(x, pp)}
        solver = ca.nlpsol("eq_ipopt", "ipopt", nlp, {
            "ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes",
            "ipopt.tol": 1e-12, "ipopt.max_iter": 500})
        problem._ipopt["solver"] = solver
    sol = solver(x0=x0, p=p)
    stats = solver.stats()
    polished = newton(problem, np.asarray(sol["x"]).ravel(), p)
    return Equilibrium(polished.x, polished.energy, polished.grad_norm, polished.hessian_scaled,
                       polished.iterations + int(stats.get("iter_count", 0)), polished.status,
                       "ipopt", polished.message or str(stats.get("return_status", "")))


def solve(problem: Problem, x0, p, *, fallback: bool = True, escape_saddle: bool = False) -> Equilibrium:
    """Warm-started equilibrium: Newton, then IPOPT when Newton fails.

    Parameters
    ----------
    escape_saddle : bool
        When Newton lands on a saddle, restart the minimiser from a point pushed along
        the direction of negative curvature (finds the stable branch nearby).  Off by
        default: continuation wants to *know* it reached a saddle.
    """
    res = newton(problem, x0, p)
    if res.ok or not fallback:
        return res
    if res.status == "saddle" and not escape_saddle:
        return res
    start = np.asarray(x0, float)
    if res.status == "saddle":
        U, g, H = _eval(problem, res.x, p)
        s = problem.scale
        w, v = np.linalg.eigh(H * s[:, None] * s[None, :])
        start = res.x + 0.05 * v[:, 0] * s
        pushed = newton(problem, start, p)
        if pushed.ok:
            return pushed
    return ipopt(problem, start, p)
