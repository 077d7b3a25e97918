"""Helpers shared by the subcommands: argument parsers with one-line errors, outputs."""
from __future__ import annotations

import json
import math
from pathlib import Path

from ..errors import ConfigError


def positive(option: str, unit: str):
    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise ConfigError(f"expected a number, got {text!r}", field=option) from None
        if not (math.isfinite(value) and value > 0):
            raise ConfigError(f"must be > 0 {unit}, got {text}", field=option)
        return value
    return parse


def finite(option: str):
    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise ConfigError(f"expected a number, got {text!r}", field=option) from None
        if not math.isfinite(value):
            raise ConfigError(f"expected a finite number, got {text!r}", field=option)
        return value
    return parse


def writable(path: str, option: str) -> str:
    """An output file's folder must exist (a typo must not create folders)."""
    folder = Path(path).parent
    if not folder.is_dir():
        raise ConfigError(f"folder '{folder}' does not exist (for {path})", field=option)
    return path


def write_json(path: str, data) -> None:
    with open(path, "w") as fh:
        json.dump(data, fh, indent=1)
        fh.write("\n")


def pressure_arg(text: str) -> tuple[str, float]:
    name, sep, value = text.partition("=")
    if not sep:
        raise ConfigError(f"expected module_name.group=MPA, got {text!r}", field="--pressure")
    try:
        return name.strip(), float(value)
    except ValueError:
        raise ConfigError(f"expected a pressure in MPa after '=', got {value!r}", field="--pressure") from None
