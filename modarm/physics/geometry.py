"""Geometry of the six-bar module: labels, vertices from the 8 reduced coordinates,
struts, the 24 threads, and strut-to-strut distances.

Conventions are those of ``shared/physics.md`` (§1–§3).  Lengths in mm, angles in
radians inside this module.  :func:`vertices` works on floats (numpy) and on CasADi
symbols alike, so the same code builds the energy graph and post-processes results.
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Any

import casadi as ca
import networkx as nx
import numpy as np

LETTERS = ("A", "B", "C")
# Vertex order used everywhere (rows of the vertex array): X11, X12, X21, X22 per letter.
VERTEX_NAMES: tuple[str, ...] = tuple(f"{x}{j}{i}" for j in (1, 2) for i in (1, 2) for x in LETTERS)
VERTEX_INDEX = {name: k for k, name in enumerate(VERTEX_NAMES)}
COORD_NAMES = ("r1", "theta1", "phi1", "r2", "theta2", "phi2", "h", "psi")
#: which reduced coordinates are lengths (mm); the rest are angles (rad)
LENGTH_COORDS = np.array([True, False, False, True, False, False, True, False])


def layer_of(name: str) -> int:
    """Layer 1..4 of a vertex name ``Xji`` (physics.md §1)."""
    j, i = int(name[1]), int(name[2])
    return {(1, 1): 1, (2, 1): 2, (1, 2): 3, (2, 2): 4}[(j, i)]


def vertex_in_layer(letter: str, layer: int) -> str:
    j, i = {1: (1, 1), 2: (2, 1), 3: (1, 2), 4: (2, 2)}[layer]
    return f"{letter}{j}{i}"


def shift(letter: str, k: int) -> str:
    """C3 letter shift: shift('A', 1) == 'B'."""
    return LETTERS[(LETTERS.index(letter) + k) % 3]


def strut_partner(name: str) -> str:
    """The other end of the strut through vertex ``name``."""
    return f"{name[0]}{name[1]}{3 - int(name[2])}"


STRUTS: tuple[tuple[str, str], ...] = tuple((f"{x}{j}1", f"{x}{j}2") for j in (1, 2) for x in LETTERS)

# physics.md §3: the 24 threads in the chirality convention where strut A11->A12
# projects onto the bottom edge A11->B11 at rest.
THREADS: tuple[tuple[str, str], ...] = tuple(tuple(p.split("-")) for p in """
A11-B11 A11-C11 B11-C11 A22-B22 A22-C22 B22-C22
A11-B21 B11-C21 C11-A21 A11-C12 B11-A12 C11-B12
A12-B21 B12-C21 C12-A21 A12-C21 B12-A21 C12-B21
A12-C22 B12-A22 C12-B22 A21-B22 B21-C22 C21-A22
""".split())  # type: ignore[misc]

STRUT_INDEX = np.array([[VERTEX_INDEX[a], VERTEX_INDEX[b]] for a, b in STRUTS])
THREAD_INDEX = np.array([[VERTEX_INDEX[a], VERTEX_INDEX[b]] for a, b in THREADS])


def thread_graph() -> nx.Graph:
    """The 24 threads as a graph; vertices carry ``letter``, ``structure``, ``end``,
    ``layer``; edges carry ``kind`` ('triangle' for the bottom/top triangles,
    'lateral' otherwise) and the layers they join."""
    g = nx.Graph()
    for name in VERTEX_NAMES:
        g.add_node(name, letter=name[0], structure=int(name[1]), end=int(name[2]),
                   layer=layer_of(name), strut_partner=strut_partner(name))
    for a, b in THREADS:
        la, lb = layer_of(a), layer_of(b)
        g.add_edge(a, b, kind="triangle" if la == lb else "lateral", layers=tuple(sorted((la, lb))))
    return g


def _backend(x: Any):
    return ca if isinstance(x, (ca.SX, ca.MX, ca.DM)) else np


def vertices(q: Any, strut_length: float) -> Any:
    """Vertex positions from the reduced coordinates (paper eqs. 1–6).

    Parameters
    ----------
    q : sequence of 8 (float or CasADi symbols)
        (r1 mm, θ1 rad, φ1 rad, r2 mm, θ2 rad, φ2 rad, h mm, ψ rad).
    strut_length : float
        L, mm.

    Returns
    -------
    (12, 3) numpy array, or a 12×3 CasADi matrix when ``q`` is symbolic; rows in
    :data:`VERTEX_NAMES` order.
    """
    symbolic = isinstance(q, (ca.SX, ca.MX))
    if not symbolic:
        return _numeric_vertices(float(strut_length))(q)
    m = ca
    r1, t1, f1, r2, t2, f2, h, psi = (q[k] for k in range(8))
    L = strut_length
    c120, s120 = -0.5, math.sqrt(3) / 2

    def structure_one(r, t, f):
        """Structure-I formula (eqs. 1–5): returns {name_suffix: (x, y, z)} for X1i."""
        px, py, pz = r / 2, math.sqrt(3) * r / 6, h / 2
        a1 = (0 * r, 0 * r, 0 * r)
        a2 = (L * m.sin(t) * m.cos(f), L * m.sin(t) * m.sin(f), L * m.cos(t))
        out = {}
        for i, a in ((1, a1), (2, a2)):
            dx, dy = a[0] - px, a[1] - py
            out[("A", i)] = a
            out[("B", i)] = (c120 * dx - s120 * dy + px, s120 * dx + c120 * dy + py, a[2])
            out[("C", i)] = (c120 * dx + s120 * dy + px, -s120 * dx + c120 * dy + py, a[2])
        return out, (px, py, pz)

    s1, p1 = structure_one(r1, t1, f1)
    s2, p2 = structure_one(r2, t2, f2)
    cp, sp = m.cos(psi), m.sin(psi)
    rows = []
    for name in VERTEX_NAMES:
        x, j, i = name[0], int(name[1]), int(name[2])
        if j == 1:
            rows.append(s1[(x, i)])
        else:
            # eq. 6: X2i = Rz(ψ){P(r2) − X1^(3−i)(r2,θ2,φ2)} + P(r1)
            v = s2[(x, 3 - i)]
            dx, dy, dz = p2[0] - v[0], p2[1] - v[1], p2[2] - v[2]
            rows.append((cp * dx - sp * dy + p1[0], sp * dx + cp * dy + p1[1], dz + p1[2]))
    return ca.vertcat(*[ca.horzcat(*r) for r in rows])


@functools.lru_cache(maxsize=16)
def _numeric_vertices(L: float):
    """q -> (12, 3) vertices for strut length L: the symbolic formula compiled once into
    a CasADi Function and called through its raw buffers (~3 µs: the simulator and the
    run's drawing ask for vertices at every tick)."""
    q = ca.SX.sym("q", 8)
    fn = ca.Function("vertices", [q], [vertices(q, L)])
    x, out = np.zeros(8), np.zeros(36)
    buf, call = fn.buffer()
    buf.set_arg(0, memoryview(x))
    buf.set_res(0, memoryview(out))

    def evaluate(qv) -> np.ndarray:
        x[:] = qv
        call()
        return out.reshape(3, 12).T.copy()   # CasADi stores the 12×3 matrix by columns
    evaluate.keep = buf                        # the buffer must outlive the closure's calls
    return evaluate


@dataclass(frozen=True)
class RestShape:
    """The analytic equal-tension rest shape (physics.md §3)."""

    strut_length: float

    @property
    def q(self) -> np.ndarray:
        L = self.strut_length
        r = math.sqrt(6) / 4 * L
        th = math.acos(1 / math.sqrt(3))
        return np.array([r, th, 0.0, r, th, 0.0, math.sqrt(3) / 2 * L, 0.0])

    @property
    def thread_length(self) -> float:
        return math.sqrt(6) / 4 * self.strut_length

    @property
    def height(self) -> float:
        return math.sqrt(3) / 2 * self.strut_length

    @property
    def min_strut_distance(self) -> float:
        return self.strut_length / 4


def segment_distance(p1: np.ndarray, q1: np.ndarray, p2: np.ndarray, q2: np.ndarray) -> float:
    """Smallest distance between segments p1q1 and p2q2 (Ericson, Real-Time Collision
    Detection, §5.1.9), mm."""
    d1, d2, r = q1 - p1, q2 - p2, p1 - p2
    a, e, f = d1 @ d1, d2 @ d2, d2 @ r
    eps = 1e-12
    if a <= eps and e <= eps:
        return float(np.linalg.norm(r))
    if a <= eps:
        s, t = 0.0, min(max(f / e, 0.0), 1.0)
    else:
        c = d1 @ r
        if e <= eps:
            t, s = 0.0, min(max(-c / a, 0.0), 1.0)
        else:
            b = d1 @ d2
            denom = a * e - b * b
            s = min(max((b * f - c * e) / denom, 0.0), 1.0) if denom > eps else 0.0
            t = (b * s + f) / e
            if t < 0.0:
                t, s = 0.0, min(max(-c / a, 0.0), 1.0)
            elif t > 1.0:
                t, s = 1.0, min(max((b - c) / a, 0.0), 1.0)
    return float(np.linalg.norm(p1 + d1 * s - (p2 + d2 * t)))


_STRUT_PAIRS = [(i, j) for i in range(6) for j in range(i + 1, 6)]


def strut_distances(verts: np.ndarray) -> np.ndarray:
    """Axis-to-axis distances of the 15 strut pairs, mm, in (i<j) order."""
    ends = verts[STRUT_INDEX]
    return np.array([segment_distance(ends[i, 0], ends[i, 1], ends[j, 0], ends[j, 1])
                     for i, j in _STRUT_PAIRS])


def min_strut_distance(verts: np.ndarray) -> float:
    """Smallest strut-axis distance, mm (the contact criterion of physics.md §6)."""
    return float(strut_distances(verts).min())


def psi_height_measured(verts: np.ndarray) -> tuple[float, float]:
    """Torsion (rad) and height (mm) the way motion capture measures them (§9):
    axis through the centroids of the bottom and top triangles; torsion the mean
    angle between the xy-projections of A11/B22, B11/C22, C11/A22."""
    idx = VERTEX_INDEX
    bottom = verts[[idx["A11"], idx["B11"], idx["C11"]]]
    top = verts[[idx["A22"], idx["B22"], idx["C22"]]]
    cb, ct = bottom.mean(axis=0), top.mean(axis=0)
    axis = ct - cb
    height = float(np.linalg.norm(axis))
    ez = axis / height
    angles = []
    for b, t in zip(bottom, top[[1, 2, 0]]):
        vb, vt = b - cb, t - ct
        vb, vt = vb - (vb @ ez) * ez, vt - (vt @ ez) * ez
        angles.append(math.atan2(np.cross(vb, vt) @ ez, vb @ vt))
    return float(np.mean(angles)), height
