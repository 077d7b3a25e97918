"""modarm: design, simulate and drive modular soft tensegrity arms actuated by thin
McKibben muscles.

The public API (docs/api.md)::

    import modarm
    arm = modarm.load_arm("arms/cap_opener.yaml")
    state = arm.solve({"torsion_1.twist+": 0.4, "torsion_2.twist+": 0.4}, torque_nmm=-461)
    result = modarm.run_study()
    log = modarm.run_sequence(modarm.load_sequence("sequences/cap_opening.yaml"))

Names are imported on first use (``import modarm`` stays fast).
"""
from __future__ import annotations

import importlib

__version__ = "0.1.0"

_EXPORTS = {
    "load_arm": "modarm.api", "load_sequence": "modarm.api", "run_sequence": "modarm.api",
    "run_study": "modarm.api", "predict": "modarm.api",
    "explore": "modarm.api", "load_design_spec": "modarm.api",
    "load_recording": "modarm.api", "analyse_recording": "modarm.api", "calibrate": "modarm.api",
    "Arm": "modarm.arm", "ArmState": "modarm.arm", "build_arm": "modarm.arm",
    "ModarmError": "modarm.errors", "ConfigError": "modarm.errors",
    "SolverError": "modarm.errors", "HardwareError": "modarm.errors",
    "AbortedRun": "modarm.errors",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'modarm' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(list(globals()) + __all__)
