"""The full 3D module model: every module's 12 vertices free in 3D, struts exactly L
long (rigid bodies with a gauge-fixed direction), so that modules bend, tilt and shear
and every state's stability is tested against asymmetric motions too (physics.md §10).
"""
from .model import Full3DModel, MuscleSet, sets_from_orbits

FAMILY = "full3d"

__all__ = ["Full3DModel", "MuscleSet", "sets_from_orbits", "FAMILY"]
