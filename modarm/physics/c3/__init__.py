"""The C3-symmetric module model: 8 reduced coordinates (paper eqs. 1–6).

Every module shape it can describe is invariant under the C3 map A->B->C->A: it twists
and stretches but cannot bend.  It is what the study, the design sweeps and the
simulated runs use by default (fast: an 8-coordinate energy per module).
"""
from .geometry import COORD_NAMES, LENGTH_COORDS, vertices
from .model import C3Model

FAMILY = "c3"

__all__ = ["C3Model", "COORD_NAMES", "LENGTH_COORDS", "vertices", "FAMILY"]
