"""The arm YAML file: modules from base to tip, interfaces, mounting, valve map.

Loaded by the one strict loader (file:line errors), then checked against the module
types (plugins), their ``params`` schemas and their valve groups.
"""
from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from .. import plugins
from ..checks import MAX_PAYLOAD_G, contact_message, range_text
from ..errors import ConfigError
from ..module import ModuleContext, ModuleType, load_type, probe_terms
from ..mountings import mounting_rotation
from ..physics.materials import Materials
from ..shipped import names as shipped_names
from ..shipped import resolve as resolve_shipped
from .loader import (Deferred, check, error_at, in_range, load_deferred, load_file,
                     non_negative, positive)
from .materials import load_materials

_NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_-]*$")


@dataclass(frozen=True)
class ModuleSpec:
    name: str
    type: str
    #: type-specific parameters, validated by the type's own schema
    params: Deferred | None = None
    #: materials YAML for this module (relative to the arm file); default: the arm's
    materials: str | None = None


@dataclass(frozen=True)
class ValveEntry:
    #: ``module_name.group`` names this valve feeds
    groups: list[str]
    #: hardware channel (Firmata pin, controller channel)
    channel: int | None = None
    #: highest pressure this valve may be driven to, MPa (default: the supply)
    limit_mpa: float | None = field(default=None, metadata={"check": positive()})
    #: the controller can set pressures on this valve (not just on/off)
    proportional: bool = False


@dataclass(frozen=True)
class HardwareSpec:
    #: a serial protocol plugin (``modarm.links``): firmata | modarm | a lab's own
    protocol: str = "firmata"
    port: str | None = None
    baud: int = field(default=57600, metadata={"check": positive()})
    #: the protocol's own options (docs/hardware.md), e.g. firmata ``pins: 70`` (a Mega)
    options: dict[str, Any] = field(default_factory=dict)

    def __validate__(self, ctx):
        known = plugins.names(plugins.LINKS)
        if self.protocol not in known:
            ctx.error("protocol", f"unknown serial protocol '{self.protocol}' "
                                  f"(available: {', '.join(known) or 'none installed'})")


@dataclass(frozen=True)
class DynamicsSpec:
    """``dynamics:`` in an arm file: what ``--dynamics`` and ``--modes`` assume (every
    default an assumption: replace them by your own measurements)."""

    #: share of each module's mass in its 12 strut ends (fittings); the rest is in 6 rods
    end_mass_fraction: float = field(default=0.3, metadata={"check": in_range(0.0, 1.0)})
    #: Kelvin–Voigt damping on every thread's length rate, N·s/mm
    thread_damping_ns_per_mm: float = field(default=0.001, metadata={"check": non_negative()})
    #: ... on every muscle's, N·s/mm
    muscle_damping_ns_per_mm: float = field(default=0.002, metadata={"check": non_negative()})
    #: iso6358: valve + tube as a sonic conductance into the muscles' volume;
    #: first_order: the quasi-static backend's fill/vent lag
    pneumatics: Literal["iso6358", "first_order"] = "iso6358"
    #: sonic conductance C of valve and tube, dm³/(s·bar) (a small 3/2 solenoid valve)
    valve_c_dm3_per_s_bar: float = field(default=0.2, metadata={"check": positive()})
    #: critical pressure ratio b of valve and tube
    valve_b: float = field(default=0.3, metadata={"check": in_range(0.0, 0.99)})
    #: dead volume of each valve's tube and fittings, cm³
    tube_volume_cm3: float = field(default=3.0, metadata={"check": non_negative()})
    #: integration step, ms (fine enough for the muscles' and contacts' fast modes)
    step_ms: float = field(default=2.0, metadata={"check": positive()})


@dataclass(frozen=True)
class ArmFile:
    name: str
    #: hanging | standing | horizontal, or {axis: [x, y, z], angle_deg: a} (a rotation of
    #: the standing arm); the C3 model takes hanging and standing only
    mounting: Any
    modules: list[ModuleSpec]
    supply_mpa: float = field(metadata={"check": in_range(0.0, 1.0)})
    valves: dict[str, ValveEntry]
    #: between consecutive modules, base to tip: ``vertex`` (top triangle of one on the
    #: bottom triangle of the next, vertex to vertex) or ``plate`` (both on a rigid plate)
    interfaces: list[Literal["vertex", "plate"]] | None = None
    description: str = ""
    #: ``free``: the base holds the first bottom triangle in place but not its size;
    #: ``plate``: clamped to a rigid base plate
    base: Literal["free", "plate"] = "free"
    payload_g: float = field(default=0.0, metadata={"check": check(
        lambda v: 0 <= v <= MAX_PAYLOAD_G, range_text(0, MAX_PAYLOAD_G, "g"))})
    materials: str | None = None
    #: the strut-contact distance, mm; absent: the arm's materials' ``module.contact_mm``
    #: (9 mm when they do not say)
    contact_mm: float | None = field(default=None, metadata={"check": check(
        lambda v: v is None or v > 0, "must be > 0")})
    #: strut-strut contact penalty, N/mm (an assumption: struts bearing through a muscle)
    contact_stiffness_n_per_mm: float = field(default=20.0, metadata={"check": non_negative()})
    hardware: HardwareSpec | None = None
    #: masses' split, damping and pneumatics of the dynamic model (``--dynamics``, ``--modes``)
    dynamics: DynamicsSpec | None = None
    #: name -> a sensor plugin's placement and noise (closed-loop control, docs/control.md)
    sensors: dict[str, Deferred] | None = None

    def __validate__(self, ctx):
        try:
            mounting_rotation(self.mounting)
        except ConfigError as exc:
            ctx.error("mounting", exc.detail)
        if not self.modules:
            ctx.error("modules", "an arm needs at least one module")
        seen = {}
        for i, m in enumerate(self.modules):
            if not _NAME.match(m.name):
                ctx.error(f"modules[{i}].name", f"'{m.name}' is not a valid module name "
                          f"(letters, digits, _ and -; no dots)")
            if m.name in seen:
                ctx.error(f"modules[{i}].name", f"duplicate module name '{m.name}' "
                          f"(also modules[{seen[m.name]}])")
            seen[m.name] = i
        if self.interfaces is not None and len(self.interfaces) != len(self.modules) - 1:
            ctx.error("interfaces", f"expected {len(self.modules) - 1} interfaces (one between "
                      f"each pair of modules), got {len(self.interfaces)}")
        channels = {}
        for vid, v in self.valves.items():
            if v.limit_mpa is None:
                # default: the supply (filled in here so every reader sees a number)
                object.__setattr__(v, "limit_mpa", self.supply_mpa)
            if v.limit_mpa > self.supply_mpa:
                ctx.error(f"valves.{vid}.limit_mpa", f"limit {v.limit_mpa} MPa is above the supply "
                          f"({self.supply_mpa} MPa)")
            if v.channel is not None:
                if v.channel < 0:
                    ctx.error(f"valves.{vid}.channel", f"must be >= 0, got {v.channel}")
                if v.channel in channels:
                    ctx.error(f"valves.{vid}.channel", f"channel {v.channel} is also used by "
                              f"valve {channels[v.channel]}")
                channels[v.channel] = vid
            if not v.groups:
                ctx.error(f"valves.{vid}.groups", "a valve must feed at least one group")


@dataclass
class LoadedArm:
    """An arm file with its module types instantiated and the valve map checked
    (built into an :class:`~modarm.arm.Arm` by :func:`modarm.api.build_arm_file`)."""

    spec: ArmFile
    path: str
    modules: list[ModuleType]
    #: ``module.group`` -> valve id
    group_valve: dict[str, str]
    #: the strut-contact distance in force (the file's, else its materials'), mm
    contact_mm: float = 9.0
    #: the ``sensors:`` section: (name, sensor class, params)
    sensors: list = field(default_factory=list)

    @property
    def interfaces(self) -> list[str]:
        if self.spec.interfaces is None:
            return ["vertex"] * (len(self.modules) - 1)
        return list(self.spec.interfaces)

    @property
    def limits_mpa(self) -> dict[str, float]:
        """Highest pressure of every ``module.group``: its valve's limit (the supply for
        a group no valve feeds)."""
        out = {f"{m.name}.{g}": self.spec.supply_mpa for m in self.modules for g in m.groups}
        out.update({g: self.spec.valves[v].limit_mpa for g, v in self.group_valve.items()})
        return out


def _resolve(base: Path, rel: str | None) -> str | None:
    if rel is None:
        return None
    p = Path(rel)
    return str(p if p.is_absolute() else base / p)


def shipped_file(kind: str, path: str, what: str) -> str:
    """``path``, or the file shipped with modarm of that name (``cap_opener``: the
    shipped arm, :func:`modarm.shipped.resolve`); a name that is neither is refused
    naming the shipped ones (``modarm list``)."""
    found = resolve_shipped(kind, path)
    if not Path(found).exists() and found == str(path) and not Path(found).parent.name:
        shipped = ", ".join(shipped_names(kind)) or "none"
        raise ConfigError(f"cannot read file: No such file or directory (and no shipped {what} "
                          f"of that name: {shipped}; see modarm list)", file=str(path))
    return found


def load_arm(path: str, materials: str | None = None) -> LoadedArm:
    """Read and check an arm YAML file, or the arm shipped with modarm of that name
    (``"cap_opener"``); ``materials`` (a file or a preset) replaces the file's materials
    for every module (a simulated plant on other materials).

    Raises
    ------
    ConfigError
        ``file:line: field.path: message`` for anything wrong, including unknown module
        types (listing the available ones), bad type params and unknown valve groups.
    """
    path = shipped_file("arms", path, "arm")
    spec = load_file(path, ArmFile)
    base = Path(path).parent
    arm_materials = _load_materials_at(spec, "materials", materials if materials is not None
                                       else _resolve(base, spec.materials))
    modules: list[ModuleType] = []
    types: dict[str, type[ModuleType]] = {}   # each type looked up once (a scan of the installed)
    for i, m in enumerate(spec.modules):
        cls = types.get(m.type)
        if cls is None:
            try:
                cls = types[m.type] = load_type(m.type)
            except ConfigError as exc:
                raise error_at(spec, f"modules[{i}].type", exc.detail) from None
        params = load_deferred(m.params, cls.Params) if m.params is not None else _defaults(spec, i, cls)
        mats = (_load_materials_at(spec, f"modules[{i}].materials", _resolve(base, m.materials))
                if m.materials and materials is None else arm_materials)
        module = cls(ModuleContext(m.name, mats), params)
        try:   # a plugin's terms that turn a symbol into NaN: said at the arm file's line
            probe_terms(module)
        except ConfigError as exc:
            raise error_at(spec, f"modules[{i}].type", exc.detail) from None
        modules.append(module)
    contact_mm = spec.contact_mm if spec.contact_mm is not None else arm_materials.contact_mm
    for m in modules:   # the study's rule too (modarm.checks): one rule per quantity
        why = contact_message(contact_mm, m.strut_length)
        if why:
            raise error_at(spec, "contact_mm" if spec.contact_mm is not None else "materials",
                           f"{why} (module '{m.name}')")
    loaded_interfaces = list(spec.interfaces) if spec.interfaces is not None else ["vertex"] * (len(modules) - 1)
    for i, kind in enumerate(loaded_interfaces):
        a, b = modules[i], modules[i + 1]
        if kind == "vertex" and abs(a.strut_length - b.strut_length) > 1e-9:
            where_ = f"interfaces[{i}]" if spec.interfaces is not None else f"modules[{i + 1}]"
            raise error_at(spec, where_, f"modules '{a.name}' (struts {a.strut_length:g} mm) and "
                           f"'{b.name}' ({b.strut_length:g} mm) meet vertex to vertex, but their "
                           f"triangles differ at rest; give them equal strut lengths or join them "
                           f"through a 'plate'")
    by_name = {m.name: m for m in modules}
    group_valve: dict[str, str] = {}
    for vid, v in spec.valves.items():
        for k, g in enumerate(v.groups):
            mod, dot, grp = g.partition(".")
            if not dot:
                raise error_at(spec, f"valves.{vid}.groups[{k}]", f"expected module_name.group, "
                               f"got '{g}' (e.g. '{modules[0].name}.{modules[0].groups[0]}')")
            if mod not in by_name:
                raise error_at(spec, f"valves.{vid}.groups[{k}]", f"unknown module '{mod}' in '{g}' "
                               f"(modules: {', '.join(by_name)})")
            if grp not in by_name[mod].groups:
                raise error_at(spec, f"valves.{vid}.groups[{k}]", f"module '{mod}' "
                               f"({by_name[mod].type_name}) has no group '{grp}' (groups: "
                               f"{', '.join(by_name[mod].groups)})")
            if g in group_valve:
                raise error_at(spec, f"valves.{vid}.groups[{k}]", f"group '{g}' is already fed by "
                               f"valve {group_valve[g]}")
            group_valve[g] = vid
    sensors = []
    if spec.sensors:
        # the closed loop's plugins (sensors, estimators, controllers: two dozen
        # dataclasses) are imported by an arm that has sensors, not by every arm
        from .control import load_sensors
        sensors = load_sensors(spec, spec.sensors, [m.name for m in modules], list(spec.valves))
    return LoadedArm(spec, path, modules, group_valve, contact_mm, sensors)


def _defaults(spec: ArmFile, i: int, cls: type[ModuleType]):
    try:
        return cls.Params()
    except TypeError as exc:
        raise error_at(spec, f"modules[{i}]", f"missing params for type '{cls.type_name}': {exc}") from None


def _load_materials_at(spec, field_path: str, path: str | None) -> Materials:
    from .materials import default_materials
    if path is None:
        return default_materials()
    try:
        return load_materials(path)
    except ConfigError as exc:
        if exc.file == path and exc.line is not None:
            raise  # an error inside the materials file names its own file and line
        raise error_at(spec, field_path, str(exc)) from None
