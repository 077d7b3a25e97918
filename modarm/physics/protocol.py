"""What every module model provides, whichever coordinates it uses.

Two models implement :class:`ModuleModel`: the C3-symmetric one (``physics/c3``, 8
reduced coordinates) and the full 3D one (``physics/full3d``).  A module type (a
plugin, :mod:`modarm.module`) describes its muscles and its own terms once
(:class:`ExtraTerms`); each model turns that into a compiled energy.  The arm
(:mod:`modarm.arm`) and the solvers only use what this protocol names.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable, Mapping, Protocol, Sequence, runtime_checkable

import casadi as ca
import numpy as np

from .topology import RestShape


class ParamLayout:
    """Named slices of a flat parameter vector (numpy side of a CasADi parameter)."""

    def __init__(self, sizes: Sequence[tuple[str, int]]):
        self.slices: dict[str, slice] = {}
        start = 0
        for name, size in sizes:
            self.slices[name] = slice(start, start + size)
            start += size
        self.size = start

    def pack(self, base: np.ndarray | None = None, **values) -> np.ndarray:
        out = np.zeros(self.size) if base is None else np.array(base, float)
        for name, value in values.items():
            out[self.slices[name]] = value
        return out

    def __repr__(self) -> str:
        return "ParamLayout(" + ", ".join(f"{k}:{s.stop - s.start}" for k, s in self.slices.items()) + ")"


@dataclass(frozen=True)
class ExtraTerms:
    """A module type's own terms beyond the core energy (e.g. gripper fingers).

    Attributes
    ----------
    names : tuple of str
        Run-time parameters of the terms (appended to the model's parameter vector).
    defaults : tuple of float
        Their default values.
    energy : callable or None
        ``energy(q, V, extra) -> SX`` (N·mm): ``q`` the module's C3 reduced coordinates
        (exact in the C3 model; in the 3D model measured from the vertices as each strut
        sees them and averaged, so that a law of q symmetric in C3 stays so), ``V`` its
        12×3 vertices in the module frame (bottom triangle in z = 0, axis along +z), and
        ``extra`` name -> SX.
    outputs : callable or None
        ``outputs(q, V, extra) -> {name: SX}``: reported quantities, compiled together.
    key : tuple
        Identifies the terms (type and params): part of every cache key.
    sources : tuple of type
        Classes whose source code defines the terms (editing them recompiles).
    label : str
        For Function names and messages (the type name).
    """

    names: tuple[str, ...] = ()
    defaults: tuple[float, ...] = ()
    energy: Callable[..., Any] | None = None
    outputs: Callable[..., Mapping[str, Any]] | None = None
    key: tuple = ()
    sources: tuple[type, ...] = ()
    label: str = "module"


NO_EXTRA = ExtraTerms()


@runtime_checkable
class ModuleModel(Protocol):
    """A compiled equilibrium model of one module.

    Attributes
    ----------
    family : str
        ``"c3"`` or ``"full3d"``.
    coord_names : tuple of str
        Names of its coordinates (C3: ``r1 theta1 phi1 r2 theta2 phi2 h psi``).
    scale : ndarray
        Characteristic size of each coordinate (mm for lengths, 1 otherwise).
    rest : RestShape
        The analytic rest shape.
    rest_coords : ndarray
        The rest shape in this model's coordinates.
    layout : ParamLayout
        Its parameter vector (pressures per group, loads, gravity, contact, the design
        block, extras).  The ``design`` block holds
        :data:`~modarm.physics.materials.DESIGN_NAMES` in that order, the same in every
        family: strut length, thread scale and natural length, Tondu–Lopez constants,
        idle-tube and added torsional stiffness.
    fgh : casadi.Function
        (q, p) -> (U, ∇U, ∇²U), compiled.
    interface : mapping
        ``"bottom"`` / ``"top"`` -> indices of the coordinates it shares with the
        neighbour below / above.
    """

    family: str
    coord_names: tuple[str, ...]
    scale: np.ndarray
    strut_length: float
    rest: RestShape
    rest_coords: np.ndarray
    layout: ParamLayout
    fgh: ca.Function
    interface: Mapping[str, tuple[int, ...]]

    def energy_function(self) -> ca.Function:
        """(q, p) -> U, symbolic (the IPOPT fallback, tests)."""

    def params(self, pressure=0.0, **loads) -> np.ndarray:
        """Parameter vector from named values; ``design={name: value}`` changes design
        parameters (default: the model's materials and strut length)."""

    def vertices(self, q: np.ndarray) -> np.ndarray:
        """(12, 3) vertices in the module frame, mm."""

    def strut_distances(self, q: np.ndarray) -> np.ndarray:
        """Axis distances of the 15 strut pairs, mm."""

    def outputs(self, q: np.ndarray, p: np.ndarray) -> dict[str, float]:
        """The module type's compiled outputs at a state."""

    def output_function(self) -> tuple[ca.Function, list[str]] | None:
        """(q, p) -> the outputs stacked, and their names; None without outputs."""


class SymbolicOutputs:
    """:meth:`ModuleModel.outputs` and :meth:`ModuleModel.output_function` of a module
    model whose ``_output_fn`` is (Buffered (q, p) -> the outputs stacked, their names),
    built from its ``extra.outputs``."""

    def output_function(self):
        """(q, p) -> the module type's outputs stacked (a Function, interpreted) and their
        names; None when it has none."""
        if self.extra.outputs is None:
            return None
        fn, names = self._output_fn
        return fn.fn, list(names)

    def outputs(self, q: np.ndarray, p: np.ndarray) -> dict[str, float]:
        """The module type's symbolic outputs at ``q`` under ``p`` (one call); {} without."""
        if self.extra.outputs is None:
            return {}
        fn, names = self._output_fn
        fn.inputs[0][:] = q
        fn.inputs[1][:] = p
        return dict(zip(names, fn()[0].tolist()))


__all__ = ["ParamLayout", "ExtraTerms", "NO_EXTRA", "ModuleModel", "SymbolicOutputs"]
