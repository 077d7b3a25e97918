"""The C3 arm: modules stacked along one axis, each in its 8 reduced coordinates.

Module i+1's frame sits on module i's top triangle, turned by π + ψ_i (the top
triangle of a six-bar module is the bottom one turned half a turn) and raised by h_i.
The arm axis is the z axis of every module: the modelled arm twists and stretches but
cannot bend.  Interfaces:

* ``vertex``: the top triangle of module i *is* the bottom triangle of module i+1:
  r2_i = r1_(i+1) (one shared coordinate), so a triangle that grows under one module's
  twist pulls on its neighbour;
* ``plate``: both triangles are bolted to a rigid plate: r2_i and r1_(i+1) stay at
  their rest value.

The base holds the first module's bottom triangle in position and orientation
(``free``: its size is free; ``plate``: clamped at rest size).

Pieces: one per module (its compiled energy, with its struts' weight along the axis)
and one *chain* piece for what depends on where a module sits in the stack: the weight
of every module at the height of its base, the payload and the tip force at the tip's
height, the tip torque and the hold spring on the tip's rotation Σψ.
"""
from __future__ import annotations

import functools
import math
from typing import Sequence

import casadi as ca
import numpy as np

from ..assembly import AffineMap, ArmKinematics, ArmModel, Assembly, ModuleSlot, Piece, arm_layout
from ..engine import Buffered, EngineOptions
from .geometry import COORD_NAMES, N_COORDS, bottom_centroid, vertices
from .model import H, PSI, R1, R2


class C3Kinematics(ArmKinematics):
    def __init__(self, slots: Sequence[ModuleSlot], maps: Sequence[AffineMap],
                 engine: EngineOptions | None = None):
        self.slots, self.maps = tuple(slots), tuple(maps)
        self.engine_options = engine
        k = len(slots)
        # every module's coordinates as one selection: Q (k, 8) = const + x[src] at dst
        self._Q0 = np.array([m.const for m in maps])
        self._dst = np.concatenate([m.rows + N_COORDS * i for i, m in enumerate(maps)])
        self._src = np.concatenate([m.cols for m in maps])
        self.h_idx = np.array([self._index(i, H) for i in range(k)])
        self.psi_idx = np.array([self._index(i, PSI) for i in range(k)])
        self.positive_coords = self.h_idx       # admissible: every height > 0

    def _index(self, module: int, coord: int) -> int:
        m = self.maps[module]
        hit = np.flatnonzero(m.rows == coord)
        if len(hit) != 1:
            raise ValueError(f"module {module}: coordinate {COORD_NAMES[coord]} is not free")
        return int(m.cols[hit[0]])

    def coords(self, x: np.ndarray) -> np.ndarray:
        Q = self._Q0.copy()
        Q.ravel()[self._dst] = x[self._src]
        return Q

    def module_coords(self, x):
        return list(self.coords(x))

    def module_q(self, x, k):
        # one row of coords(x): the same numbers without the other modules'
        q = self._Q0[k].copy()
        m = self.maps[k]
        q[m.rows] = x[m.cols]
        return q

    def psi_height(self, x):
        return x[self.psi_idx], x[self.h_idx]

    def readout(self, x):
        # the tip too: the simulator reports it at every tick, from the same two picks
        psi, hs = x[self.psi_idx], x[self.h_idx]
        heights = hs.tolist()
        if len(heights) < 8:
            # Python's sum adds left to right, as numpy does below 8 terms (its pairwise
            # blocks start at 8): the same numbers, without ndarray.sum's call overhead
            rot, z = sum(psi.tolist()), sum(heights)
        else:
            rot, z = float(psi.sum()), float(hs.sum())
        return np.degrees(psi).tolist(), heights, rot, _tip(rot, z)

    def tip_rotation(self, x, p=None):
        return float(x[self.psi_idx].sum())

    def tip(self, x, p=None):
        return _tip(float(x[self.psi_idx].sum()), float(x[self.h_idx].sum()))

    def world_vertices(self, x):
        # one call of world_vertices_sx compiled (the simulator draws the arm 25 times a
        # second: the loop below took six times the interpreted graph, and building that
        # graph was a pause at every run's first frame): keyed on what defines
        # the graph, so that a run loads it instead of building it
        fn = self.__dict__.get("_world_fn")
        if fn is None or fn[1] != len(x):
            from ..engine import cache_key, compiled
            n = len(x)
            key = cache_key("c3-world-vertices", n, [
                (float(slot.model.L), m.size, m.rows.tolist(), m.cols.tolist(), m.coef.tolist(),
                 m.const.tolist()) for slot, m in zip(self.slots, self.maps)])

            def build():
                xs = ca.SX.sym("x", n)
                return ca.Function("c3_world_vertices", [xs], [ca.densify(self.world_vertices_sx(xs))])
            fn = self.__dict__["_world_fn"] = (Buffered(compiled("c3_world_vertices", key, build, engine=self.engine_options)), n)
        b = fn[0]
        b.inputs[0][:] = x
        V = b()[0].reshape(3, -1).T
        return [V[12 * i:12 * i + 12].copy() for i in range(len(self.slots))]

    def world_vertices_loop(self, x):
        """:meth:`world_vertices` module by module in numpy (the reference the compiled
        call is tested against)."""
        out, theta, z = [], 0.0, 0.0
        for slot, q in zip(self.slots, self.coords(x)):
            V = vertices(q, slot.model.L)
            c = bottom_centroid(q)
            R = np.array([[math.cos(theta), -math.sin(theta), 0], [math.sin(theta), math.cos(theta), 0],
                          [0, 0, 1]])
            out.append((V - c) @ R.T + [0, 0, z])
            theta += math.pi + q[PSI]
            z += q[H]
        return out

    def world_vertices_sx(self, x):
        rows, theta, z = [], 0.0, 0.0
        for slot, m in zip(self.slots, self.maps):
            q = m(x)
            V = vertices(q, slot.model.L)
            cx, cy = q[0] / 2, math.sqrt(3) * q[0] / 6
            c, s_ = ca.cos(theta), ca.sin(theta)
            for r in range(12):
                px, py = V[r, 0] - cx, V[r, 1] - cy
                rows.append(ca.horzcat(c * px - s_ * py, s_ * px + c * py, V[r, 2] + z))
            theta = theta + math.pi + q[PSI]
            z = z + q[H]
        return ca.vertcat(*rows)

    def admissible(self, x):
        """Every module's top triangle above its bottom one.  Pushed hard enough, a
        module's struts pass through each other and it turns inside out; the contact
        penalty acts on the distance between strut axes, which grows again once they
        have crossed, so such a state can look like an equilibrium: it is a collapse."""
        return bool(np.all(x[self.h_idx] > 0.0))

    def inadmissible_message(self, x, where):
        hs = x[self.h_idx]
        worst = int(np.argmin(hs))
        return (f"the arm collapses {where}: module '{self.slots[worst].name}' would turn inside "
                f"out (height {hs[worst]:.1f} mm); its strut contact cannot carry this load")


def _tip(rot: float, z: float) -> tuple[float, np.ndarray, np.ndarray]:
    """A C3 tip turned by ``rot`` about the axis at height ``z``: (rot, position, R)."""
    c, s = math.cos(rot), math.sin(rot)
    return rot, np.array((0.0, 0.0, z)), np.array(((c, -s, 0.0), (s, c, 0.0), (0.0, 0.0, 1.0)))


def _chain_piece(k: int, engine: EngineOptions | None = None) -> tuple[ca.Function, ca.Function]:
    """The arm-level terms of a stack of ``k`` C3 modules as a Function of
    (h_1..h_k, ψ_1..ψ_k), compiled once per k: the masses and the payload are
    parameters (the arm's parameter map holds them as constants), so that every design
    shares it."""
    from ..engine import cache_key, compiled
    q = ca.SX.sym("q", 2 * k)
    p = ca.SX.sym("p", 6 + k)  # gravity_z, force_z, torque_z, hold_stiffness, hold_angle,
    g_z, force_z, torque_z, k_hold, th_hold = (p[i] for i in range(5))   # masses, payload
    masses, payload_kg = p[5:5 + k], p[5 + k]
    h, psi = q[:k], q[k:]
    U, z_base = 0, 0
    for i in range(k):
        # module i's struts sit z_base higher in the world than in its own frame
        U += -masses[i] * g_z * z_base
        z_base = z_base + h[i]
    rot = ca.sum1(psi)
    U += -payload_kg * g_z * z_base - force_z * z_base - torque_z * rot
    # an object held at the tip (a cap that sticks): a torsional spring to its angle
    U += 0.5 * k_hold * (rot - th_hold) ** 2
    f = ca.Function("c3_chain_U", [q, p], [U])
    fgh = compiled("c3_chain_fgh", cache_key("c3-chain", k), lambda: ca.Function(
        "c3_chain_fgh", [q, p], [U, ca.densify(ca.gradient(U, q)), ca.densify(ca.hessian(U, q)[0])]),
        engine=engine)
    return f, fgh


def _pair_orbits() -> list[tuple[int, int]]:
    """One (strut of module i, strut of module i+1) pair per C3 orbit (the C3 map turns
    both modules' letters together): 36 pairs less the 3 that meet at a shared vertex
    (X21–X22 of one module and X11–X12 of the next are joined there, not in contact):
    11 orbits."""
    from ..topology import STRUTS, shift
    seen, reps = {(3 + k, k) for k in range(3)}, []
    for a in range(6):
        for b in range(6):
            if (a, b) in seen:
                continue
            for k in range(3):
                ia = STRUTS.index(tuple(shift(v[0], k) + v[1:] for v in STRUTS[a]))
                ib = STRUTS.index(tuple(shift(v[0], k) + v[1:] for v in STRUTS[b]))
                seen.add((ia, ib))
            reps.append((a, b))
    return reps


def _interface_contact(La: float, Lb: float, engine: EngineOptions | None = None):
    """Strut contact between module i and module i+1 of a C3 stack: (q_i, q_i+1) (16) and
    (contact_mm, contact_stiffness); with a gate (> 0 where it is not zero).  The graph
    is built only where a Function is (a compilation, no compiler, the IPOPT fallback's
    whole energy): building it took ~20 ms per interface at every arm's assembly."""
    from ..engine import cache_key, compiled
    key = cache_key("c3-interface-contact", La, Lb)

    def build():
        q, pc, U, _ = _interface_graph(La, Lb)
        return ca.Function("c3_interface_contact_fgh", [q, pc],
                           [U, ca.densify(ca.gradient(U, q)), ca.densify(ca.hessian(U, q)[0])])

    def gate():
        q, pc, _, g = _interface_graph(La, Lb)
        return ca.Function("c3_interface_gate", [q, pc], [g])

    def energy():
        q, pc, U, _ = _interface_graph(La, Lb)
        return ca.Function("c3_interface_contact_U", [q, pc], [U])
    return (energy, compiled("c3_interface_contact_fgh", key, build, engine=engine),
            compiled("c3_interface_gate", key, gate, engine=engine))


@functools.lru_cache(maxsize=8)
def _interface_graph(La: float, Lb: float):
    """(q, pc, U, gate) of :func:`_interface_contact`, symbolic."""
    from .. import contact
    from ..topology import STRUT_INDEX
    q = ca.SX.sym("q", 16)
    pc = ca.SX.sym("pc", 2)
    qa, qb = q[:8], q[8:]

    def centred(qq, L):
        V = vertices(qq, L)
        c = ca.horzcat(qq[0] / 2, math.sqrt(3) * qq[0] / 6, 0)
        return V - ca.repmat(c, 12, 1)
    Va = centred(qa, La)
    t = math.pi + qa[PSI]
    R = ca.vertcat(ca.horzcat(ca.cos(t), -ca.sin(t), 0), ca.horzcat(ca.sin(t), ca.cos(t), 0),
                   ca.horzcat(0, 0, 1))
    Vb = ca.mtimes(centred(qb, Lb), R.T) + ca.repmat(ca.horzcat(0, 0, qa[H]), 12, 1)
    ds = []
    for i, j in _pair_orbits():
        (a, b), (c, d) = STRUT_INDEX[i], STRUT_INDEX[j]
        ds.append(contact.segment_distance_sx(Va[a, :], Va[b, :], Vb[c, :], Vb[d, :]))
    U = sum(3 * contact.penalty(d, pc[0], pc[1]) for d in ds)
    gate = ca.if_else(pc[1] > 0, pc[0] - ca.mmin(ca.vertcat(*ds)), -1)
    return q, pc, U, gate


def assemble(slots: Sequence[ModuleSlot], interfaces: Sequence[str], *, base: str = "free",
             payload_kg: float = 0.0, contact_mm: float = 9.0,
             contact_stiffness: float = 20.0, engine: EngineOptions | None = None) -> ArmModel:
    """The C3 arm of ``slots`` (base to tip); see the module docstring.  ``engine``:
    how its arm-level Functions are compiled and its numbers computed (None: the
    process's defaults; the modules' own come with their models)."""
    if len(interfaces) != len(slots) - 1:
        raise ValueError("one interface between each pair of modules")
    group_names = tuple(f"{s.name}.{g}" for s in slots for g in s.groups)
    extra_names = tuple(f"{s.name}.{e}" for s in slots for e in s.extra_names)
    # hysteretic modules' thread anchors: a block of the arm's parameters per module
    hist_sizes = [s.model.layout.slices["history"].stop - s.model.layout.slices["history"].start
                  if "history" in s.model.layout.slices else 0 for s in slots]
    layout = arm_layout(group_names, extra_names, int(sum(hist_sizes)))
    names, scale, x_rest = [], [], []
    maps: list[AffineMap] = []
    prev_top = None           # arm index of the previous module's r2 (vertex interface)
    for i, slot in enumerate(slots):
        rest_q = slot.model.rest_coords
        terms, const = [], np.zeros(N_COORDS)
        for c in range(N_COORDS):
            fixed = ((c == R1 and i == 0 and base == "plate")
                     or (c == R1 and i > 0 and interfaces[i - 1] == "plate")
                     or (c == R2 and i < len(slots) - 1 and interfaces[i] == "plate"))
            if fixed:
                const[c] = rest_q[c]                       # clamped to a plate
            elif c == R1 and i > 0:
                terms.append((c, prev_top, 1.0))           # vertex: the shared triangle
            else:
                terms.append((c, len(names), 1.0))
                names.append(f"{slot.name}.{COORD_NAMES[c]}")
                scale.append(slot.model.scale[c])
                x_rest.append(rest_q[c])
        m = AffineMap.build(N_COORDS, terms, const)
        maps.append(m)
        top = [col for r, col, _ in terms if r == R2]
        prev_top = top[0] if top else None
    n = len(names)
    pieces = []
    g_off = e_off = h_off = 0
    history, history_rest = [], []
    P = layout.slices
    for i, (slot, m) in enumerate(zip(slots, maps)):
        E = slot.model
        lay = E.layout
        base_p = E.params(0.0, contact_mm=contact_mm, contact_stiffness=contact_stiffness)
        terms = []
        for j in range(len(slot.groups)):
            terms.append((lay.slices["pressure"].start + j, P["pressure"].start + g_off + j, 1.0))
        for j in range(len(slot.extra_names)):
            terms.append((lay.slices["extra"].start + j, P["extra"].start + e_off + j, 1.0))
            base_p[lay.slices["extra"].start + j] = 0.0
        # w, N per strut along +z, from gravity's axial component
        terms.append((lay.slices["weight"].start, P["gravity"].start + 2, slot.mass_kg / 6))
        const = base_p.copy()
        const[lay.slices["pressure"]] = 0.0
        const[lay.slices["weight"]] = 0.0
        if hist_sizes[i]:
            hs = lay.slices["history"]
            terms += [(hs.start + j, P["history"].start + h_off + j, 1.0) for j in range(hist_sizes[i])]
            history.append((i, P["history"].start + h_off, hist_sizes[i]))
            history_rest.append(const[hs].copy())
            const[hs] = 0.0
            h_off += hist_sizes[i]
        pmap = AffineMap.build(lay.size, terms, const)
        pieces.append(Piece(slot.name, E.fgh, (lambda E=E: E.core_f), m, pmap))
        cmap = AffineMap.build(2, [], [contact_mm, contact_stiffness])
        pieces.append(Piece(f"{slot.name}.contact", E.contact_fgh, (lambda E=E: E.contact_f), m, cmap,
                            gate=len(pieces) - 1))
        g_off += len(slot.groups)
        e_off += len(slot.extra_names)
    # strut contact between neighbouring modules (gated: evaluated only near contact)
    cparams = AffineMap.build(2, [], [contact_mm, contact_stiffness])
    for i in range(len(slots) - 1):
        energy, fgh, gate = _interface_contact(slots[i].model.L, slots[i + 1].model.L, engine)
        a, b = maps[i], maps[i + 1]
        imap = AffineMap.build(16, list(zip(a.rows, a.cols, a.coef)) +
                               [(8 + r, c, w) for r, c, w in zip(b.rows, b.cols, b.coef)],
                               np.concatenate([a.const, b.const]))
        pieces.append(Piece(f"contact {slots[i].name}/{slots[i + 1].name}", fgh, energy,
                            imap, cparams, gate=gate))
    kin = C3Kinematics(slots, maps, engine)
    k = len(slots)
    chain_f, chain_fgh = _chain_piece(k, engine)
    cmap = AffineMap.build(2 * k, [(i, int(kin.h_idx[i]), 1.0) for i in range(k)]
                           + [(k + i, int(kin.psi_idx[i]), 1.0) for i in range(k)])
    pmap = AffineMap.build(6 + k, [(0, P["gravity"].start + 2, 1.0), (1, P["force"].start + 2, 1.0),
                                   (2, P["torque"].start + 2, 1.0), (2, P["axis_torque"].start, 1.0),
                                   (3, P["hold_stiffness"].start, 1.0), (4, P["hold_angle"].start, 1.0)],
                           [0.0] * 5 + [s.mass_kg for s in slots] + [payload_kg])
    # linear in the heights (weights, payload, tip force) and in Σψ (tip torque) but for
    # the hold spring ½k(Σψ − θ)²: its Hessian couples the ψ alone
    pieces.append(Piece("chain", chain_fgh, lambda: chain_f, cmap, pmap, hessian=tuple(range(k, 2 * k))))
    assembly = Assembly(pieces, n, layout.size, engine=engine)
    extra_defaults = np.array([d for s in slots for d in s.model.extra.defaults], float)
    return ArmModel("c3", tuple(s.name for s in slots), tuple(names), np.array(scale),
                    np.array(x_rest), layout, group_names, extra_names, extra_defaults, assembly,
                    kin, tuple(s.model for s in slots), tuple(range(0, 2 * k, 2)),
                    float(np.mean([s.model.L for s in slots])), lateral_loads=False,
                    info={"history": tuple(history),
                          "history_rest": (np.concatenate(history_rest) if history_rest
                                           else np.zeros(0))})


__all__ = ["assemble", "C3Kinematics"]
