"""The controlled quantities, and the model an estimator and a controller work on.

A quantity is named as in a control step's ``quantity``: ``rotation_deg`` (the tip's
rotation about the arm axis from the resting pose, deg), ``height_mm`` (the tip's
distance from the base along the axis, mm) or ``<module>.twist_deg`` (a module's own
twist ψ from the resting pose, deg).  :class:`Quantities` reads them off an arm's
coordinates; the simulated plant has its own (its own arm, its own resting pose), the
controller's model its own.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Mapping, Sequence

import numpy as np

from ..arm.loads import NO_LOADS, Loads
from ..errors import ConfigError
from ..plan import ValveSpec

#: the quantities every arm has (plus ``<module>.twist_deg`` per module)
QUANTITIES = ("rotation_deg", "height_mm")
UNITS = {"rotation_deg": "deg", "height_mm": "mm"}


def check_quantity(name: str, modules: Sequence[str]) -> str:
    """``name`` if the arm has it, else a ConfigError listing the ones it has."""
    if name in QUANTITIES:
        return name
    mod, dot, what = name.partition(".")
    if dot and what == "twist_deg" and mod in modules:
        return name
    known = list(QUANTITIES) + [f"{m}.twist_deg" for m in modules]
    raise ConfigError(f"unknown quantity '{name}' (known: {', '.join(known)})")


def unit_of(name: str) -> str:
    return UNITS.get(name, "deg")


class Quantities:
    """The controlled quantities of one arm, from its coordinates (zeroed at its resting
    pose under gravity, where a real arm's sensors are zeroed)."""

    def __init__(self, arm) -> None:
        from ..arm.statics import resting
        self.arm = arm
        self.names = [m.name for m in arm.modules]
        self._zero: dict[str, float] = {}
        rest = resting(arm)
        self._zero = {q: self.value(q, rest.x) for q in self.all()}

    def all(self) -> list[str]:
        return self._all

    @property
    def _all(self) -> list[str]:
        names = self.__dict__.get("_names_all")
        if names is None:
            names = self.__dict__["_names_all"] = list(QUANTITIES) + [f"{m}.twist_deg" for m in self.names]
        return names

    def value(self, name: str, x: np.ndarray) -> float:
        kin = self.arm.model.kinematics
        if name == "rotation_deg":
            v = math.degrees(kin.tip_rotation(x))
        elif name == "height_mm":
            v = float(kin.tip(x)[1][2])
        else:
            v = float(kin.readout(x)[0][self.names.index(name.partition(".")[0])])
        return v - self._zero.get(name, 0.0)


class QuantityValues(dict):
    """The quantities at one state, each read off when first asked for (a control tick
    needs one or two of them)."""

    def __init__(self, quantities: Quantities, x: np.ndarray) -> None:
        super().__init__()
        self._q, self._x = quantities, x

    def __missing__(self, name: str) -> float:
        if name not in self._q.all():
            raise KeyError(name)
        v = self[name] = self._q.value(name, self._x)
        return v

    def complete(self) -> dict:
        """Every quantity as a plain dict."""
        return {n: self[n] for n in self._q.all()}


@dataclass
class ControlModel:
    """What an estimator and a controller know of the arm: the model (an
    :class:`~modarm.arm.Arm` built from the arm file, with the materials the controller
    assumes), its sensors (bound to it), the valve map and the loads it knows of.

    Attributes
    ----------
    arm : Arm
    valves : tuple of ValveSpec
    group_valve : mapping
        ``module.group`` -> valve id.
    supply_mpa : float, MPa
    sensors : list of Sensor
    loads : Loads
        Gravity and the module types' run-time parameters (no tip load: that is estimated).
    dynamic_plant : bool or None
        Whether the plant the loop drives has the arm's inertia: True simulated in motion
        (``--dynamics``), False simulated quasi-static, None not known (behind a serial
        port).  A derivative's default depends on it
        (:func:`modarm.control.controllers.default_kd`).
    """

    arm: object
    valves: tuple[ValveSpec, ...]
    group_valve: Mapping[str, str]
    supply_mpa: float
    sensors: list
    loads: Loads = NO_LOADS
    dynamic_plant: bool | None = None

    def __post_init__(self) -> None:
        self.quantities = Quantities(self.arm)
        self.spec = {v.valve: v for v in self.valves}
        for s in self.sensors:
            s.bind(self.arm)
        # the tip loads enter the parameter vector linearly: their columns, once
        p0 = np.asarray(self.arm.params(None, self.loads), float)
        self._p0 = p0
        # the pressures sit in the vector as they are: each valve's entries, once
        groups = self.arm._indices["group"]
        self._valve_rows = {}
        for g, v in self.group_valve.items():
            if g in groups:
                self._valve_rows.setdefault(v, []).append(groups[g])
        self.d_torque = np.asarray(self.arm.params(None, self.loads.replace(torque_nmm=1.0)), float) - p0
        self.d_force = np.asarray(self.arm.params(None, self.loads.replace(force_n=1.0)), float) - p0

    def group_pressures(self, valve_mpa: Mapping[str, float]) -> dict[str, float]:
        """Every fed group's pressure (MPa) from its valve's."""
        return {g: float(valve_mpa.get(v, 0.0)) for g, v in self.group_valve.items()}

    def params(self, valve_mpa: Mapping[str, float], torque_nmm: float = 0.0,
               force_n: float = 0.0) -> np.ndarray:
        p = self._p0.copy()
        for v, rows in self._valve_rows.items():
            value = float(valve_mpa.get(v, 0.0))
            if not (0.0 <= value <= self.limit(v) + 1e-9):   # a reading beyond the limits
                value = min(max(value, 0.0), self.limit(v)) if math.isfinite(value) else 0.0
            p[rows] = value
        return p + torque_nmm * self.d_torque + force_n * self.d_force

    def limit(self, valve: str) -> float:
        v = self.spec[valve]
        return min(v.limit_mpa, self.supply_mpa)


__all__ = ["QUANTITIES", "UNITS", "check_quantity", "unit_of", "Quantities", "QuantityValues",
           "ControlModel"]
