"""The arm: modules stacked base to tip in one CasADi energy, solved warm-started.

Each module keeps its 8 reduced coordinates in its own frame (z from its bottom
triangle to its top one).  Module i+1's frame sits on module i's top triangle, turned
by π + ψ_i (the top triangle of a six-bar module is the bottom one turned half a
turn) and raised by h_i.  The arm axis is the z axis of every module: the reduced
coordinates are C3-symmetric, so the modelled arm twists and stretches but cannot bend.

Energy: Σ module energies (threads, muscles at their group pressures, contact, extra
terms such as gripper fingers) + gravity of every strut at its height in the world
+ payload at the tip − τ·(tip rotation) − F·(tip distance from the base).  Interfaces:

* ``vertex``: the top triangle of module i *is* the bottom triangle of module i+1:
  r2_i = r1_(i+1) (one shared coordinate), so a triangle that grows under one module's
  twist pulls on its neighbour;
* ``plate``: both triangles are bolted to a rigid plate: r2_i and r1_(i+1) stay at
  their rest value.

The base fixes the first module's bottom triangle in position and orientation; with
``base: plate`` its size too.  Gravity points from base to
tip when ``hanging``, from tip to base when ``standing``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Mapping

import casadi as ca
import numpy as np

from .module import GRAVITY, ModuleType
from .physics.energy import ParamLayout
from .physics.geometry import LENGTH_COORDS, vertices
from .physics.solver import GRAD_TOL, Equilibrium, Problem, solve


@dataclass(frozen=True)
class ArmState:
    """A solved arm.

    Attributes
    ----------
    q : list of ndarray (8,)
        Each module's reduced coordinates (mm, rad) in its own frame.
    psi_deg, height_mm : list of float
        Per module.
    tip_rotation_deg : float
        Σψ, the tip's rotation about the arm axis relative to the rest pose.
    tip_position_mm : (3,) ndarray
        Centroid of the last module's top triangle, world frame (base centroid at 0,
        z along the arm from the base).
    outputs : list of dict
        Each module type's own outputs (aperture, grip force, ...).
    eq : Equilibrium
        The verified solver result.
    params : ndarray
        The parameter vector it was solved for (:meth:`Arm.params`).
    """

    q: list
    psi_deg: list
    height_mm: list
    tip_rotation_deg: float
    tip_position_mm: np.ndarray
    outputs: list
    eq: Equilibrium
    params: np.ndarray | None = None


class Arm:
    """Modules stacked from base to tip, one energy, one warm-started solver.

    Parameters
    ----------
    modules : list of ModuleType
    interfaces : list of str
        ``vertex`` or ``plate`` between consecutive modules.
    mounting : str
        ``hanging`` or ``standing``.
    base : str
        ``free``: the base holds the first module's bottom triangle in place and
        orientation but not its size (as in the single-module statics of the study,
        which keeps a lone module mirror-symmetric); ``plate``: the triangle is clamped
        to a rigid base plate (r1 fixed at rest).
    payload_kg : float
        Mass hanging from the tip, kg.
    contact_mm, contact_stiffness : float
        Strut contact distance (mm) and penalty stiffness (N/mm).
    """

    def __init__(self, modules: list[ModuleType], interfaces: list[str], mounting: str = "hanging",
                 payload_kg: float = 0.0, contact_mm: float = 9.0, contact_stiffness: float = 20.0,
                 base: str = "free"):
        if len(interfaces) != len(modules) - 1:
            raise ValueError("one interface between each pair of modules")
        self.modules, self.interfaces, self.mounting, self.base = modules, list(interfaces), mounting, base
        self.payload_kg, self.contact_mm, self.contact_stiffness = payload_kg, contact_mm, contact_stiffness
        self.group_names = [f"{m.name}.{g}" for m in modules for g in m.groups]
        self.extra_names = [f"{m.name}.{k}" for m in modules for k in m.extra_parameters]
        self.layout = ParamLayout([("pressure", len(self.group_names)), ("torque", 1), ("force", 1),
                                   ("gravity", 1), ("extra", len(self.extra_names)),
                                   ("hold_stiffness", 1), ("hold_angle", 1)])
        self._build()
        self.snaps = 0
        self.reset()

    # ------------------------------------------------------------------ graph
    def _build(self) -> None:
        free, scale, x_rest = [], [], []
        self._slots: list[list] = []   # per module: 8 entries ('x', index) | ('const', value)
        prev_r2 = None
        for i, m in enumerate(self.modules):
            rest_q = m.energy.rest.q
            slots = []
            for k in range(8):
                if k == 0 and i == 0 and self.base == "plate":
                    slots.append(("const", rest_q[0]))             # clamped to a base plate
                elif k == 0 and i > 0 and self.interfaces[i - 1] == "plate":
                    slots.append(("const", rest_q[0]))
                elif k == 0 and i > 0:
                    slots.append(prev_r2)                           # vertex: shared triangle
                elif k == 3 and i < len(self.modules) - 1 and self.interfaces[i] == "plate":
                    slots.append(("const", rest_q[3]))
                else:
                    slots.append(("x", len(free)))
                    free.append((i, k))
                    scale.append(m.strut_length if LENGTH_COORDS[k] else 1.0)
                    x_rest.append(rest_q[k])
            prev_r2 = slots[3]
            self._slots.append(slots)
        self.n = len(free)
        self.x_rest = np.array(x_rest)
        self.scale = np.array(scale)
        x = ca.SX.sym("x", self.n)
        p = ca.SX.sym("p", self.layout.size)
        # the symbolic energy serves the IPOPT fallback and the tests; Newton uses the
        # assembled evaluator (compiled module pieces + the arm's linear terms)
        f = ca.Function("arm_U", [x, p], [self._energy(x, p)], ["x", "p"], ["U"])
        # stopping at half the verification bound leaves the arm within ~1e-9 rad and
        # ~1e-6 mm of the exact equilibrium (stiffness ~1e3 N·mm/rad, ~1e-2 N/mm) and
        # saves an evaluation on most simulator ticks
        self.problem = Problem(None, self.scale, float(np.mean([m.strut_length for m in self.modules])),
                               f, evaluator=_ArmEvaluator(self), stop_tol=0.5 * GRAD_TOL)

    def module_q(self, x, i: int):
        """Module i's 8 coordinates from the arm vector (symbolic or numeric)."""
        vals = [x[ref] if kind == "x" else ref for kind, ref in self._slots[i]]
        return ca.vertcat(*vals) if isinstance(x, ca.SX) else np.array(vals, float)

    def _energy(self, x, p):
        lay = self.layout
        pres = p[lay.slices["pressure"]]
        extra = p[lay.slices["extra"]]
        g_sign = 1.0 if self.mounting == "hanging" else -1.0
        gz = p[lay.slices["gravity"]][0] * g_sign       # m/s² along +z (base to tip)
        U, z_base, rot = 0, 0, 0
        gi = ei = 0
        for i, m in enumerate(self.modules):
            q = self.module_q(x, i)
            w = m.mass_kg * gz / 6                       # N per strut along +z
            # (element-wise: casadi's vertcat of an empty 1x0 slice adds a row)
            pm = ca.vertcat(self.module_params(i, pres[gi:gi + len(m.groups)], w),
                            *[extra[ei + j] for j in range(len(m.extra_parameters))])
            U += m.model.f(q, pm)
            # the module's struts sit z_base higher in the world than in its own frame
            U += -6 * w * z_base
            z_base = z_base + q[6]
            rot = rot + q[7]
            gi += len(m.groups)
            ei += len(m.extra_parameters)
        U += -self.payload_kg * gz * z_base
        U += -p[lay.slices["torque"]][0] * rot - p[lay.slices["force"]][0] * z_base
        # an object held at the tip (a cap that sticks): a torsional spring to its angle
        U += 0.5 * p[lay.slices["hold_stiffness"]][0] * (rot - p[lay.slices["hold_angle"]][0]) ** 2
        return U

    def module_params(self, i: int, pressures, weight):
        """Module i's core parameter vector (symbolic or numeric pressures/weight)."""
        E = self.modules[i].energy
        base = E.params(0.0, contact_mm=self.contact_mm, contact_stiffness=self.contact_stiffness)
        sl_p, sl_w = E.layout.slices["pressure"], E.layout.slices["weight"]
        if isinstance(pressures, ca.SX) or isinstance(weight, ca.SX):
            v = ca.SX(base)
            v[sl_p] = pressures
            v[sl_w] = weight
            return v
        base[sl_p] = pressures
        base[sl_w] = weight
        return base

    # ------------------------------------------------------------------ solving
    @classmethod
    def from_loaded(cls, loaded) -> "Arm":
        """The arm of a :class:`~modarm.config.arm.LoadedArm` (an arm YAML file)."""
        s = loaded.spec
        return cls(loaded.modules, loaded.interfaces, s.mounting, s.payload_g / 1000.0,
                   s.contact_mm, s.contact_stiffness_n_per_mm, s.base)

    def params(self, pressures: Mapping[str, float] | None = None, torque_nmm: float = 0.0,
               force_n: float = 0.0, gravity: bool = True,
               extra: Mapping[str, float] | None = None, hold_stiffness: float = 0.0,
               hold_angle_deg: float = 0.0) -> np.ndarray:
        """Parameter vector: ``pressures`` by ``module.group`` (MPa), tip torque about
        the axis (N·mm, positive in the sense of positive twist), axial tip force (N,
        positive pulling the tip away from the base), gravity on/off, extra module
        parameters by ``module.name`` (e.g. ``hand.object_diameter_mm``), and an object
        held at the tip: a torsional spring (N·mm/rad) pulling the tip rotation to
        ``hold_angle_deg`` (its reaction is the torque the object feels)."""
        pr = np.zeros(len(self.group_names))
        for name, value in (pressures or {}).items():
            pr[self.group_names.index(name)] = value
        ex = np.array([float(m.extra_parameters[k]) for m in self.modules for k in m.extra_parameters])
        for name, value in (extra or {}).items():
            ex[self.extra_names.index(name)] = value
        return self.layout.pack(pressure=pr, torque=torque_nmm, force=force_n,
                                gravity=GRAVITY if gravity else 0.0, extra=ex,
                                hold_stiffness=hold_stiffness, hold_angle=math.radians(hold_angle_deg))

    #: largest state change accepted in one quasi-static step (strut lengths, rad);
    #: a larger one may be a jump to another branch, so the step is halved
    _NEAR = 0.3

    def solve(self, params: np.ndarray, x0: np.ndarray | None = None,
              start: ArmState | None = None) -> ArmState:
        """Equilibrium reached quasi-statically from the last solved state (or ``start``).

        The parameters move from the last solved ones to ``params`` in steps small
        enough for the arm to follow its branch, as the real arm does while its valves
        fill; a branch that ends on the way (a snap-through) is left for the nearest
        stable state, and counted in :attr:`snaps`.  With ``x0`` the solve starts there
        directly.

        Raises
        ------
        SolverError
            When no stable equilibrium is verified.
        """
        from .errors import SolverError
        params = np.asarray(params, float)
        if start is not None:
            self._x, self._p, self._last_move = start.eq.x, start.params, None
        if x0 is not None:
            eq = solve(self.problem, x0, params, escape_saddle=True)
            if not eq.ok:
                raise SolverError(f"no stable arm equilibrium from the given start: {eq.message}")
            if not self._upright(eq.x):
                raise SolverError(self._collapse_message(eq.x, 1.0))
        else:
            eq = self._follow(params)
        self._x, self._p = eq.x, params
        return self.state(eq, params)

    def _follow(self, target: np.ndarray) -> Equilibrium:
        """Move the loads from the last solved ones to ``target`` in steps whose answers
        stay within :attr:`_NEAR` of the state before them: the whole way at once when
        that holds (every simulator tick), smaller steps where the arm moves a lot."""
        from .errors import SolverError
        start, delta = self._p, target - self._p
        x, s, ds, smallest = self._x, 0.0, 1.0, 1.0 / 1024
        guess = self._predict(delta)
        eq = None
        while s < 1.0:
            s_try = min(1.0, s + ds)
            x0 = guess if (guess is not None and s == 0.0 and s_try == 1.0) else x
            eq = solve(self.problem, x0, start + s_try * delta, fallback=False)
            near = (eq.ok and float(np.max(np.abs(eq.x - x) / self.scale)) < self._NEAR
                    and self._upright(eq.x))
            if not near and ds > smallest:
                ds /= 2
                continue
            if not eq.ok:  # the branch ends here: the arm snaps to the nearest stable state
                eq = solve(self.problem, x, start + s_try * delta, escape_saddle=True)
                if not eq.ok:
                    raise SolverError(f"no stable arm equilibrium at {s_try:.4f} of the way "
                                      f"to the requested loads: {eq.message}")
                self.snaps += 1
            if not self._upright(eq.x):
                raise SolverError(self._collapse_message(eq.x, s_try))
            x, s = eq.x, s_try
            ds = min(2 * ds, 1.0)
        self._last_move = (delta, eq.x - self._x)
        return eq

    def _upright(self, x: np.ndarray) -> bool:
        """Every module's top triangle above its bottom one.  Pushed hard enough, a
        module's struts pass through each other and it turns inside out; the contact
        penalty acts on the distance between strut axes, which grows again once they
        have crossed, so such a state can look like an equilibrium: it is a collapse."""
        return bool(np.all(x[self.problem.evaluator.h_idx] > 0.0))

    def _collapse_message(self, x: np.ndarray, s: float) -> str:
        hs = x[self.problem.evaluator.h_idx]
        worst = int(np.argmin(hs))
        return (f"the arm collapses at {s:.3f} of the way to the requested loads: module "
                f"'{self.modules[worst].name}' would turn inside out (height {hs[worst]:.1f} mm); "
                f"its strut contact cannot carry this load")

    def _predict(self, delta: np.ndarray):
        """Secant start for a load change along the previous one (simulator ticks):
        the last state change scaled to this step; None when the loads turned."""
        last = getattr(self, "_last_move", None)
        if last is None:
            return None
        d0, dx0 = last
        n0 = float(d0 @ d0)
        if n0 == 0.0:
            return None
        ratio = float(delta @ d0) / n0
        cos = float(delta @ d0) / (np.sqrt(n0 * float(delta @ delta)) or 1.0)
        if cos < 0.99 or not 0.0 < ratio < 2.0:
            return None
        return self._x + ratio * dx0

    def state(self, eq: Equilibrium, params: np.ndarray) -> ArmState:
        ev = self.problem.evaluator
        Q = ev.X.copy()                       # fixed coordinates are already in place
        Q.ravel()[ev.dst] = eq.x[ev.src]
        extra = dict(zip(self.extra_names, params[self.layout.slices["extra"]]))
        outs = []
        for m, q in zip(self.modules, Q):
            mine = {k: extra[f"{m.name}.{k}"] for k in m.extra_parameters}
            outs.append(m.outputs(q, mine) if mine or type(m).outputs is not ModuleType.outputs else {})
        psi, h = Q[:, 7], Q[:, 6]
        return ArmState(list(Q), np.degrees(psi).tolist(), h.tolist(), math.degrees(psi.sum()),
                        np.array([0.0, 0.0, h.sum()]), outs, eq, np.array(params, float))

    def reset(self) -> None:
        """Back to the unloaded rest shape (no pressure, no gravity, no load)."""
        self._x, self._p = self.x_rest.copy(), self.params(gravity=False)
        self._last_move = None

    # ------------------------------------------------------------------ geometry
    def world_vertices(self, state: ArmState) -> list[np.ndarray]:
        """Each module's 12 vertices in the world frame, mm."""
        out, theta, z = [], 0.0, 0.0
        for m, q in zip(self.modules, state.q):
            V = vertices(q, m.strut_length)
            c = np.array([q[0] / 2, math.sqrt(3) * q[0] / 6, 0.0])
            R = np.array([[math.cos(theta), -math.sin(theta), 0], [math.sin(theta), math.cos(theta), 0],
                          [0, 0, 1]])
            out.append((V - c) @ R.T + [0, 0, z])
            theta += math.pi + q[7]
            z += q[6]
        return out


class _ArmEvaluator:
    """(x, p) -> (U, ∇U, ∇²U) of the arm, assembled from each module's compiled
    function.  The arm-level terms (gravity offsets, payload, tip wrench, hold spring)
    are linear or quadratic in the h's and ψ's and are added here exactly.

    Every module's inputs and outputs live in rows of shared arrays, so gathering the
    modules' coordinates is one indexed copy and scattering their gradients and
    Hessians into the arm's is one ``bincount`` each (the arm is called ~10⁴ times per
    simulated run: Python overhead matters as much as the compiled calls)."""

    def __init__(self, arm: Arm):
        self.arm = arm
        k, n = len(arm.modules), arm.n
        self.X, self.P = np.zeros((k, 8)), [None] * k
        self.U, self.G, self.H = np.zeros((k, 1)), np.zeros((k, 8)), np.zeros((k, 8, 8))
        self.calls, self._buffers = [], []
        src, dst, g_sel, g_to, h_sel, h_to = [], [], [], [], [], []
        for i, m in enumerate(arm.modules):
            fn = m.model.fgh
            self.P[i] = np.zeros(fn.size1_in(1))
            buf, call = fn.buffer()
            buf.set_arg(0, memoryview(self.X[i]))
            buf.set_arg(1, memoryview(self.P[i]))
            buf.set_res(0, memoryview(self.U[i]))
            buf.set_res(1, memoryview(self.G[i]))
            buf.set_res(2, memoryview(self.H[i]))
            self.calls.append(call)
            self._buffers.append(buf)           # they hold the memoryviews alive
            for c, (kind, ref) in enumerate(arm._slots[i]):
                if kind == "x":
                    src.append(ref)
                    dst.append(8 * i + c)
                else:
                    self.X[i, c] = ref          # fixed coordinates stay in the buffer
            free = [(c, ref) for c, (kind, ref) in enumerate(arm._slots[i]) if kind == "x"]
            for c, ref in free:
                g_sel.append(8 * i + c)
                g_to.append(ref)
                for c2, ref2 in free:
                    h_sel.append(64 * i + 8 * c + c2)
                    h_to.append(n * ref + ref2)
        self.src, self.dst = np.array(src), np.array(dst)
        self.g_sel, self.g_to = np.array(g_sel), np.array(g_to)
        self.h_sel, self.h_to = np.array(h_sel), np.array(h_to)
        self.h_idx = np.array([arm._slots[i][6][1] for i in range(k)])
        self.psi_idx = np.array([arm._slots[i][7][1] for i in range(k)])
        self.ix_psi = np.ix_(self.psi_idx, self.psi_idx)
        self._p_key = None
        self.n = n
        # flat views of the shared buffers (no per-call ravel)
        self.X_flat, self.G_flat, self.H_flat = self.X.reshape(-1), self.G.reshape(-1), self.H.reshape(-1)
        # where each module's pressures, weight and extras sit in its parameter buffer
        self._param_maps, gi, ei = [], 0, 0
        for i, m in enumerate(arm.modules):
            E = m.energy
            self.P[i][:E.layout.size] = arm.module_params(i, np.zeros(len(m.groups)), 0.0)
            n_e = len(m.extra_parameters)
            self._param_maps.append((self.P[i], E.layout.slices["pressure"], E.layout.slices["weight"],
                                     slice(E.layout.size, E.layout.size + n_e),
                                     slice(gi, gi + len(m.groups)), slice(ei, ei + n_e), m.mass_kg))
            gi += len(m.groups)
            ei += n_e

    def _set_params(self, p) -> np.ndarray:
        """Write each module's parameters into its buffer; return ∂U/∂h_j of the
        arm's linear terms (every weight further out, the payload, the tip force)."""
        arm, lay = self.arm, self.arm.layout
        pres, extra = p[lay.slices["pressure"]], p[lay.slices["extra"]]
        gz = p[lay.slices["gravity"]][0] * (1.0 if arm.mounting == "hanging" else -1.0)
        weights = np.empty(len(arm.modules))
        for i, (buf, sl_p, sl_w, sl_e, src_p, src_e, mass) in enumerate(self._param_maps):
            buf[sl_p] = pres[src_p]
            buf[sl_w] = mass * gz / 6
            buf[sl_e] = extra[src_e]
            weights[i] = mass * gz
        beyond = np.concatenate([np.cumsum(weights[::-1])[::-1][1:], [0.0]])
        return -(beyond + arm.payload_kg * gz + p[lay.slices["force"]][0])

    def __call__(self, x, p):
        key = p.tobytes()
        if key != self._p_key:  # the module parameters only change with p
            lay = self.arm.layout
            self._p_key, self._dh = key, self._set_params(p)
            self._tip = tuple(float(p[lay.slices[s]][0]) for s in ("torque", "hold_stiffness", "hold_angle"))
        n = self.n
        self.X_flat[self.dst] = x[self.src]
        for call in self.calls:
            call()
        # Σ_j dh_j h_j reproduces Σ_i −W_i z_base_i − (payload g + F) z_tip
        U = float(self.U.sum()) + float(self._dh @ x[self.h_idx])
        G = np.bincount(self.g_to, weights=self.G_flat[self.g_sel], minlength=n)
        H = np.bincount(self.h_to, weights=self.H_flat[self.h_sel], minlength=n * n).reshape(n, n)
        G[self.h_idx] += self._dh
        tau, k, th = self._tip
        rot = float(x[self.psi_idx].sum())
        U += -tau * rot + 0.5 * k * (rot - th) ** 2
        G[self.psi_idx] += -tau + k * (rot - th)
        if k:
            H[self.ix_psi] += k
        return U, G, H


def arm_topology(arm: Arm) -> dict:
    """What never changes in the arm's drawing (cached on the arm): struts and threads
    as vertex-index pairs into the stacked vertices (12 per module), each muscle as the
    4-vertex polyline it is routed along (far end of strut a, a, b, far end of strut
    b) with its ``module.group``, and the module of each vertex."""
    cached = getattr(arm, "_topology", None)
    if cached is not None:
        return cached
    from .physics.geometry import STRUT_INDEX, THREAD_INDEX, VERTEX_INDEX, strut_partner
    struts, threads, muscles, groups, owner = [], [], [], [], []
    for i, m in enumerate(arm.modules):
        off = 12 * i
        struts.append(STRUT_INDEX + off)
        threads.append(THREAD_INDEX + off)
        E = m.energy
        for k, orbit in enumerate(E.orbits):
            if orbit.degenerate:
                continue
            for a, b in orbit.muscles:
                muscles.append([off + VERTEX_INDEX[v] for v in (strut_partner(a), a, b, strut_partner(b))])
                groups.append(f"{m.name}.{m.groups[E.groups[k]]}")
        owner += [i] * 12
    arm._topology = {"struts": np.vstack(struts), "threads": np.vstack(threads),
                     "muscles": np.array(muscles, dtype=int).reshape(-1, 4),
                     "muscle_groups": groups, "module_of_vertex": np.array(owner)}
    return arm._topology


def arm_geometry(arm: Arm, state: ArmState, pressures: Mapping[str, float] | None = None) -> dict:
    """The arm's drawing in the world frame, as the rerun sink's ``geometry`` mapping:
    :func:`arm_topology` plus the stacked vertices (mm) and each muscle's pressure (MPa,
    from ``pressures`` by ``module.group``)."""
    topo = arm_topology(arm)
    pressures = pressures or {}
    return {"vertices": np.vstack(arm.world_vertices(state)),
            "struts": topo["struts"], "threads": topo["threads"], "muscles": topo["muscles"],
            "muscle_pressure_mpa": np.array([float(pressures.get(g, 0.0)) for g in topo["muscle_groups"]]),
            "module_of_vertex": topo["module_of_vertex"]}


def predict(arm: Arm, pressures: Mapping[str, float] | None = None, torque_nmm: float = 0.0,
            force_n: float = 0.0, gravity: bool = True,
            extra: Mapping[str, float] | None = None) -> tuple[ArmState, ArmState, dict]:
    """What the arm does under the given pressures and tip load.

    The arm is first solved at zero pressure with the same gravity and no tip load (its
    resting pose, where a motion-capture session is zeroed), then the pressures and
    loads are applied quasi-statically from there.  Returns (rest, loaded, report),
    ``report`` being the documented JSON of ``modarm arm``.
    """
    arm.reset()
    rest = arm.solve(arm.params(gravity=gravity, extra=extra))
    state = arm.solve(arm.params(pressures, torque_nmm, force_n, gravity, extra))
    modules = []
    for m, q, psi, h, out, q0 in zip(arm.modules, state.q, state.psi_deg, state.height_mm,
                                      state.outputs, rest.q):
        modules.append({"name": m.name, "type": m.type_name, "psi_deg": psi, "height_mm": h,
                        "psi_from_rest_deg": psi - math.degrees(q0[7]),
                        "height_ratio": h / m.energy.rest.height,
                        "r1_mm": float(q[0]), "r2_mm": float(q[3]),
                        **{k: float(v) for k, v in out.items()}})
    aperture = next((o["aperture_mm"] for o in state.outputs if "aperture_mm" in o), None)
    report = {
        "modules": modules,
        "tip": {"rotation_deg": state.tip_rotation_deg - rest.tip_rotation_deg,
                "rotation_abs_deg": state.tip_rotation_deg,
                "rest_rotation_deg": rest.tip_rotation_deg,
                "position_mm": [float(v) for v in state.tip_position_mm],
                "rest_position_mm": [float(v) for v in rest.tip_position_mm]},
        "gripper_aperture_mm": aperture,
        "loads": {"pressures_mpa": dict(pressures or {}), "torque_nmm": torque_nmm,
                  "force_n": force_n, "gravity": gravity, "mounting": arm.mounting},
        "solver": {"grad_norm_n": state.eq.grad_norm, "min_eig": state.eq.min_eig,
                   "status": state.eq.status, "snaps": arm.snaps},
    }
    return rest, state, report
