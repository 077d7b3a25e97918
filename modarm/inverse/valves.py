"""Valve states as a user writes them (``on``, ``off``, a pressure in MPa) and as the
inverse answers them, with the same rules as a sequence step (docs/sequences.md):
``on`` is the supply (a proportional valve: min(supply, limit)), a pressure is for
proportional valves only and never above the valve's limit, 0 vents."""
from __future__ import annotations

import math
from typing import Any, Mapping, Sequence

from ..errors import ConfigError
from ..plan import EPS_MPA, ValveCommand, ValveSpec


def valve_command(valve: ValveSpec, value: Any, supply_mpa: float, *, field: str | None = None,
                  proportional: bool | None = None) -> ValveCommand:
    """The command ``value`` (on/off/true/false or MPa) means for ``valve``.

    Raises
    ------
    ConfigError
        A pressure on an on/off valve, above the limit, negative or not finite; an
        on/off valve whose limit is below the supply switched on.
    """
    prop = valve.proportional if proportional is None else proportional
    vid = valve.valve
    if isinstance(value, str):
        text = value.strip().lower()
        if text in ("on", "off", "true", "false"):
            value = text in ("on", "true")
        else:
            try:
                value = float(text)
            except ValueError:
                raise ConfigError(f"valve {vid}: expected on, off or a pressure in MPa, got "
                                  f"{value!r}", field=field) from None
    if isinstance(value, bool):
        if not value:
            return ValveCommand(False, 0.0)
        if prop:
            return ValveCommand(True, min(supply_mpa, valve.limit_mpa))
        if supply_mpa > valve.limit_mpa + EPS_MPA:
            raise ConfigError(f"on/off valve {vid} would reach the supply {supply_mpa} MPa, above "
                              f"its limit {valve.limit_mpa} MPa", field=field)
        return ValveCommand(True, float(supply_mpa))
    if isinstance(value, (int, float)):
        p = float(value)
        if not math.isfinite(p) or p < 0:
            raise ConfigError(f"valve {vid}: pressure must be a finite number >= 0 MPa, got {value}",
                              field=field)
        if p > valve.limit_mpa + EPS_MPA:
            raise ConfigError(f"valve {vid}: {p} MPa is above its limit {valve.limit_mpa} MPa",
                              field=field)
        if p == 0:
            return ValveCommand(False, 0.0)
        if not prop:
            raise ConfigError(f"valve {vid} is on/off: use on or off, not a pressure (set "
                              f"`proportional: true` in the arm file for a proportional valve)",
                              field=field)
        return ValveCommand(True, p)
    raise ConfigError(f"valve {vid}: expected on, off or a pressure in MPa, got {value!r}", field=field)


def valve_commands(valves: Sequence[ValveSpec], values: Mapping[str, Any] | None, supply_mpa: float,
                   *, field: str | None = None, proportional: bool | None = None) -> dict[str, ValveCommand]:
    """``{valve id: value}`` as commands (unknown valve ids refused, listing the known)."""
    by_id = {v.valve: v for v in valves}
    out = {}
    for vid, value in (values or {}).items():
        if vid not in by_id:
            raise ConfigError(f"unknown valve '{vid}' (known: {', '.join(by_id)})", field=field)
        out[vid] = value if isinstance(value, ValveCommand) else \
            valve_command(by_id[vid], value, supply_mpa, field=field, proportional=proportional)
    return out


__all__ = ["valve_command", "valve_commands"]
