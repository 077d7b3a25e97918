"""The paper's measured numbers as data (``modarm/data/paper_measurements.yaml``), each
with its source (section, figure), and the residual table of the ``paper`` presets."""
from __future__ import annotations

from importlib import resources
from pathlib import Path

import yaml


def measurements_path() -> Path:
    return Path(str(resources.files("modarm") / "data" / "paper_measurements.yaml"))


def measurements() -> dict[str, dict]:
    """Flat ``{"module.psi_at_0_4_mpa_deg.(A11 A21, A12 C22)": {"value", "source"}, ...}``."""
    data = yaml.safe_load(measurements_path().read_text())
    out: dict[str, dict] = {}

    def walk(prefix, node):
        if isinstance(node, dict) and "value" in node and "source" in node:
            out[prefix] = node
            return
        for key, value in node.items():
            walk(f"{prefix}.{key}" if prefix else str(key), value)
    walk("", data)
    return out


__all__ = ["measurements", "measurements_path"]
