"""An arm built from module types: the frozen physics model and what it was made of.

:func:`build_arm` asks every module type for its compiled model in the chosen family
(``c3`` by default) and lets the family assemble them (``physics/c3/arm.py``).  The
result, :class:`Arm`, is immutable; solving it never changes it (``arm.solve`` and the
functions of :mod:`modarm.arm.statics` take a start state and return a new one).
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field
from typing import Mapping, Sequence

import numpy as np

from ..errors import ConfigError
from ..module import GRAVITY, ModuleType
from ..physics.arm import ArmModel

#: gravity in the base frame (z from the base along the arm's rest axis) per mounting
MOUNTINGS = {"hanging": (0.0, 0.0, 1.0), "standing": (0.0, 0.0, -1.0)}


@dataclass(frozen=True, eq=False)
class Arm:
    """Modules stacked from base to tip, assembled into one energy.

    Attributes
    ----------
    model : ArmModel
        The frozen physics (coordinates, compiled pieces, kinematics).
    modules : tuple of ModuleType
        The module types, base to tip.
    interfaces : tuple of str
        ``vertex`` or ``plate`` between consecutive modules.
    mounting : str
        ``hanging`` or ``standing``.
    base : str
        ``free`` (the base holds the first bottom triangle in place and orientation, not
        its size) or ``plate`` (clamped at rest size).
    payload_kg : float
    contact_mm, contact_stiffness : float
        Strut contact distance (mm) and penalty stiffness (N/mm).
    limits_mpa : mapping
        Highest pressure per ``module.group`` (its valve's limit), MPa.
    name : str
    """

    model: ArmModel
    modules: tuple[ModuleType, ...]
    interfaces: tuple[str, ...]
    mounting: str = "hanging"
    base: str = "free"
    payload_kg: float = 0.0
    contact_mm: float = 9.0
    contact_stiffness: float = 20.0
    limits_mpa: Mapping[str, float] = field(default_factory=dict)
    name: str = "arm"

    # -------------------------------------------------------------- names
    @property
    def family(self) -> str:
        return self.model.family

    @property
    def group_names(self) -> tuple[str, ...]:
        return self.model.group_names

    @property
    def extra_names(self) -> tuple[str, ...]:
        return self.model.extra_names

    @property
    def n(self) -> int:
        return self.model.n

    @property
    def mass_kg(self) -> float:
        return sum(m.mass_kg for m in self.modules) + self.payload_kg

    @functools.cached_property
    def gravity_direction(self) -> np.ndarray:
        """Unit vector of gravity in the base frame."""
        return np.array(MOUNTINGS[self.mounting])

    # -------------------------------------------------------------- parameters
    def params(self, pressures: Mapping[str, float] | None = None, torque_nmm: float = 0.0,
               force_n: float = 0.0, gravity: bool = True,
               extra: Mapping[str, float] | None = None, hold_stiffness: float = 0.0,
               hold_angle_deg: float = 0.0) -> np.ndarray:
        """The arm's parameter vector, checked.

        Parameters
        ----------
        pressures : mapping
            MPa by ``module.group``; others 0.
        torque_nmm : float
            Tip torque about the arm axis, N·mm, positive in the sense of positive twist.
        force_n : float
            Axial tip force, N, positive pulling the tip away from the base.
        gravity : bool
            Gravity on (along the mounting) or off.
        extra : mapping
            The module types' run-time parameters by ``module.name``
            (e.g. ``hand.object_diameter_mm``).
        hold_stiffness, hold_angle_deg : float
            An object held at the tip: a torsional spring (N·mm/rad) pulling the tip
            rotation to ``hold_angle_deg`` (its reaction is the torque the object feels).

        Raises
        ------
        ConfigError
            An unknown group or extra parameter (the message lists the known ones), a
            pressure that is not a finite number in 0 .. its limit, a non-finite load.
        """
        idx = self._indices
        p = idx["base"].copy()
        if pressures:
            groups, limits = idx["group"], self.limits_mpa
            for name, value in pressures.items():
                k = groups.get(name)
                if k is None:
                    raise ConfigError(f"unknown group '{name}' (groups: {', '.join(self.group_names)})")
                value = float(value)
                if not (value >= 0 and math.isfinite(value)):
                    raise ConfigError(f"{name}: pressure must be a finite number >= 0 MPa, got {value}")
                limit = limits.get(name)
                if limit is not None and value > limit + 1e-9:
                    raise ConfigError(f"{name}: {value} MPa is above its limit {limit} MPa")
                p[k] = value
        if extra:
            extras = idx["extra"]
            for name, value in extra.items():
                k = extras.get(name)
                if k is None:
                    known = ", ".join(self.extra_names) or "none"
                    raise ConfigError(f"unknown extra parameter '{name}' (known: {known})")
                value = float(value)
                if not math.isfinite(value):
                    raise ConfigError(f"{name} must be a finite number, got {value}")
                p[k] = value
        for what, value in (("torque_nmm", torque_nmm), ("force_n", force_n),
                            ("hold_stiffness", hold_stiffness), ("hold_angle_deg", hold_angle_deg)):
            if not math.isfinite(value):
                raise ConfigError(f"{what} must be a finite number, got {value}")
        if gravity:
            p[idx["gravity"]] = idx["g"]
        p[idx["force_z"]] = force_n
        p[idx["torque_z"]] = torque_nmm
        p[idx["hold_stiffness"]] = hold_stiffness
        p[idx["hold_angle"]] = math.radians(hold_angle_deg)
        return p

    @functools.cached_property
    def _indices(self) -> dict:
        """Where each named parameter sits in the vector (computed once per arm)."""
        lay = self.model.layout
        sl = lay.slices
        base = lay.pack(extra=self.model.extra_defaults)
        return {"base": base,
                "group": {g: sl["pressure"].start + k for k, g in enumerate(self.group_names)},
                "extra": {e: sl["extra"].start + k for k, e in enumerate(self.extra_names)},
                "gravity": sl["gravity"], "g": self.gravity_direction * GRAVITY,
                "force_z": sl["force"].start + 2, "torque_z": sl["torque"].start + 2,
                "hold_stiffness": sl["hold_stiffness"].start, "hold_angle": sl["hold_angle"].start}

    def pressures_of(self, p: np.ndarray) -> dict[str, float]:
        return dict(zip(self.group_names, p[self.model.layout.slices["pressure"]]))

    def extras_of(self, p: np.ndarray) -> dict[str, float]:
        return dict(zip(self.extra_names, p[self.model.layout.slices["extra"]]))

    # -------------------------------------------------------------- solving
    def rest_state(self):
        """The unloaded analytic rest shape (no pressure, no gravity, no load)."""
        from .statics import state_of
        return state_of(self, self.model.x_rest, self.params(gravity=False))

    def solve(self, pressures: Mapping[str, float] | None = None, *, torque_nmm: float = 0.0,
              force_n: float = 0.0, gravity: bool = True, extra: Mapping[str, float] | None = None,
              start=None):
        """What the arm does under these pressures and tip loads, reached quasi-statically
        (see :func:`modarm.arm.statics.follow`) from ``start`` (an ArmState; default the
        resting pose: solved at zero pressure with the same gravity and no tip load).

        Returns
        -------
        ArmState
        """
        from .statics import follow, resting
        if start is None:
            start = resting(self, gravity=gravity, extra=extra)
        return follow(self, start, self.params(pressures, torque_nmm, force_n, gravity, extra))


def build_arm(modules: Sequence[ModuleType], interfaces: Sequence[str] | None = None, *,
              mounting: str = "hanging", base: str = "free", payload_kg: float = 0.0,
              contact_mm: float = 9.0, contact_stiffness: float = 20.0,
              limits_mpa: Mapping[str, float] | None = None, family: str = "c3",
              name: str = "arm") -> Arm:
    """Assemble module types (base to tip) into an :class:`Arm` in model ``family``.

    Raises
    ------
    ConfigError
        An unknown family or mounting, or a number of interfaces that does not fit.
    """
    modules = tuple(modules)
    interfaces = tuple(interfaces) if interfaces is not None else ("vertex",) * (len(modules) - 1)
    if len(interfaces) != len(modules) - 1:
        raise ConfigError(f"expected {len(modules) - 1} interfaces (one between each pair of "
                          f"modules), got {len(interfaces)}")
    if mounting not in MOUNTINGS:
        raise ConfigError(f"unknown mounting '{mounting}' (known: {', '.join(MOUNTINGS)})")
    if family != "c3":
        raise ConfigError(f"unknown model family '{family}' (known: c3)")
    from ..physics.c3.arm import ModuleSlot, assemble
    slots = [ModuleSlot(m.name, m.model(family), m.mass_kg, tuple(m.groups),
                        tuple(m.extra_parameters)) for m in modules]
    model = assemble(slots, interfaces, base=base, payload_kg=payload_kg, contact_mm=contact_mm,
                     contact_stiffness=contact_stiffness)
    return Arm(model, modules, interfaces, mounting, base, payload_kg, contact_mm,
               contact_stiffness, dict(limits_mpa or {}), name)


__all__ = ["Arm", "build_arm", "MOUNTINGS"]
