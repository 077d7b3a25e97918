"""Calibration: design parameters of the materials fitted to measured ψ(P) and h(P).

One CasADi NLP over every data point of every data set, solved with IPOPT:

    minimise   Σ_i  ((ψ_i(q_i) − ψ̂_i) / σ_ψ)² + ((h_i(q_i)/h0 − r̂_i) / σ_h)²
    over       θ (the fitted design parameters, scaled to 1 at their start) and q_i
    subject to ∇_q U(q_i; P_i, θ) = 0  for every point i

(each point's state is a variable, its equilibrium an equality), warm-started from
forward solves along each data set's pressure path.  Afterwards every point is solved
forward again from the fitted state and must be a verified minimum (scaled gradient,
positive-definite Hessian) next to it: a saddle the NLP may have settled on is refused.

Uncertainty: the residuals' Jacobian with respect to θ at the optimum (through the
equilibria: dq/dθ = −H_qq⁻¹ H_qθ) gives the covariance s² (JᵀJ)⁻¹ with s² the residual
variance (σ's are only units; the data's own scatter scales the errors), hence
standard errors and correlations.  A near-null direction of J (a singular value below
``IDENTIFIABLE`` of the largest) is a combination the data cannot identify; it is named
in the result (physics.md §7: a thread scale s is a pressure scale 1/s, so thread.scale
and a muscle force scale such as muscle.r0_mm are not separable from ψ(P) alone).
"""
from __future__ import annotations

import csv
import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import casadi as ca
import numpy as np

from ..errors import ConfigError, SolverError
from ..physics.arrangements import Arrangement
from ..physics.c3 import C3Model
from ..physics.materials import DESIGN_NAMES, Materials
from ..physics.newton import solve
from .module import measured_module, module_params, sweep

#: parameters a calibration may fit (by their materials-file path), with a typical size
#: used to scale a parameter whose start value is 0
FITTABLE = {n: 1.0 for n in DESIGN_NAMES if n != "strut_length_mm"}
FITTABLE["module.torsion_stiffness_nmm_per_rad"] = 100.0
FITTABLE["muscle.passive.stiffness_n"] = 3.0
SIGMA_PSI_DEG = 1.0
SIGMA_RATIO = 0.01
#: a singular value of the scaled Jacobian below this fraction of the largest: not identifiable
IDENTIFIABLE = 1e-4
#: ψ and h/h0 at points closer than this in pressure are one point (MPa)
BIN_MPA = 1e-3


@dataclass(frozen=True, eq=False)
class DataSet:
    """Measured points of one module.

    Attributes
    ----------
    source : str
    arrangement : Arrangement
        The module's pressurised arrangement (its mirror idle, as measured).
    pressure_mpa, psi_deg, height_ratio : (N,) ndarray
        NaN where a quantity was not measured; ψ relative to the unpressurised state.
    branch : tuple of str
        ``loading`` / ``unloading`` per point (the order points are followed in).
    """

    source: str
    arrangement: Arrangement
    pressure_mpa: np.ndarray
    psi_deg: np.ndarray
    height_ratio: np.ndarray
    branch: tuple = ()


def load_dataset(path, arrangement: Arrangement) -> DataSet:
    """A data set from the JSON of ``modarm mocap`` (frames binned by branch and
    pressure) or a CSV ``pressure_mpa, psi_deg, height_ratio[, branch]`` (empty cells
    for what was not measured)."""
    path = Path(path)
    fname = os.fspath(path)
    if path.suffix.lower() == ".json":
        try:
            data = json.loads(path.read_text())
            frames = data["frames"]
            P = np.array([f["pressure_mpa"] for f in frames], float)
            psi = np.array([np.nan if f["psi_deg"] is None else f["psi_deg"] for f in frames], float)
            r = np.array([np.nan if f["height_ratio"] is None else f["height_ratio"] for f in frames], float)
            br = [f.get("branch", "loading") for f in frames]
        except OSError as err:
            raise ConfigError(f"cannot read: {err.strerror or err}", file=fname) from None
        except (ValueError, KeyError, TypeError) as err:
            raise ConfigError(f"not the JSON of modarm mocap ({type(err).__name__}: {err})",
                              file=fname) from None
        return _binned(DataSet(fname, arrangement, P, psi, r, tuple(br)))
    from .recording import _number, _rows
    rows = _rows(path)
    if not rows:
        raise ConfigError("empty file (expected pressure_mpa, psi_deg, height_ratio[, branch])", file=fname)
    head_line, head = rows[0]
    need = ["pressure_mpa", "psi_deg", "height_ratio"]
    if head[:3] != need or len(head) > 4 or (len(head) == 4 and head[3] != "branch"):
        raise ConfigError(f"expected the header pressure_mpa, psi_deg, height_ratio[, branch], got "
                          f"{', '.join(head)[:80]}", file=fname, line=head_line)
    P, psi, r, br = [], [], [], []
    for line, cells in rows[1:]:
        if len(cells) != len(head):
            raise ConfigError(f"{len(cells)} cells, the header has {len(head)}", file=fname, line=line)
        P.append(_number(cells[0], fname, line, "pressure_mpa", False))
        psi.append(_number(cells[1], fname, line, "psi_deg", True))
        r.append(_number(cells[2], fname, line, "height_ratio", True))
        b = cells[3] if len(head) == 4 else "loading"
        if b not in ("loading", "unloading"):
            raise ConfigError(f"expected loading or unloading, got {b[:20]!r}", file=fname, line=line,
                              field="branch")
        br.append(b)
        if P[-1] < 0:
            raise ConfigError(f"must be >= 0, got {P[-1]:g}", file=fname, line=line, field="pressure_mpa")
    if not P:
        raise ConfigError("no data rows", file=fname, line=head_line)
    return DataSet(fname, arrangement, np.array(P), np.array(psi), np.array(r), tuple(br))


def _binned(ds: DataSet) -> DataSet:
    """Consecutive frames at one pressure level and branch become one point (mean)."""
    keys = [(b, round(p / BIN_MPA)) for b, p in zip(ds.branch, ds.pressure_mpa)]
    order, groups = [], {}
    for k, key in enumerate(keys):
        if key not in groups:
            groups[key] = []
            order.append(key)
        groups[key].append(k)
    P, psi, r, br = [], [], [], []
    for key in order:
        idx = groups[key]
        P.append(float(np.mean(ds.pressure_mpa[idx])))
        psi.append(float(np.nanmean(ds.psi_deg[idx])) if np.isfinite(ds.psi_deg[idx]).any() else math.nan)
        r.append(float(np.nanmean(ds.height_ratio[idx])) if np.isfinite(ds.height_ratio[idx]).any() else math.nan)
        br.append(key[0])
    return DataSet(ds.source, ds.arrangement, np.array(P), np.array(psi), np.array(r), tuple(br))


@dataclass(frozen=True, eq=False)
class Fit:
    """A calibration's result.

    Attributes
    ----------
    names : tuple of str
        The fitted parameters.
    start, values, std_errors : dict name -> float
        Start and fitted values, and standard errors (None where not identifiable).
    correlations : (k, k) ndarray
    identifiable : bool
    warnings : tuple of str
        One per combination the data cannot identify, naming it.
    materials : Materials
        The base materials with the fitted values.
    datasets : tuple of DataSet
    residuals : list of dict
        Per data set: model ψ and h/h0 at every point and the residuals.
    cost : float
        Σ of squared normalised residuals.
    verified : bool
        Every fitted point re-solved forward to a verified minimum next to the NLP's state.
    ipopt_status : str
    """

    names: tuple
    start: dict
    values: dict
    std_errors: dict
    correlations: np.ndarray
    identifiable: bool
    warnings: tuple
    materials: Materials
    datasets: tuple
    residuals: list
    cost: float
    verified: bool
    ipopt_status: str
    iterations: int = 0
    extra: dict = field(default_factory=dict)

    def to_json(self) -> dict:
        return {
            "fitted": [{"name": n, "start": self.start[n], "value": self.values[n],
                        "std_error": self.std_errors[n]} for n in self.names],
            "correlations": [[_num(x) for x in row] for row in self.correlations],
            "identifiable": self.identifiable, "warnings": list(self.warnings),
            "cost": self.cost, "verified": self.verified, "ipopt_status": self.ipopt_status,
            "iterations": self.iterations,
            "datasets": [{"source": ds.source, "arrangement": ds.arrangement.name,
                          "points": [{"pressure_mpa": float(p), "branch": b,
                                      "psi_deg": _num(ds.psi_deg[k]), "height_ratio": _num(ds.height_ratio[k]),
                                      "model_psi_deg": _num(r["model_psi_deg"][k]),
                                      "model_height_ratio": _num(r["model_height_ratio"][k]),
                                      "residual_psi_deg": _num(r["residual_psi_deg"][k]),
                                      "residual_height_ratio": _num(r["residual_height_ratio"][k])}
                                     for k, (p, b) in enumerate(zip(ds.pressure_mpa, ds.branch))]}
                         for ds, r in zip(self.datasets, self.residuals)],
            "materials": self.materials.source,
        }


def _num(x):
    return None if x is None or not np.isfinite(x) else float(x)


# ---------------------------------------------------------------- the NLP
class _Problem:
    """Everything the NLP and the forward solves share."""

    def __init__(self, datasets, names, materials: Materials, strut_length_mm: float):
        self.names = tuple(names)
        self.materials = materials
        self.models = {}
        for ds in datasets:
            key = ds.arrangement.name
            if key not in self.models:
                self.models[key] = measured_module(ds.arrangement, materials, strut_length_mm)
        self.start = materials.design()
        self.scale = np.array([abs(self.start[n]) if self.start[n] != 0 else FITTABLE[n] for n in self.names])
        self.idx = [DESIGN_NAMES.index(n) for n in self.names]

    def design(self, x) -> dict:
        return {n: float(v) for n, v in zip(self.names, np.asarray(x) * self.scale)}

    def params(self, model: C3Model, pressure: float, x=None):
        return module_params(model, pressure, self.design(x) if x is not None else None)


def calibrate(datasets, names, materials: Materials, *, strut_length_mm: float = 130.0,
              sigma_psi_deg: float = SIGMA_PSI_DEG, sigma_ratio: float = SIGMA_RATIO,
              progress=None) -> Fit:
    """Fit ``names`` to ``datasets`` (see the module docstring).

    Raises
    ------
    ConfigError
        An unknown or unfittable parameter name, or data with nothing to fit.
    SolverError
        No forward solution at the start, IPOPT failing, or a fitted point that is not a
        verified minimum on its branch.
    """
    names = list(dict.fromkeys(names))
    for n in names:
        if n not in FITTABLE:
            raise ConfigError(f"unknown parameter '{n}' (fittable: {', '.join(FITTABLE)})", field="--fit")
        if not materials.applies(n):
            raise ConfigError(f"{n}: the muscle is a measured table, it has no Tondu–Lopez constants",
                              field="--fit")
    if not names:
        raise ConfigError("nothing to fit: give --fit PARAM", field="--fit")
    n_obs = sum(int(np.isfinite(ds.psi_deg).sum() + np.isfinite(ds.height_ratio).sum()) for ds in datasets)
    if n_obs <= len(names):
        raise ConfigError(f"{n_obs} measured values cannot fit {len(names)} parameters", field="DATA")
    pb = _Problem(datasets, names, materials, strut_length_mm)
    k = len(names)
    x0 = np.where(np.array([pb.start[n] for n in names]) != 0, 1.0, 0.0)
    # warm start: forward solves along each data set's path, at the start values
    points = []      # (dataset index, point index, model)
    q_start = []
    for d, ds in enumerate(datasets):
        model = pb.models[ds.arrangement.name]
        sw = sweep(model, ds.pressure_mpa, design=pb.design(x0))
        if not sw.ok.all():
            bad = ds.pressure_mpa[~sw.ok][0]
            raise SolverError(f"{ds.source}: no stable equilibrium of the start materials at "
                              f"{bad:g} MPa")
        for i in range(len(ds.pressure_mpa)):
            points.append((d, i, model))
            q_start.append(sw.q[i])
    N = len(points)
    w_psi, w_h = 1.0 / sigma_psi_deg, 1.0 / sigma_ratio
    groups = {}
    for j, (d, i, model) in enumerate(points):
        groups.setdefault(datasets[d].arrangement.name, []).append(j)
    solver, iterations = _nlp(pb, groups, k)
    par = []
    for key, cols in groups.items():
        model = pb.models[key]
        P = np.array([datasets[points[j][0]].pressure_mpa[points[j][1]] for j in cols])
        psi = np.array([datasets[points[j][0]].psi_deg[points[j][1]] for j in cols])
        ratio = np.array([datasets[points[j][0]].height_ratio[points[j][1]] for j in cols])
        par += [pb.params(model, 0.0), P, np.nan_to_num(psi), np.nan_to_num(ratio),
                w_psi * np.isfinite(psi), w_h * np.isfinite(ratio), [model.rest.height]]
    par.append(pb.scale)
    par = np.concatenate([np.ravel(np.asarray(v, float)) for v in par])
    lbx = np.concatenate([np.where(x0 > 0, 0.02, 0.0), np.full(8 * N, -np.inf)])
    ubx = np.concatenate([np.full(k, 50.0), np.full(8 * N, np.inf)])
    z0 = np.concatenate([x0, np.concatenate(q_start)])
    if progress:
        progress(0, 2, "IPOPT")
        iterations.n, iterations.tell = 0, lambda n: progress(0, 2, f"IPOPT iteration {n}")
    try:
        sol = solver(x0=z0, p=par, lbx=lbx, ubx=ubx, lbg=0.0, ubg=0.0)
    finally:
        iterations.tell = None
    stats = solver.stats()
    status = str(stats.get("return_status"))
    # a direction the data cannot see leaves IPOPT on a flat valley floor: its search
    # direction vanishes there; the identifiability check below says which one
    if not stats.get("success", False) and status not in ("Search_Direction_Becomes_Too_Small",
                                                          "Solved_To_Acceptable_Level"):
        raise SolverError(f"calibration: IPOPT did not converge ({status})")
    z = np.asarray(sol["x"]).ravel()
    x = z[:k]
    Qf = z[k:].reshape(N, 8)
    design = pb.design(x)
    try:
        fitted = materials.with_design(design, source=f"{materials.source}; calibrated: " +
                                       ", ".join(f"{n}={v:.6g}" for n, v in design.items()))
    except ValueError as err:
        raise SolverError(f"calibration ended at values no law can take: {err}") from None
    if progress:
        progress(1, 2, "verifying")
    verified, residuals, J, rvec = _verify_and_jacobian(pb, datasets, points, Qf, x, w_psi, w_h)
    if progress:
        progress(2, 2, "done")
    cost = float(0.5 * rvec @ rvec)
    std, corr, ok, warnings = _uncertainty(pb, J, rvec, x)
    if not verified:
        raise SolverError("calibration: a fitted point is not a verified minimum on its branch "
                          "(the NLP settled on a saddle or jumped branches)")
    return Fit(tuple(names), {n: pb.start[n] for n in names}, design, std, corr, ok, tuple(warnings),
               fitted, tuple(datasets), residuals, cost, verified, str(stats.get("return_status")),
               int(stats.get("iter_count", 0)))


_SOLVERS: dict = {}


def _nlp(pb: "_Problem", groups: dict, k: int):
    """The calibration NLP for these models, point counts and fitted names, built once per
    process (the data, the start values and the scales are its parameters): every
    point's equilibrium ∇_q U = 0 through one mapped gradient Function per model (its
    derivatives, the Lagrangian's Hessian included, are those of one point, mapped)."""
    key = (tuple((name, pb.models[name]._key, pb.models[name].layout.size, len(cols))
                 for name, cols in groups.items()), pb.names)
    if key in _SOLVERS:
        return _SOLVERS[key]
    N = sum(len(c) for c in groups.values())
    X = ca.MX.sym("theta", k)
    Q = ca.MX.sym("Q", 8, N)
    pars, cons, res = [], [None] * N, []
    n_par = 0
    blocks = []
    for name, cols in groups.items():
        model = pb.models[name]
        n = len(cols)
        q = ca.SX.sym("q", 8)
        p = ca.SX.sym("p", model.layout.size)
        scale = np.where([True, False, False, True, False, False, True, False], model.L, 1.0)
        # the gradient in N (lengths by L, angles by 1): a well-scaled constraint
        grad = ca.Function("grad", [q, p], [ca.gradient(model.core_expression(q, p), q) * scale / model.L])
        base = ca.MX.sym("base", model.layout.size)
        P = ca.MX.sym("P", 1, n)
        psi, ratio = ca.MX.sym("psi", 1, n), ca.MX.sym("ratio", 1, n)
        wp, wh = ca.MX.sym("wpsi", 1, n), ca.MX.sym("wh", 1, n)
        h0 = ca.MX.sym("h0")
        pars += [base, ca.vec(P), ca.vec(psi), ca.vec(ratio), ca.vec(wp), ca.vec(wh), h0]
        blocks.append((model, cols, base, P, psi, ratio, wp, wh, h0, grad))
    sc = ca.MX.sym("scale", k)
    pars.append(sc)
    for model, cols, base, P, psi, ratio, wp, wh, h0, grad in blocks:
        n = len(cols)
        sl = model.layout.slices["design"]
        e_p = np.zeros(model.layout.size)
        e_p[model.layout.slices["pressure"].start] = 1.0
        rows = [base[r] for r in range(model.layout.size)]
        for m, di in enumerate(pb.idx):
            rows[sl.start + di] = X[m] * sc[m]
        fixed = ca.vertcat(*rows)
        Pm = ca.repmat(fixed, 1, n) + ca.mtimes(ca.DM(e_p), P)
        Qg = Q[:, cols]
        G = grad.map(n)(Qg, Pm)
        for c, col in enumerate(cols):
            cons[col] = G[:, c]
        res.append(ca.vec(wp * (Qg[7, :] * (180.0 / math.pi) - psi)))
        res.append(ca.vec(wh * (Qg[6, :] / h0 - ratio)))
    r = ca.vertcat(*res)
    x_all, p_all, g_all = ca.vertcat(X, ca.vec(Q)), ca.vertcat(*pars), ca.vertcat(*cons)
    nlp = {"x": x_all, "p": p_all, "f": 0.5 * ca.sumsqr(r), "g": g_all}
    iterations = _Iterations(x_all.numel(), g_all.numel(), p_all.numel())
    solver = ca.nlpsol("calibration", "ipopt", nlp, {
        "ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes", "ipopt.tol": 1e-10,
        "ipopt.max_iter": 500, "iteration_callback": iterations})
    _SOLVERS[key] = (solver, iterations)   # the callback lives as long as its solver
    if len(_SOLVERS) > 16:
        _SOLVERS.pop(next(iter(_SOLVERS)))
    return solver, iterations


class _Iterations(ca.Callback):
    """IPOPT's iteration callback: ``tell(n)`` after each iteration (the calibration's
    progress, its long stage), nothing when ``tell`` is None."""

    def __init__(self, nx: int, ng: int, np_: int):
        ca.Callback.__init__(self)
        self.sizes = {"x": nx, "lam_x": nx, "g": ng, "lam_g": ng, "lam_p": np_, "f": 1}
        self.tell, self.n = None, 0
        self.construct("calibration_iterations", {})

    def get_n_in(self):
        return ca.nlpsol_n_out()

    def get_n_out(self):
        return 1

    def get_name_in(self, i):
        return ca.nlpsol_out(i)

    def get_name_out(self, i):
        return "ret"

    def get_sparsity_in(self, i):
        return ca.Sparsity.dense(self.sizes.get(ca.nlpsol_out(i), 0), 1)

    def eval(self, arg):
        if self.tell is not None:
            self.n += 1
            self.tell(self.n)
        return [0]


def _verify_and_jacobian(pb, datasets, points, Qf, x, w_psi, w_h):
    """Re-solve every point forward from its fitted state (verified minimum, next to it),
    and the residual Jacobian dr/dx through the equilibria."""
    k = len(pb.names)
    residuals = [{"model_psi_deg": np.full(len(ds.pressure_mpa), np.nan),
                  "model_height_ratio": np.full(len(ds.pressure_mpa), np.nan),
                  "residual_psi_deg": np.full(len(ds.pressure_mpa), np.nan),
                  "residual_height_ratio": np.full(len(ds.pressure_mpa), np.nan)} for ds in datasets]
    rows, rvec = [], []
    verified = True
    sens = {}
    for key, model in pb.models.items():
        q = ca.SX.sym("q", 8)
        p = ca.SX.sym("p", model.layout.size)
        U = model.core_expression(q, p)
        g = ca.gradient(U, q)
        sens[key] = ca.Function("sens", [q, p], [ca.jacobian(g, q), ca.jacobian(g, p)])
    for j, (d, i, model) in enumerate(points):
        ds = datasets[d]
        par = pb.params(model, float(ds.pressure_mpa[i]), x)
        eq = solve(model.problem, Qf[j], par)
        scale = np.where([True, False, False, True, False, False, True, False], model.L, 1.0)
        if not eq.ok or np.abs((eq.x - Qf[j]) / scale).max() > 1e-3:
            verified = False
        qv = eq.x if eq.ok else Qf[j]
        Hqq, Hqp = (np.asarray(m) for m in sens[ds.arrangement.name](qv, par))
        sl = model.layout.slices["design"]
        dp_dx = np.zeros((model.layout.size, k))
        for m, di in enumerate(pb.idx):
            dp_dx[sl.start + di, m] = pb.scale[m]
        dq_dx = -np.linalg.solve(Hqq, Hqp @ dp_dx)
        psi_m = math.degrees(qv[7])
        ratio_m = qv[6] / model.rest.height
        R = residuals[d]
        R["model_psi_deg"][i], R["model_height_ratio"][i] = psi_m, ratio_m
        if np.isfinite(ds.psi_deg[i]):
            R["residual_psi_deg"][i] = ds.psi_deg[i] - psi_m
            rvec.append(w_psi * (psi_m - ds.psi_deg[i]))
            rows.append(w_psi * math.degrees(1) * dq_dx[7])
        if np.isfinite(ds.height_ratio[i]):
            R["residual_height_ratio"][i] = ds.height_ratio[i] - ratio_m
            rvec.append(w_h * (ratio_m - ds.height_ratio[i]))
            rows.append(w_h * dq_dx[6] / model.rest.height)
    return verified, residuals, np.array(rows), np.array(rvec)


def _uncertainty(pb, J, r, x):
    """Standard errors, correlations, identifiability (see the module docstring)."""
    k = J.shape[1]
    n = J.shape[0]
    # in relative units (each column a relative change of its parameter)
    Jr = J * np.where(x != 0, x, 1.0)
    U, S, Vt = np.linalg.svd(Jr, full_matrices=False)
    warnings = []
    bad = S < IDENTIFIABLE * S.max() if S.size else np.zeros(0, bool)
    for s, v in zip(S[bad], Vt[bad]):
        v = v / np.abs(v).max()
        v = v * np.sign(v[np.argmax(np.abs(v))])
        terms = " ".join(f"{c:+.2f}·Δ{n}/{n}" for c, n in zip(v, pb.names) if abs(c) > 1e-3)
        involved = [n for c, n in zip(v, pb.names) if abs(c) > 1e-3]
        why = ""
        if "thread.scale" in involved and any(n in involved for n in ("muscle.r0_mm", "muscle.a", "muscle.b")):
            why = (" (physics.md §7: scaling every thread force by s is the same as dividing the "
                   "pressure by s, so the thread scale and a muscle force scale are not separable "
                   "from ψ(P) alone)")
        warnings.append(f"the data cannot identify {' and '.join(involved)} separately: changing them "
                        f"along {terms} leaves the fit unchanged (singular value {s / S.max():.1e} of "
                        f"the largest){why}; fix all but one of them")
    dof = max(n - k, 1)
    s2 = float(r @ r) / dof
    names = pb.names
    if bad.any():
        std = {nm: None for nm in names}
        corr = np.full((k, k), np.nan)
        return std, corr, False, warnings
    cov = s2 * np.linalg.inv(J.T @ J)
    sd = np.sqrt(np.diag(cov))
    std = {nm: float(v * sc) for nm, v, sc in zip(names, sd, pb.scale)}
    corr = cov / np.outer(sd, sd)
    return std, corr, True, warnings


def residual_table(fit: Fit) -> str:
    """A text table: every point, measured, model, residual."""
    lines = [f"{'data':<22} {'branch':<9} {'P_MPa':>6} {'psi':>8} {'model':>8} {'res':>7} "
             f"{'h/h0':>7} {'model':>7} {'res':>7}"]
    for ds, r in zip(fit.datasets, fit.residuals):
        for k, p in enumerate(ds.pressure_mpa):
            def c(v, fmt):
                return f"{v:{fmt}}" if np.isfinite(v) else " " * len(f"{0.0:{fmt}}")
            lines.append(f"{Path(ds.source).name[:22]:<22} {ds.branch[k]:<9} {p:6.3f} "
                         f"{c(ds.psi_deg[k], '8.2f')} {c(r['model_psi_deg'][k], '8.2f')} "
                         f"{c(r['residual_psi_deg'][k], '+7.2f')} {c(ds.height_ratio[k], '7.4f')} "
                         f"{c(r['model_height_ratio'][k], '7.4f')} {c(r['residual_height_ratio'][k], '+7.4f')}")
    return "\n".join(lines)


def write_residual_csv(fit: Fit, path) -> None:
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["source", "arrangement", "branch", "pressure_mpa", "psi_deg", "model_psi_deg",
                    "height_ratio", "model_height_ratio"])
        for ds, r in zip(fit.datasets, fit.residuals):
            for k, p in enumerate(ds.pressure_mpa):
                w.writerow([ds.source, ds.arrangement.name, ds.branch[k], p, ds.psi_deg[k],
                            r["model_psi_deg"][k], ds.height_ratio[k], r["model_height_ratio"][k]])


__all__ = ["DataSet", "Fit", "load_dataset", "calibrate", "residual_table", "FITTABLE",
           "IDENTIFIABLE", "write_residual_csv"]
