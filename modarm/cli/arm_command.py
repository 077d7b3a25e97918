"""``modarm arm``: what an arm does under pressures and a tip load."""
from __future__ import annotations

import math

from ..checks import MAX_FORCE_N, MAX_TORQUE_NMM, shorten
from ..errors import ConfigError
from .common import finite, model_option, pressure_arg, write_json, writable


#: the tip loads' flags: their unit and the largest magnitude modarm takes (modarm.checks)
LOAD_FLAGS = {"--torque": ("N·mm", MAX_TORQUE_NMM), "--force": ("N", MAX_FORCE_N)}


def scalar_or_vector(option: str, text: str) -> tuple[float, list[float] | None]:
    """``NMM`` (a number) or ``X,Y,Z`` (three numbers): (scalar, None) or (0, vector),
    refused past the largest load modarm takes with the flag named (not the arm's own
    parameter, ``torque_nmm``)."""
    parts = [t for t in text.replace(" ", "").split(",")]
    if len(parts) not in (1, 3):
        raise ConfigError(f"expected a number or three numbers X,Y,Z, got {shorten(repr(text))}",
                          field=option)
    values = [finite(option)(t) for t in parts]
    unit, bound = LOAD_FLAGS[option]
    size = math.hypot(*values)
    if size > bound:
        shown = values[0] if len(values) == 1 else size   # a number as typed, a vector's size
        raise ConfigError(f"at most {bound:g} {unit} in magnitude, got {shown:g}", field=option)
    return (values[0], None) if len(values) == 1 else (0.0, values)


#: the most natural modes --modes reports
MAX_MODES = 100


def cmd_arm(args) -> int:
    from .. import api
    from ..arm.loads import Loads
    from ..config.arm_file import load_arm
    loaded = load_arm(args.arm)
    groups = [f"{m.name}.{g}" for m in loaded.modules for g in m.groups]
    limits = loaded.limits_mpa
    pressures = {}
    for text in args.pressure or []:
        name, value = pressure_arg(text)
        if name not in groups:
            raise ConfigError(f"unknown group '{name}' (groups: {', '.join(groups)})", field="--pressure")
        vid = loaded.group_valve.get(name)
        limit = limits[name]
        if not 0 <= value <= limit:
            raise ConfigError(f"{name}={value} MPa is outside 0 .. {limit} MPa (the limit of "
                              f"{'valve ' + vid if vid else 'the supply'})", field="--pressure")
        pressures[name] = value
    if args.modes is not None and not 1 <= args.modes <= MAX_MODES:
        raise ConfigError(f"{args.modes} modes asked: 1 .. {MAX_MODES}", field="--modes")
    torque, torque_vec = scalar_or_vector("--torque", args.torque)
    force, force_vec = scalar_or_vector("--force", args.force)
    for option, path in (("--json", args.json), ("--rrd", args.rrd)):
        if path:
            writable(path, option)
    arm = api.build_arm_file(loaded, args.model, mounting=args.mounting, engine=args.engine)
    hold = 0.0
    if args.hold_axis:
        from ..physics.full3d.stack import HELD_LATERAL_STIFFNESS
        hold = HELD_LATERAL_STIFFNESS
    loads = Loads(torque_nmm=torque, force_n=force, gravity=not args.no_gravity,
                  force_vec=force_vec, torque_vec=torque_vec, hold_lateral=hold)
    # the masses and damping only where the modes need them (the dynamics module and its
    # dataclasses are not imported by a plain solve)
    result = api.solve(arm, pressures, loads, stability=not args.no_stability,
                       modes=args.modes or 0,
                       dynamics=api.dynamics_config(loaded) if args.modes else None)
    print(result.summary())
    if args.json:
        write_json(args.json, result.as_dict())
        print(f"wrote {args.json}")
    if args.rrd:
        result.write_rrd(args.rrd)
        swings = f", t = 2 .. {2 + len(result.modes)} s: the modes" if result.modes else ""
        print(f"wrote {args.rrd} (t = 0 s: resting pose, t = 1 s: loaded{swings})")
    return 0


def add(sub) -> None:
    p = sub.add_parser("arm", help="predict what an arm (YAML) does under pressures and a tip load")
    p.add_argument("arm", metavar="ARM",
                   help="the arm: an arm YAML file or a shipped arm's name (modarm list)")
    p.add_argument("--pressure", metavar="MODULE.GROUP=MPA", action="append",
                   help="a valve group's pressure, MPa, e.g. torsion_1.twist+=0.4 (repeatable; "
                        "groups not named stay at 0)")
    p.add_argument("--torque", metavar="NMM|TX,TY,TZ", default="0",
                   help="a number: tip torque about the fixed arm axis, N·mm, positive in the "
                        "sense of positive twist; three numbers: a couple on the tip (3D model). "
                        "Negative values as typed: --torque -200, --torque -50,0,0 or "
                        "--torque=-50,0,0")
    p.add_argument("--force", metavar="N|FX,FY,FZ", default="0",
                   help="a number: axial tip force, N, positive pulling away from the base; "
                        "three numbers: a dead force at the tip, base frame (3D model). Negative "
                        "values as typed: --force -0.01,0,0 or --force=-0.01,0,0")
    model_option(p, help="c3: C3-symmetric modules (fast; twist and stretch only), 3d: every "
                        "vertex free (bending, side loads, any mounting); default c3, or 3d "
                        "for an arm that needs it")
    p.add_argument("--mounting", choices=("hanging", "standing", "horizontal"),
                   help="override the arm file's mounting")
    p.add_argument("--hold-axis", action="store_true",
                   help="hold the tip on the arm axis, as a cap on a bottle does (3D model)")
    p.add_argument("--no-stability", action="store_true",
                   help="skip the 3D stability check of the state")
    p.add_argument("--no-gravity", action="store_true",
                   help="leave out the arm's own weight and the payload's")
    p.add_argument("--modes", metavar="N", type=int, nargs="?", const=6, default=None,
                   help="the N (default 6) lowest natural frequencies and mode shapes at the "
                        "state, from the Hessian and the mass matrix (the arm file's dynamics:)")
    p.add_argument("--json", metavar="PATH",
                   help="write the state (JSON, schema modarm.arm: docs/schemas.md)")
    p.add_argument("--rrd", metavar="PATH",
                   help="write a rerun recording: the resting pose, the loaded one, the modes")
    p.set_defaults(func=cmd_arm)
