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

In the C3 model the three threads of an orbit share their history (they have equal
lengths), so a module has 8 anchors; the history block of the parameter vector holds
(λ_a, f_a, λ_dn, λ_up) per orbit, the crossings computed here numerically.
"""
from __future__ import annotations

import numpy as np

from .materials import RubberThread, ThreadFit

#: history entries per thread orbit in the parameter vector
PER_ORBIT = 4


def law_energy(fit_l: ThreadFit, fit_u: ThreadFit, K: float, lam, anchor):
    """∫ f dλ from λ_a (per unit natural length) of the hysteretic law, symbolic or
    numeric in ``lam``; ``anchor`` = (λ_a, f_a, λ_dn, λ_up) floats or symbols."""
    import casadi as ca
    la, fa, ldn, lup = anchor

    def line(x):
        d = x - la
        return fa * d + 0.5 * K * d * d
    up = line(lup) + fit_l.energy(lam, 1.0) - fit_l.energy(lup, 1.0)
    dn = line(ldn) + fit_u.energy(lam, 1.0) - fit_u.energy(ldn, 1.0)
    return ca.if_else(lam >= lup, up, ca.if_else(lam <= ldn, dn, line(lam)))


def tension(fit_l: ThreadFit, fit_u: ThreadFit, K: float, lam, la, fa) -> np.ndarray:
    """The law's tension at ``lam`` (numpy)."""
    return np.clip(fa + K * (lam - la), fit_u.load(lam), fit_l.load(lam))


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


def crossings(fit_l: ThreadFit, fit_u: ThreadFit, K: float, la, fa) -> tuple[np.ndarray, np.ndarray]:
    """λ_dn ≤ λ_a ≤ λ_up where the line f_a + K (λ − λ_a) meets the unloading curve below
    and the loading curve above: safeguarded Newton (the line is steeper than either
    curve, so each difference is increasing and its root unique), to 1e-12 N of tension."""
    la, fa = np.asarray(la, float), np.asarray(fa, float)
    span = 1.0 + np.maximum(fa, 0) / K

    tol = 1e-12 * np.maximum(1.0, np.abs(fa))     # N: the tension's own rounding

    def solve(fit, lo, hi):
        lo, hi = lo.copy(), hi.copy()
        x = np.clip(la, lo, hi)
        done = np.zeros(x.shape, bool)
        for _ in range(80):
            g = fa + K * (x - la) - fit.load(x)
            done |= np.abs(g) <= tol
            if done.all():
                break
            neg = g < 0
            lo, hi = np.where(neg, x, lo), np.where(neg, hi, x)
            x_new = x - g / (K - _slope(fit, x))
            # outside the bracket (or a flat derivative): bisect instead
            bad = ~np.isfinite(x_new) | (x_new < lo) | (x_new > hi)
            x = np.where(done, x, np.where(bad, 0.5 * (lo + hi), x_new))
        return x
    # above: g = line − f_l increases (K > slope), g(λ_a) ≤ 0
    lup = solve(fit_l, la, la + span)
    # below: line − f_u, increasing, ≥ 0 at λ_a
    ldn = solve(fit_u, la - span, la)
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
        self.fit_l, self.fit_u, self.K = th.fit, th.unloading, th.reversal_n
        q0 = model.rest.q if q0 is None else q0
        lam = self._stretch(q0, model.default_params)
        self.la = lam
        self.fa = self.fit_l.load(lam)
        self._update()

    def _stretch(self, q, p) -> np.ndarray:
        law = self.model.law_values(np.asarray(p, float))
        return self.model.thread_orbit_lengths(q) / float(law.natural_length)

    def _update(self):
        self.ldn, self.lup = crossings(self.fit_l, self.fit_u, self.K, self.la, self.fa)

    def block(self) -> np.ndarray:
        return np.column_stack([self.la, self.fa, self.ldn, self.lup]).ravel()

    def params(self, p: np.ndarray) -> np.ndarray:
        out = np.array(p, float)
        out[self.model.layout.slices["history"]] = self.block()
        return out

    def advance(self, q, p) -> None:
        """Move the anchors to the accepted state ``q`` (tension there unchanged)."""
        lam = self._stretch(q, p)
        self.fa = tension(self.fit_l, self.fit_u, self.K, lam, self.la, self.fa)
        self.la = lam
        self._update()

    def on_loading_curve(self) -> np.ndarray:
        """(8,) bool: which orbits are on their loading curve (tension f_l)."""
        return np.isclose(self.fa, self.fit_l.load(self.la), rtol=0, atol=1e-9)


def history_for(model) -> ThreadHistory | None:
    """A fresh history for a hysteretic model, None for one without hysteresis."""
    return ThreadHistory(model) if getattr(model, "hysteretic", False) else None


__all__ = ["ThreadHistory", "history_for", "law_energy", "tension", "crossings", "PER_ORBIT"]
