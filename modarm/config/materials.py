"""Reading a materials file: rubber-thread and muscle calibrations.

A materials YAML file (the packaged default is ``modarm/data/materials.yaml``) names a
thread calibration table (CSV: ``normalised_length, load_n, branch``) and a muscle
model (the Tondu–Lopez law, or a measured CSV table ``pressure_mpa, contraction,
tension_n``).  Tables are checked row by row, and every problem is a
:class:`~modarm.errors.ConfigError` naming ``file:line: field``.  The physics lives in
:mod:`modarm.physics.materials`; this module only reads and checks files.

Relative table paths are relative to the YAML file.  ``thread.table: default`` means
the packaged synthetic thread table ``modarm/data/thread_default.csv``.
"""
from __future__ import annotations

import functools
import math
import os
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Literal

import numpy as np

from modarm.config.loader import (check, error_at, in_range, load_csv_rows, load_file,
                                  non_negative, positive)
from modarm.checks import MAX_FORCE_N, MAX_PRESSURE_MPA
from modarm.errors import ConfigError
from modarm.physics.materials import (Materials, ModuleStructure, PassiveTube, RubberThread,
                                      TableMuscle, ThreadFit, TonduLopezMuscle)

__all__ = ["load_materials", "default_materials", "default_materials_path",
           "default_thread_table_path", "MaterialsFile", "ThreadSpec", "MuscleSpec",
           "PassiveSpec", "read_thread_table", "read_muscle_table", "MIN_THREAD_POINTS",
           "MIN_LEVEL_POINTS", "MIN_PRESSURE_LEVELS", "SLACK_NOISE", "ModuleSpec"]

MIN_THREAD_POINTS = 5
"""Fewest rows a thread branch needs for the polynomial fit."""
MIN_LEVEL_POINTS = 3
"""Fewest rows per pressure level of a muscle table."""
MIN_PRESSURE_LEVELS = 2
"""Fewest pressure levels of a muscle table (each of MIN_LEVEL_POINTS rows or more);
with 0 MPa (added when missing) 3 levels are linear in pressure, 4 or more cubic."""
SLACK_NOISE = 0.01
"""Normalised lengths down to 1 − SLACK_NOISE are accepted as measurement noise of a
slack thread (they are left out of the fit); anything shorter is an error."""
_TABLE_EPS_RANGE = (-0.3, 0.45)  # contraction range TableMuscle builds its energy on
#: longest normalised thread length a table may list (rubber breaks near 8x)
MAX_STRETCH = 10.0

_THREAD_COLUMNS = {"normalised_length": float, "load_n": float, "branch": str}
_MUSCLE_COLUMNS = {"pressure_mpa": float, "contraction": float, "tension_n": float}


# ---------------------------------------------------------------- schema


@dataclass(frozen=True)
class ThreadSpec:
    """``thread:`` section.

    natural_length_mm : float, mm (> 0).
    table : str, CSV path relative to the YAML file, or ``default``.
    scale : float, a factor on the whole force curve (> 0, default 1: as measured).
    branch : ``loading`` | ``unloading`` | ``mean`` | ``hysteresis``.
    max_order : int, highest polynomial order tried (1 … 12, the paper's limit).
    tolerance : float, error-norm limit as a fraction of the largest load (0 < t < 1).
    reversal_stiffness_n, hysteresis_scale : ``branch: hysteresis`` only: the slope (N per
        unit normalised length) between the curves, and the factor on their gap (1: the
        table's unloading curve; 0: none).
    """

    natural_length_mm: float = field(metadata={"check": positive()})
    table: str
    branch: Literal["loading", "unloading", "mean", "hysteresis"] = "loading"
    max_order: int = field(default=12, metadata={"check": in_range(1, 12)})
    tolerance: float = field(default=0.01, metadata={"check": check(lambda v: 0 < v < 1,
                                                                     "must be in (0, 1)")})
    scale: float = field(default=1.0, metadata={"check": positive()})
    reversal_stiffness_n: float = field(default=200.0, metadata={"check": positive()})
    hysteresis_scale: float = field(default=1.0, metadata={"check": non_negative()})


@dataclass(frozen=True)
class PassiveSpec:
    """``muscle.passive:`` the idle tube (N per unit strain) and braid lock."""

    stiffness_n: float = field(default=3.0, metadata={"check": non_negative()})
    braid_angle_deg: float = field(default=30.0, metadata={"check": check(
        lambda v: 0 < v < 90, "must be in (0, 90) degrees")})
    lock_stiffness_n: float = field(default=2000.0, metadata={"check": positive()})


@dataclass(frozen=True)
class MuscleSpec:
    """``muscle:`` section.  r0_mm, a, b, k are used by ``tondu_lopez`` only."""

    model: Literal["tondu_lopez", "table"]
    r0_mm: float = field(default=1.5, metadata={"check": positive()})
    a: float = field(default=9.0, metadata={"check": positive()})
    b: float = field(default=4.0, metadata={"check": positive()})
    k: float = field(default=1.5, metadata={"check": positive()})
    table: str | None = None
    passive: PassiveSpec = field(default_factory=PassiveSpec)

    def __validate__(self, ctx):
        if self.model == "tondu_lopez":
            if self.a <= self.b:
                ctx.error("a", f"must be > b ({self.b:g}) so that a pressurised muscle pulls "
                               f"(active force needs a > b), got {self.a:g}")
            if self.table is not None:
                ctx.error("table", "only used with model 'table' (model is 'tondu_lopez'); "
                                   "remove it or set model: table")
        elif self.table is None:
            ctx.error("table", "required when model is 'table' (a CSV with columns "
                               "pressure_mpa, contraction, tension_n)")


@dataclass(frozen=True)
class ModuleSpec:
    """``module:`` what the six-bar model lacks (optional section).

    torsion_stiffness_nmm_per_rad : float, N·mm/rad (>= 0, default 0): a torsional spring
    between the module's triangles (an assumption until calibrated).
    contact_mm : float or null, mm (> 0): the strut-contact distance (strut Ø + muscle Ø);
    null: the arm file's or the study's own (9 mm by default).
    """

    torsion_stiffness_nmm_per_rad: float = field(default=0.0, metadata={"check": non_negative()})
    contact_mm: float | None = field(default=None, metadata={"check": check(
        lambda v: v is None or v > 0, "must be > 0 (mm)")})


@dataclass(frozen=True)
class MaterialsFile:
    """A whole materials file."""

    thread: ThreadSpec
    muscle: MuscleSpec
    module: ModuleSpec = field(default_factory=ModuleSpec)


# ---------------------------------------------------------------- paths

#: packaged materials presets by name (``--materials paper``, ``materials: paper``): a file
#: of that name, where it exists, takes precedence
PRESETS = {"paper": "materials_paper.yaml", "paper_passive": "materials_paper_passive.yaml"}


def preset_path(name: str) -> Path:
    """The packaged file of preset ``name`` (:data:`PRESETS`)."""
    return Path(str(resources.files("modarm") / "data" / PRESETS[name]))



def default_materials_path() -> Path:
    """The packaged ``modarm/data/materials.yaml``."""
    return Path(str(resources.files("modarm") / "data" / "materials.yaml"))


def default_thread_table_path() -> Path:
    """The packaged synthetic thread table ``modarm/data/thread_default.csv``."""
    return Path(str(resources.files("modarm") / "data" / "thread_default.csv"))


def _resolve_table(spec, field_name: str, name: str, yaml_path: Path,
                   allow_default: bool) -> Path:
    if allow_default and name == "default":
        return default_thread_table_path()
    path = Path(name).expanduser()
    if not path.is_absolute():
        path = yaml_path.parent / path
    try:
        with open(path, "rb"):
            pass
    except OSError as err:
        raise error_at(spec, field_name,
                       f"cannot read '{name}': {err.strerror or err}") from None
    return path


def _data_lines(path: Path) -> list[int]:
    """1-based line numbers of the header and of each data row of a CSV, with the same
    skipping rule as :func:`load_csv_rows` (blank lines and ``#`` comments)."""
    text = path.read_bytes().decode("utf-8-sig")
    return [n for n, raw in enumerate(text.splitlines(), start=1)
            if raw.strip() and not raw.lstrip().startswith("#")]


# ---------------------------------------------------------------- thread table


def _check_load_monotone(fname, lam, load, lines):
    for i in range(1, len(lam)):
        if load[i] < load[i - 1]:
            raise ConfigError(
                f"not monotone: load falls from {load[i - 1]:.2f} to {load[i]:.2f} N as "
                f"normalised_length rises (a thread calibration must be monotone)",
                file=fname, line=lines[i], field="load_n")


def read_thread_table(path: str | os.PathLike, branch: str = "loading"
                      ) -> tuple[np.ndarray, np.ndarray]:
    """Normalised lengths (increasing) and loads (N) of one branch of a thread table.

    Parameters
    ----------
    path : path-like
        CSV with columns ``normalised_length`` (l / natural length), ``load_n`` (N) and
        ``branch`` (``loading`` | ``unloading``).
    branch : str
        ``loading``, ``unloading`` or ``mean`` (the unloading branch interpolated onto
        the loading branch's lengths, within the range both cover, and averaged).

    Raises
    ------
    ConfigError
        ``file:line: column: ...`` for a row that breaks the rules (see docs/materials.md).
    """
    path = Path(path)
    fname = os.fspath(path)
    rows = load_csv_rows(path, _THREAD_COLUMNS)
    lines = _data_lines(path)
    header_line, row_lines = lines[0], lines[1:]
    for row, line in zip(rows, row_lines):
        if row["branch"] not in ("loading", "unloading"):
            raise ConfigError(f"expected one of 'loading', 'unloading', got {row['branch']!r}",
                              file=fname, line=line, field="branch")
        if not math.isfinite(row["normalised_length"]) or not math.isfinite(row["load_n"]):
            raise ConfigError("expected finite numbers", file=fname, line=line)
        if abs(row["load_n"]) > MAX_FORCE_N:
            raise ConfigError(f"must be at most {MAX_FORCE_N:g} N in magnitude (a rubber "
                              f"thread), got {row['load_n']:g}", file=fname, line=line,
                              field="load_n")
        if row["normalised_length"] > MAX_STRETCH:
            raise ConfigError(f"must be at most {MAX_STRETCH:g} (l / natural length), got "
                              f"{row['normalised_length']:g}", file=fname, line=line,
                              field="normalised_length")
        if row["normalised_length"] < 1.0 - SLACK_NOISE:
            raise ConfigError(
                f"{row['normalised_length']:.4f} is below 1 (normalised length is "
                f"l / natural length: a slack thread reads 1; noise down to "
                f"{1 - SLACK_NOISE:g} is accepted)",
                file=fname, line=line, field="normalised_length")

    def one(name: str) -> tuple[np.ndarray, np.ndarray, list[int]]:
        picked = [(r["normalised_length"], r["load_n"], ln)
                  for r, ln in zip(rows, row_lines) if r["branch"] == name]
        if len(picked) < MIN_THREAD_POINTS:
            raise ConfigError(
                f"too few points in branch '{name}' ({len(picked)}; need at least "
                f"{MIN_THREAD_POINTS})",
                file=fname, line=picked[-1][2] if picked else header_line, field="load_n")
        lam = np.array([p[0] for p in picked])
        load = np.array([p[1] for p in picked])
        ln = [p[2] for p in picked]
        steps = np.diff(lam)
        # loading is recorded short to long; unloading may be listed either way
        direction = 1.0 if name == "loading" or steps[0] > 0 else -1.0
        bad = np.flatnonzero(direction * steps <= 0)
        if bad.size:
            i = bad[0] + 1
            how = ("not strictly increasing in branch 'loading'", "list the loading branch from short to long") \
                if name == "loading" else \
                ("not monotone in branch 'unloading'",
                 "list the branch in one direction, long to short or short to long")
            raise ConfigError(f"{how[0]}: {lam[i]:.4f} after {lam[i - 1]:.4f} ({how[1]})",
                              file=fname, line=ln[i], field="normalised_length")
        if direction < 0:
            lam, load, ln = lam[::-1], load[::-1], ln[::-1]
        _check_load_monotone(fname, lam, load, ln)
        if lam[-1] <= 1.0:
            raise ConfigError(
                f"branch '{name}' never stretches the thread (largest normalised_length "
                f"{lam[-1]:.4f}; need points above 1)",
                file=fname, line=ln[-1], field="normalised_length")
        return lam, load, ln

    if branch in ("loading", "unloading"):
        lam, load, _ = one(branch)
    elif branch == "mean":
        lam_l, load_l, _ = one("loading")
        lam_u, load_u, _ = one("unloading")
        inside = (lam_l >= lam_u[0]) & (lam_l <= lam_u[-1])
        lam = lam_l[inside]
        load = 0.5 * (load_l[inside] + np.interp(lam, lam_u, load_u))
        if lam.size < MIN_THREAD_POINTS:
            raise ConfigError(
                f"too few points in branch 'mean' ({lam.size} loading lengths inside the "
                f"unloading range; need at least {MIN_THREAD_POINTS})",
                file=fname, line=header_line, field="load_n")
    else:
        raise ValueError(f"branch must be 'loading', 'unloading' or 'mean', got {branch!r}")
    return lam, load


# ---------------------------------------------------------------- muscle table


def read_muscle_table(path: str | os.PathLike, passive: PassiveTube | None = None) -> TableMuscle:
    """A :class:`TableMuscle` from a CSV ``pressure_mpa, contraction, tension_n``.

    Rows of one pressure level are contiguous, in increasing contraction
    (ε = 1 − l/l_rest); at least 2 levels of at least 3 rows each; tension ≥ 0, N.
    """
    path = Path(path)
    fname = os.fspath(path)
    rows = load_csv_rows(path, _MUSCLE_COLUMNS)
    lines = _data_lines(path)
    header_line, row_lines = lines[0], lines[1:]
    levels: list[tuple[float, list[float], list[float], list[int]]] = []
    for row, line in zip(rows, row_lines):
        p, e, t = row["pressure_mpa"], row["contraction"], row["tension_n"]
        if not all(map(math.isfinite, (p, e, t))):
            raise ConfigError("expected finite numbers", file=fname, line=line)
        if not 0 <= p <= MAX_PRESSURE_MPA:
            raise ConfigError(f"must be >= 0 and at most {MAX_PRESSURE_MPA:g} MPa, got {p:g}",
                              file=fname, line=line, field="pressure_mpa")
        if t < 0:
            raise ConfigError(f"negative tension {t:g} N (a muscle only pulls: tension >= 0)",
                              file=fname, line=line, field="tension_n")
        if t > MAX_FORCE_N:
            raise ConfigError(f"must be at most {MAX_FORCE_N:g} N, got {t:g}",
                              file=fname, line=line, field="tension_n")
        lo, hi = _TABLE_EPS_RANGE
        if not lo <= e <= hi:
            raise ConfigError(f"{e:g} is outside [{lo:g}, {hi:g}] (contraction is "
                              f"1 - l/l_rest)", file=fname, line=line, field="contraction")
        if levels and levels[-1][0] == p:
            level = levels[-1]
            if e <= level[1][-1]:
                raise ConfigError(
                    f"not increasing at pressure {p:g} MPa: {e:g} after {level[1][-1]:g} "
                    f"(list each level from small to large contraction)",
                    file=fname, line=line, field="contraction")
            level[1].append(e), level[2].append(t), level[3].append(line)
            continue
        for q, _, _, seen in levels:
            if q == p:
                raise ConfigError(
                    f"duplicate pressure level {p:g} MPa (first block on lines "
                    f"{seen[0]}-{seen[-1]}; keep each level's rows together)",
                    file=fname, line=line, field="pressure_mpa")
        levels.append((p, [e], [t], [line]))
    for p, eps, _, ln in levels:
        if len(eps) < MIN_LEVEL_POINTS:
            raise ConfigError(
                f"too few points at pressure {p:g} MPa ({len(eps)}; need at least "
                f"{MIN_LEVEL_POINTS})", file=fname, line=ln[-1], field="contraction")
    last_line = row_lines[-1] if row_lines else header_line
    if len(levels) < MIN_PRESSURE_LEVELS:
        raise ConfigError(
            f"too few pressure levels ({len(levels)}; need at least {MIN_PRESSURE_LEVELS} "
            f"with at least {MIN_LEVEL_POINTS} points each)",
            file=fname, line=last_line, field="pressure_mpa")
    levels.sort(key=lambda lv: lv[0])
    return TableMuscle(tuple(lv[0] for lv in levels), tuple(tuple(lv[1]) for lv in levels),
                       tuple(tuple(lv[2]) for lv in levels),
                       passive if passive is not None else PassiveTube())


# ---------------------------------------------------------------- whole file


def load_materials(path: str | os.PathLike | None = None) -> Materials:
    """Read a materials YAML file (``None``: the packaged defaults).

    Parameters
    ----------
    path : path-like or None
        The materials file; tables named in it are relative to its folder.

    Returns
    -------
    Materials
        ``source`` names the file (and says when these are the packaged assumptions).

    Raises
    ------
    ConfigError
        ``file:line: field: ...`` for any problem in the YAML or in a table it names.
    """
    packaged = path is None
    yaml_path = default_materials_path() if packaged else Path(path)
    if not packaged and not yaml_path.exists() and yaml_path.name in PRESETS:
        yaml_path = preset_path(yaml_path.name)   # `materials: paper` names a packaged preset
    spec = load_file(yaml_path, MaterialsFile)
    th = spec.thread
    table = _resolve_table(th, "table", th.table, yaml_path, allow_default=True)

    def fitted(branch):
        lam, load = read_thread_table(table, branch)
        keep = lam >= 1.0  # slack-noise rows carry no information for the fit
        try:
            return ThreadFit.fit(lam[keep], load[keep], max_order=th.max_order,
                                 tolerance=th.tolerance)
        except ValueError as err:
            raise error_at(th, "tolerance", f"{err} (table '{table.name}', branch '{branch}'; "
                                            f"raise max_order or tolerance, or check the data)"
                           ) from None
    if th.branch == "hysteresis":
        fit, unloading = fitted("loading"), fitted("unloading")
        thread = RubberThread(th.natural_length_mm, fit, th.scale, unloading, th.reversal_stiffness_n,
                              th.hysteresis_scale)
        try:
            thread.check_hysteresis()
        except ValueError as err:
            name, _, message = str(err).partition(": ")
            raise error_at(th, name.split(".", 1)[1], message) from None
    else:
        if th.hysteresis_scale != 1.0:
            raise error_at(th, "hysteresis_scale", f"only with branch: hysteresis (branch is "
                                                   f"{th.branch})")
        fit = fitted(th.branch)
        thread = RubberThread(th.natural_length_mm, fit, th.scale)

    mu = spec.muscle
    passive = PassiveTube(mu.passive.stiffness_n, mu.passive.braid_angle_deg,
                          mu.passive.lock_stiffness_n)
    if mu.model == "tondu_lopez":
        muscle = TonduLopezMuscle(mu.r0_mm, mu.a, mu.b, mu.k, passive)
        muscle_desc = f"Tondu-Lopez r0={mu.r0_mm:g} mm a={mu.a:g} b={mu.b:g} k={mu.k:g}"
    else:
        muscle_path = _resolve_table(mu, "table", mu.table, yaml_path, allow_default=False)
        muscle = read_muscle_table(muscle_path, passive)
        muscle_desc = f"table {muscle_path.name}"
    note = " (packaged defaults: assumptions from physics.md §7, not measurements)" \
        if packaged else ""
    scaled = f" x {th.scale:g}" if th.scale != 1.0 else ""
    torsion = spec.module.torsion_stiffness_nmm_per_rad
    extra = f"; module torsion {torsion:g} N·mm/rad" if torsion else ""
    if spec.module.contact_mm is not None:
        extra += f"; strut contact at {spec.module.contact_mm:g} mm"
    branch = th.branch if th.branch != "hysteresis" else (
        f"hysteresis (reversal {th.reversal_stiffness_n:g} N, gap x {th.hysteresis_scale:g})")
    source = (f"{os.fspath(yaml_path)}{note}: thread {table.name} branch {branch} "
              f"order {fit.order}{scaled}; muscle {muscle_desc}{extra}")
    return Materials(thread, muscle, source, ModuleStructure(torsion, spec.module.contact_mm))


@functools.cache
def default_materials() -> Materials:
    """The packaged default materials (cached; the result is immutable)."""
    return load_materials(None)


# ---------------------------------------------------------------- writing


def write_materials(path: str | os.PathLike, design: dict[str, float], base: str | os.PathLike | None = None,
                    header: str = "") -> str:
    """Write a materials file: ``base`` (a materials YAML, None = the packaged defaults)
    with the design parameters ``design`` (names of
    :data:`~modarm.physics.materials.DESIGN_NAMES`) replaced.  Table paths are written
    relative to the new file (``default`` stays the packaged table), so the file is
    accepted as it is by every command (``--materials``, ``materials:``).

    Returns the text written.
    """
    base_path = default_materials_path() if base is None else Path(base)
    spec = load_file(base_path, MaterialsFile)
    out = Path(path)
    values = {"thread.natural_length_mm": spec.thread.natural_length_mm, "thread.scale": spec.thread.scale,
              "muscle.r0_mm": spec.muscle.r0_mm, "muscle.a": spec.muscle.a, "muscle.b": spec.muscle.b,
              "muscle.k": spec.muscle.k, "muscle.passive.stiffness_n": spec.muscle.passive.stiffness_n,
              "module.torsion_stiffness_nmm_per_rad": spec.module.torsion_stiffness_nmm_per_rad,
              "thread.reversal_stiffness_n": spec.thread.reversal_stiffness_n,
              "thread.hysteresis_scale": spec.thread.hysteresis_scale,
              "module.contact_mm": spec.module.contact_mm}
    for name, value in design.items():
        if name not in values:
            raise ValueError(f"{name}: not a value of the materials file")
        values[name] = float(value)

    def table(name: str | None, allow_default: bool) -> str:
        if name is None:
            return "null"
        if allow_default and name == "default":
            return "default"
        p = Path(name).expanduser()
        p = p if p.is_absolute() else (base_path.parent / p)
        if base is None and p.resolve() == default_thread_table_path().resolve():
            return "default"
        try:
            rel = os.path.relpath(p.resolve(), out.resolve().parent)
        except ValueError:    # another drive
            rel = str(p.resolve())
        return _quote(rel)

    th, mu = spec.thread, spec.muscle
    lines = [f"# {h}" for h in header.splitlines()] if header else []
    lines += [
        "thread:",
        f"  natural_length_mm: {values['thread.natural_length_mm']!r}",
        f"  table: {table(th.table, True)}",
        f"  branch: {th.branch}",
        f"  max_order: {th.max_order}",
        f"  tolerance: {th.tolerance!r}",
        f"  scale: {values['thread.scale']!r}",
        f"  reversal_stiffness_n: {values['thread.reversal_stiffness_n']!r}",
        f"  hysteresis_scale: {values['thread.hysteresis_scale']!r}",
        "muscle:",
        f"  model: {mu.model}",
        f"  r0_mm: {values['muscle.r0_mm']!r}",
        f"  a: {values['muscle.a']!r}",
        f"  b: {values['muscle.b']!r}",
        f"  k: {values['muscle.k']!r}",
        f"  table: {table(mu.table, False)}",
        "  passive:",
        f"    stiffness_n: {values['muscle.passive.stiffness_n']!r}",
        f"    braid_angle_deg: {mu.passive.braid_angle_deg!r}",
        f"    lock_stiffness_n: {mu.passive.lock_stiffness_n!r}",
        "module:",
        f"  torsion_stiffness_nmm_per_rad: {values['module.torsion_stiffness_nmm_per_rad']!r}",
        f"  contact_mm: {'null' if values['module.contact_mm'] is None else repr(float(values['module.contact_mm']))}",
    ]
    text = "\n".join(lines) + "\n"
    out.write_text(text)
    return text


def _quote(text: str) -> str:
    return "'" + text.replace("'", "''") + "'"


__all__ += ["write_materials", "PRESETS", "preset_path"]
