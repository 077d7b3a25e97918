"""Synthetic recordings made from the model itself (tests, benchmarks, examples).

The module's equilibria along a pressure path (loading then unloading by default) give
its vertices; each frame is moved by a random rigid motion of the whole module, markers
sit ``marker_offset_mm`` beyond each strut tip along the strut, and Gaussian noise is
added to every marker: ``noise_mm`` is its rms 3D error (σ = noise_mm / √3 per
coordinate, the way motion-capture systems quote their accuracy).  Coordinates and pressures are rounded
to float32 (what C3D stores), so the same recording written as the generic CSV, a Motive
CSV and a C3D file reads back to identical numbers.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..physics.topology import VERTEX_NAMES
from .estimate import markers_of
from .module import Sweep, sweep
from .recording import Recording


@dataclass(frozen=True, eq=False)
class Synthetic:
    """A synthetic recording and the truth it was made from."""

    recording: Recording
    truth: Sweep              # the model along the path (C3 ψ, h per frame)
    rotations: np.ndarray     # (F, 3, 3)
    translations: np.ndarray  # (F, 3)

    @property
    def psi_deg(self) -> np.ndarray:
        """The model's ψ relative to frame 0, deg."""
        return self.truth.psi_deg - self.truth.psi_deg[0]

    @property
    def height_ratio(self) -> np.ndarray:
        return self.truth.height_mm / self.truth.height_mm[0]


def up_and_down(pmax: float = 0.4, step: float = 0.05, frames_per_level: int = 1) -> np.ndarray:
    """0 → pmax → 0 in steps (the paper's Fig. 11 protocol), each level repeated."""
    up = np.round(np.arange(0.0, pmax + 1e-9, step), 10)
    path = np.concatenate([up, up[-2::-1]])
    return np.repeat(path, frames_per_level)


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    w, x, y, z = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def make_recording(model, pressures, *, marker_offset_mm: float = 23.5, noise_mm: float = 0.2,
                   seed: int = 0, rate_hz: float = 100.0, design=None, history=None,
                   missing=None, source: str = "<synthetic>", float32: bool = True) -> Synthetic:
    """A recording of ``model`` along ``pressures``.

    Parameters
    ----------
    missing : mapping frame -> sequence of vertex names, optional
        Markers to leave out (NaN) in those frames.
    """
    rng = np.random.default_rng(seed)
    truth = sweep(model, pressures, design=design, history=history)
    if not truth.ok.all():
        raise ValueError(f"the model has no verified equilibrium at {np.flatnonzero(~truth.ok)[:3]}")
    F = len(truth.pressure_mpa)
    M = np.empty((F, 12, 3))
    Rs, ts = np.empty((F, 3, 3)), np.empty((F, 3))
    for f in range(F):
        R = random_rotation(rng)
        t = rng.uniform(-500.0, 500.0, size=3)
        Rs[f], ts[f] = R, t
        M[f] = markers_of(model.vertices(truth.q[f]), marker_offset_mm) @ R.T + t
    M += rng.normal(scale=noise_mm / np.sqrt(3.0), size=M.shape)
    for f, names in (missing or {}).items():
        for name in names:
            M[f, VERTEX_NAMES.index(name)] = np.nan
    time = np.arange(F) / rate_hz
    p = np.asarray(truth.pressure_mpa, float)
    if float32:
        M, p, time = (x.astype(np.float32).astype(float) for x in (M, p, time))
    return Synthetic(Recording(source, time, p, M), truth, Rs, ts)


__all__ = ["Synthetic", "make_recording", "up_and_down", "random_rotation"]
