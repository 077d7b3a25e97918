"""An arm in motion: masses, damping and pneumatics for the variational integrator of
:mod:`modarm.physics.dynamics`, and its natural modes.

:class:`ArmDynamics` is built once per arm (the masses from each module type's
``mass_g``, split by :class:`DynamicsConfig`'s ``end_mass_fraction``; the muscles of
every valve group with their rest lengths, for the groups' volumes) and advances a
:class:`~modarm.physics.dynamics.DynamicState` over an interval with the loads ramping
from their value at its start to the end (``advance``).  Everything that is an
assumption (masses' split, damping, valve conductance, tube volume) is a field of
:class:`DynamicsConfig`, read from the arm file's ``dynamics:`` section.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..physics.engine.arrays import unique
from ..physics.dynamics import (END_MASS_FRACTION, Damping, DynamicState, VariationalIntegrator,
                                arm_elements, modes, vertex_mass_matrix)
from ..physics.pneumatics import P_ATM_PA, ValveFlow, muscle_volume_mm3, step_pressure
from .build import Arm
from .statics import ArmState, state_of


@dataclass(frozen=True)
class DynamicsConfig:
    """What the dynamic model assumes (the arm file's ``dynamics:``; every default an
    assumption to replace by measurements).

    Attributes
    ----------
    end_mass_fraction : float
        Share of each module's mass in its 12 strut ends (fittings), the rest in 6
        uniform rods.
    damping : Damping
        Kelvin–Voigt coefficients on the threads' and muscles' length rates, N·s/mm.
    pneumatics : str
        ``iso6358`` (valve and tube as a sonic conductance; group volume from the
        muscles' contraction) or ``first_order`` (the quasi-static backend's lag).
    valve : ValveFlow
        Sonic conductance C, critical ratio b and tube volume of every valve.
    muscle_r0_mm : float
        Inner radius for a muscle's volume when its law has none (a measured table).
    step_s : float or None
        The integration step; None: the run's tick.
    mass_scale : float
        Every mass times s and the damping times √s (1: as built; → 0: the quasi-static
        limit): the damping ratio of every mode stays as it is, its period shrinks by √s.
    """

    end_mass_fraction: float = END_MASS_FRACTION
    damping: Damping = field(default_factory=Damping)
    pneumatics: str = "iso6358"
    valve: ValveFlow = field(default_factory=ValveFlow)
    muscle_r0_mm: float = 1.5
    step_s: float | None = None
    mass_scale: float = 1.0


class ArmDynamics:
    """The dynamic model of one arm (see the module docstring)."""

    def __init__(self, arm: Arm, config: DynamicsConfig | None = None):
        self.arm, self.config = arm, config or DynamicsConfig()
        c = self.config
        masses = [c.mass_scale * m.mass_kg for m in arm.modules]
        self.Mv = vertex_mass_matrix(masses, c.mass_scale * arm.payload_kg, c.end_mass_fraction)
        root = math.sqrt(c.mass_scale)          # the same damping ratio at every mass scale
        self.elements = arm_elements(arm.model.modules, Damping(
            root * c.damping.thread_ns_per_mm, root * c.damping.muscle_ns_per_mm))
        self.integrator = VariationalIntegrator(arm.model, self.Mv, self.elements)
        self._groups = self._muscle_groups()
        # every group's muscles in one array per law (a tick's volumes and tensions are a
        # few vectorised calls, not one per group or per muscle)
        self._names = list(self._groups)
        idx = [v[0] for v in self._groups.values()]
        self._slot = np.concatenate([np.full(len(i), k) for k, i in enumerate(idx)]).astype(int) \
            if idx else np.zeros(0, int)
        self._idx = np.concatenate(idx).astype(int) if idx else np.zeros(0, int)
        self._rest = np.concatenate([v[1] for v in self._groups.values()]) if idx else np.zeros(0)
        self._r0 = np.concatenate([v[2] for v in self._groups.values()]) if idx else np.zeros(0)
        self._braid = np.concatenate([np.full(len(v[0]), v[3]) for v in self._groups.values()]) \
            if idx else np.zeros(0)
        self._count = np.bincount(self._slot, minlength=len(self._names))
        self._laws = self._law_blocks()
        # one braid angle per law (muscle_volume_mm3 takes it as a scalar), found once
        self._braids = [(float(b), self._braid == b) for b in unique(self._braid)]
        # each muscle's pressure: its group's entry of the parameter vector
        ps = arm.model.layout.slices["pressure"]
        where = {g: ps.start + k for k, g in enumerate(arm.model.group_names)}
        self._p_of_muscle = np.array([where[g] for g in self._names], int)[self._slot] \
            if len(self._slot) else np.zeros(0, int)

    # ------------------------------------------------------------------ volumes
    def _muscle_groups(self) -> dict[str, tuple[np.ndarray, np.ndarray, np.ndarray, float]]:
        """``module.group`` -> (element indices, rest lengths, r0 per muscle, braid angle)."""
        el = self.elements
        V_rest, _ = self.arm.model.kinematics.vertex_jacobian(self.arm.model.x_rest)
        rest = el.lengths(V_rest)
        out = {}
        for k, m in enumerate(self.arm.modules):
            law = m.materials.muscle
            r0 = float(getattr(law, "r0_mm", self.config.muscle_r0_mm))
            braid = float(law.passive.braid_angle_deg)
            for gi, g in enumerate(m.groups):
                idx = np.flatnonzero((el.module == k) & (el.group == gi))
                out[f"{m.name}.{g}"] = (idx, rest[idx], np.full(len(idx), r0), braid)
        return out

    def _law_blocks(self) -> list:
        """(muscle law, positions in the group-ordered muscle arrays) per distinct law that
        gives a tension numerically (Tondu–Lopez)."""
        blocks: dict[int, list] = {}
        at = 0
        for k, m in enumerate(self.arm.modules):
            for g in m.groups:
                n = len(self._groups[f"{m.name}.{g}"][0])
                law = m.materials.muscle
                if hasattr(law, "tension"):
                    blocks.setdefault(id(law), [law, []])[1].extend(range(at, at + n))
                at += n
        return [(law, np.array(pos, int)) for law, pos in blocks.values()]

    def group_volumes_mm3(self, x: np.ndarray) -> dict[str, float]:
        """Every valve group's muscles' inner volume at the state x, mm³."""
        lengths = self.integrator.lengths(x)
        eps = 1.0 - lengths[self._idx] / self._rest
        vol = np.empty(len(eps))
        for braid, at in self._braids:
            vol[at] = muscle_volume_mm3(self._r0[at], self._rest[at], eps[at], braid)
        total = np.bincount(self._slot, weights=vol, minlength=len(self._names))
        return {g: float(v) for g, v in zip(self._names, total)}

    def muscle_tension_n(self, state: ArmState) -> dict[str, float]:
        """Mean active + passive tension of each group's muscles at a state (N; laws that
        give a tension numerically: Tondu–Lopez)."""
        lengths = self.integrator.lengths(state.x)[self._idx]
        p = state.params[self._p_of_muscle]
        total = np.zeros(len(self._names))
        counted = np.zeros(len(self._names), bool)
        for law, pos in self._laws:
            t = law.tension(lengths[pos], self._rest[pos], p[pos])
            total += np.bincount(self._slot[pos], weights=t, minlength=len(self._names))
            counted[self._slot[pos]] = True
        return {g: float(total[k] / self._count[k]) for k, g in enumerate(self._names)
                if counted[k] and self._count[k]}

    # ------------------------------------------------------------------ motion
    def at_rest(self, state: ArmState) -> DynamicState:
        """The dynamic state of an equilibrium at rest (no velocity)."""
        return DynamicState(0.0, np.array(state.x, float), np.zeros(len(state.x)), None)

    def advance(self, dyn: DynamicState, p_start: np.ndarray, p_end: np.ndarray,
                duration_s: float, steps: int = 1) -> DynamicState:
        """``steps`` steps over ``duration_s``, the parameters ramping linearly from
        ``p_start`` to ``p_end`` (each step sees its middle's)."""
        h = duration_s / steps
        for j in range(steps):
            dyn = self._step(dyn, p_start + (j / steps) * (p_end - p_start),
                             p_start + ((j + 1) / steps) * (p_end - p_start), h, 0)
        return dyn

    def _step(self, dyn, pa, pb, h, depth):
        """One step from loads pa to pb; halved (recursively, up to 1/256) where Newton
        does not converge (a violent event: struts striking each other)."""
        try:
            return self.integrator.step(dyn, 0.5 * (pa + pb), h)
        except ArithmeticError:
            if depth >= 8:
                raise
            pm = 0.5 * (pa + pb)
            half = self._step(dyn, pa, pm, 0.5 * h, depth + 1)
            return self._step(half, pm, pb, 0.5 * h, depth + 1)

    def state(self, dyn: DynamicState, params: np.ndarray) -> ArmState:
        """The configuration as an ArmState (not an equilibrium: ``eq`` is None)."""
        return state_of(self.arm, dyn.x, params)

    def energy(self, dyn: DynamicState, params: np.ndarray) -> tuple[float, float]:
        return self.integrator.energy(dyn, params)

    def modes(self, state: ArmState, n: int = 6) -> tuple[np.ndarray, np.ndarray]:
        """The n lowest natural frequencies (Hz) and mode shapes of small motions about
        the equilibrium ``state``."""
        return modes(self.arm.model, self.Mv, state.x, state.params, n)


def _describe_c3(arm: Arm, state: ArmState, z: np.ndarray) -> dict:
    """A C3 mode: twist or stretch (whichever moves the tip triangle's corners more),
    and the module whose own shape changes most."""
    kin = arm.model.kinematics
    e = 1e-4
    plus, minus = state.x + e * z, state.x - e * z
    rp, cp, _ = kin.tip(plus, state.params)
    rm, cm, _ = kin.tip(minus, state.params)
    axial = float(abs(cp[2] - cm[2]) / (2 * e))
    twist = abs(rp - rm) / (2 * e)
    top = np.vstack(kin.world_vertices(state.x))[-3:]          # the tip triangle (A22 B22 C22)
    radius = float(np.linalg.norm(top - top.mean(axis=0), axis=1).mean())
    own = []
    for mm, qp, qm in zip(arm.model.modules, kin.module_coords(plus), kin.module_coords(minus)):
        own.append(float(np.abs(mm.vertices(qp) - mm.vertices(qm)).max()) / (2 * e))
    return {"kind": "twist" if twist * radius > axial else "stretch",
            "direction": [0.0, 0.0, 1.0], "module": arm.modules[int(np.argmax(own))].name,
            "axial_mm": axial, "twist_deg": math.degrees(twist)}


def describe_modes(arm: Arm, state: ArmState, freqs, shapes) -> list[dict]:
    """What each mode does (the same words as the stability report's softest mode)."""
    from .stability import describe_mode
    arm3 = arm
    out = []
    for f, z in zip(freqs, shapes.T):
        if arm.family_info.bends:
            d = describe_mode(arm3, state.x, state.params, z)
        else:
            d = _describe_c3(arm, state, z)
        out.append({"frequency_hz": float(f), **d})
    return out


def modes_report(arm: Arm, state: ArmState, n: int = 6,
                 config: DynamicsConfig | None = None) -> list[dict]:
    """The n lowest natural modes about an equilibrium, for ``modarm arm --modes``'s JSON:
    per mode ``frequency_hz``, what it does (``kind``, ``direction``, the tip's motion per
    mm of largest vertex motion, as the stability report's softest mode) and
    ``vertex_motion_mm`` (every vertex's motion, base frame, module by module in the
    order of docs/conventions.md §1, scaled to 1 mm largest)."""
    if n < 1:
        return []
    dyn = ArmDynamics(arm, config)
    freqs, shapes = dyn.modes(state, n)
    out = describe_modes(arm, state, freqs, shapes)
    _, J = arm.model.kinematics.vertex_jacobian(state.x)
    for d, z in zip(out, shapes.T):
        d["vertex_motion_mm"] = [[round(float(v), 6) for v in row] for row in (J @ z).reshape(-1, 3)]
        d["shape"] = z
    return out


__all__ = ["DynamicsConfig", "ArmDynamics", "describe_modes", "modes_report", "Damping", "ValveFlow",
           "P_ATM_PA", "step_pressure"]
