"""Module types are plugins: the base class they derive from and the registry.

A module type is a class registered under the entry-point group ``modarm.modules``
(``pyproject.toml``: ``[project.entry-points."modarm.modules"] mytype =
"mypkg.mod:MyType"``).  The built-ins (``torsion``, ``contraction``, ``gripper``) are
registered exactly the same way from the package ``modarm_modules`` (folder
``modules/``).  A type provides

* ``Params``: a frozen dataclass, the YAML schema of its ``params:`` section;
* ``groups``: its valve groups (named chambers, each a set of muscles on one valve);
* :meth:`ModuleType.orbits`: the muscle orbits and the group of each: the CasADi
  equilibrium model is then the core energy (:class:`~modarm.physics.energy.ModuleEnergy`)
  with group pressures, loads and gravity as parameters;
* optionally extra energy terms (:meth:`extra_energy`, e.g. gripper fingers on an
  object) with their own run-time parameters (:attr:`extra_parameters`);
* :meth:`outputs`: what it reports (ψ, height, aperture, ...).
"""
from __future__ import annotations

import dataclasses
import functools
from dataclasses import dataclass
from importlib.metadata import entry_points
from typing import Any, ClassVar, Sequence

import casadi as ca
import numpy as np

from .errors import ConfigError
from .physics.arrangements import Arrangement, Orbit
from .physics.arrangements import parse as parse_arrangement
from .physics.energy import ModuleEnergy
from .physics.geometry import vertices
from .physics.jit import compile_function
from .physics.materials import Materials

ENTRY_POINT_GROUP = "modarm.modules"
GRAVITY = 9.81  # m/s²


def arrangement_param(ctx, text: str, field: str = "arrangement") -> Arrangement:
    """Parse a module type's arrangement parameter inside its ``__validate__``: a bad
    name is reported at that field's file:line."""
    try:
        return parse_arrangement(text)
    except ConfigError as exc:
        ctx.error(field, exc.detail)


@dataclass(frozen=True)
class ModuleContext:
    """What a module type gets to build itself: its name, params and materials."""

    name: str
    materials: Materials


class ModuleType:
    """Base class of every module type (built-in or a lab's own).

    Subclasses set ``type_name``, ``Params``, ``groups`` and implement :meth:`orbits`.
    ``Params`` must have at least ``strut_length_mm`` and ``mass_g`` fields.
    """

    type_name: ClassVar[str] = ""
    Params: ClassVar[type]
    groups: ClassVar[tuple[str, ...]] = ()
    #: run-time parameters of :meth:`extra_energy`: name -> default value
    extra_parameters: ClassVar[dict[str, float]] = {}

    def __init__(self, ctx: ModuleContext, params: Any):
        self.name = ctx.name
        self.materials = ctx.materials
        self.params = params

    # -------------------------------------------------------------- to implement
    def orbits(self) -> tuple[Sequence[Orbit], Sequence[int]]:
        """Muscle orbits and the index (into :attr:`groups`) of each orbit's group."""
        raise NotImplementedError

    def extra_energy(self, q, V, extra) -> Any:
        """Extra CasADi energy (N·mm) from symbols q (8), local vertices V (12×3) and
        the ``extra_parameters`` symbols (dict name -> SX).  Default: none."""
        return 0

    def outputs(self, q: np.ndarray, extra: dict[str, float]) -> dict[str, float]:
        """Type-specific outputs at a solved state (beyond ψ and height)."""
        return {}

    # -------------------------------------------------------------- provided
    @property
    def strut_length(self) -> float:
        return float(self.params.strut_length_mm)

    @property
    def mass_kg(self) -> float:
        return float(self.params.mass_g) / 1000.0

    @functools.cached_property
    def energy(self) -> ModuleEnergy:
        orbits, groups = self.orbits()
        return _cached_energy(self.strut_length, self.materials, tuple(orbits), tuple(groups))

    @functools.cached_property
    def model(self) -> "ModuleModel":
        """The module's equilibrium model: core energy + its extra terms, compiled once
        per (type, params, materials) and shared by identical modules."""
        key = (type(self), self.params, self.materials)
        if key not in _MODELS:
            _MODELS[key] = ModuleModel(self)
        return _MODELS[key]

    def group_index(self, group: str) -> int:
        try:
            return self.groups.index(group)
        except ValueError:
            raise KeyError(group) from None

    def vertices(self, q: np.ndarray) -> np.ndarray:
        return vertices(q, self.strut_length)


class ModuleModel:
    """A module's energy with its extra parameters appended: one CasADi graph.

    Parameter vector: the core :class:`ModuleEnergy` layout followed by the type's
    ``extra_parameters`` in declaration order.
    """

    def __init__(self, module: ModuleType):
        E = module.energy
        self.energy = E
        self.extra_names = tuple(module.extra_parameters)
        n_core = E.layout.size
        q = ca.SX.sym("q", 8)
        p = ca.SX.sym("p", n_core + len(self.extra_names))
        V = vertices(q, E.L)
        extra = {k: p[n_core + j] for j, k in enumerate(self.extra_names)}
        U = E.expression(q, p[:n_core], V) + module.extra_energy(q, V, extra)
        self.f = ca.Function(f"{module.type_name}_U", [q, p], [U])
        g = ca.densify(ca.gradient(U, q))
        H = ca.densify(ca.hessian(U, q)[0])
        name = "".join(c if c.isalnum() else "_" for c in module.type_name)
        self.fgh = compile_function(ca.Function(f"{name}_fgh", [q, p], [U, g, H]))
        self.n_params = n_core + len(self.extra_names)


_MODELS: dict = {}


@functools.lru_cache(maxsize=None)
def _cached_energy(L, materials, orbits, groups) -> ModuleEnergy:
    # one graph per module type and geometry: two identical torsion modules share it
    return ModuleEnergy(L, materials, orbits, groups)


def available_types() -> dict[str, Any]:
    """Entry points of the group ``modarm.modules``: name -> EntryPoint."""
    return {ep.name: ep for ep in entry_points(group=ENTRY_POINT_GROUP)}


def load_type(name: str) -> type[ModuleType]:
    """The module-type class registered as ``name``.

    Raises
    ------
    ConfigError
        Unknown type (the message lists the available ones) or a plugin that does not
        derive from :class:`ModuleType`.
    """
    eps = available_types()
    if name not in eps:
        known = ", ".join(sorted(eps)) or "none installed"
        raise ConfigError(f"unknown module type '{name}' (available: {known})")
    try:
        cls = eps[name].load()
    except Exception as exc:  # a broken third-party plugin must not crash the CLI
        raise ConfigError(f"module type '{name}' failed to load from {eps[name].value}: {exc}") from None
    where = f"module type '{name}' ({eps[name].value})"
    if not (isinstance(cls, type) and issubclass(cls, ModuleType)):
        raise ConfigError(f"{where} does not derive from "
                          f"modarm.module.ModuleType: did you forget to subclass it?")
    params = getattr(cls, "Params", None)
    if not dataclasses.is_dataclass(params):
        raise ConfigError(f"{where} has no Params dataclass (the schema of its YAML params)")
    fields = {f.name for f in dataclasses.fields(params)}
    missing = [f for f in ("strut_length_mm", "mass_g") if f not in fields]
    if missing:
        raise ConfigError(f"{where}: Params lacks {', '.join(missing)}")
    if not (isinstance(cls.groups, tuple) and cls.groups and all(isinstance(g, str) for g in cls.groups)):
        raise ConfigError(f"{where}: groups must be a non-empty tuple of valve-group names")
    if cls.orbits is ModuleType.orbits:
        raise ConfigError(f"{where} does not implement orbits() (its muscle orbits and groups)")
    return cls
