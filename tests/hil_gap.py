"""The gap between a closed-loop run over a serial port and the same run in process.

Both runs log the plant's true tip rotation at every control sample; the run over the
port also logs each sample's plant time (``truth_t_s``).  The in-process run is taken at
that time as a zero-order hold (its state holds between its ticks).  Two gaps per sample:

* *aligned*: at that very time;
* *within a tick*: the closest of the in-process values within one control period either
  side.  The pty's latency and the host's scheduling can move a command by a tick, and in
  the fraction of a second after a disturbance the tip turns several degrees a tick, so
  that one shifted command alone reads as a gap of degrees there.

The tests bound the second at every sample and the first at all but 1 % of them: a
one-off shift passes; a plant a tick behind the host throughout (what the emulator's
ordering of a tick after the commands sent before it prevents) reads degrees apart over
the whole recovery after hold_twist's torque step, several per cent of its samples.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Gaps:
    t_s: np.ndarray          # control time of each sample compared
    aligned: np.ndarray      # |difference| at the plant's time, deg
    within_tick: np.ndarray  # the smallest |difference| within ±slack of it, deg

    def worst(self) -> tuple[float, float]:
        """(the largest within-a-tick gap, the control time it occurs at)."""
        k = int(np.argmax(self.within_tick))
        return float(self.within_tick[k]), float(self.t_s[k])

    def aligned_share_above(self, bound: float) -> float:
        return float(np.mean(self.aligned >= bound)) if len(self.aligned) else 0.0


def zoh_gaps(hil: dict, ref: dict, after_s: float = 1.0, slack_s: float = 0.01) -> Gaps:
    """Each control sample of ``hil`` after ``after_s`` against ``ref`` (see the module
    docstring); ``slack_s``: one control period."""
    t_ref = np.asarray(ref["signals"]["t_s"], float)
    y_ref = np.asarray(ref["signals"]["truth"], float)
    t = np.asarray(hil["signals"]["t_s"], float)
    tt = np.asarray(hil["signals"]["truth_t_s"], float)
    y = np.asarray(hil["signals"]["truth"], float)
    keep = t >= after_s
    at = np.searchsorted(t_ref, tt[keep] + 1e-9, side="right") - 1
    lo = np.maximum(np.searchsorted(t_ref, tt[keep] - slack_s + 1e-9, side="right") - 1, 0)
    hi = np.maximum(np.searchsorted(t_ref, tt[keep] + slack_s + 1e-9, side="right") - 1, lo)
    near = np.array([np.min(np.abs(v - y_ref[a:b + 1])) for v, a, b in zip(y[keep], lo, hi)])
    return Gaps(t[keep], np.abs(y[keep] - y_ref[at]), near)
