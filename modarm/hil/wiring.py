"""Which controller input each of an arm file's sensors is wired to (docs/hardware.md).

A sensor's ``input:`` names it (``I0``, ``A2``, ``L0``); a sensor without one takes the
next free input of its kind, in the order of the arm file (the first IMU ``I0``, the first
pressure sensor ``A0`` ...).  Motion-capture sensors (``markers``) have none.  The host
and an emulated plant read the same arm file, so they agree.
"""
from __future__ import annotations

from typing import Sequence

#: the input an emulated plant adds for the truth (never a real controller's)
TRUTH_INPUT = "T0"


def inputs_of(sensors: Sequence[tuple]) -> dict[str, str]:
    """Sensor name -> input, for an arm file's ``sensors`` ((name, class, params) each)."""
    taken = {p.input for _, _, p in sensors if getattr(p, "input", "")}
    out: dict[str, str] = {}
    for name, cls, params in sensors:
        kind = getattr(cls, "input_kind", None)
        if kind is None:
            continue
        wired = getattr(params, "input", "")
        if not wired:
            k = 0
            while f"{kind}{k}" in taken:
                k += 1
            wired = f"{kind}{k}"
            taken.add(wired)
        out[name] = wired
    return out


__all__ = ["inputs_of", "TRUTH_INPUT"]
