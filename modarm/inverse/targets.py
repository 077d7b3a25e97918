"""What the inverse statics aims at: the tip's rotation and position, and how far off a
state is.

* ``tip.rotation_deg``: the tip's rotation about the fixed arm axis from the resting pose
  under gravity (``modarm arm``'s ``tip.rotation_deg``: ``ArmState.tip_rotation_abs_deg``
  minus the resting pose's), deg;
* ``tip.position_mm``: the tip centroid in the base frame (``modarm arm``'s
  ``tip.position_mm``: origin at the base centroid, z along the arm's rest axis from the
  base to the tip), mm.  The C3 model's tip stays on the axis: only (0, 0, z) is in reach.

The misfit the NLP minimises is ``W_DEG (Δrotation/deg)² + W_MM |Δposition/mm|²``: one
degree weighs as much as one millimetre (it only matters when both are asked for and
not both can be met).  A target is *reached* when every part is within its tolerance
(default 0.1° and 0.5 mm).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np

from ..errors import ConfigError

#: weight of the rotation misfit, per deg²
W_DEG = 1.0
#: weight of the position misfit, per mm²
W_MM = 1.0
#: default tolerances: a target within these is reached
TOLERANCE_DEG = 0.1
TOLERANCE_MM = 0.5

#: the largest target accepted: far beyond any arm (100 turns, 100 m), small enough that
#: the misfit's squares stay finite
MAX_ROTATION_DEG = 36000.0
MAX_POSITION_MM = 1.0e5

ROTATION, POSITION = "tip.rotation_deg", "tip.position_mm"
TARGET_KEYS = (ROTATION, POSITION)


@dataclass(frozen=True)
class Targets:
    """The target of an inverse solve (at least one of the two).

    Attributes
    ----------
    rotation_deg : float or None
        Tip rotation about the fixed arm axis from the resting pose, deg.
    position_mm : (3,) tuple or None
        Tip centroid in the base frame, mm.
    tolerance_deg, tolerance_mm : float
        Within these the target counts as reached.
    """

    rotation_deg: float | None = None
    position_mm: tuple[float, float, float] | None = None
    tolerance_deg: float = TOLERANCE_DEG
    tolerance_mm: float = TOLERANCE_MM

    def __post_init__(self):
        if self.rotation_deg is None and self.position_mm is None:
            raise ConfigError(f"no target: give {ROTATION} and/or {POSITION}")
        if self.rotation_deg is not None:
            r = float(self.rotation_deg)
            if not math.isfinite(r):
                raise ConfigError(f"{ROTATION} must be a finite number of degrees, got {self.rotation_deg}")
            if abs(r) > MAX_ROTATION_DEG:
                raise ConfigError(f"{ROTATION} must be at most {MAX_ROTATION_DEG:g} deg in "
                                  f"magnitude, got {r:g}")
            object.__setattr__(self, "rotation_deg", r)
        if self.position_mm is not None:
            try:
                v = tuple(float(c) for c in self.position_mm)
            except (TypeError, ValueError):
                raise ConfigError(f"{POSITION} must be three numbers X,Y,Z in mm, got "
                                  f"{self.position_mm!r}") from None
            if len(v) != 3 or not all(math.isfinite(c) for c in v):
                raise ConfigError(f"{POSITION} must be three finite numbers X,Y,Z in mm, got "
                                  f"{self.position_mm!r}")
            if max(abs(c) for c in v) > MAX_POSITION_MM:
                raise ConfigError(f"{POSITION} must be within {MAX_POSITION_MM:g} mm of the base "
                                  f"in each coordinate, got {', '.join(f'{c:g}' for c in v)}")
            object.__setattr__(self, "position_mm", v)
        for name in ("tolerance_deg", "tolerance_mm"):
            t = float(getattr(self, name))
            if not (math.isfinite(t) and t > 0):
                raise ConfigError(f"{name} must be a number > 0, got {getattr(self, name)}")
            object.__setattr__(self, name, t)

    @classmethod
    def of(cls, targets: "Targets | Mapping[str, Any]", **tolerances) -> "Targets":
        """From a mapping ``{"tip.rotation_deg": 90, "tip.position_mm": [x, y, z]}`` (the
        keys of ``modarm arm``'s report), or a Targets as it is."""
        if isinstance(targets, Targets):
            return targets
        if not isinstance(targets, Mapping):
            raise ConfigError(f"targets must be a mapping {{{ROTATION}: deg, {POSITION}: "
                              f"[x, y, z]}}, got {targets!r}")
        unknown = [k for k in targets if k not in TARGET_KEYS]
        if unknown:
            raise ConfigError(f"unknown target '{unknown[0]}' (known: {', '.join(TARGET_KEYS)})")
        return cls(targets.get(ROTATION), targets.get(POSITION), **tolerances)

    def as_dict(self) -> dict:
        out: dict = {}
        if self.rotation_deg is not None:
            out[ROTATION] = self.rotation_deg
        if self.position_mm is not None:
            out[POSITION] = list(self.position_mm)
        out["tolerance_deg"], out["tolerance_mm"] = self.tolerance_deg, self.tolerance_mm
        return out

    def describe(self) -> str:
        parts = []
        if self.rotation_deg is not None:
            parts.append(f"tip rotation {self.rotation_deg:g} deg")
        if self.position_mm is not None:
            parts.append("tip at (" + ", ".join(f"{c:g}" for c in self.position_mm) + ") mm")
        return " and ".join(parts)


def parse_target(text: str, option: str = "--target") -> tuple[str, Any]:
    """``tip.rotation_deg=DEG`` or ``tip.position_mm=X,Y,Z`` (the command line's form)."""
    key, sep, value = text.partition("=")
    key = key.strip()
    if not sep:
        raise ConfigError(f"expected {ROTATION}=DEG or {POSITION}=X,Y,Z, got {text!r}", field=option)
    if key not in TARGET_KEYS:
        raise ConfigError(f"unknown target '{key}' (known: {', '.join(TARGET_KEYS)})", field=option)
    parts = [t.strip() for t in value.split(",")]
    try:
        numbers = [float(t) for t in parts]
    except ValueError:
        raise ConfigError(f"{key}: expected numbers, got {value!r}", field=option) from None
    if not all(math.isfinite(v) for v in numbers):
        raise ConfigError(f"{key}: expected finite numbers, got {value!r}", field=option)
    if key == ROTATION:
        if len(numbers) != 1:
            raise ConfigError(f"{key}: expected one angle in degrees, got {value!r}", field=option)
        if abs(numbers[0]) > MAX_ROTATION_DEG:
            raise ConfigError(f"{key}: at most {MAX_ROTATION_DEG:g} deg in magnitude, got "
                              f"{numbers[0]:g}", field=option)
        return key, numbers[0]
    if len(numbers) != 3:
        raise ConfigError(f"{key}: expected three numbers X,Y,Z in mm, got {value!r}", field=option)
    if max(abs(v) for v in numbers) > MAX_POSITION_MM:
        raise ConfigError(f"{key}: each coordinate at most {MAX_POSITION_MM:g} mm in magnitude, "
                          f"got {value!r}", field=option)
    return key, tuple(numbers)


@dataclass(frozen=True)
class Misfit:
    """How far a state is from the target: reached − target per part (None where not
    asked for)."""

    rotation_deg: float | None
    position_mm: np.ndarray | None

    @property
    def value(self) -> float:
        """The weighted sum of squares the NLP minimises (deg², mm²)."""
        v = 0.0
        if self.rotation_deg is not None:
            v += W_DEG * self.rotation_deg ** 2
        if self.position_mm is not None:
            v += W_MM * float(self.position_mm @ self.position_mm)
        return v

    @property
    def position_error_mm(self) -> float | None:
        return None if self.position_mm is None else float(np.linalg.norm(self.position_mm))

    def within(self, targets: Targets) -> bool:
        ok = True
        if self.rotation_deg is not None:
            ok &= abs(self.rotation_deg) <= targets.tolerance_deg
        if self.position_mm is not None:
            ok &= self.position_error_mm <= targets.tolerance_mm
        return bool(ok)

    def describe(self) -> str:
        parts = []
        if self.rotation_deg is not None:
            parts.append(f"{abs(self.rotation_deg):.3g} deg")
        if self.position_mm is not None:
            parts.append(f"{self.position_error_mm:.3g} mm")
        return " and ".join(parts)


def misfit(targets: Targets, rotation_deg: float, position_mm) -> Misfit:
    """The misfit of a state whose tip rotation (from the resting pose) and position are
    given."""
    r = None if targets.rotation_deg is None else float(rotation_deg) - targets.rotation_deg
    p = None if targets.position_mm is None else \
        np.asarray(position_mm, float) - np.asarray(targets.position_mm)
    return Misfit(r, p)


__all__ = ["Targets", "Misfit", "misfit", "parse_target", "TARGET_KEYS", "ROTATION", "POSITION",
           "W_DEG", "W_MM", "TOLERANCE_DEG", "TOLERANCE_MM", "MAX_ROTATION_DEG", "MAX_POSITION_MM"]
