"""An arm as one energy: compiled pieces joined by affine maps, frozen once.

A *piece* is a compiled Function (q, p) -> (U, ∇U, ∇²U) of its own coordinates and
parameters: a module's energy, or an arm-level term (gravity along the chain, the
payload, the tip wrench, contact between neighbouring modules).  Its coordinates are
an affine function of the arm's coordinate vector x (shared triangles, clamped ones,
coordinates eliminated by a constraint) and its parameters an affine function of the
arm's parameter vector.  The arm's energy is the sum of its pieces, so

* the numeric evaluator (Newton's) gathers every piece's inputs with one indexed
  operation, calls the compiled pieces, and scatters gradients and Hessians with one
  ``bincount`` each (no term is coded twice: the pieces *are* the terms);
* the symbolic energy (IPOPT's fallback, tests) composes the same pieces' Functions.

Which pieces and maps an arm has is decided by its model family (``c3/arm.py``,
``full3d/arm.py``); :class:`ArmModel` is what both return and what the statics use.
"""
from __future__ import annotations

import functools
from dataclasses import dataclass, field
from typing import Callable, Mapping, Sequence

import casadi as ca
import numpy as np

from .engine import Buffered, EngineOptions
from .engine.protocol import StepSettings
from .newton import GRAD_TOL, Problem
from .protocol import ParamLayout


@dataclass(frozen=True)
class ModuleSlot:
    """One module of an arm as an assembler sees it."""

    name: str
    model: object                    # a ModuleModel of the assembler's family
    mass_kg: float
    groups: tuple[str, ...]          # this module's valve-group names
    extra_names: tuple[str, ...]     # its extra-term parameter names


def arm_layout(group_names: Sequence[str], extra_names: Sequence[str], n_history: int = 0) -> ParamLayout:
    """The arm parameter vector, the same for every model family: pressures by
    ``module.group`` (MPa), extra parameters by ``module.name``, gravity (3, m/s², base
    frame), the tip force (3, N) and couple (3, N·mm), the hold spring on the tip's
    rotation (N·mm/rad, and its angle, rad), a lateral hold on the arm axis (N/mm) and the
    reference angle the tip rotation is unwrapped about (rad).  ``torque`` is a couple
    (3, N·mm); ``axis_torque`` (N·mm) turns the tip about the fixed arm axis (the scalar
    ``--torque``; in the C3 model the two are the same thing).  ``history`` holds the
    thread anchors of hysteretic modules (:mod:`modarm.physics.hysteresis`): state of the
    path, not a load, moved by the statics after every accepted state."""
    return ParamLayout([("pressure", len(group_names)), ("extra", len(extra_names)),
                        ("gravity", 3), ("force", 3), ("torque", 3), ("axis_torque", 1),
                        ("hold_stiffness", 1), ("hold_angle", 1), ("hold_lateral", 1),
                        ("rotation_ref", 1), ("history", n_history)])


@dataclass(frozen=True, eq=False)
class AffineMap:
    """y = A x + c, with A stored as (row, col, coef) triples.

    Attributes
    ----------
    size : int
        len(y).
    rows, cols : (k,) int
        Entries of A.
    coef : (k,) float
    const : (size,) float
    """

    size: int
    rows: np.ndarray
    cols: np.ndarray
    coef: np.ndarray
    const: np.ndarray

    @classmethod
    def build(cls, size: int, terms: Sequence[tuple[int, int, float]], const=None) -> "AffineMap":
        t = list(terms)
        return cls(size, np.array([r for r, _, _ in t], int), np.array([c for _, c, _ in t], int),
                   np.array([w for _, _, w in t], float),
                   np.zeros(size) if const is None else np.asarray(const, float).copy())

    def dense(self, n: int) -> np.ndarray:
        A = np.zeros((self.size, n))
        np.add.at(A, (self.rows, self.cols), self.coef)
        return A

    def __call__(self, x):
        """Numeric (ndarray) or symbolic (SX/MX column) application."""
        if not isinstance(x, (ca.SX, ca.MX)):
            x = np.asarray(x, float)
            pick = self.__dict__.get("_pick")
            if pick is None:
                # every row at most one entry (a module's coordinates and parameters): the
                # same numbers as A x + c for a finite x, without the dense product
                single = len(np.unique(self.rows)) == len(self.rows)
                pick = ((self.rows, self.cols, None if np.all(self.coef == 1.0) else self.coef)
                        if single else False)
                object.__setattr__(self, "_pick", pick)
            if pick and x.ndim == 1:
                rows, cols, coef = pick
                out = self.const.copy()
                out[rows] += x[cols] if coef is None else coef * x[cols]
                return out
            A = self.__dict__.get("_A")
            if A is None or A.shape[1] != len(x):
                A = self.dense(len(x))
                object.__setattr__(self, "_A", A)   # cached: a frozen map of fixed width
            return A @ x + self.const
        if isinstance(x, (ca.SX, ca.MX)):
            out = [float(c) for c in self.const]
            out = [ca.SX(c) if isinstance(x, ca.SX) else ca.MX(c) for c in out]
            for r, c, w in zip(self.rows, self.cols, self.coef):
                out[r] = out[r] + float(w) * x[int(c)]
            return ca.vertcat(*out) if out else (ca.SX(0, 1) if isinstance(x, ca.SX) else ca.MX(0, 1))


class _Gather:
    """y = A v + c for a sparse A given as (row, col, coef) triples, into a kept array.

    The rows that only select an entry of v (one unit weight, no constant) are copied;
    the others are summed with one ``bincount`` over their entries, in the given order.
    A 3D cap opener's strut pairs (1908 rows, 95 % of them selections): a tenth faster
    than one ``bincount`` (the same numbers but for the sign of a zero)."""

    def __init__(self, out: np.ndarray, rows, cols, coef, const):
        rows, cols = np.asarray(rows, int), np.asarray(cols, int)
        coef, const = np.asarray(coef, float), np.asarray(const, float)
        self.out = out          # written in place (compiled calls may be bound to it)
        per_row = np.bincount(rows, minlength=len(out))
        pick = (coef == 1.0) & (per_row[rows] == 1) & (const[rows] == 0.0)
        self._sel_rows, self._sel_cols = rows[pick], cols[pick]
        selected = np.zeros(len(out), bool)
        selected[self._sel_rows] = True
        self._rest = np.flatnonzero(~selected)          # summed rows (or constant only)
        slot = np.full(len(out), -1)
        slot[self._rest] = np.arange(len(self._rest))
        self._rest_slot, self._rest_cols = slot[rows[~pick]], cols[~pick]
        self._rest_coef, self._rest_const = coef[~pick], const[self._rest]
        #: every row a selection: one copy, nothing summed
        self.selection = not len(self._rest)

    def __call__(self, v: np.ndarray) -> np.ndarray:
        out = self.out
        out[self._sel_rows] = v[self._sel_cols]
        if not self.selection:
            out[self._rest] = self._rest_const + np.bincount(
                self._rest_slot, self._rest_coef * v[self._rest_cols], minlength=len(self._rest))
        return out


@dataclass(frozen=True, eq=False)
class Piece:
    """One compiled term of the arm's energy.

    Attributes
    ----------
    name : str
    fgh : casadi.Function
        (q, p) -> (U, ∇U, ∇²U), dense outputs.
    energy : callable
        () -> casadi.Function (q, p) -> U, symbolic (built on first use).
    coords : AffineMap
        Arm coordinates -> the piece's q.
    params : AffineMap
        Arm parameters -> the piece's p.
    gate : int, casadi.Function or None
        Where the piece's energy is exactly zero (strut contact far from any contact) it
        need not be evaluated: an int names an earlier piece whose Function's 4th output
        (a scalar) is > 0 where this piece is not zero; a Function (q, p) -> scalar of the
        piece's own inputs says the same (a cheap distance test).
    hessian : tuple of int or None
        The entries of q the Hessian can couple: outside these rows and columns its
        ∇²U is zero for every input (a term linear in the other entries), and is neither
        scattered nor in the arm's envelope.  None: all of q.  tests/test_banded.py
        holds every declaration to CasADi's own sparsity of the piece's energy.
    """

    name: str
    fgh: ca.Function
    energy: Callable[[], ca.Function]
    coords: AffineMap
    params: AffineMap
    gate: "int | ca.Function | None" = None
    hessian: "tuple[int, ...] | None" = None

    def hessian_entries(self) -> np.ndarray:
        """Indices into ``coords``' entries (rows, cols, coef) whose q entry the Hessian
        can couple: all of them without a ``hessian`` declaration."""
        rows = np.asarray(self.coords.rows)
        if self.hessian is None:
            return np.arange(len(rows))
        return np.flatnonzero(np.isin(rows, np.asarray(self.hessian, int)))


@dataclass(frozen=True, eq=False)
class PairSet:
    """Strut contact of many pairs of struts, each pair evaluated only where it is within
    the contact distance (most states: none), through one small compiled function of the
    pair's 12 coordinates (each strut an end point and a direction, as in the 3D model).

    Attributes
    ----------
    name : str
    maps : tuple of AffineMap
        Arm coordinates -> each pair's (p_a, v_a, p_b, v_b), 12 numbers.
    lengths : (n_pairs, 2) ndarray
        The two struts' lengths, mm.
    params : AffineMap
        Arm parameters -> (contact_mm, contact_stiffness).
    """

    name: str
    maps: tuple
    lengths: np.ndarray
    params: AffineMap


@functools.lru_cache(maxsize=4)
def _pair_functions(engine: EngineOptions | None = None):
    """The compiled contact penalty of one strut pair and the distance of many (mapped)."""
    from . import contact
    from .engine import cache_key, compiled
    z = ca.SX.sym("z", 12)
    pp = ca.SX.sym("pp", 4)                     # La, Lb, contact_mm, contact_stiffness

    def ends(pa, va, L):
        return pa.T, (pa + L * va / ca.norm_2(va)).T
    a0, a1 = ends(z[0:3], z[3:6], pp[0])
    b0, b1 = ends(z[6:9], z[9:12], pp[1])
    d = contact.segment_distance_sx(a0, a1, b0, b1)
    U = contact.penalty(d, pp[2], pp[3])
    key = cache_key("strut-pair-contact")
    fgh = compiled("pair_contact_fgh", key, lambda: ca.Function(
        "pair_contact_fgh", [z, pp], [U, ca.densify(ca.gradient(U, z)), ca.densify(ca.hessian(U, z)[0])]),
        engine=engine)
    dist_sx = ca.Function("pair_distance", [z, pp[:2]], [d])
    dist = compiled("pair_distance", key, lambda: dist_sx, engine=engine)
    return ca.Function("pair_contact_U", [z, pp], [U]), fgh, dist, dist_sx


@functools.lru_cache(maxsize=16)
def _pair_distances(k: int, engine: EngineOptions | None = None) -> ca.Function:
    """The distances of ``k`` strut pairs in one compiled call: the pair's SX distance
    mapped serially, so that the generated C loops over the pairs (the map of the compiled
    one-pair Function costs CasADi's call overhead per pair: 159 pairs of a 3D cap opener
    took two to three times as long that way, the same numbers bit for bit)."""
    from .engine import cache_key, compiled
    dist_sx = _pair_functions(engine)[3]    # outside the build: no compilation inside another
    name = f"pair_distances_{k}"
    return compiled(name, cache_key("strut-pair-distances", k),
                    lambda: dist_sx.map(name, "serial", k, [], []), engine=engine)


class _PairSetEvaluator:
    """Distances of every pair in one mapped call; the penalty of the pairs within the
    contact distance in one mapped call too, scattered at once.  A 3D arm has most of the
    time 6 or 12 pairs in contact (measured on the cap opening), which pair by pair cost
    a Python call each; the active set seldom changes between Newton steps, so its
    scatter indices are kept."""

    PLANS = 64     # active sets whose scatter indices are kept

    def __init__(self, ps: PairSet, n: int, n_params: int, engine: EngineOptions | None = None):
        self.ps, self.n, self.engine_options = ps, n, engine
        k = len(ps.maps)
        self.k = k
        self.A = np.vstack([m.dense(n) for m in ps.maps]) if k else np.zeros((0, n))
        self.c = np.concatenate([m.const for m in ps.maps]) if k else np.zeros(0)
        # the same map as a gather (a few entries per row: far cheaper than A @ x)
        self._gather = _Gather(np.zeros(12 * k),
                               np.concatenate([m.rows + 12 * j for j, m in enumerate(ps.maps)]) if k else [],
                               np.concatenate([m.cols for m in ps.maps]) if k else [],
                               np.concatenate([m.coef for m in ps.maps]) if k else [], self.c)
        self.P = ps.params.dense(n_params)
        self.Pc = ps.params.const
        width = max(k, 1)          # fixed for the arm: mapped over exactly its pairs
        self._dist = Buffered(_pair_distances(width, engine) if width > 1 else _pair_functions(engine)[2])
        #: one pair's (U, ∇U, ∇²U): what the mapped calls map (and the native kernel calls)
        self.pair_fgh = _pair_functions(engine)[1]
        self.width = width
        self._dist.inputs[1].reshape(width, 2)[:k] = ps.lengths
        # per pair: its gradient and Hessian entries scattered into the arm's (bincount)
        self._scatter = []
        for m in ps.maps:
            r, c, w = m.rows, m.cols, m.coef
            ri, rj = np.meshgrid(np.arange(len(r)), np.arange(len(r)), indexing="ij")
            ri, rj = ri.ravel(), rj.ravel()
            self._scatter.append((r, c, w, r[ri] * 12 + r[rj], c[ri] * n + c[rj], w[ri] * w[rj]))
        self.last_active: list[int] = []
        self._maps: dict[int, Buffered] = {}
        self._plans: dict[bytes, tuple] = {}

    def _mapped(self, m: int) -> Buffered:
        """The pair penalty mapped over exactly ``m`` pairs (each width built once: a
        few dozen at most, and padding would cost a pair's evaluation per slot)."""
        b = self._maps.get(m)
        if b is None:
            fgh = _pair_functions(self.engine_options)[1]
            b = self._maps[m] = Buffered(fgh.map(m) if m > 1 else fgh)
        return b

    def _plan(self, active: np.ndarray) -> tuple:
        """Scatter of the active pairs (slot i of the mapped call is pair active[i]):
        gradient (from, to, weight) and Hessian (from, to, weight), concatenated."""
        key = active.tobytes()
        plan = self._plans.get(key)
        if plan is None:
            parts = [self._scatter[j] for j in active]
            h_to = np.concatenate([ht for *_rest, ht, _ in parts])
            # the Hessian entries summed per distinct target (in the same order as a
            # bincount over all n² would), then added there: a few hundred sums, not n²
            targets, slot = np.unique(h_to, return_inverse=True)
            plan = (np.concatenate([r + 12 * i for i, (r, *_rest) in enumerate(parts)]),
                    np.concatenate([c for _, c, *_rest in parts]),
                    np.concatenate([w for _, _, w, *_rest in parts]),
                    np.concatenate([hs + 144 * i for i, (_, _, _, hs, _, _) in enumerate(parts)]),
                    targets, slot.ravel(), np.concatenate([hw for *_rest, hw in parts]))
            if len(self._plans) >= self.PLANS:
                self._plans.clear()
            self._plans[key] = plan
        return plan

    def __call__(self, x, p, G, H):
        k = self.k
        if not k:
            return 0.0
        dc, kc = self.P @ p + self.Pc
        if not kc > 0:
            self.last_active = []
            return 0.0
        Z = self._gather(x).reshape(k, 12)
        self._dist.inputs[0].reshape(self.width, 12)[:k] = Z
        D = self._dist()[0][:k]
        active = np.flatnonzero(D < dc)
        self.last_active = active.tolist()
        m = len(active)
        if not m:
            return 0.0
        b = self._mapped(m)
        pin = b.inputs[1].reshape(m, 4)
        b.inputs[0].reshape(m, 12)[:] = Z[active]
        pin[:, :2] = self.ps.lengths[active]
        pin[:, 2], pin[:, 3] = dc, kc
        Uz, gz, hz = b()
        g_from, g_to, g_w, h_from, targets, slot, h_w = self._plan(active)
        n = self.n
        G += np.bincount(g_to, g_w * gz[g_from], minlength=n)
        sums = np.bincount(slot, h_w * hz[h_from], minlength=len(targets))
        flat = H.reshape(-1)
        if np.shares_memory(flat, H):
            flat[targets] += sums
        else:
            H += np.bincount(targets, sums, minlength=n * n).reshape(n, n)
        U = 0.0
        for u in Uz.tolist():     # summed in turn, as pair by pair
            U += u
        return U

    def energy(self, x, p):
        f = _pair_functions(self.engine_options)[0]
        pc = ca.mtimes(ca.DM(self.P), p) + ca.DM(self.Pc)
        U = 0
        for j, m in enumerate(self.ps.maps):
            L = self.ps.lengths[j]
            U += f(m(x), ca.vertcat(float(L[0]), float(L[1]), pc[0], pc[1]))
        return U




class Assembly:
    """(x, p) -> (U, ∇U, ∇²U) of a sum of pieces; see the module docstring."""

    def __init__(self, pieces: Sequence[Piece], n: int, n_params: int,
                 pair_sets: Sequence[PairSet] = (), *, engine: EngineOptions | None = None):
        self.pieces, self.n, self.n_params = tuple(pieces), n, n_params
        #: how it is evaluated and solved (None: the process's defaults)
        self.options = engine
        self.pair_sets = [_PairSetEvaluator(ps, n, n_params, engine) for ps in pair_sets]
        sizes = [pc.coords.size for pc in self.pieces]
        offsets = np.concatenate([[0], np.cumsum(sizes)]).astype(int)
        self.Q = np.zeros(int(offsets[-1]))            # every piece's q, concatenated
        self._const = np.concatenate([pc.coords.const for pc in self.pieces]) if self.pieces else np.zeros(0)
        self.U = np.zeros(len(self.pieces))
        self.G = np.zeros(int(offsets[-1]))
        self.Hs = [np.zeros(s * s) for s in sizes]
        self._calls, self._bufs = [], []
        p_sizes = [pc.params.size for pc in self.pieces]
        p_off = np.concatenate([[0], np.cumsum(p_sizes)]).astype(int)
        self._P = np.zeros(int(p_off[-1]))             # every piece's p, concatenated
        # one affine map for all of them: P = M p + c (when p changes, once per solve), as
        # a gather of M's few entries (a dense product cost more on the C3 arm, every solve)
        pm = [pc.params for pc in self.pieces]
        self._params = _Gather(self._P,
                               np.concatenate([m.rows + o for m, o in zip(pm, p_off)]) if pm else [],
                               np.concatenate([m.cols for m in pm]) if pm else [],
                               np.concatenate([m.coef for m in pm]) if pm else [],
                               np.concatenate([m.const for m in pm]) if pm else np.zeros(0))
        self._gates: list[tuple] = []
        self._aux: dict[int, np.ndarray] = {}
        rows, cols, coef = [], [], []          # scatter of the pieces always evaluated
        g_rows, g_cols, g_coef = [], [], []    # gather of every piece's inputs
        h_sel, h_to, h_w = [], [], []
        h_base = 0
        self._H_all = np.zeros(int(sum(s * s for s in sizes)))
        self._offsets, self._sizes, self._p_off = offsets, sizes, p_off
        self._h_base = np.concatenate([[0], np.cumsum([s * s for s in sizes])]).astype(int)
        for k, pc in enumerate(self.pieces):
            o, s = int(offsets[k]), sizes[k]
            buf, call = pc.fgh.buffer()
            buf.set_arg(0, memoryview(self.Q[o:o + s]))
            buf.set_arg(1, memoryview(self._P[p_off[k]:p_off[k + 1]]))
            buf.set_res(0, memoryview(self.U[k:k + 1]))
            buf.set_res(1, memoryview(self.G[o:o + s]))
            buf.set_res(2, memoryview(self._H_all[h_base:h_base + s * s]))
            if pc.fgh.n_out() > 3:
                aux = self._aux[k] = np.zeros(pc.fgh.numel_out(3))
                buf.set_res(3, memoryview(aux))
            if pc.gate is None:
                self._calls.append(call)
            elif isinstance(pc.gate, ca.Function):
                gate = Buffered(pc.gate)   # reads the piece's own inputs from the shared arrays
                gate._buf.set_arg(0, memoryview(self.Q[o:o + s]))
                gate._buf.set_arg(1, memoryview(self._P[p_off[k]:p_off[k + 1]]))
                self._gates.append([k, gate, slice(o, o + s), slice(h_base, h_base + s * s), call, False])
            else:
                if pc.gate not in self._aux:
                    raise ValueError(f"piece {pc.name}: its gate piece {pc.gate} comes later or "
                                     f"has no gate output")
                self._gates.append([k, self._aux[pc.gate], slice(o, o + s),
                                    slice(h_base, h_base + s * s), call, False])
            self._bufs.append(buf)                    # they hold the memoryviews alive
            m = pc.coords
            r, c, w = m.rows, m.cols, m.coef
            # Hessian: every pair of entries of the map within this piece (of those its
            # Hessian can couple)
            hk = pc.hessian_entries()
            ri, rj = np.meshgrid(hk, hk, indexing="ij")
            ri, rj = ri.ravel(), rj.ravel()
            # the piece's Hessian is stored column-major; it is symmetric
            scatter = (r + o, c, w, h_base + r[ri] * s + r[rj], c[ri] * n + c[rj], w[ri] * w[rj])
            g_rows.append(r + o)
            g_cols.append(c)
            g_coef.append(w)
            if pc.gate is None:
                for acc, part in zip((rows, cols, coef, h_sel, h_to, h_w), scatter):
                    acc.append(part)
            else:   # scattered only when evaluated
                self._gates[-1].append(scatter)
            h_base += s * s
        cat = (lambda parts, dt: np.concatenate(parts).astype(dt) if parts else np.zeros(0, dt))
        self._rows, self._cols, self._coef = cat(rows, int), cat(cols, int), cat(coef, float)
        self._g_rows, self._g_cols, self._g_coef = cat(g_rows, int), cat(g_cols, int), cat(g_coef, float)
        self._h_sel, self._h_to, self._h_w = cat(h_sel, int), cat(h_to, int), cat(h_w, float)
        self._coords = _Gather(self.Q, self._g_rows, self._g_cols, self._g_coef, self._const)
        self._p_key: bytes | None = None
        self.calls = 0
        # the gates as the evaluation reads them: every distance-test Function called in
        # one loop, then each gated piece's test value read from its output array (the
        # Buffered wrapper, the tuple unpacking and an isinstance per gate per call cost
        # together a fifth of the C3 cap opener's evaluation)
        self._gate_calls = [g[1]._call for g in self._gates if isinstance(g[1], Buffered)]
        self._gate_plan = [(g[0], g[1].outputs[0] if isinstance(g[1], Buffered) else g[1], g[4])
                           for g in self._gates]
        # the scatter of the pieces always evaluated and of the gated ones that are, one
        # array each per set of evaluated gated pieces (a handful per run): one bincount
        # for the gradient and one for the Hessian whatever is in contact
        self._gate_scatter = [g[6] for g in self._gates]
        self._scatters: dict[tuple, tuple] = {}
        self._engine = None

    @property
    def engine(self):
        """The engine that computes this assembly's numbers
        (:func:`~modarm.physics.engine.native.engine_for`: the native kernel where every
        piece is compiled and the options allow it, else the Python loops); made on
        first use."""
        if self._engine is None:
            from .engine.native import engine_for
            self._engine = engine_for(self)
        return self._engine

    @functools.cached_property
    def structure(self):
        """The Hessian's envelope (:class:`~modarm.physics.engine.banded.Envelope`) from
        every piece's block: the coordinates its Hessian can couple (``Piece.hessian``),
        every pair of them (the pieces' Hessians are dense there), gated pieces and strut
        pairs included."""
        from .engine.banded import Envelope
        return Envelope(self.n, [np.asarray(pc.coords.cols)[pc.hessian_entries()] for pc in self.pieces]
                        + [m.cols for ps in self.pair_sets for m in ps.ps.maps])

    #: sets of evaluated gated pieces whose scatter arrays are kept
    SCATTERS = 64

    def _scatter(self, active: tuple) -> tuple:
        """(rows, cols, coef, h_sel, h_to, h_w) of the always-evaluated pieces followed by
        the gated pieces ``active`` (indices into the gate plan); coef / h_w None where
        every weight is 1."""
        sc = self._scatters.get(active)
        if sc is None:
            parts = [self._gate_scatter[j] for j in active]
            rows, cols, coef, h_sel, h_to, h_w = (
                np.concatenate([base] + [part[i] for part in parts])
                for i, base in enumerate((self._rows, self._cols, self._coef,
                                          self._h_sel, self._h_to, self._h_w)))
            sc = (rows.astype(int), cols.astype(int), None if np.all(coef == 1.0) else coef,
                  h_sel.astype(int), h_to.astype(int), None if np.all(h_w == 1.0) else h_w)
            if len(self._scatters) >= self.SCATTERS:
                self._scatters.clear()
            self._scatters[active] = sc
        return sc

    def set_params(self, p: np.ndarray) -> None:
        key = p.tobytes()
        if key == self._p_key:
            return
        self._p_key = key
        self._params(p)

    def __call__(self, x, p):
        """(U, ∇U, ∇²U) at (x, p), by its :attr:`engine` (the same numbers to rounding
        either way)."""
        engine = self._engine if self._engine is not None else self.engine
        return engine.evaluate(x, p)

    def evaluate_python(self, x, p):
        """(U, ∇U, ∇²U) at (x, p) in Python around the compiled pieces."""
        self.set_params(p)
        n = self.n
        self._coords(x)
        for call in self._calls:
            call()
        for call in self._gate_calls:
            call()
        active = ()
        Uk = self.U
        for j, (k, value, call) in enumerate(self._gate_plan):
            if value[0] > 0:
                call()
                active += (j,)
            else:   # exactly zero here
                Uk[k] = 0.0
        self.calls += 1
        U = float(self.U.sum())
        sc = self._scatters.get(active) or self._scatter(active)
        rows, cols, coef, h_sel, h_to, h_w = sc
        Gw = self.G[rows]
        if coef is not None:
            Gw *= coef
        G = np.bincount(cols, weights=Gw, minlength=n)
        Hw = self._H_all[h_sel]
        if h_w is not None:
            Hw *= h_w
        H = np.bincount(h_to, weights=Hw, minlength=n * n).reshape(n, n)
        for ps in self.pair_sets:
            U += ps(x, p, G, H)
        return U, G, H

    def piece_coords(self, k: int, x) -> np.ndarray:
        return self.pieces[k].coords(x)

    def energy_function(self) -> ca.Function:
        """(x, p) -> U: the same pieces, composed symbolically."""
        x, p = ca.SX.sym("x", self.n), ca.SX.sym("p", self.n_params)
        U = 0
        for pc in self.pieces:
            q = pc.coords(x)
            pp = ca.mtimes(ca.DM(pc.params.dense(self.n_params)), p) + ca.DM(pc.params.const)
            U += pc.energy()(q, pp)
        for ps in self.pair_sets:
            U += ps.energy(x, p)
        return ca.Function("arm_U", [x, p], [U], ["x", "p"], ["U"])


def function_engine(fgh: ca.Function, engine: EngineOptions | None = None):
    """The native engine (:class:`~modarm.physics.engine.native.NativeEngine`) of one
    compiled (q, p) -> (U, ∇U, ∇²U[, gate]) Function on its own (a module alone: the
    study's problems, each row's Newton iteration in C), or None where there is none."""
    from .engine.native import NativeEngine, native_assembly
    n, m = fgh.size1_in(0), fgh.size1_in(1)
    ident = (lambda k: AffineMap.build(k, [(i, i, 1.0) for i in range(k)]))  # noqa: E731
    kernel = native_assembly(Assembly([Piece(fgh.name(), fgh, lambda: None, ident(n), ident(m))], n, m,
                                      engine=engine))
    return None if kernel is None else NativeEngine(kernel)


class UnitDirections:
    """x -> x with the coordinate triples ``idx`` (k, 3) scaled to unit length (a
    Problem's ``retract``; the native kernel reads ``idx``)."""

    def __init__(self, idx: np.ndarray):
        self.idx = np.asarray(idx, int)

    def __call__(self, x: np.ndarray) -> np.ndarray:
        V = x[self.idx]
        x[self.idx] = V / np.sqrt(np.einsum("ij,ij->i", V, V))[:, None]
        return x


def unit_directions(idx: np.ndarray) -> UnitDirections:
    """x -> x with the coordinate triples ``idx`` (k, 3) scaled to unit length."""
    return UnitDirections(idx)


class ArmKinematics:
    """What a model family tells about an arm state x (see ``c3/arm.py``)."""

    #: coordinates that must be positive, where :meth:`admissible` is exactly that test
    #: (the native kernel then makes it in C); None: another test
    positive_coords: np.ndarray | None = None

    def module_coords(self, x: np.ndarray) -> list[np.ndarray]:
        raise NotImplementedError

    def psi_height(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Per module ψ (rad, relative to the module's rest twist) and height (mm)."""
        raise NotImplementedError

    def readout(self, x: np.ndarray) -> tuple[list[float], list[float], float | None, tuple | None]:
        """Per module ψ (deg) and height (mm) as lists of floats; the tip rotation about
        the arm axis (rad) and :meth:`tip` where they come with them at little cost (else
        None: ask :meth:`tip_rotation`, :meth:`tip`).  What a state reports at every
        simulator tick."""
        psi, h = self.psi_height(x)
        return np.degrees(psi).tolist(), [float(v) for v in h], None, None

    def module_q(self, x: np.ndarray, k: int) -> np.ndarray:
        """Module k's coordinates alone (:meth:`module_coords` ``[k]``)."""
        return self.module_coords(x)[k]

    def tip_rotation(self, x: np.ndarray, p: np.ndarray | None = None) -> float:
        """Tip rotation about the (fixed) arm axis, rad: what a torque about that axis
        works through."""
        return self.tip(x, p)[0]

    def tip_twist(self, x: np.ndarray, p: np.ndarray | None = None) -> float:
        """The tip's turn about its own normal, rad (the twist part of its orientation;
        the same as :meth:`tip_rotation` for a tip on the axis)."""
        return self.tip_rotation(x, p)

    def tip(self, x: np.ndarray, p: np.ndarray | None = None) -> tuple[float, np.ndarray, np.ndarray]:
        """Tip rotation about the arm axis (rad), position (3,) mm and orientation (3, 3),
        in the base frame (``p``: the parameters, for the unwrapping reference)."""
        raise NotImplementedError

    def world_vertices(self, x: np.ndarray) -> list[np.ndarray]:
        """Each module's (12, 3) vertices in the base frame, mm."""
        raise NotImplementedError

    def world_vertices_sx(self, x):
        """The same as one CasADi expression (12·k rows, 3 columns) of the symbol ``x``."""
        raise NotImplementedError

    def vertex_jacobian(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(V, J): every module's vertices stacked ((12·k)·3,: x, y, z of each vertex in
        turn) and their Jacobian with respect to the arm coordinates ((12·k)·3, n): what
        the kinetic energy and the mode shapes need.  One compiled call."""
        fn = self.__dict__.get("_vertex_fn")
        if fn is None or fn[1] != len(x):
            xs = ca.SX.sym("x", len(x))
            V = ca.reshape(self.world_vertices_sx(xs).T, -1, 1)      # row by row
            f = ca.Function("arm_vertices", [xs], [V, ca.densify(ca.jacobian(V, xs))])
            fn = self.__dict__["_vertex_fn"] = (Buffered(f), len(x))
        b = fn[0]
        b.inputs[0][:] = x
        V, J = b()
        return V.copy(), J.reshape(len(x), -1).T.copy()

    def admissible(self, x: np.ndarray) -> bool:
        return True

    def inadmissible_message(self, x: np.ndarray, where: str) -> str:
        return f"the arm reaches an inadmissible state {where}"


@dataclass(frozen=True, eq=False)
class ArmModel:
    """A frozen arm: coordinates, the energy's pieces, parameters, kinematics.

    Built once by a model family's ``assemble`` from module models; the statics
    (:mod:`modarm.arm.statics`) take it and keep their own state.

    Attributes
    ----------
    family : str
    module_names : tuple of str
    coord_names : tuple of str
        ``module.coordinate`` for every arm coordinate.
    scale : (n,) ndarray
    x_rest : (n,) ndarray
        The unloaded rest shape.
    layout : ParamLayout
        ``pressure`` (every ``module.group``), ``extra`` (every ``module.parameter``),
        ``gravity`` (3, m/s², base frame), ``force`` (3, N, at the tip), ``torque``
        (3, N·mm, on the tip), ``hold_stiffness`` (N·mm/rad), ``hold_angle`` (rad).
    group_names, extra_names : tuple of str
    extra_defaults : (k,) ndarray
    assembly : Assembly
    kinematics : ArmKinematics
    problem : Problem
    modules : tuple of ModuleModel
    gauge : callable or None
    """

    family: str
    module_names: tuple[str, ...]
    coord_names: tuple[str, ...]
    scale: np.ndarray
    x_rest: np.ndarray
    layout: ParamLayout
    group_names: tuple[str, ...]
    extra_names: tuple[str, ...]
    extra_defaults: np.ndarray
    assembly: Assembly
    kinematics: ArmKinematics
    modules: tuple
    module_pieces: tuple[int, ...]
    length_ref: float
    lateral_loads: bool
    gauge: Callable[[np.ndarray], np.ndarray] | None = None
    info: Mapping[str, object] = field(default_factory=dict)
    #: (k, 3) indices of coordinates that are unit vectors up to a gauge (3D strut
    #: directions): Newton's trial points are normalised there (Problem.retract)
    directions: np.ndarray | None = None
    #: whether the solver falls back to IPOPT on the whole energy as one CasADi graph;
    #: for a 3D arm (~110 coordinates, every strut pair) building it takes ~6 s and a
    #: solve ~1 s (measured), where a longer Newton run (with its Hessian shift it is a
    #: minimiser too) does the same job: no IPOPT there
    fallback_energy: bool = True

    @property
    def n(self) -> int:
        return len(self.x_rest)

    @functools.cached_property
    def problem(self) -> Problem:
        # stopping at half the verification bound leaves the arm within ~1e-9 rad and
        # ~1e-6 mm of the exact equilibrium and saves an evaluation on most ticks
        energy = self.assembly.energy_function if self.fallback_energy else None
        return Problem(self.assembly.engine, self.scale, self.length_ref, energy,
                       stop_tol=0.5 * GRAD_TOL, gauge=self.gauge,
                       retract=None if self.directions is None else unit_directions(self.directions))

    @functools.cached_property
    def step_settings(self) -> StepSettings:
        """What a quasi-static step's first attempt is accepted by
        (:func:`~modarm.arm.statics.move_loads`): converged and verified, within the
        continuation's jump bound of the start, admissible."""
        from .continuation import QUADRATIC_AGREEMENT, QUASI_STATIC
        kin = self.kinematics
        return StepSettings(self.problem.settings, QUADRATIC_AGREEMENT, QUASI_STATIC.jump_tol,
                            kin.positive_coords, kin.admissible)

    def module_params(self, k: int, p: np.ndarray) -> np.ndarray:
        """Module k's own parameter vector for arm parameters ``p``."""
        return self.assembly.pieces[self.module_pieces[k]].params(p)

    def module_outputs(self, k: int, x: np.ndarray, p: np.ndarray) -> dict[str, float]:
        """Module k's symbolic outputs (:meth:`ModuleModel.output_function`) at the arm's
        (x, p): the module's outputs composed with its piece's maps of the arm's
        coordinates and parameters, one interpreted call (the simulator asks for the
        gripper's at every tick: one call, less than half the time of three steps).  {} without
        outputs."""
        calls = self.__dict__.setdefault("_output_calls", {})
        call = calls.get(k)
        if call is None:
            out = self.modules[k].output_function()
            if out is None:
                call = calls[k] = False
            else:
                fn, names = out
                piece = self.assembly.pieces[self.module_pieces[k]]
                xs, ps = ca.SX.sym("x", self.assembly.n), ca.SX.sym("p", self.assembly.n_params)
                composed = ca.Function(f"{fn.name()}_of_arm", [xs, ps],
                                       [fn(piece.coords(xs), piece.params(ps))])
                call = calls[k] = (Buffered(composed), names)
        if call is False:
            return {}
        b, names = call
        b.inputs[0][:] = x
        b.inputs[1][:] = p
        return dict(zip(names, b()[0].tolist()))

    def module_coords(self, x: np.ndarray) -> list[np.ndarray]:
        return self.kinematics.module_coords(x)


def vector(value, what: str) -> np.ndarray:
    v = np.asarray(value, float).reshape(-1)
    if v.shape != (3,):
        raise ValueError(f"{what} must have 3 components, got {v.shape[0]}")
    return v


__all__ = ["AffineMap", "Piece", "PairSet", "Assembly", "function_engine", "ArmKinematics", "ArmModel", "ModuleSlot",
           "arm_layout", "vector"]
