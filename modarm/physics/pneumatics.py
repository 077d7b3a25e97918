"""Valve-group pneumatics: a volume filled from the supply and vented to atmosphere through
a valve and its tube, with the ISO 6358 flow model.

Each valve group is one volume: its muscles (each the McKibben braid's volume at its
contraction) plus the tube.  A 3/2 solenoid valve connects it to the supply when
energised and to the atmosphere when not; a proportional valve is modelled as an ideal
pressure regulator in front of the same restriction (it fills towards its set-point and
vents above it).  The flow through the valve and tube (one restriction, ISO 6358):

    q_m = C · p_up · ρ0 · √(T0 / T)                       p_down / p_up ≤ b  (choked)
    q_m = C · p_up · ρ0 · √(T0 / T) · √(1 − ((r − b) / (1 − b))²)   r = p_down / p_up > b

with C the sonic conductance and b the critical pressure ratio (both assumptions by
default: replace them by your valve's datasheet values).  Isothermal filling
(p V = m R T, T = 293.15 K): dp/dt = (R T q_m − p dV/dt) / V.

Absolute pressures inside, gauge pressures (MPa) at the interface: a muscle's force law
takes the gauge pressure.

The muscle's volume (the inner tube of a braided sleeve): with braid angle θ, fibre length
b and n turns, l = b cos θ and V = b³ sin²θ cos θ / (4π n²); at rest (angle α0, length
l0, radius r0) V0 = π r0² l0, so at contraction ε (l = l0 (1 − ε), cos θ = cos α0 (1 − ε))

    V(ε) = V0 · sin²θ cos θ / (sin²α0 cos α0)

the braid geometry the Tondu–Lopez constants come from (a = 3/tan²α0, b = 1/sin²α0:
a = 9, b = 4 is α0 = 30°).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

P_ATM_PA = 101325.0          #: atmospheric pressure, Pa
R_AIR = 287.05               #: specific gas constant of air, J/(kg K)
T_AIR = 293.15               #: temperature, K (isothermal filling: an assumption)
RHO0 = 1.185                 #: ISO 8778 reference density, kg/m³ (at T0 = 293.15 K)
T0 = 293.15
_SQRT_T = math.sqrt(T0 / T_AIR)


@dataclass(frozen=True)
class ValveFlow:
    """One valve and its tube as an ISO 6358 restriction.

    Parameters
    ----------
    c_dm3_per_s_bar : float
        Sonic conductance C, dm³/(s·bar) (an assumption by default: a small 3/2 solenoid
        valve with 1–2 m of 2 mm tube; take yours from the datasheet).
    b : float
        Critical pressure ratio (an assumption: 0.3).
    tube_volume_mm3 : float
        The dead volume of the tube and fittings, mm³.
    """

    c_dm3_per_s_bar: float = 0.2
    b: float = 0.3
    tube_volume_mm3: float = 3000.0

    @property
    def C(self) -> float:
        """Sonic conductance, m³/(s·Pa)."""
        return self.c_dm3_per_s_bar * 1e-3 / 1e5

    def mass_flow(self, p_up: np.ndarray, p_down: np.ndarray) -> np.ndarray:
        """kg/s from ``p_up`` to ``p_down`` (absolute Pa, p_up ≥ p_down)."""
        p_up, p_down = np.asarray(p_up, float), np.asarray(p_down, float)
        r = np.clip(p_down / np.maximum(p_up, 1e-9), 0.0, 1.0)
        sub = np.sqrt(np.clip(1.0 - ((r - self.b) / (1.0 - self.b)) ** 2, 0.0, 1.0))
        psi = np.where(r <= self.b, 1.0, sub)
        return self.C * p_up * RHO0 * math.sqrt(T0 / T_AIR) * psi

    def flow(self, p_source_pa: float, p_pa: float) -> float:
        """Mass flow into the volume (kg/s, negative out) from a source at ``p_source_pa``
        (scalars: the simulator's inner loop)."""
        return self.flow_and_slope(p_source_pa, p_pa)[0]


    def flow_and_slope(self, p_source_pa: float, p_pa: float) -> tuple[float, float]:
        """:meth:`flow` and its derivative with respect to the volume's pressure (kg/(s·Pa);
        infinite where the subsonic flow meets its source: r = 1)."""
        k = self.C * RHO0 * _SQRT_T
        b = self.b
        if p_source_pa >= p_pa:          # filling: up = source, down = p, r = p / source
            up = p_source_pa
            if up <= 0.0:
                return 0.0, 0.0
            r = p_pa / up
            if r <= b:
                return k * up, 0.0
            u = (r - b) / (1.0 - b)
            psi = math.sqrt(max(0.0, 1.0 - u * u))
            if psi == 0.0:
                return 0.0, -math.inf
            return k * up * psi, -k * u / ((1.0 - b) * psi)
        # venting: up = p, down = source, r = source / p; q = −k p ψ(r)
        r = p_source_pa / p_pa
        if r <= b:
            return -k * p_pa, -k
        u = (r - b) / (1.0 - b)
        psi = math.sqrt(max(0.0, 1.0 - u * u))
        if psi == 0.0:
            return 0.0, -math.inf
        # d(p ψ(r))/dp = ψ + p ψ'(r) (−r / p) = ψ − r ψ'(r),  ψ'(r) = −u / ((1 − b) ψ)
        return -k * p_pa * psi, -k * (psi + r * u / ((1.0 - b) * psi))


def muscle_volume_mm3(r0_mm: float, rest_length_mm, contraction, braid_angle_deg: float = 30.0):
    """Inner volume of a McKibben muscle at contraction ε (mm³); see the module docstring."""
    a0 = math.radians(braid_angle_deg)
    cos_t = math.cos(a0) * (1.0 - np.asarray(contraction, float))
    cos_t = np.clip(cos_t, 1e-6, 1.0)
    v0 = math.pi * r0_mm ** 2 * np.asarray(rest_length_mm, float)
    return v0 * (1.0 - cos_t ** 2) * cos_t / (math.sin(a0) ** 2 * math.cos(a0))


def step_pressure(valve: ValveFlow, p_pa: float, source_pa: float, V_mm3: float, dV_mm3: float,
                  h: float) -> tuple[float, float]:
    """One backward-Euler step (h s) of a group's absolute pressure towards ``source_pa``
    (the supply, the atmosphere, or a regulator's set-point), with its volume going from
    V − dV to V (mm³).  Returns (new pressure Pa, mass flow in kg/s over the step).

    dp/dt = (R T q(p) − p dV/dt) / V is solved implicitly (the flow near the source
    pressure is stiff: its slope is infinite there), by bracketed Newton on the scalar p."""
    V = V_mm3 * 1e-9
    dVdt = dV_mm3 * 1e-9 / h
    lo, hi = min(p_pa, source_pa), max(p_pa, source_pa)
    # the volume's own change can push p a little outside [p, source]
    # (a fixed volume stays within [p, source]: venting never goes below the atmosphere)
    pad = abs(p_pa * dVdt * h / max(V, 1e-15)) + (1.0 if dVdt else 0.0)
    lo, hi = max(lo - pad, 1.0), hi + pad

    def residual(p):
        return p - p_pa - h * (R_AIR * T_AIR * valve.flow(source_pa, p) - p * dVdt) / V
    r_lo, r_hi = residual(lo), residual(hi)
    if r_lo > 0 or r_hi < 0:     # not bracketed (a violent volume change): explicit step
        p = p_pa + h * (R_AIR * T_AIR * valve.flow(source_pa, p_pa) - p_pa * dVdt) / V
        return max(p, 1.0), valve.flow(source_pa, p_pa)
    p = min(max(p_pa, lo), hi)
    RT_V = h * R_AIR * T_AIR / V
    for _ in range(100):
        q, dq = valve.flow_and_slope(source_pa, p)
        r = p - p_pa - RT_V * q + h * p * dVdt / V
        if abs(r) < 1e-6:        # Pa
            break
        if r > 0:
            hi = p
        else:
            lo = p
        # the residual's slope, 1 − h (R T q'(p) − dV/dt) / V: positive, infinite at the
        # source (bisect there)
        slope = 1.0 - RT_V * dq + h * dVdt / V
        p_new = p - r / slope if 0 < slope < math.inf else 0.5 * (lo + hi)
        if not lo < p_new < hi:
            p_new = 0.5 * (lo + hi)
        p = p_new
    return p, valve.flow(source_pa, p)


def choked_fill_time(valve: ValveFlow, V_mm3: float, p0_pa: float, p1_pa: float, supply_pa: float) -> float:
    """Closed form: the time (s) a fixed volume takes from ``p0_pa`` to ``p1_pa`` (absolute)
    while the flow from ``supply_pa`` stays choked (p1 ≤ b · supply): the flow is then
    constant, dp/dt = R T C ρ0 √(T0/T) p_s / V."""
    if p1_pa > valve.b * supply_pa + 1e-9:
        raise ValueError("the flow is not choked up to that pressure")
    rate = R_AIR * T_AIR * float(valve.mass_flow(supply_pa, p0_pa)) / (V_mm3 * 1e-9)
    return (p1_pa - p0_pa) / rate


__all__ = ["ValveFlow", "muscle_volume_mm3", "step_pressure", "choked_fill_time", "P_ATM_PA",
           "R_AIR", "T_AIR", "RHO0"]
