"""The golden cases: commands whose JSON output is kept in this folder.

Each case is (file stem, modarm CLI arguments); the JSON is written with ``--json``.
``python tests/golden/regenerate.py`` rewrites the files from the current code: do that
only when a change of the numbers is intended, and say why in the commit.  The files in
the repository were written by commit 7778cae (before the architecture issue) and are
still matched to 1e-9 by today's code, but for ``arm_lift``: rewritten when strut contact
between neighbouring modules entered the model (issue 9; the contracted lift module's
struts touch its neighbours' and the state moves by ~2e-6 mm).
"""
CASES = [
    ("study", ["study"]),
    ("arm_rest", ["arm", "arms/cap_opener.yaml"]),
    ("arm_plus", ["arm", "arms/cap_opener.yaml", "--pressure", "torsion_1.twist+=0.4",
                  "--pressure", "torsion_2.twist+=0.4"]),
    ("arm_minus", ["arm", "arms/cap_opener.yaml", "--pressure", "torsion_1.twist-=0.4",
                   "--pressure", "torsion_2.twist-=0.4"]),
    ("arm_plus_tq", ["arm", "arms/cap_opener.yaml", "--pressure", "torsion_1.twist+=0.4",
                     "--pressure", "torsion_2.twist+=0.4", "--torque", "-461"]),
    ("arm_minus_tq", ["arm", "arms/cap_opener.yaml", "--pressure", "torsion_1.twist-=0.4",
                      "--pressure", "torsion_2.twist-=0.4", "--torque", "461"]),
    ("arm_lift", ["arm", "arms/cap_opener.yaml", "--pressure", "lift.contract=0.4", "--no-gravity"]),
    ("arm_grip", ["arm", "arms/cap_opener.yaml", "--pressure", "hand.grip=0.4"]),
    ("arm_nograv", ["arm", "arms/cap_opener.yaml", "--no-gravity"]),
    ("run", ["run", "sequences/cap_opening.yaml", "--fast"]),
]
#: keys that hold timings or machine-specific text, not results
VOLATILE = {"wall_s", "materials"}
