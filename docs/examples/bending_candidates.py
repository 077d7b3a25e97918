"""Where to put a bending module's muscles: every candidate placement, in the 3D model.

A candidate is a C3 arrangement split by starting letter into three groups (the
``bending`` module type, modules/bending.py).  For each non-degenerate arrangement this
builds a one-module arm (free base, no gravity: the module's own response), pressurises
group ``a`` alone to 0.4 MPa, and reports the bend, its direction, the height change and
the twist; then groups ``a`` and ``b`` together (the bending plane should turn by 60°).

    .venv/bin/python docs/examples/bending_candidates.py [--out docs/bending_candidates.md]

The first run compiles one 3D graph per candidate (a few seconds each).
"""
from __future__ import annotations

import argparse
import math
import sys
import tempfile
from pathlib import Path

import numpy as np

import modarm
from modarm.arm.stability import stability
from modarm.arm.statics import predict
from modarm.errors import SolverError
from modarm.physics import blas
from modarm.physics.arrangements import all_arrangements

ARM = """name: bending_candidate
mounting: hanging
base: free
supply_mpa: 0.4
modules:
  - {{name: m, type: bending, params: {{arrangement: "{arr}"}}}}
interfaces: []
valves:
  Va: {{groups: [m.a], channel: 2, limit_mpa: 0.4}}
  Vb: {{groups: [m.b], channel: 3, limit_mpa: 0.4}}
  Vc: {{groups: [m.c], channel: 4, limit_mpa: 0.4}}
"""


def evaluate(name: str, folder: Path, pressure: float = 0.4) -> dict:
    path = folder / "arm.yaml"
    path.write_text(ARM.format(arr=name))
    arm = modarm.load_arm(path, model="3d")
    row = {"arrangement": name}
    for label, groups in (("a", ["m.a"]), ("ab", ["m.a", "m.b"])):
        try:
            rest, s = predict(arm, {g: pressure for g in groups}, gravity=False)
        except SolverError as exc:
            row[label] = {"error": str(exc)}
            continue
        bend, lean = arm.model.kinematics.bends(s.x)[0]
        row[label] = {
            "bend_deg": math.degrees(bend),
            "direction_deg": math.degrees(math.atan2(lean[1], lean[0])),
            "height_change_pct": 100 * (s.height_mm[0] / rest.height_mm[0] - 1),
            "twist_deg": s.psi_deg[0] - rest.psi_deg[0],
            "stable_3d": stability(arm, s).stable_3d,
            "min_strut_distance_mm": float(arm.model.modules[0].strut_distances(s.q[0]).min()),
        }
    return row


def table(rows: list[dict]) -> str:
    head = ("| arrangement | bend (a) | direction | height | twist | strut gap | "
            "bend (a+b) | plane turns by |\n|---|---|---|---|---|---|---|---|")
    lines = [head]
    for r in rows:
        a, ab = r["a"], r["ab"]
        if "error" in a:
            lines.append(f"| `{r['arrangement']}` | fails: {a['error'][:60]} | | | | | | |")
            continue
        turn = "" if "error" in ab else f"{(ab['direction_deg'] - a['direction_deg'] + 180) % 360 - 180:+.0f}°"
        abb = ab["error"][:40] if "error" in ab else f"{ab['bend_deg']:.1f}°"
        lines.append(f"| `{r['arrangement']}` | {a['bend_deg']:.1f}° | {a['direction_deg']:.0f}° | "
                     f"{a['height_change_pct']:+.1f} % | {a['twist_deg']:+.1f}° | "
                     f"{a['min_strut_distance_mm']:.1f} mm | {abb} | {turn} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", help="write the markdown table here")
    args = ap.parse_args(argv)
    blas.set_threads(1)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        cands = [a for a in all_arrangements() if not a.degenerate]
        for k, arr in enumerate(cands, 1):
            print(f"[{k}/{len(cands)}] {arr.name}", file=sys.stderr, flush=True)
            rows.append(evaluate(arr.name, Path(tmp)))
    good = [r for r in rows if "error" not in r["a"]]
    good.sort(key=lambda r: -r["a"]["bend_deg"])
    bad = [r for r in rows if "error" in r["a"]]
    text = table(good + bad)
    print(text)
    if args.out:
        Path(args.out).write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
