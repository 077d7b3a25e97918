"""A bending module: three muscle groups 120° apart, one valve each.

The muscles are those of a C3 arrangement (``arrangement``), split by the letter they
start from: group ``a`` holds the arrangement's A-muscles (one of each orbit), ``b`` the
B-muscles, ``c`` the C-muscles.  One group alone pulls one side of the module short and
bends it; two groups together bend it between their sides (steering the bending plane);
all three are the arrangement itself, C3-symmetric.  The muscles are not C3-symmetric
group by group, so the type exists only in the 3D model (``--model 3d``).

The default placement was chosen with the 3D model among every non-degenerate
arrangement (docs/bending.md: the candidates, and the bend, height change and twist
each gives at 0.4 MPa; ``docs/examples/bending_candidates.py`` reproduces the table).
"""
from __future__ import annotations

from dataclasses import dataclass, field

from modarm.config.loader import positive
from modarm.module import ModuleType, arrangement_param
from modarm.physics.arrangements import parse


@dataclass(frozen=True)
class BendingParams:
    strut_length_mm: float = field(default=130.0, metadata={"check": positive()})
    #: module mass, g (an assumption: as a torsion module, with 6 muscles instead of 12)
    mass_g: float = field(default=78.0, metadata={"check": positive()})
    #: the arrangement whose muscles, split by starting letter, make the three groups
    arrangement: str = "(A11 C21, A12 A22)"

    def __validate__(self, ctx):
        arr = arrangement_param(ctx, self.arrangement)
        if arr.degenerate:
            ctx.error("arrangement", f"{arr.name} has a degenerate orbit: a muscle that joins the "
                                     f"two ends of one strut cannot bend the module")


class BendingModule(ModuleType):
    type_name = "bending"
    Params = BendingParams
    groups = ("a", "b", "c")

    def muscles(self):
        out = []
        for orbit in parse(self.params.arrangement).orbits:
            for k, (a, b) in enumerate(orbit.muscles):    # the A-, B- and C-muscle
                out.append((a, b, k))
        return out
