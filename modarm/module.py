"""Module types are plugins: the base class they derive from and their registry.

A module type is a class registered under the entry-point group ``modarm.modules``
(``pyproject.toml``: ``[project.entry-points."modarm.modules"] mytype =
"mypkg.mod:MyType"``).  The built-ins (``torsion``, ``contraction``, ``gripper``) are
registered exactly the same way from the package ``modarm_modules`` (folder
``modules/``).  A type provides

* ``Params``: a frozen dataclass, the YAML schema of its ``params:`` section;
* ``groups``: its valve groups (named chambers, each a set of muscles on one valve);
* :meth:`ModuleType.orbits`: the muscle orbits and the group of each; every model
  family (C3, 3D) builds the module's compiled energy from them with group pressures,
  loads and gravity as parameters;
* optionally extra energy terms (:meth:`extra_energy`, e.g. gripper fingers on an
  object) with their own run-time parameters (:attr:`extra_parameters`), and outputs,
  either symbolic (:meth:`output_expressions`, compiled with the energy) or numeric
  (:meth:`outputs`).

See docs/arm-format.md, "Writing your own module type".
"""
from __future__ import annotations

import dataclasses
import math
from collections import OrderedDict
from dataclasses import dataclass
from typing import Any, ClassVar, Mapping, Sequence

import casadi as ca
import numpy as np

from . import plugins
from .errors import ConfigError
from .physics import families
from .physics.arrangements import Arrangement, Orbit
from .physics.arrangements import parse as parse_arrangement
from .physics.engine.options import EngineOptions, resolve
from .physics.families import ModuleDescription
from .physics.materials import Materials
from .physics.protocol import ExtraTerms, ModuleModel
from .physics.topology import RestShape

ENTRY_POINT_GROUP = plugins.MODULES.group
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
    """What a module type gets to build itself: its name and materials."""

    name: str
    materials: Materials


class ModuleType:
    """Base class of every module type (built-in or a lab's own).

    Subclasses set ``type_name``, ``Params``, ``groups`` and implement :meth:`orbits`.
    ``Params`` must be a frozen dataclass with at least ``strut_length_mm`` and
    ``mass_g`` fields.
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

    def muscles(self) -> Sequence[tuple[str, str, int]]:
        """Muscle by muscle, for a type whose muscles are not C3-symmetric: ``(a, b,
        group index)`` per muscle, each routed from the far end of a's strut over a to b
        and over b's strut.  Such a type exists only in the 3D model.  Implement either
        this or :meth:`orbits`."""
        raise NotImplementedError

    @property
    def c3_symmetric(self) -> bool:
        """Whether the type's muscles are C3 orbits (it can be built in the C3 model)."""
        return type(self).orbits is not ModuleType.orbits

    def extra_energy(self, q, V, extra) -> Any:
        """Extra CasADi energy (N·mm).

        Parameters
        ----------
        q : SX (8,)
            The module's C3 reduced coordinates (r1, θ1, φ1, r2, θ2, φ2, h, ψ; mm, rad).
        V : SX (12, 3)
            Its vertices in the module frame, rows in
            :data:`~modarm.physics.topology.VERTEX_NAMES` order (A11 B11 C11 A12 B12
            C12 A21 B21 C21 A22 B22 C22), mm; the bottom triangle in z = 0.
        extra : dict of str to SX
            The :attr:`extra_parameters` symbols.
        """
        return 0

    def output_expressions(self, q, V, extra) -> Mapping[str, Any]:
        """Reported quantities as CasADi expressions of the same symbols as
        :meth:`extra_energy`; compiled once with the model, evaluated per state."""
        return {}

    def outputs(self, q: np.ndarray, extra: dict[str, float]) -> dict[str, float]:
        """Numeric outputs at a solved state (beyond ψ and height): ``q`` the C3
        coordinates (numpy), ``extra`` the numeric extra parameters."""
        return {}

    # -------------------------------------------------------------- provided
    @property
    def strut_length(self) -> float:
        return float(self.params.strut_length_mm)

    @property
    def mass_kg(self) -> float:
        return float(self.params.mass_g) / 1000.0

    @property
    def rest(self) -> RestShape:
        """The analytic rest shape (``rest.q``: C3 coordinates, ``rest.height`` mm)."""
        return RestShape(self.strut_length)

    def extra_terms(self) -> ExtraTerms:
        cls = type(self)
        overridden = (lambda name: getattr(cls, name) is not getattr(ModuleType, name))
        return ExtraTerms(
            names=tuple(self.extra_parameters), defaults=tuple(float(v) for v in self.extra_parameters.values()),
            energy=self.extra_energy if overridden("extra_energy") else None,
            outputs=self.output_expressions if overridden("output_expressions") else None,
            key=(f"{cls.__module__}.{cls.__qualname__}", self.params),
            sources=(cls,), label=self.type_name or cls.__name__)

    @property
    def has_numeric_outputs(self) -> bool:
        return type(self).outputs is not ModuleType.outputs

    def model(self, family: str = "c3", engine: EngineOptions | None = None) -> ModuleModel:
        """The module's compiled equilibrium model in ``family`` (a registered model
        family: :mod:`modarm.physics.families`), computed as ``engine`` says (None: the
        process's defaults): built once per (family, type, params, materials, engine)
        and shared by identical modules (a bounded cache)."""
        fam = families.get(family)
        opts = resolve(engine)
        return MODELS.get((fam.name, type(self), self.params, self.materials, opts),
                          lambda: _build(fam, self, opts))

    def description(self) -> ModuleDescription:
        """What a model family builds the module from (plain data, no plugin object)."""
        cls = type(self)
        if self.c3_symmetric:
            orbits, groups = self.orbits()
            orbits, groups, muscles = tuple(orbits), tuple(groups), None
        else:
            orbits = groups = None
            muscles = tuple(tuple(m) for m in self.muscles())
        return ModuleDescription(self.name, self.type_name, cls.__module__, self.strut_length,
                                 self.materials, orbits, groups, muscles, self.extra_terms())

    def group_index(self, group: str) -> int:
        try:
            return self.groups.index(group)
        except ValueError:
            raise KeyError(group) from None


def _non_finite(expr) -> bool:
    """Whether a CasADi expression (or a number) holds a NaN or infinite constant."""
    if isinstance(expr, (int, float)):
        return not math.isfinite(expr)
    try:
        e = ca.SX(expr)
    except (NotImplementedError, TypeError, RuntimeError):
        return False   # MX or another type: left to the solver's own checks
    f = ca.Function("probe", [ca.vertcat(*ca.symvar(e))] if e.n_dep() or not e.is_constant()
                    else [], [e])
    return any(f.instruction_id(k) == ca.OP_CONST and not math.isfinite(f.instruction_constant(k))
               for k in range(f.n_instructions()))


def probe_terms(module: ModuleType) -> None:
    """Call a type's :meth:`~ModuleType.extra_energy` and
    :meth:`~ModuleType.output_expressions` once on fresh CasADi symbols and refuse a
    result holding NaN or infinity: ``math.sqrt(x)`` on a CasADi symbol returns ``nan``
    (it converts the symbol to a float), which would end, much later, in "line search
    failed".  An exception inside the plugin is reported the same way, naming it."""
    cls = type(module)
    where = f"module type '{module.type_name}' ({cls.__module__}.{cls.__qualname__})"
    q, V = ca.SX.sym("q", 8), ca.SX.sym("V", 12, 3)
    extra = {n: ca.SX.sym(n) for n in module.extra_parameters}
    for name in ("extra_energy", "output_expressions"):
        if getattr(cls, name) is getattr(ModuleType, name):
            continue
        try:
            result = getattr(module, name)(q, V, extra)
        except Exception as exc:  # noqa: BLE001 - a plugin's bug, said in one line
            text = (str(exc).strip().splitlines() or [""])[0]
            raise ConfigError(f"{where}: its {name} failed on CasADi symbols: "
                              f"{type(exc).__name__}: {text}") from None
        parts = result.items() if isinstance(result, Mapping) else [("", result)]
        for key, expr in parts:
            if _non_finite(expr):
                what = f"output '{key}'" if key else "energy"
                raise ConfigError(
                    f"{where}: its {name} gives a NaN or infinite {what} on CasADi symbols: "
                    f"math.sqrt, math.sin, math.exp, ... turn a symbol into nan; use "
                    f"casadi.sqrt, casadi.sin, casadi.exp, ... (docs/arm-format.md)")


def _build(fam: families.Family, module: ModuleType, engine: EngineOptions) -> ModuleModel:
    """The module's model in ``fam``, after the checks every family shares: the type's
    terms on CasADi symbols, and what the family can model (C3 orbits, hysteresis)."""
    probe_terms(module)
    if fam.needs_orbits and not module.c3_symmetric:
        other = families.first(lambda f: not f.needs_orbits)
        where = f"the {other.label} model (use --model {other.option})" if other else "no model"
        raise ConfigError(f"module '{module.name}' ({module.type_name}) declares its muscles "
                          f"one by one, not as C3 orbits: it exists only in {where}")
    if not fam.thread_hysteresis and module.materials.thread.unloading is not None:
        able = " or ".join(f.label for f in families.registered() if f.thread_hysteresis)
        raise ConfigError(f"module '{module.name}': thread hysteresis (branch: hysteresis) is "
                          f"modelled in the {able or 'no'} model only; use thread branch loading, "
                          f"unloading or mean for the {fam.label} model")
    return fam.build_module(module.description(), engine)


class _ModelCache:
    """Compiled models by (family, type, params, materials, engine), least recently used first
    out: bounded, so a long sweep over many designs does not grow without limit."""

    def __init__(self, size: int = 64):
        self.size = size
        self._models: OrderedDict = OrderedDict()

    def get(self, key, build):
        if key in self._models:
            self._models.move_to_end(key)
            return self._models[key]
        model = self._models[key] = build()
        while len(self._models) > self.size:
            self._models.popitem(last=False)
        return model

    def clear(self) -> None:
        self._models.clear()


MODELS = _ModelCache()


def available_types() -> dict[str, Any]:
    """Entry points of the group ``modarm.modules``: name -> EntryPoint."""
    return plugins.available(plugins.MODULES)


def load_type(name: str) -> type[ModuleType]:
    """The module-type class registered as ``name``.

    Raises
    ------
    ConfigError
        Unknown type (the message lists the available ones) or a plugin that does not
        derive from :class:`ModuleType` or lacks a part the arm needs.
    """
    cls, where = plugins.load_described(plugins.MODULES, name, ModuleType)
    params = getattr(cls, "Params", None)
    if not dataclasses.is_dataclass(params):
        raise ConfigError(f"{where} has no Params dataclass (the schema of its YAML params)")
    if not params.__dataclass_params__.frozen:
        raise ConfigError(f"{where}: its Params dataclass must be frozen "
                          f"(@dataclass(frozen=True)): modules with equal params share one "
                          f"compiled model, so params must be hashable")
    fields = {f.name for f in dataclasses.fields(params)}
    missing = [f for f in ("strut_length_mm", "mass_g") if f not in fields]
    if missing:
        raise ConfigError(f"{where}: Params lacks {', '.join(missing)}")
    if not (isinstance(cls.groups, tuple) and cls.groups and all(isinstance(g, str) for g in cls.groups)):
        raise ConfigError(f"{where}: groups must be a non-empty tuple of valve-group names")
    if cls.orbits is ModuleType.orbits and cls.muscles is ModuleType.muscles:
        raise ConfigError(f"{where} does not implement orbits() (its muscle orbits and groups) "
                          f"or muscles() (muscle by muscle)")
    return cls


__all__ = ["ModuleType", "ModuleContext", "arrangement_param", "available_types", "load_type",
           "GRAVITY", "ENTRY_POINT_GROUP"]
