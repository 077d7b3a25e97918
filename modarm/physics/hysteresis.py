"""Thread hysteresis: the loading curve while a thread lengthens, the unloading one while it
shortens, every state a verified minimum of an energy.

The scheme (a "stop" operator between two envelope curves).  Each thread carries a
history: its *anchor*, the normalised length λ_a and tension f_a at the last accepted
state.  From there its tension law is

    f(λ) = clamp(f_a + K (λ − λ_a),  f_u(λ),  f_l(λ))

with f_l, f_u the fitted loading and unloading curves and K the *reversal stiffness*
(N per unit normalised length, an assumption: how steeply a real thread leaves one
curve for the other when it turns; K exceeds both curves' slopes, so the law is
increasing and the two crossings λ_dn ≤ λ_a ≤ λ_up are unique).  Lengthening from the
anchor the tension rises along K until it meets the loading curve and follows it;
shortening, it drops along K to the unloading curve and follows that.  For a fixed
anchor the law is a continuous increasing function of λ, its energy (the exact integral)
convex in λ, so every quasi-static step is an ordinary equilibrium of a smooth-enough
energy, found and verified (gradient, positive-definite Hessian) by the usual solver.
After each accepted state the anchors move to it (:meth:`ThreadHistory.advance`): the
tension there is unchanged, so the state stays an equilibrium of the new energy, and
the scheme does not depend on the step size as long as no thread turns within a step (a
step within one regime lands on the same line or curve; a thread that lengthens and
shortens again inside one step is seen as doing only the net move: 4× finer steps change
ψ by < 0.01° on the default sweep).  A thread on the loading curve that keeps lengthening follows exactly
the non-hysteretic loading law.

The gap between the curves is a law parameter: the unloading curve used is
``f_u,h = f_l − h (f_l − f_u)`` with ``f_u`` the table's unloading fit and ``h`` the
*hysteresis scale* (``thread.hysteresis_scale``, 1 = the table as measured, 0 = no
hysteresis): a calibration's knob, like the reversal stiffness K.

In the C3 model the three threads of an orbit share their history (they have equal
lengths), so a module has 8 anchors; the history block of the parameter vector holds
(λ_a, f_a, λ_dn, λ_up, K, h) per orbit, the crossings computed here numerically.  K and h
are parameters, not constants of the compiled graph, so a calibration moves them without
compiling anything.
"""
from __future__ import annotations

import numpy as np

from .materials import RubberThread, ThreadFit

#: history entries per thread orbit in the parameter vector: λ_a, f_a, λ_dn, λ_up, K, h
PER_ORBIT = 6
#: the three regimes of the law (:meth:`ThreadHistory.regime`)
LOADING, LINE, UNLOADING = 0, 1, 2


def unloading_energy(fit_l: ThreadFit, fit_u: ThreadFit, h, lam):
    """∫ f_u,h dλ (per unit natural length) of the unloading curve with hysteresis scale
    ``h`` (floats or symbols)."""
    e_l = fit_l.energy(lam, 1.0)
    return e_l - h * (e_l - fit_u.energy(lam, 1.0))


def unloading_load(fit_l: ThreadFit, fit_u: ThreadFit, h, lam):
    """f_u,h(λ) = f_l − h (f_l − f_u)."""
    f_l = fit_l.load(lam)
    return f_l - h * (f_l - fit_u.load(lam))


def law_energy(fit_l: ThreadFit, fit_u: ThreadFit, lam, anchor):
    """∫ f dλ from λ_a (per unit natural length) of the hysteretic law, symbolic or
    numeric in ``lam``; ``anchor`` = (λ_a, f_a, λ_dn, λ_up, K, h) floats or symbols."""
    import casadi as ca
    la, fa, ldn, lup, K, h = anchor

    def line(x):
        d = x - la
        return fa * d + 0.5 * K * d * d
    up = line(lup) + fit_l.energy(lam, 1.0) - fit_l.energy(lup, 1.0)
    dn = line(ldn) + unloading_energy(fit_l, fit_u, h, lam) - unloading_energy(fit_l, fit_u, h, ldn)
    return ca.if_else(lam >= lup, up, ca.if_else(lam <= ldn, dn, line(lam)))


def tension(fit_l: ThreadFit, fit_u: ThreadFit, K, lam, la, fa, h=1.0) -> np.ndarray:
    """The law's tension at ``lam`` (numpy; K and h scalars or per-thread arrays)."""
    return np.clip(fa + K * (lam - la), unloading_load(fit_l, fit_u, h, lam), fit_l.load(lam))


def _slope(fit: ThreadFit, lam) -> np.ndarray:
    """d load / dλ of a fitted curve (numpy), 0 where slack."""
    lam = np.asarray(lam, float)
    x = (lam - 1.0) / fit.scale
    acc = np.zeros_like(x)
    for k, c in reversed(list(enumerate(fit.coefficients, start=1))):
        acc = acc * np.clip(x, 0.0, 1.0) + k * c
    # acc = Σ k c_k x^(k-1) evaluated by Horner in x (clipped to the fitted range)
    inside = np.where(x <= 0, 0.0, acc) / fit.scale
    return np.where(x <= 1, inside, fit._slope_at_end() / fit.scale)


def crossings(fit_l: ThreadFit, fit_u: ThreadFit, K, la, fa, h=1.0) -> tuple[np.ndarray, np.ndarray]:
    """λ_dn ≤ λ_a ≤ λ_up where the line f_a + K (λ − λ_a) meets the unloading curve
    (hysteresis scale ``h``) below and the loading curve above: safeguarded Newton (the
    line is steeper than either curve, so each difference is increasing and its root
    unique), to 1e-12 N of tension.  K and h scalars or per-thread arrays."""
    la, fa = np.asarray(la, float), np.asarray(fa, float)
    K, h = np.broadcast_to(np.asarray(K, float), la.shape), np.broadcast_to(np.asarray(h, float), la.shape)
    span = 1.0 + np.maximum(fa, 0) / K

    tol = 1e-12 * np.maximum(1.0, np.abs(fa))     # N: the tension's own rounding

    def solve(load, slope, lo, hi):
        lo, hi = lo.copy(), hi.copy()
        x = np.clip(la, lo, hi)
        done = np.zeros(x.shape, bool)
        for _ in range(80):
            g = fa + K * (x - la) - load(x)
            done |= np.abs(g) <= tol
            if done.all():
                break
            neg = g < 0
            lo, hi = np.where(neg, x, lo), np.where(neg, hi, x)
            x_new = x - g / (K - slope(x))
            # outside the bracket (or a flat derivative): bisect instead
            bad = ~np.isfinite(x_new) | (x_new < lo) | (x_new > hi)
            x = np.where(done, x, np.where(bad, 0.5 * (lo + hi), x_new))
        return x
    # above: g = line − f_l increases (K > slope), g(λ_a) ≤ 0
    lup = solve(fit_l.load, lambda x: _slope(fit_l, x), la, la + span)
    # below: line − f_u,h, increasing, ≥ 0 at λ_a

    def slope_u(x):
        s_l = _slope(fit_l, x)
        return s_l - h * (s_l - _slope(fit_u, x))
    ldn = solve(lambda x: unloading_load(fit_l, fit_u, h, x), slope_u, la - span, la)
    return ldn, lup


class ThreadHistory:
    """The history of a hysteretic module's threads along a quasi-static path.

    Parameters
    ----------
    model : C3Model
        With hysteretic materials (``model.hysteretic``).
    q0 : ndarray, optional
        The state the threads were last loaded to (default the rest shape: every thread
        on its loading curve at its rest stretch).

    Use ``p = history.params(p)`` before each solve and ``history.advance(q, p)`` after
    each accepted state.
    """

    def __init__(self, model, q0=None):
        self.model = model
        th: RubberThread = model.materials.thread
        self.fit_l, self.fit_u, self.K, self.h = th.fit, th.unloading, th.reversal_n, th.hysteresis_scale
        q0 = model.rest.q if q0 is None else q0
        lam = self._stretch(q0, model.default_params)
        self.la = lam
        self.fa = self.fit_l.load(lam)
        self._update()

    def _stretch(self, q, p) -> np.ndarray:
        law = self.model.law_values(np.asarray(p, float))
        return self.model.thread_orbit_lengths(q) / float(law.natural_length)

    def _update(self):
        self.ldn, self.lup = crossings(self.fit_l, self.fit_u, self.K, self.la, self.fa, self.h)

    def block(self) -> np.ndarray:
        n = len(self.la)
        return np.column_stack([self.la, self.fa, self.ldn, self.lup, np.full(n, self.K),
                                np.full(n, self.h)]).ravel()

    def params(self, p: np.ndarray) -> np.ndarray:
        out = np.array(p, float)
        out[self.model.layout.slices["history"]] = self.block()
        return out

    def advance(self, q, p) -> None:
        """Move the anchors to the accepted state ``q`` (tension there unchanged)."""
        lam = self._stretch(q, p)
        self.fa = tension(self.fit_l, self.fit_u, self.K, lam, self.la, self.fa, self.h)
        self.la = lam
        self._update()

    def regime(self, q, p) -> np.ndarray:
        """(8,) int: where each orbit's tension is at ``q`` under the current anchors:
        :data:`LOADING` (on the loading curve), :data:`LINE` (between the curves, on
        the reversal line) or :data:`UNLOADING` (on the unloading curve)."""
        lam = self._stretch(q, p)
        return np.where(lam >= self.lup, LOADING, np.where(lam <= self.ldn, UNLOADING, LINE))

    def on_loading_curve(self) -> np.ndarray:
        """(8,) bool: which orbits are on their loading curve (tension f_l)."""
        return np.isclose(self.fa, self.fit_l.load(self.la), rtol=0, atol=1e-9)


def history_for(model) -> ThreadHistory | None:
    """A fresh history for a hysteretic model, None for one without hysteresis."""
    return ThreadHistory(model) if getattr(model, "hysteretic", False) else None


__all__ = ["ThreadHistory", "history_for", "law_energy", "tension", "crossings", "PER_ORBIT",
           "unloading_load", "unloading_energy", "LOADING", "LINE", "UNLOADING"]
