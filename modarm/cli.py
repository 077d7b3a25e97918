"""Command line: ``modarm study | arm | run | demo | ports | emulate``.

Every deliberate error is a :class:`~modarm.errors.ModarmError` and ends as one line on
stderr with exit status 2 (bad input) or 1 (a failed run); no tracebacks for users.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path

from .errors import ConfigError, ModarmError


def _positive(option: str, unit: str):
    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise ConfigError(f"expected a number, got {text!r}", field=option) from None
        if not (math.isfinite(value) and value > 0):
            raise ConfigError(f"must be > 0 {unit}, got {text}", field=option)
        return value
    return parse


def _writable(path: str, option: str) -> str:
    """An output file's folder must exist (a typo must not create folders)."""
    folder = Path(path).parent
    if not folder.is_dir():
        raise ConfigError(f"folder '{folder}' does not exist (for {path})", field=option)
    return path


def _write_json(path: str, data) -> None:
    with open(path, "w") as fh:
        json.dump(data, fh, indent=1)
        fh.write("\n")


# ----------------------------------------------------------------------------- study
def _study_config(args):
    from .config.materials import load_materials
    from .study import StudyConfig
    strut = _positive("--strut-length", "mm")(args.strut_length)
    contact = _positive("--contact-mm", "mm")(args.contact_mm)
    pmax = _positive("--pmax", "MPa")(args.pmax)
    dp = _positive("--dp", "MPa")(args.dp)
    if dp > pmax:
        raise ConfigError(f"must not exceed --pmax ({pmax} MPa), got {dp}", field="--dp")
    if contact >= strut / 4:
        raise ConfigError(f"must be below the rest strut distance L/4 = {strut / 4:g} mm, got {contact:g}",
                          field="--contact-mm")
    return StudyConfig(load_materials(args.materials), strut, contact, pmax, dp)


def cmd_study(args) -> int:
    from . import study
    from .physics.arrangements import lookup
    for name in args.arrangement or []:
        try:
            lookup(name)
        except ConfigError as exc:
            raise ConfigError(exc.detail, field="--arrangement") from None
    cfg = _study_config(args)
    for option, path in (("--json", args.json), ("--csv", args.csv)):
        if path:
            _writable(path, option)
    t0 = time.perf_counter()
    res = study.run_study(cfg, progress=study.terminal_progress())
    wall = time.perf_counter() - t0
    if args.arrangement:
        wanted = {lookup(n).name for n in args.arrangement}
        wanted |= {lookup(n).mirror().name for n in args.arrangement}
        print(study.format_table_subset(res, wanted))
    else:
        print(study.format_table(res))
    print(f"({len(res.results)} arrangements, {res.solves} equilibria, {wall:.2f} s; "
          f"materials: {cfg.materials.source})")
    if args.json:
        _write_json(args.json, study.to_json(res))
        print(f"wrote {args.json}")
    if args.csv:
        study.write_csv(res, args.csv)
        print(f"wrote {args.csv}")
    if args.plots:
        for path in study.write_plots(res, args.plots):
            print(f"wrote {path}")
    return 0


def _add_study(sub):
    p = sub.add_parser("study", help="sweep the 27 muscle arrangements (paper §II-C)")
    p.add_argument("--json", metavar="PATH")
    p.add_argument("--csv", metavar="PATH")
    p.add_argument("--plots", metavar="DIR", help="write Fig. 6 and Fig. 7 as PNG (needs matplotlib)")
    p.add_argument("--materials", metavar="FILE", help="materials YAML (default: the packaged defaults)")
    p.add_argument("--strut-length", metavar="MM", default="130")
    p.add_argument("--contact-mm", metavar="MM", default="9")
    p.add_argument("--pmax", metavar="MPA", default="0.4")
    p.add_argument("--dp", metavar="MPA", default="0.05")
    p.add_argument("--arrangement", metavar="NAME", action="append",
                   help="print only this arrangement and its mirror (repeatable)")
    p.set_defaults(func=cmd_study)


# ----------------------------------------------------------------------------- arm
def _pressure_arg(text: str) -> tuple[str, float]:
    name, sep, value = text.partition("=")
    if not sep:
        raise ConfigError(f"expected module_name.group=MPA, got {text!r}", field="--pressure")
    try:
        return name.strip(), float(value)
    except ValueError:
        raise ConfigError(f"expected a pressure in MPa after '=', got {value!r}", field="--pressure") from None


def _float_arg(option: str):
    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise ConfigError(f"expected a number, got {text!r}", field=option) from None
        if not math.isfinite(value):
            raise ConfigError(f"expected a finite number, got {text!r}", field=option)
        return value
    return parse


def cmd_arm(args) -> int:
    from .composer import Arm, arm_geometry, predict
    from .config.arm import load_arm
    loaded = load_arm(args.arm)
    pressures = {}
    for text in args.pressure or []:
        name, value = _pressure_arg(text)
        if name not in loaded.group_valve and name not in [f"{m.name}.{g}" for m in loaded.modules for g in m.groups]:
            known = ", ".join(f"{m.name}.{g}" for m in loaded.modules for g in m.groups)
            raise ConfigError(f"unknown group '{name}' (groups: {known})", field="--pressure")
        vid = loaded.group_valve.get(name)
        limit = loaded.spec.valves[vid].limit_mpa if vid else loaded.spec.supply_mpa
        if not 0 <= value <= limit:
            raise ConfigError(f"{name}={value} MPa is outside 0 .. {limit} MPa (the limit of "
                              f"{'valve ' + vid if vid else 'the supply'})", field="--pressure")
        pressures[name] = value
    torque = _float_arg("--torque")(args.torque)
    force = _float_arg("--force")(args.force)
    for option, path in (("--json", args.json), ("--rrd", args.rrd)):
        if path:
            _writable(path, option)
    arm = Arm.from_loaded(loaded)
    rest, state, report = predict(arm, pressures, torque, force, not args.no_gravity)
    report["arm"] = loaded.spec.name
    print(f"{loaded.spec.name}: {len(arm.modules)} modules, {loaded.spec.mounting}"
          f"{'' if not args.no_gravity else ' (gravity off)'}, "
          f"{sum(m.mass_kg for m in arm.modules) * 1000 + loaded.spec.payload_g:.0f} g")
    print(f"  loads: {', '.join(f'{k}={v:g} MPa' for k, v in pressures.items()) or 'no pressure'}; "
          f"tip torque {torque:g} N·mm, tip force {force:g} N")
    for m in report["modules"]:
        extra = f"  aperture {m['aperture_mm']:.1f} mm" if "aperture_mm" in m else ""
        print(f"  {m['name']:<12} {m['type']:<12} psi {m['psi_deg']:+8.2f} deg "
              f"(from rest {m['psi_from_rest_deg']:+8.2f})  height {m['height_mm']:7.2f} mm{extra}")
    tip = report["tip"]
    print(f"  tip rotation {tip['rotation_deg']:+.2f} deg from the resting pose "
          f"({tip['rotation_abs_deg']:+.2f} deg absolute), tip at z = {tip['position_mm'][2]:.1f} mm")
    if args.json:
        _write_json(args.json, report)
        print(f"wrote {args.json}")
    if args.rrd:
        from .run.rerun_sink import RerunSink
        sink = RerunSink(args.rrd, recording_name=f"modarm arm {loaded.spec.name}")
        for t, st in ((0.0, rest), (1.0, state)):
            sink.state(t, {"pressures_mpa": {}, "modules": [{"name": m.name, "psi_deg": p, "height_mm": h}
                           for m, p, h in zip(arm.modules, st.psi_deg, st.height_mm)],
                           "tip_rotation_deg": st.tip_rotation_deg - rest.tip_rotation_deg,
                           "tip_position_mm": list(st.tip_position_mm),
                           "geometry": arm_geometry(arm, st, pressures if st is state else {})})
        sink.close()
        print(f"wrote {args.rrd} (t = 0 s: resting pose, t = 1 s: loaded)")
    return 0


def _add_arm(sub):
    p = sub.add_parser("arm", help="predict what an arm (YAML) does under pressures and a tip load")
    p.add_argument("arm", metavar="ARM.yaml")
    p.add_argument("--pressure", metavar="MODULE.GROUP=MPA", action="append")
    p.add_argument("--torque", metavar="NMM", default="0",
                   help="tip torque about the arm axis, N·mm, positive in the sense of positive twist")
    p.add_argument("--force", metavar="N", default="0", help="axial tip force, N, positive pulling away from the base")
    p.add_argument("--no-gravity", action="store_true")
    p.add_argument("--json", metavar="PATH")
    p.add_argument("--rrd", metavar="PATH")
    p.set_defaults(func=cmd_arm)


# ----------------------------------------------------------------------------- demo
def cmd_demo(args) -> int:
    """The main job on the embedded default: the paper's cap opening on the simulated
    arm (no hardware), with a rerun recording and the run log written to ``--out``."""
    from .run.cli import run_demo
    return run_demo(args.out)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="modarm", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    from .hw.cli import add_subcommands as add_hardware
    from .run.cli import add_subcommands as add_run
    _add_study(sub)
    _add_arm(sub)
    add_run(sub)
    add_hardware(sub)
    p = sub.add_parser("demo", help="the main job on the embedded default: the simulated cap opening")
    p.add_argument("--out", default="out", metavar="DIR")
    p.set_defaults(func=cmd_demo)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
        return int(args.func(args) or 0)
    except ModarmError as exc:
        print(f"modarm: {exc}", file=sys.stderr)
        return exc.exit_status
    except KeyboardInterrupt:
        print("modarm: interrupted", file=sys.stderr)
        return 130
    except OSError as exc:   # an output path that cannot be written, say
        where = f"'{exc.filename}': " if exc.filename else ""
        print(f"modarm: cannot use {where}{exc.strerror or exc}", file=sys.stderr)
        return 2
    except BrokenPipeError:
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 1


if __name__ == "__main__":
    sys.exit(main())
