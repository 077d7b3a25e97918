"""Estimators: the arm's state and an unknown tip load from the latest readings.

An estimator plugin (entry-point group ``modarm.estimators``, base :class:`Estimator`)
is given the :class:`~modarm.control.model.ControlModel` once and, at every control
tick, the latest reading of each sensor and the valve commands in force; it returns an
:class:`Estimate`.  Built-ins:

* ``energy``: the state is an equilibrium of the model's energy under the sensed
  pressures and an unknown tip load θ (the torque about the axis, and the axial force
  when asked for), and θ is the load whose equilibrium best explains the sensors:
  minimise ½ Σ ((h(x) − y)/σ)² + ½ (θ − θ̂)ᵀ P⁻¹ (θ − θ̂) subject to ∇ₓU(x; p, θ) = 0.
  (The energy cannot be minimised over θ itself: it is linear in a dead load, so the
  load enters through the equilibrium it makes.)  A warm-started Gauss–Newton on the
  compiled energy's gradient and Hessian: each iteration linearises the equilibrium,
  x(δθ) = x − H⁻¹(∇U + B δθ) with B = ∂∇U/∂θ (exact: U is linear in θ), and solves the
  weighted least squares in δθ.  The covariance of θ is (AᵀWA + P⁻¹)⁻¹ with
  A = J_h H⁻¹ B (the Hessian's compliance seen by the sensors), that of x is
  H⁻¹B Σ_θ BᵀH⁻¹.  The filter over time is the prior (θ̂, P): the last estimate, its
  covariance grown by a random walk of the load (``load_rate_nmm``), an iterated
  Kalman filter.  The reported state is the equilibrium under the filtered load, so
  the sensors' noise is filtered through the model.
* ``truth``: the simulated plant's own state and load (simulation only; for comparison).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import ClassVar, Literal, Mapping

import numpy as np

from ..errors import ConfigError
from ..physics.newton import solve as equilibrium
from ..plugins import Kind, load
from .model import ControlModel, QuantityValues
from .sensors import Reading

ESTIMATORS = Kind("modarm.estimators", "estimator", "modarm.control.estimators.Estimator")


@dataclass(frozen=True)
class Estimate:
    """One estimate of the arm.

    Attributes
    ----------
    t_s : float, s
    x : (n,) ndarray or None
        The model's coordinates.
    quantities : dict of str -> float
        Every controlled quantity (:mod:`modarm.control.model`) at ``x``.
    torque_nmm, force_n : float
        The estimated tip load (N·mm about the axis, N along it).
    torque_std_nmm : float
        Its standard deviation (NaN where not estimated).
    residual : float
        RMS of the sensors' residuals in their standard deviations.
    converged : bool
    iterations : int
    """

    t_s: float
    x: np.ndarray | None
    quantities: dict
    torque_nmm: float = 0.0
    force_n: float = 0.0
    torque_std_nmm: float = math.nan
    residual: float = 0.0
    converged: bool = True
    iterations: int = 0


class Estimator:
    """Base class of an estimator (register it under ``modarm.estimators``)."""

    name: ClassVar[str] = ""
    Params: ClassVar[type]

    def __init__(self, params=None) -> None:
        self.params = params if params is not None else self.Params()

    def start(self, model: ControlModel, truth=None) -> None:
        """Before the run: the model (and, for ``truth``, the plant's state source)."""
        self.model = model

    def update(self, t_s: float, latest: Mapping[str, Reading],
               commanded_mpa: Mapping[str, float]) -> Estimate:
        raise NotImplementedError


@dataclass(frozen=True)
class EnergyParams:
    #: the unknown tip loads: ``torque`` (about the axis), ``force`` (along it)
    loads: list[Literal["torque", "force"]] = field(default_factory=lambda: ["torque"])
    #: prior standard deviation of the torque before any reading, N·mm
    torque_std_nmm: float = 1000.0
    #: ... of the force, N
    force_std_n: float = 10.0
    #: how fast the load may wander (a random walk): standard deviation per √s, N·mm
    #: (the force's: this over 100 mm, N)
    load_rate_nmm: float = 7.0
    #: Gauss–Newton iterations per update, at most
    max_iter: int = 8
    #: the smallest standard deviation a residual is weighted by, in the sensor's units
    #: (deg, mm): the quasi-static model's own error while the arm swings (an
    #: assumption, from the cap opener's ringing of a few degrees in --dynamics)
    noise_floor: float = 2.0
    #: a reading older on arrival than its sensor's latency and one of its periods by more
    #: than this is dropped and counted, never used (a slow link, a backed-up port), ms
    max_late_ms: float = 10.0

    def __validate__(self, ctx):
        if not (math.isfinite(self.max_late_ms) and self.max_late_ms >= 0):
            ctx.error("max_late_ms", f"must be >= 0, got {self.max_late_ms}")
        if not self.loads or len(set(self.loads)) != len(self.loads):
            ctx.error("loads", "name torque and/or force, each once")
        for name in ("torque_std_nmm", "force_std_n", "load_rate_nmm", "noise_floor"):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) > 0):
                ctx.error(name, f"must be > 0, got {getattr(self, name)}")
        if not 1 <= self.max_iter <= 100:
            ctx.error("max_iter", f"must be in 1 .. 100, got {self.max_iter}")


class EnergyEstimator(Estimator):
    """State and tip load from the model's energy and the sensors (module docstring)."""

    name = "energy"
    Params = EnergyParams

    def start(self, model: ControlModel, truth=None) -> None:
        self.model = model
        arm = model.arm
        self.problem = arm.model.problem
        self.engine = self.problem.engine
        self.scale = np.asarray(self.problem.scale, float)
        self.x = np.array(_rest_x(arm), float)
        cols = {"torque": model.d_torque, "force": model.d_force}
        self.D = np.column_stack([cols[k] for k in self.params.loads])
        std = {"torque": self.params.torque_std_nmm, "force": self.params.force_std_n}
        self.theta = np.zeros(len(self.params.loads))
        self.P = np.diag([std[k] ** 2 for k in self.params.loads])
        rate = {"torque": self.params.load_rate_nmm, "force": self.params.load_rate_nmm / 100.0}
        self.Q = np.diag([rate[k] ** 2 for k in self.params.loads])
        self.t = None
        self._B, self._B_x = None, None
        self.fitted = [s for s in model.sensors if s.depends_on_state and s.fitted]
        self.pressure_of = {s.params.valve: s.name for s in model.sensors
                            if s.type_name == "pressure"}

    def _pressures(self, latest, commanded) -> dict[str, float]:
        out = {}
        for v in self.model.spec:
            r = latest.get(self.pressure_of.get(v, ""))
            p = r.value[0] if r is not None else commanded.get(v, 0.0)
            out[v] = min(max(float(p), 0.0), self.model.limit(v))
        return out

    def update(self, t_s, latest, commanded_mpa) -> Estimate:
        model, arm = self.model, self.model.arm
        if self.t is not None:
            self.P = self.P + self.Q * max(t_s - self.t, 0.0)
        self.t = t_s
        pressures = self._pressures(latest, commanded_mpa)
        p0 = model.params(pressures)
        ys, sig, rows = [], [], []
        for s in self.fitted:
            r = latest.get(s.name)
            if r is None:
                continue
            idx = list(s.fitted)
            ys.append(np.asarray(r.value, float)[idx])
            sig.append(np.full(len(idx), max(s.params.noise, self.params.noise_floor)))
            rows.append((s, idx))
        y = np.concatenate(ys) if ys else np.zeros(0)
        w = 1.0 / np.concatenate(sig) ** 2 if sig else np.zeros(0)
        theta_prior, P_inv = self.theta.copy(), _inv(self.P)
        x, theta = self.x.copy(), self.theta.copy()
        converged, it, cov = False, 0, self.P
        B = self._B
        for it in range(1, self.params.max_iter + 1):
            p = p0 + self.D @ theta
            _, g, H = self.engine.evaluate(x, p)
            if B is None or float(np.max(np.abs(x - self._B_x) / self.scale)) > 0.02:
                # ∂∇U/∂θ at x: exact (U is linear in a dead load); it changes slowly with
                # x (not at all for a C3 torque), so it is kept until x moves: the answer
                # is where ∇U = 0, evaluated exactly at every iteration, whatever B is
                B = np.column_stack([self.engine.evaluate(x, p + self.D[:, j])[1] - g
                                     for j in range(len(theta))])
                self._B, self._B_x = B, x.copy()
            try:
                L = np.linalg.cholesky(H)
            except np.linalg.LinAlgError:
                # off the stable branch (a poor start, a big change): back to the model's
                # equilibrium under the current load first, then on with the fit
                eq = equilibrium(self.problem, x, p, escape_saddle=True)
                if not eq.ok:
                    break          # no stable state: no estimate this tick
                x = np.asarray(eq.x, float)
                _, g, H = self.engine.evaluate(x, p)
                B = np.column_stack([self.engine.evaluate(x, p + self.D[:, j])[1] - g
                                     for j in range(len(theta))])
                try:
                    L = np.linalg.cholesky(H)
                except np.linalg.LinAlgError:
                    break
            # L proves the Hessian positive definite; one LU call solves for both
            X = np.linalg.solve(H, np.column_stack((g, B)))
            u, V = X[:, 0], X[:, 1:]
            if len(y):
                h, J = self._predict(rows, x, pressures)
                A = J @ V
                r0 = h - y - J @ u
                N = A.T @ (w[:, None] * A) + P_inv
                rhs = A.T @ (w * r0) - P_inv @ (theta - theta_prior)
            else:
                N, rhs = P_inv, -P_inv @ (theta - theta_prior)
            cov = _inv(N)
            d_theta = cov @ rhs
            dx = -u - V @ d_theta
            step = float(np.max(np.abs(dx / self.scale)))
            if step > 0.3:                     # a poor start must not fly off
                dx *= 0.3 / step
                d_theta *= 0.3 / step
            x, theta = x + dx, theta + d_theta
            if step < 1e-5 and float(np.max(np.abs(d_theta))) < 1e-4 * (1 + float(np.max(np.abs(theta)))):
                converged = True
                break
        residual = 0.0
        if converged or it == self.params.max_iter:
            # a finite iterate near the solution still moves the filter on
            finite = bool(np.all(np.isfinite(x)) and np.all(np.isfinite(theta)))
            converged = converged and finite
            if finite:
                self.x, self.theta, self.P = x, theta, 0.5 * (cov + cov.T)
                if len(y):
                    h, _ = self._predict(rows, x, pressures, jacobian=False)
                    residual = float(math.sqrt(np.mean((h - y) ** 2 * w)))
        q = QuantityValues(model.quantities, self.x.copy())
        loads = dict(zip(self.params.loads, self.theta))
        std = math.sqrt(self.P[0, 0]) if "torque" in loads else math.nan
        return Estimate(t_s, q._x, q, float(loads.get("torque", 0.0)),
                        float(loads.get("force", 0.0)), std, residual, converged, it)

    def _predict(self, rows, x, pressures, jacobian: bool = True):
        arm = self.model.arm
        hs, Js = [], []
        for s, idx in rows:
            hs.append(s.measure(arm, x, pressures)[idx])
            if jacobian:
                Js.append(s.jacobian(arm, x, pressures, idx, self.scale))
        return np.concatenate(hs), (np.vstack(Js) if jacobian else None)


def _inv(M: np.ndarray) -> np.ndarray:
    """The inverse of a small symmetric positive definite matrix (one or two loads)."""
    if M.shape == (1, 1):
        return np.array([[1.0 / M[0, 0]]])
    return np.linalg.inv(M)


def _rest_x(arm) -> np.ndarray:
    from ..arm.statics import resting
    return resting(arm).x


@dataclass(frozen=True)
class TruthParams:
    #: as the energy estimator's (readings are checked though this one ignores them), ms
    max_late_ms: float = 10.0


class TruthEstimator(Estimator):
    """The simulated plant's own state (simulation only: a reference to compare with)."""

    name = "truth"
    Params = TruthParams

    def start(self, model: ControlModel, truth=None) -> None:
        if truth is None:
            raise ConfigError("the truth estimator needs the simulated plant (backend sim)")
        self.model, self.truth = model, truth

    def update(self, t_s, latest, commanded_mpa) -> Estimate:
        q, torque, force = self.truth()
        return Estimate(t_s, None, q, torque, force, 0.0, 0.0, True, 0)


def load_estimator(name: str) -> type[Estimator]:
    """The estimator class registered as ``name`` (``modarm.estimators``)."""
    return load(ESTIMATORS, name, Estimator)


__all__ = ["ESTIMATORS", "Estimate", "Estimator", "EnergyEstimator", "EnergyParams",
           "TruthEstimator", "load_estimator"]
