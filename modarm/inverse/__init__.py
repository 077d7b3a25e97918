"""Inverse statics: which valve pressures bring the tip to a target (``modarm inverse``,
docs/inverse.md).

    targets.py      the target (tip rotation from the resting pose, tip position), misfit
    valves.py       valve states as written (on/off/MPa) and as answered
    derivatives.py  the NLP's derivatives beyond the solver's, piece by piece
    nlp.py          one IPOPT NLP with the arm's equilibrium as constraints
    solve.py        on/off combinations, forward solves, the NLP, the verification
    steps.py        target steps of a sequence resolved to valve commands

The Python entry point for an arm file is :func:`modarm.solve_inverse`; for an assembled
:class:`~modarm.arm.Arm` and its valve map, :func:`inverse_statics`.
"""
from __future__ import annotations

from .solve import InverseResult, inverse_statics
from .targets import Misfit, Targets, parse_target
from .valves import valve_command, valve_commands

__all__ = ["inverse_statics", "InverseResult", "Targets", "Misfit", "parse_target",
           "valve_command", "valve_commands"]
