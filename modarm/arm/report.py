"""The documented JSON of ``modarm arm`` and its text summary (README, "The arm")."""
from __future__ import annotations

import math
from typing import Mapping

from .arm import Arm
from .statics import ArmState


def arm_report(arm: Arm, rest: ArmState, state: ArmState, *, pressures: Mapping[str, float],
               torque_nmm: float, force_n: float, gravity: bool) -> dict:
    """``{"modules": [...], "tip": {...}, "gripper_aperture_mm", "loads", "solver"}``:
    per module ψ, height, ψ from the resting pose, height ratio, r1, r2 and the type's
    outputs; the tip's rotation from the resting pose and absolute, its position."""
    modules = []
    for m, q, psi, h, out, q0 in zip(arm.modules, state.q, state.psi_deg, state.height_mm,
                                      state.outputs, rest.q):
        modules.append({"name": m.name, "type": m.type_name, "psi_deg": psi, "height_mm": h,
                        "psi_from_rest_deg": psi - math.degrees(q0[7]),
                        "height_ratio": h / m.rest.height,
                        "r1_mm": float(q[0]), "r2_mm": float(q[3]),
                        **{k: float(v) for k, v in out.items()}})
    aperture = next((o["aperture_mm"] for o in state.outputs if "aperture_mm" in o), None)
    return {
        "modules": modules,
        "tip": {"rotation_deg": state.tip_rotation_abs_deg - rest.tip_rotation_abs_deg,
                "rotation_abs_deg": state.tip_rotation_abs_deg,
                "rest_rotation_deg": rest.tip_rotation_abs_deg,
                "position_mm": [float(v) for v in state.tip_position_mm],
                "rest_position_mm": [float(v) for v in rest.tip_position_mm]},
        "gripper_aperture_mm": aperture,
        "loads": {"pressures_mpa": dict(pressures), "torque_nmm": torque_nmm,
                  "force_n": force_n, "gravity": gravity, "mounting": arm.mounting},
        "solver": {"grad_norm_n": state.eq.grad_norm, "min_eig": state.eq.min_eig,
                   "status": state.eq.status, "snaps": state.snaps},
    }


def summary_lines(arm: Arm, report: dict, *, gravity: bool) -> list[str]:
    """The text ``modarm arm`` prints."""
    pressures = report["loads"]["pressures_mpa"]
    lines = [f"{arm.name}: {len(arm.modules)} module{'s' if len(arm.modules) != 1 else ''}, "
             f"{arm.mounting}{'' if gravity else ' (gravity off)'}, {arm.mass_kg * 1000:.0f} g",
             f"  loads: {', '.join(f'{k}={v:g} MPa' for k, v in pressures.items()) or 'no pressure'}; "
             f"tip torque {report['loads']['torque_nmm']:g} N·mm, tip force {report['loads']['force_n']:g} N"]
    for m in report["modules"]:
        extra = f"  aperture {m['aperture_mm']:.1f} mm" if "aperture_mm" in m else ""
        lines.append(f"  {m['name']:<12} {m['type']:<12} psi {m['psi_deg']:+8.2f} deg "
                     f"(from rest {m['psi_from_rest_deg']:+8.2f})  height {m['height_mm']:7.2f} mm{extra}")
    tip = report["tip"]
    lines.append(f"  tip rotation {tip['rotation_deg']:+.2f} deg from the resting pose "
                 f"({tip['rotation_abs_deg']:+.2f} deg absolute), tip at z = {tip['position_mm'][2]:.1f} mm")
    return lines


__all__ = ["arm_report", "summary_lines"]
