"""From marker trajectories to torsion and height (paper §II-D, physics.md §9).

Per frame: each vertex is its marker moved ``marker_offset_mm`` back along its strut;
the axis through the centroids of the bottom (A11 B11 C11) and top (A22 B22 C22)
triangles is the module's axis; the height is the centroid distance and the torsion the
mean angle between the projections of A11/B22, B11/C22, C11/A22 onto the plane normal
to the axis (:func:`~modarm.physics.measure.psi_height_measured`, vectorised here),
reported relative to the unpressurised frame (the first frame at the lowest pressure,
or ``reference_frame``).  How rigid the struts look is the rms of measured minus
nominal strut length.

A frame with a few markers missing (at least ``min_markers`` seen) is estimated: the
module state that best fits its visible markers at that frame's pressure
(:class:`~.estimate.ShapeEstimator`); a frame with fewer is skipped and counted.
Loading and unloading are told apart by the direction of pressure change (a change
smaller than ``deadband_mpa`` from the last turning point keeps the branch); the
hysteresis is the largest gap between the branches at equal pressure.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..errors import ConfigError
from ..physics.c3 import C3Model
from ..physics.materials import Materials
from ..physics.topology import BOTTOM, STRUT_INDEX, TOP
from .estimate import ShapeEstimator, markers_of
from .module import measured_module, module_params, rest_height, sweep
from .recording import Recording, detect_units

LOADING, UNLOADING = "loading", "unloading"


@dataclass(frozen=True)
class MocapSettings:
    """How a recording is analysed (units: mm, MPa)."""

    strut_length_mm: float = 130.0
    marker_offset_mm: float = 23.5
    reference_frame: int | None = None
    #: fewest markers a frame needs to be analysed (fewer: skipped); 12 seen = measured
    #: directly, fewer = estimated from the energy
    min_markers: int = 8
    units: str = "auto"
    deadband_mpa: float = 0.005


@dataclass(frozen=True, eq=False)
class MocapResult:
    """An analysed recording.  Per-frame arrays have one entry per recording frame
    (NaN for skipped frames)."""

    recording: Recording
    settings: MocapSettings
    vertices: np.ndarray          # (F, 12, 3) reconstructed (NaN where skipped)
    psi_deg: np.ndarray           # relative to the reference frame
    height_mm: np.ndarray
    height_ratio: np.ndarray
    branch: list
    markers_seen: np.ndarray
    estimated: np.ndarray
    skipped: np.ndarray
    strut_rms_mm: np.ndarray
    reference: int
    summary: dict
    model: dict | None = None
    model_vertices: np.ndarray | None = None   # (F, 12, 3) placed on the measured ones
    notes: tuple = field(default_factory=tuple)


# ---------------------------------------------------------------- geometry, vectorised
def vertices_from_markers(M: np.ndarray, offset: float) -> np.ndarray:
    """(F, 12, 3) vertices: each marker moved ``offset`` back along its strut (the strut's
    direction from its two markers; NaN where either is missing)."""
    V = np.full_like(M, np.nan)
    a, b = STRUT_INDEX[:, 0], STRUT_INDEX[:, 1]
    d = M[:, b] - M[:, a]
    u = d / np.linalg.norm(d, axis=2, keepdims=True)
    V[:, a] = M[:, a] + offset * u
    V[:, b] = M[:, b] - offset * u
    return V


def psi_height(V: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Absolute torsion (rad) and height (mm) of (F, 12, 3) vertices, physics.md §9."""
    bottom, top = V[:, list(BOTTOM)], V[:, list(TOP)][:, [1, 2, 0]]
    cb, ct = bottom.mean(axis=1, keepdims=True), top.mean(axis=1, keepdims=True)
    axis = (ct - cb)[:, 0]
    h = np.linalg.norm(axis, axis=1)
    ez = (axis / h[:, None])[:, None, :]
    vb, vt = bottom - cb, top - ct
    vb = vb - np.sum(vb * ez, axis=2, keepdims=True) * ez
    vt = vt - np.sum(vt * ez, axis=2, keepdims=True) * ez
    ang = np.arctan2(np.sum(np.cross(vb, vt) * ez, axis=2), np.sum(vb * vt, axis=2))
    # the mean of three angles near ±180° must not wrap: average about the first
    ang = ang[:, :1] + np.angle(np.exp(1j * (ang - ang[:, :1])))
    return ang.mean(axis=1), h


def strut_rms(M: np.ndarray, L: float, offset: float) -> np.ndarray:
    """rms over the visible struts of (marker distance − 2·offset − L), mm."""
    d = np.linalg.norm(M[:, STRUT_INDEX[:, 1]] - M[:, STRUT_INDEX[:, 0]], axis=2) - 2 * offset - L
    n = np.isfinite(d).sum(axis=1)
    with np.errstate(invalid="ignore"):
        return np.where(n > 0, np.sqrt(np.nansum(d ** 2, axis=1) / np.maximum(n, 1)), np.nan)


def branches(pressure: np.ndarray, deadband: float) -> list[str]:
    """Loading while the pressure rises, unloading while it falls; a move smaller than
    ``deadband`` from the last turning point keeps the branch (sensor noise)."""
    out, state = [], LOADING
    extreme = pressure[0] if len(pressure) else 0.0
    for p in pressure:
        if state == LOADING:
            if p > extreme:
                extreme = p
            elif p < extreme - deadband:
                state, extreme = UNLOADING, p
        else:
            if p < extreme:
                extreme = p
            elif p > extreme + deadband:
                state, extreme = LOADING, p
        out.append(state)
    return out


def _binned(p, y, resolution=1e-3):
    """Mean y per pressure level (levels rounded to ``resolution`` MPa), sorted."""
    keys = np.round(p / resolution).astype(int)
    levels = np.unique(keys)
    return levels * resolution, np.array([y[keys == k].mean() for k in levels])


def hysteresis(p, y, branch) -> tuple[float, float | None]:
    """Largest |loading − unloading| at equal pressure over the range both cover, and
    where (MPa); (0, None) when one branch is missing."""
    ok = np.isfinite(y)
    b = np.asarray(branch)
    lo, un = ok & (b == LOADING), ok & (b == UNLOADING)
    if lo.sum() < 2 or un.sum() < 2:
        return 0.0, None
    pl, yl = _binned(p[lo], y[lo])
    pu, yu = _binned(p[un], y[un])
    a, c = max(pl[0], pu[0]), min(pl[-1], pu[-1])
    grid = np.unique(np.concatenate([pl, pu]))
    grid = grid[(grid >= a - 1e-12) & (grid <= c + 1e-12)]
    if grid.size == 0:
        return 0.0, None
    gap = np.abs(np.interp(grid, pl, yl) - np.interp(grid, pu, yu))
    k = int(np.argmax(gap))
    return float(gap[k]), float(grid[k])


# ---------------------------------------------------------------- the analysis
def analyse(rec: Recording, settings: MocapSettings = MocapSettings(), *,
            arrangement=None, materials: Materials | None = None,
            progress=None) -> MocapResult:
    """Analyse a recording (see the module docstring).

    Parameters
    ----------
    arrangement : Arrangement, optional
        The module's pressurised arrangement: the missing-marker estimate uses its
        energy, and the result gets the model's ψ and height at the same pressures.
        Without it the estimate uses the unpressurised module (threads only).
    materials : Materials, optional
        Default: the packaged defaults.
    progress : callable (done, total), optional
    """
    s = settings
    if not s.min_markers >= 6 or s.min_markers > 12:
        raise ConfigError(f"must be 6 … 12, got {s.min_markers}", field="--min-markers")
    rec = detect_units(rec, s.strut_length_mm, s.marker_offset_mm, s.units)
    if materials is None:
        from ..config.materials import default_materials
        materials = default_materials()
    M = rec.markers_mm
    F = rec.n_frames
    seen = rec.seen()
    n_seen = seen.sum(axis=1)
    complete = n_seen == 12
    skipped = n_seen < s.min_markers
    estimated = ~complete & ~skipped
    if skipped.all():
        raise ConfigError(f"every frame has fewer than {s.min_markers} markers: nothing to analyse",
                          file=rec.source)
    V = vertices_from_markers(M, s.marker_offset_mm)
    model = (measured_module(arrangement, materials, s.strut_length_mm) if arrangement is not None
             else C3Model(s.strut_length_mm, materials, []))
    if estimated.any():
        V[estimated] = _estimate(model, rec, estimated, s, progress)
    V[skipped] = np.nan
    psi_abs, h = psi_height(V)
    ref = _reference(rec, skipped, s.reference_frame)
    psi = np.degrees(np.angle(np.exp(1j * (psi_abs - psi_abs[ref]))))
    ratio = h / h[ref]
    branch = branches(rec.pressure_mpa, s.deadband_mpa)
    rms = strut_rms(M, s.strut_length_mm, s.marker_offset_mm)
    keep = ~skipped
    pmax = float(rec.pressure_mpa[keep].max())
    at_max = keep & (rec.pressure_mpa >= pmax - 1e-3)
    hp, hp_at = hysteresis(rec.pressure_mpa, psi, branch)
    hh, hh_at = hysteresis(rec.pressure_mpa, ratio, branch)
    summary = {"psi_at_max_pressure_deg": float(np.mean(psi[at_max])),
               "height_ratio_at_max_pressure": float(np.mean(ratio[at_max])),
               "max_pressure_mpa": pmax,
               "hysteresis_psi_deg": hp, "hysteresis_psi_at_mpa": hp_at,
               "hysteresis_height_ratio": hh, "hysteresis_height_at_mpa": hh_at,
               "frames": F, "analysed": int(keep.sum()), "estimated": int(estimated.sum()),
               "skipped": int(skipped.sum()), "reference_frame": int(ref),
               "reference_height_mm": float(h[ref]),
               "strut_rms_mm_median": float(np.nanmedian(rms[keep])) if np.isfinite(rms[keep]).any() else None}
    res = MocapResult(rec, s, V, psi, h, ratio, branch, n_seen, estimated, skipped, rms, ref, summary)
    if arrangement is not None:
        res = _with_model(res, model, arrangement, materials)
    return res


def _reference(rec, skipped, wanted) -> int:
    if wanted is not None:
        if not 0 <= wanted < rec.n_frames:
            raise ConfigError(f"frame {wanted} is not in the recording (0 … {rec.n_frames - 1})",
                              field="--reference-frame")
        if skipped[wanted]:
            raise ConfigError(f"frame {wanted} is skipped (too few markers): choose another",
                              field="--reference-frame")
        return int(wanted)
    p = np.where(skipped, np.inf, rec.pressure_mpa)
    return int(np.flatnonzero(p == p.min())[0])


def _estimate(model: C3Model, rec: Recording, frames: np.ndarray, s: MocapSettings, progress):
    """Vertices of the estimated frames (in recording order, warm-started)."""
    est = ShapeEstimator(model, s.marker_offset_mm)
    out = []
    q = None
    idx = np.flatnonzero(frames)
    eq_cache: dict[float, np.ndarray] = {}
    for n, f in enumerate(idx):
        P = float(rec.pressure_mpa[f])
        p = module_params(model, P) if model.n_groups else model.params()
        if q is None or abs(P - last_p) > 0.02:
            key = round(P, 3)
            if key not in eq_cache:
                sw = sweep(model, [P]) if model.n_groups else None
                eq_cache[key] = sw.q[0] if sw is not None and sw.ok[0] else model.rest.q
            q = eq_cache[key]
        qf, R, t, ok, rms = est.fit(rec.markers_mm[f], p, q)
        if ok:
            q = qf
        last_p = P
        V = markers_to_world(model, qf, R, t)
        out.append(V)
        if progress:
            progress(n + 1, len(idx))
    return np.array(out)


def markers_to_world(model: C3Model, q, R, t) -> np.ndarray:
    """The model's vertices at ``q`` placed by R, t (module frame -> world)."""
    return model.vertices(q) @ R.T + t


def _with_model(res: MocapResult, model: C3Model, arrangement, materials) -> MocapResult:
    """The model's ψ and height at the recording's pressures, along its path."""
    rec = res.recording
    keep = ~res.skipped
    from ..physics.hysteresis import history_for
    history = history_for(model)
    sw = sweep(model, rec.pressure_mpa, history=history)
    q_ref = sw.q[res.reference]
    psi_m = sw.psi_deg - math.degrees(q_ref[7])
    ratio_m = sw.height_mm / q_ref[6]
    good = keep & sw.ok
    d_psi = res.psi_deg[good] - psi_m[good]
    d_h = res.height_ratio[good] - ratio_m[good]
    hp, _ = hysteresis(rec.pressure_mpa, np.where(sw.ok, psi_m, np.nan), res.branch)
    hh, _ = hysteresis(rec.pressure_mpa, np.where(sw.ok, ratio_m, np.nan), res.branch)
    placed = np.full_like(res.vertices, np.nan)
    from .estimate import kabsch
    for f in np.flatnonzero(good):
        Vm = model.vertices(sw.q[f])
        R, t = kabsch(Vm, res.vertices[f])
        placed[f] = Vm @ R.T + t
    model_json = {
        "arrangement": arrangement.name,
        "idle": (arrangement.mirror().name if not arrangement.self_mirror else None),
        "materials": materials.source,
        "hysteresis": history is not None,
        "psi_deg": [None if not ok else float(v) for v, ok in zip(psi_m, sw.ok)],
        "height_ratio": [None if not ok else float(v) for v, ok in zip(ratio_m, sw.ok)],
        "rms_psi_deg": float(np.sqrt(np.mean(d_psi ** 2))) if d_psi.size else None,
        "rms_height_ratio": float(np.sqrt(np.mean(d_h ** 2))) if d_h.size else None,
        "hysteresis_psi_deg": hp, "hysteresis_height_ratio": hh,
        "unsolved_frames": int((keep & ~sw.ok).sum()),
    }
    return MocapResult(**{**res.__dict__, "model": model_json, "model_vertices": placed})


# ---------------------------------------------------------------- outputs
def _f(x):
    return None if x is None or not np.isfinite(x) else float(x)


def to_json(res: MocapResult) -> dict:
    """The documented JSON of ``modarm mocap`` (README, docs/experiments.md)."""
    rec = res.recording
    frames = []
    skipped = []
    for f in range(rec.n_frames):
        if res.skipped[f]:
            skipped.append({"frame": f, "time_s": float(rec.time_s[f]),
                            "pressure_mpa": float(rec.pressure_mpa[f]),
                            "markers_seen": int(res.markers_seen[f])})
            continue
        frames.append({"frame": f, "time_s": float(rec.time_s[f]),
                       "pressure_mpa": float(rec.pressure_mpa[f]),
                       "psi_deg": _f(res.psi_deg[f]), "height_mm": _f(res.height_mm[f]),
                       "height_ratio": _f(res.height_ratio[f]), "branch": res.branch[f],
                       "markers_seen": int(res.markers_seen[f]), "estimated": bool(res.estimated[f]),
                       "strut_rms_mm": _f(res.strut_rms_mm[f])})
    s = res.settings
    out = {"source": rec.source, "units": rec.units,
           "settings": {"strut_length_mm": s.strut_length_mm, "marker_offset_mm": s.marker_offset_mm,
                        "min_markers": s.min_markers, "deadband_mpa": s.deadband_mpa,
                        "reference_frame": res.reference},
           "frames": frames, "skipped": skipped, "summary": res.summary}
    if res.model is not None:
        m = dict(res.model)
        keep = [f for f in range(rec.n_frames) if not res.skipped[f]]
        m["psi_deg"] = [m["psi_deg"][f] for f in keep]
        m["height_ratio"] = [m["height_ratio"][f] for f in keep]
        out["model"] = m
    return out


def write_csv(res: MocapResult, path) -> None:
    import csv
    rec = res.recording
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        cols = ["frame", "time_s", "pressure_mpa", "psi_deg", "height_mm", "height_ratio", "branch",
                "markers_seen", "estimated", "skipped", "strut_rms_mm"]
        if res.model is not None:
            cols += ["model_psi_deg", "model_height_ratio"]
        w.writerow(cols)
        for f in range(rec.n_frames):
            row = [f, f"{rec.time_s[f]:.6f}", f"{rec.pressure_mpa[f]:.6f}"]
            row += ["" if not np.isfinite(v) else f"{v:.6f}"
                    for v in (res.psi_deg[f], res.height_mm[f], res.height_ratio[f])]
            row += [res.branch[f], int(res.markers_seen[f]), int(res.estimated[f]), int(res.skipped[f]),
                    "" if not np.isfinite(res.strut_rms_mm[f]) else f"{res.strut_rms_mm[f]:.4f}"]
            if res.model is not None:
                row += ["" if v is None else f"{v:.6f}" for v in (res.model["psi_deg"][f],
                                                                  res.model["height_ratio"][f])]
            w.writerow(row)


__all__ = ["MocapSettings", "MocapResult", "analyse", "to_json", "write_csv", "vertices_from_markers",
           "psi_height", "branches", "hysteresis", "LOADING", "UNLOADING"]
