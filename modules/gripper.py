"""Module III, gripper: the torsion module's 12 muscles driven together by one group.

Both arrangements at equal pressure cancel their twists and draw the top triangle in;
rubber fingers are fixed to the top-layer strut ends (A22, B22, C22): each leaves its
strut bent towards the axis by ``finger_bend_deg`` (90°: square to the strut), with
length ``finger_length_mm``, so the fingertips follow the struts as they tilt.  The
aperture is twice the fingertips' mean distance from the axis.  Holding a cylinder of diameter D, each finger bends by δ = D/2 − ρ (ρ the
fingertip's distance from the axis as if the finger were rigid) and pushes on it with
k_f δ: that bending energy ½ k_f δ² is part of the module's energy, so gripping an
object also resists the closing.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import casadi as ca

from modarm.config.loader import in_range, non_negative, positive
from modarm.module import ModuleType, arrangement_param
from modarm.physics.arrangements import parse
from modarm.physics.topology import VERTEX_INDEX

_TIPS = [(VERTEX_INDEX[f"{x}21"], VERTEX_INDEX[f"{x}22"]) for x in "ABC"]


@dataclass(frozen=True)
class GripperParams:
    strut_length_mm: float = field(default=130.0, metadata={"check": positive()})
    #: module mass including fingers, g (an assumption: the rest of the paper's 339 g)
    mass_g: float = field(default=93.0, metadata={"check": positive()})
    arrangement: str = "(A11 A21, A12 C22)"
    #: rubber finger from the strut end to its tip, mm (an assumption)
    finger_length_mm: float = field(default=40.0, metadata={"check": non_negative()})
    #: angle between strut and finger, towards the axis, degrees (an assumption)
    finger_bend_deg: float = field(default=90.0, metadata={"check": in_range(0.0, 150.0)})
    #: fingertip stiffness against an object, N/mm (an assumption: a stiff rubber pad)
    finger_stiffness_n_per_mm: float = field(default=8.0, metadata={"check": positive()})
    #: friction coefficient finger/object (an assumption: rubber pads on a knurled cap;
    #: with 1.0 the modelled grip slips below the paper's cap torque)
    friction: float = field(default=1.5, metadata={"check": positive()})

    def __validate__(self, ctx):
        arr = arrangement_param(ctx, self.arrangement)
        if arr.self_mirror:
            ctx.error("arrangement", f"{arr.name} is its own mirror: the gripper needs an "
                      f"arrangement and its mirror (twelve different muscles)")
        if any(o.degenerate for o in arr.orbits):
            ctx.error("arrangement", f"{arr.name} has an orbit joining the two ends of one strut: "
                      f"those muscles cannot act")


class GripperModule(ModuleType):
    type_name = "gripper"
    Params = GripperParams
    groups = ("grip",)
    #: diameter of the object between the fingers, mm (0: nothing in the hand)
    extra_parameters = {"object_diameter_mm": 0.0}

    def orbits(self):
        plus = parse(self.params.arrangement)
        return list(plus.orbits) + list(plus.mirror().orbits), [0, 0, 0, 0]

    def _tip_radius(self, V, k: int):
        """Distance (mm) of finger k's tip (k = 0, 1, 2: on A22, B22, C22) from the module
        axis, rigid finger, as a CasADi expression of the symbolic vertices ``V`` (12×3).
        Each finger is its own expression, so the terms are C3-symmetric as a whole and
        act on every finger in the 3D model (where the three may differ)."""
        i, j = _TIPS[k]
        top = V[j, :]
        u = (top - V[i, :]) / self.strut_length                      # strut direction
        c = (V[VERTEX_INDEX["A11"], :] + V[VERTEX_INDEX["B11"], :] + V[VERTEX_INDEX["C11"], :]) / 3
        inward = c - top
        inward = ca.horzcat(inward[0], inward[1], 0)
        w = inward - ca.dot(inward, u) * u                           # ⟂ strut, towards the axis
        w = w / ca.sqrt(ca.dot(w, w))
        beta = math.radians(self.params.finger_bend_deg)
        tip = top + self.params.finger_length_mm * (math.cos(beta) * u + math.sin(beta) * w)
        d = tip - c
        return ca.sqrt(d[0] ** 2 + d[1] ** 2)

    def _fingers(self, V, extra):
        """(tip radius, bending δ) of each finger."""
        D = extra["object_diameter_mm"]
        out = []
        for k in range(3):
            rho = self._tip_radius(V, k)
            out.append((rho, ca.if_else(D > 0, ca.fmax(D / 2 - rho, 0), 0)))
        return out

    def extra_energy(self, q, V, extra):
        k_f = self.params.finger_stiffness_n_per_mm
        return sum(0.5 * k_f * delta ** 2 for _, delta in self._fingers(V, extra))

    def output_expressions(self, q, V, extra):
        """Aperture, grip force and holding torque: the same fingertip geometry as the
        energy's, compiled with the model (the simulator asks for them at every tick)."""
        D = extra["object_diameter_mm"]
        fingers = self._fingers(V, extra)
        rho = sum(r for r, _ in fingers) / 3
        touching = sum(d for _, d in fingers)
        grip = self.params.finger_stiffness_n_per_mm * touching        # sum over the fingers
        return {"aperture_mm": ca.if_else(touching > 0, D, 2 * rho), "free_aperture_mm": 2 * rho,
                "grip_force_n": grip,
                # Coulomb friction of the fingers on a cylinder of radius D/2
                "max_torque_nmm": self.params.friction * grip * D / 2}
