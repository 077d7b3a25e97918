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

The base is a rigid plate (r1 of the first module fixed).  Gravity points from base to
tip when ``hanging``, from tip to base when ``standing``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Mapping

import casadi as ca
import numpy as np

from .module import GRAVITY, ModuleType
from .physics.energy import ParamLayout
from .physics.geometry import LENGTH_COORDS, vertices
from .physics.solver import Equilibrium, Problem, solve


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
    """

    q: list
    psi_deg: list
    height_mm: list
    tip_rotation_deg: float
    tip_position_mm: np.ndarray
    outputs: list
    eq: Equilibrium


class Arm:
    """Modules stacked from base to tip, one energy, one warm-started solver.

    Parameters
    ----------
    modules : list of ModuleType
    interfaces : list of str
        ``vertex`` or ``plate`` between consecutive modules.
    mounting : str
        ``hanging`` or ``standing``.
    payload_kg : float
        Mass hanging from the tip, kg.
    contact_mm, contact_stiffness : float
        Strut contact distance (mm) and penalty stiffness (N/mm).
    """

    def __init__(self, modules: list[ModuleType], interfaces: list[str], mounting: str = "hanging",
                 payload_kg: float = 0.0, contact_mm: float = 9.0, contact_stiffness: float = 20.0):
        if len(interfaces) != len(modules) - 1:
            raise ValueError("one interface between each pair of modules")
        self.modules, self.interfaces, self.mounting = modules, list(interfaces), mounting
        self.payload_kg, self.contact_mm, self.contact_stiffness = payload_kg, contact_mm, contact_stiffness
        self.group_names = [f"{m.name}.{g}" for m in modules for g in m.groups]
        self.extra_names = [f"{m.name}.{k}" for m in modules for k in m.extra_parameters]
        self.layout = ParamLayout([("pressure", len(self.group_names)), ("torque", 1), ("force", 1),
                                   ("gravity", 1), ("extra", len(self.extra_names))])
        self._build()
        self._x = self.x_rest.copy()

    # ------------------------------------------------------------------ graph
    def _build(self) -> None:
        free, scale, x_rest = [], [], []
        self._slots: list[list] = []   # per module: 8 entries ('x', index) | ('const', value)
        prev_r2 = None
        for i, m in enumerate(self.modules):
            rest_q = m.energy.rest.q
            slots = []
            for k in range(8):
                if k == 0 and i == 0:
                    slots.append(("const", rest_q[0]))             # base plate
                elif k == 0 and self.interfaces[i - 1] == "plate":
                    slots.append(("const", rest_q[0]))
                elif k == 0:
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
        U = self._energy(x, p)
        # dense outputs: the solver reads them through raw buffers
        g = ca.densify(ca.gradient(U, x))
        H = ca.densify(ca.hessian(U, x)[0])
        fgh = ca.Function("arm_fgh", [x, p], [U, g, H], ["x", "p"], ["U", "grad", "hess"])
        f = ca.Function("arm_U", [x, p], [U], ["x", "p"], ["U"])
        self.problem = Problem(fgh, self.scale, float(np.mean([m.strut_length for m in self.modules])), f)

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
            E = m.energy
            q = self.module_q(x, i)
            w = m.mass_kg * gz / 6                       # N per strut along +z
            mp = E.layout.pack(pressure=np.zeros(E.n_groups), installed=np.ones(len(E.orbits)))
            pm = ca.SX(mp)
            pm[E.layout.slices["pressure"]] = pres[gi:gi + len(m.groups)]
            pm[E.layout.slices["weight"]] = w
            pm[E.layout.slices["contact_mm"]] = self.contact_mm
            pm[E.layout.slices["contact_stiffness"]] = self.contact_stiffness
            V = vertices(q, m.strut_length)
            U += E.expression(q, pm, V)
            ex = {k: extra[ei + j] for j, k in enumerate(m.extra_parameters)}
            U += m.extra_energy(q, V, ex)
            # the module's struts sit z_base higher in the world than in its own frame
            U += -6 * w * z_base
            z_base = z_base + q[6]
            rot = rot + q[7]
            gi += len(m.groups)
            ei += len(m.extra_parameters)
        U += -self.payload_kg * gz * z_base
        U += -p[lay.slices["torque"]][0] * rot - p[lay.slices["force"]][0] * z_base
        return U

    # ------------------------------------------------------------------ solving
    def params(self, pressures: Mapping[str, float] | None = None, torque_nmm: float = 0.0,
               force_n: float = 0.0, gravity: bool = True,
               extra: Mapping[str, float] | None = None) -> np.ndarray:
        """Parameter vector: ``pressures`` by ``module.group`` (MPa), tip torque about
        the axis (N·mm, positive in the sense of positive twist), axial tip force (N,
        positive pulling the tip away from the base), gravity on/off, extra module
        parameters by ``module.name`` (e.g. ``hand.object_diameter_mm``)."""
        pr = np.zeros(len(self.group_names))
        for name, value in (pressures or {}).items():
            pr[self.group_names.index(name)] = value
        ex = np.array([float(m.extra_parameters[k]) for m in self.modules for k in m.extra_parameters])
        for name, value in (extra or {}).items():
            ex[self.extra_names.index(name)] = value
        return self.layout.pack(pressure=pr, torque=torque_nmm, force=force_n,
                                gravity=GRAVITY if gravity else 0.0, extra=ex)

    def solve(self, params: np.ndarray, x0: np.ndarray | None = None) -> ArmState:
        """Equilibrium, warm-started from the last answer (or ``x0``).

        Raises
        ------
        SolverError
            When no stable equilibrium is verified.
        """
        from .errors import SolverError
        start = self._x if x0 is None else x0
        eq = solve(self.problem, start, params, escape_saddle=True)
        if not eq.ok:
            eq2 = solve(self.problem, self.x_rest, params, escape_saddle=True)
            if not eq2.ok:
                raise SolverError(f"no stable arm equilibrium: {eq.message}")
            eq = eq2
        self._x = eq.x
        return self.state(eq, params)

    def state(self, eq: Equilibrium, params: np.ndarray) -> ArmState:
        qs = [self.module_q(eq.x, i) for i in range(len(self.modules))]
        extra = dict(zip(self.extra_names, params[self.layout.slices["extra"]]))
        outs = []
        for m, q in zip(self.modules, qs):
            mine = {k: extra[f"{m.name}.{k}"] for k in m.extra_parameters}
            outs.append(m.outputs(q, mine))
        rot = sum(q[7] for q in qs)
        return ArmState(qs, [math.degrees(q[7]) for q in qs], [float(q[6]) for q in qs],
                        math.degrees(rot), np.array([0.0, 0.0, sum(q[6] for q in qs)]), outs, eq)

    def reset(self) -> None:
        self._x = self.x_rest.copy()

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
