"""Model families register themselves: what each one is called, builds and can do.

A *model family* is one way of modelling a module (its coordinates and energy) and of
stacking modules into an arm.  modarm ships two: the C3-symmetric model
(``physics/c3``: 8 coordinates per module; it twists and stretches) and the full 3D
model (``physics/full3d``: every vertex free; it bends, takes side loads and any
mounting).  Each declares itself as a :class:`Family` in its own package (``FAMILY``)
and is registered under the entry-point group ``modarm.families``, exactly as a lab's
own family is (``pyproject.toml``)::

    [project.entry-points."modarm.families"]
    shell = "mylab.shell:FAMILY"          # a Family instance

:func:`register` adds one in this process (a notebook, a test).  Everything above the
physics that depends on the family asks here, by name (:func:`get`: ``"c3"``,
``"3d"`` or ``"full3d"``) or by capability (``get(arm.family).side_loads``), never by
comparing family names (docs/architecture.md, "A model family").
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable, Iterator

from ..errors import ConfigError
from ..installed import entry_points

#: the entry-point group families register under
ENTRY_POINT_GROUP = "modarm.families"


@dataclass(frozen=True)
class ModuleDescription:
    """What a family's builder is given to build one module's model: plain data taken
    from the module type (its geometry, materials, muscles and own terms), never the
    plugin object itself.

    Attributes
    ----------
    name : str
        The module's name in its arm (``torsion_1``), for messages.
    type_name : str
        Its type's name (``torsion``), for messages.
    type_module : str
        The dotted module of the type's class (``modarm_modules.torsion``), for messages.
    strut_length : float
        Strut length L, mm.
    materials : Materials
    orbits : tuple of Orbit, or None
        The muscles as C3 orbits; None for a type whose muscles are given one by one.
    groups : tuple of int, or None
        The valve group (index into the type's groups) of each orbit.
    muscles : tuple of (str, str, int), or None
        Muscle by muscle ``(a, b, group index)``, for a type that is not C3-symmetric.
    extra : ExtraTerms
        The type's own energy terms and outputs (``physics.protocol.ExtraTerms``).
    """

    name: str
    type_name: str
    type_module: str
    strut_length: float
    materials: Any
    orbits: tuple | None
    groups: tuple | None
    muscles: tuple | None
    extra: Any


@dataclass(frozen=True)
class Family:
    """A model family: its names, what builds it, and what it can do.

    Attributes
    ----------
    name : str
        The canonical name (``ArmModel.family``): ``c3``, ``full3d``.
    option : str
        What ``--model``, ``load_arm(model=)`` and every report call it: ``c3``, ``3d``.
    label : str
        How messages name it: ``C3`` ("the C3 model"), ``3D``.
    build_module : callable
        ``build_module(description, engine) -> ModuleModel``: one module's model from a
        :class:`ModuleDescription` and the engine options (or None).
    assemble : callable
        ``assemble(slots, interfaces, *, base, payload_kg, contact_mm,
        contact_stiffness, engine) -> ArmModel`` (``physics/c3/stack.py: assemble``).
    aliases : tuple of str
        Other names it is found by (``full3d`` for ``3d``).
    model_type : type, optional
        The class of its module models (``C3Model``).
    needs_orbits : bool
        It builds only module types whose muscles are C3 orbits.
    side_loads : bool
        Its arms take sideways tip loads and any mounting (gravity off the axis).
    bends : bool
        Its modules bend: a state has bending angles (``kinematics.bends``).
    checked_in : str, optional
        The family whose model checks this family's states for stability in 3D: its
        own name when its Hessian is the 3D one, another's (``full3d`` for ``c3``) when
        its states are embedded there by their vertices; None: not checkable.
    embed : callable, optional
        ``embed(world_vertices, arm_model) -> x``: a state given by every module's
        vertices as this family's coordinates (how another family's states are checked
        here).
    tip_sx : callable, optional
        ``tip_sx(arm_model, x, ref) -> (rotation, position)``: the tip's rotation about
        the fixed axis (rad) and position (3, mm) as CasADi expressions of the arm's
        coordinates (inverse statics); None: no inverse statics in this family.
    fallback_energy : bool
        Its arms build the whole energy as one graph for IPOPT's fallback (a 3D arm's
        is too large: Newton runs longer instead).
    compiled_inverse_derivatives : bool
        Inverse statics compiles its derivatives for this family's arms (small enough
        to pay off).
    thread_hysteresis : bool
        It models thread hysteresis (``branch: hysteresis`` materials).
    default_rank : int, optional
        Chosen when no model is asked for, lowest rank first where it can take the arm
        (its module types and mounting); None: only when asked for by name.
    """

    name: str
    option: str
    label: str
    build_module: Callable[..., Any]
    assemble: Callable[..., Any]
    aliases: tuple[str, ...] = ()
    model_type: type | None = None
    needs_orbits: bool = False
    side_loads: bool = False
    bends: bool = False
    checked_in: str | None = None
    embed: Callable[..., Any] | None = None
    tip_sx: Callable[..., Any] | None = None
    fallback_energy: bool = True
    compiled_inverse_derivatives: bool = False
    thread_hysteresis: bool = False
    default_rank: int | None = None

    @property
    def names(self) -> tuple[str, ...]:
        """Every name it is found by: canonical, option, aliases."""
        return tuple(dict.fromkeys((self.name, self.option, *self.aliases)))

    @property
    def checks_itself(self) -> bool:
        """Its states are checked for 3D stability in its own model (its Hessian)."""
        return self.checked_in == self.name


#: registered families by canonical name, in registration order
_registered: dict[str, Family] = {}
#: entry points already loaded (by entry-point name): a miss rescans only the new ones
_loaded: set[str] = set()


def register(family: Family) -> Family:
    """Add ``family`` to the registry (the same object again is a no-op).

    Raises
    ------
    ConfigError
        Not a :class:`Family`, or one of its names taken by another family.
    """
    if not isinstance(family, Family):
        raise ConfigError(f"a model family must be a modarm.physics.families.Family, got "
                          f"{type(family).__name__}")
    if _registered.get(family.name) is family:
        return family
    taken = {n: f for f in _registered.values() for n in f.names}
    for n in family.names:
        if n in taken:
            raise ConfigError(f"model family '{family.name}': the name '{n}' is taken by the "
                              f"family '{taken[n].name}'")
    _registered[family.name] = family
    return family


def _scan() -> None:
    """Register the entry points of ``modarm.families`` not loaded yet (built-ins
    included: they are declared exactly like a lab's)."""
    for ep in entry_points(ENTRY_POINT_GROUP):
        if ep.name in _loaded:
            continue
        _loaded.add(ep.name)
        try:
            family = ep.load()
        except Exception as exc:   # a broken third-party family must not crash the CLI
            raise ConfigError(f"model family '{ep.name}' failed to load from {ep.value}: "
                              f"{exc}") from None
        if not isinstance(family, Family):
            raise ConfigError(f"model family '{ep.name}' ({ep.value}) is not a "
                              f"modarm.physics.families.Family")
        register(family)


def _find(name: str) -> Family | None:
    for f in _registered.values():
        if name in f.names:
            return f
    return None


def get(name: str) -> Family:
    """The family called ``name`` (canonical name, option or alias).

    Raises
    ------
    ConfigError
        An unknown name (the message lists the options: ``known: c3, 3d``).
    """
    if not isinstance(name, str):
        raise ConfigError(f"a model is named by a string (known: {', '.join(options())}), got "
                          f"{type(name).__name__}")
    found = _find(name)
    if found is None:
        _scan()
        found = _find(name)
    if found is None:
        shown = name if len(name) <= 40 else name[:37] + "..."
        raise ConfigError(f"unknown model '{shown}' (known: {', '.join(options())})")
    return found


def registered() -> tuple[Family, ...]:
    """Every family, in registration order (the installed ones scanned first)."""
    _scan()
    return tuple(_registered.values())


def options() -> list[str]:
    """What ``--model`` takes: every family's option."""
    return [f.option for f in registered()]


def first(test: Callable[[Family], bool]) -> Family | None:
    """The first family by default rank (then registration order) that passes ``test``:
    the one a message suggests ("use the 3D model")."""
    ranked = sorted(registered(), key=lambda f: (f.default_rank is None, f.default_rank or 0))
    return next((f for f in ranked if test(f)), None)


class Options:
    """:func:`options`, read when first used: an argparse ``choices`` that costs nothing
    to a command which never reads it (see ``modarm.plugins.lazy_choices``)."""

    def __init__(self):
        self._names: list[str] | None = None

    def _get(self) -> list[str]:
        if self._names is None:
            self._names = options()
        return self._names

    def __getitem__(self, i):
        return self._get()[i]

    def __len__(self) -> int:
        return len(self._get())

    def __contains__(self, name: object) -> bool:
        return name in self._get()

    def __iter__(self) -> Iterator[str]:
        return iter(self._get())


__all__ = ["Family", "ModuleDescription", "ENTRY_POINT_GROUP", "register", "get", "registered",
           "options", "first", "Options"]
