"""The module's potential energy U(q; pressures, loads, gravity) as one CasADi graph.

U = Σ threads F(l) + Σ muscles G(l; P) − τ ψ + W h − w Σ_struts z_mid    (paper eq. 7,
physics.md §6).  The graph is built once per module type with pressures, loads and
gravity as parameters; which muscle orbits are installed is a parameter too, so one
graph over the 18 possible orbits serves all 27 arrangements of the study.
"""
from __future__ import annotations

import functools
from typing import Sequence

import casadi as ca
import numpy as np

from .geometry import COORD_NAMES, LENGTH_COORDS, STRUT_INDEX, VERTEX_INDEX, RestShape, vertices
from .arrangements import Orbit
from .jit import compile_function
from .materials import Materials


class ParamLayout:
    """Named slices of a flat parameter vector (numpy side of a CasADi parameter)."""

    def __init__(self, sizes: Sequence[tuple[str, int]]):
        self.slices: dict[str, slice] = {}
        start = 0
        for name, size in sizes:
            self.slices[name] = slice(start, start + size)
            start += size
        self.size = start

    def pack(self, base: np.ndarray | None = None, **values) -> np.ndarray:
        out = np.zeros(self.size) if base is None else np.array(base, float)
        for name, value in values.items():
            out[self.slices[name]] = value
        return out


def _thread_orbit_representatives() -> list[tuple[int, int]]:
    """One thread per C3 orbit (8 of them): the reduced coordinates are C3-symmetric,
    so the three threads of an orbit always have the same length."""
    from .geometry import THREADS, shift
    seen, reps = set(), []
    for a, b in THREADS:
        key = frozenset((a, b))
        if key in seen:
            continue
        for k in range(3):
            seen.add(frozenset((shift(a[0], k) + a[1:], shift(b[0], k) + b[1:])))
        reps.append((VERTEX_INDEX[a], VERTEX_INDEX[b]))
    return reps


THREAD_ORBITS = _thread_orbit_representatives()


def _strut_pair_orbits() -> list[tuple[int, int]]:
    """One strut pair per C3 orbit: 15 pairs fall into 5 orbits of 3."""
    from .geometry import STRUTS, shift
    seen, reps = set(), []
    for i in range(6):
        for j in range(i + 1, 6):
            key = frozenset((STRUTS[i], STRUTS[j]))
            if key in seen:
                continue
            for k in range(3):
                seen.add(frozenset(tuple(shift(v[0], k) + v[1:] for v in s) for s in (STRUTS[i], STRUTS[j])))
            reps.append((i, j))
    return reps


STRUT_PAIR_ORBITS = _strut_pair_orbits()


def segment_distance_sx(p1, q1, p2, q2):
    """Segment-segment distance as a CasADi expression (same algorithm as
    :func:`modarm.physics.geometry.segment_distance`; the struts have length L > 0)."""
    d1, d2, r = q1 - p1, q2 - p2, p1 - p2
    a, e = ca.dot(d1, d1), ca.dot(d2, d2)
    b, c, f = ca.dot(d1, d2), ca.dot(d1, r), ca.dot(d2, r)
    denom = a * e - b * b

    def clamp(x):
        return ca.fmin(ca.fmax(x, 0), 1)

    s = ca.if_else(denom > 1e-9 * a * e, clamp((b * f - c * e) / denom), 0)
    t = (b * s + f) / e
    s = ca.if_else(t < 0, clamp(-c / a), ca.if_else(t > 1, clamp((b - c) / a), s))
    t = clamp(t)
    diff = p1 + d1 * s - (p2 + d2 * t)
    return ca.sqrt(ca.dot(diff, diff) + 1e-12)


class ModuleEnergy:
    """Energy of one six-bar module whose muscles are C3 orbits (three muscles each).

    Parameters
    ----------
    strut_length : float
        L, mm.
    materials : Materials
        Thread and muscle laws.
    orbits : sequence of Orbit
        The muscle orbits that may be installed (fixed topology of the graph).
    groups : sequence of int
        Pressure group (valve group) of each orbit; ``n_groups = max + 1``.

    Notes
    -----
    Parameter vector (see :attr:`layout`): ``pressure`` (n_groups, MPa), ``installed``
    (per orbit, 0/1: an orbit that is not installed contributes nothing, not even its
    passive tube), ``torque`` (τ on the top triangle, N·mm), ``axial`` (W, N, pushing
    the top down), ``weight`` (w, N per strut along +z: positive when the module hangs
    from its bottom triangle).  The paper's study (27 arrangements) is one graph over all
    18 orbits with ``installed`` choosing the arrangement: muscle choice is a parameter.
    """

    def __init__(self, strut_length: float, materials: Materials, orbits: Sequence[Orbit],
                 groups: Sequence[int] | None = None):
        if not strut_length > 0:
            raise ValueError(f"strut length must be > 0 mm, got {strut_length}")
        self.L = float(strut_length)
        self.materials = materials
        self.orbits = tuple(orbits)
        self.groups = tuple(range(len(self.orbits))) if groups is None else tuple(groups)
        if len(self.groups) != len(self.orbits):
            raise ValueError("one group index per orbit")
        self.n_groups = max(self.groups) + 1 if self.groups else 0
        self.rest = RestShape(self.L)
        rest_v = vertices(self.rest.q, self.L)
        self.rest_lengths = np.array([
            2 * self.L + float(np.linalg.norm(rest_v[VERTEX_INDEX[o.muscles[0][0]]]
                                              - rest_v[VERTEX_INDEX[o.muscles[0][1]]]))
            for o in self.orbits])
        self.layout = ParamLayout([
            ("pressure", self.n_groups), ("installed", len(self.orbits)),
            ("torque", 1), ("axial", 1), ("weight", 1), ("contact_mm", 1), ("contact_stiffness", 1)])
        q = ca.SX.sym("q", 8)
        p = ca.SX.sym("p", self.layout.size)
        self._sym = (q, p, self.expression(q, p))
        self.f = ca.Function("module_U", [q, p], [self._sym[2]], ["q", "p"], ["U"])
        self.scale = np.where(LENGTH_COORDS, self.L, 1.0)
        self.default_params = self.layout.pack(installed=np.ones(len(self.orbits)))

    @functools.cached_property
    def fgh(self) -> ca.Function:
        """(q, p) -> (U, ∇U, ∇²U) in one compiled call (C when a compiler is there)."""
        q, p, U = self._sym
        # dense outputs: the solver reads them through raw buffers
        g = ca.densify(ca.gradient(U, q))
        H = ca.densify(ca.hessian(U, q)[0])
        fn = ca.Function("module_fgh", [q, p], [U, g, H], ["q", "p"], ["U", "grad", "hess"])
        return compile_function(fn)

    # ------------------------------------------------------------------ graph
    def muscle_lengths(self, V):
        """Length (mm) of the A-muscle of each orbit, routed over both struts
        (physics.md §4): 2L + |αβ|.  ``V`` numeric or symbolic 12×3."""
        out = []
        for o in self.orbits:
            a, b = (VERTEX_INDEX[v] for v in o.muscles[0])
            d = V[a, :] - V[b, :]
            out.append(2 * self.L + (ca.sqrt(ca.sumsqr(d)) if isinstance(V, ca.SX)
                                     else float(np.linalg.norm(d))))
        return out

    def expression(self, q, p, V=None):
        """U as a CasADi expression of symbols ``q`` (8) and ``p`` (layout.size)."""
        lay = self.layout
        V = vertices(q, self.L) if V is None else V
        th = self.materials.thread
        U = 0
        for a, b in THREAD_ORBITS:
            d = V[a, :] - V[b, :]
            U += 3 * th.energy(ca.sqrt(ca.sumsqr(d)))
        pres = p[lay.slices["pressure"]]
        inst = p[lay.slices["installed"]]
        muscle = self.materials.muscle
        for k, (o, l_m) in enumerate(zip(self.orbits, self.muscle_lengths(V))):
            if o.degenerate:
                continue  # length is 3L whatever q is: constant energy, no force
            U += 3 * inst[k] * muscle.energy(l_m, self.rest_lengths[k], pres[self.groups[k]])
        psi, h = q[7], q[6]
        U += -p[lay.slices["torque"]][0] * psi + p[lay.slices["axial"]][0] * h
        z_mid = [0.5 * (V[i, 2] + V[j, 2]) for i, j in STRUT_INDEX]
        U += -p[lay.slices["weight"]][0] * sum(z_mid)
        # strut-strut contact: a stiff penalty once two strut axes come closer than
        # contact_mm (strut Ø + muscle Ø).  Off (stiffness 0) in the paper's study, which
        # stops at first contact instead.
        d_c, k_c = p[lay.slices["contact_mm"]][0], p[lay.slices["contact_stiffness"]][0]
        for i, j in STRUT_PAIR_ORBITS:
            d = segment_distance_sx(V[STRUT_INDEX[i][0], :], V[STRUT_INDEX[i][1], :],
                                    V[STRUT_INDEX[j][0], :], V[STRUT_INDEX[j][1], :])
            U += 3 * 0.5 * k_c * ca.fmax(d_c - d, 0) ** 2
        return U

    # ------------------------------------------------------------------ parameters
    def params(self, pressure: Sequence[float] | float = 0.0, *, installed=None, torque: float = 0.0,
               axial: float = 0.0, weight: float = 0.0, contact_mm: float = 9.0,
               contact_stiffness: float = 0.0) -> np.ndarray:
        """Parameter vector (pressure MPa per group, τ N·mm, W N, w N per strut,
        contact distance mm and penalty stiffness N/mm; 0 = no contact model)."""
        pr = np.broadcast_to(np.asarray(pressure, float), (self.n_groups,))
        inst = np.ones(len(self.orbits)) if installed is None else installed
        return self.layout.pack(pressure=pr, installed=inst, torque=torque, axial=axial,
                                weight=weight, contact_mm=contact_mm,
                                contact_stiffness=contact_stiffness)


def coords_dict(q: np.ndarray) -> dict[str, float]:
    """Reduced coordinates as a dict, angles in degrees (the interface unit)."""
    return {name: float(np.degrees(v)) if not is_len else float(v)
            for name, v, is_len in zip(COORD_NAMES, q, LENGTH_COORDS)}
