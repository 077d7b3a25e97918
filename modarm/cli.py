"""Command line: ``modarm study | arm | run | demo | ports | emulate``.

Every deliberate error is a :class:`~modarm.errors.ModarmError` and ends as one line on
stderr with exit status 2 (bad input) or 1 (a failed run); no tracebacks for users.
"""
from __future__ import annotations

import argparse
import json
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
        if not value > 0:
            raise ConfigError(f"must be > 0 {unit}, got {text}", field=option)
        return value
    return parse


def _write_json(path: str, data) -> None:
    Path(path).parent.mkdir(parents=True, exist_ok=True)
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
        Path(args.csv).parent.mkdir(parents=True, exist_ok=True)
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


# ----------------------------------------------------------------------------- demo
def cmd_demo(args) -> int:
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    ns = argparse.Namespace(json=str(out / "study.json"), csv=str(out / "study.csv"),
                            plots=str(out / "figures"), materials=None, strut_length="130",
                            contact_mm="9", pmax="0.4", dp="0.05", arrangement=None)
    return cmd_study(ns)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="modarm", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    _add_study(sub)
    p = sub.add_parser("demo", help="the main job on the embedded default (no hardware)")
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
    except BrokenPipeError:
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 1


if __name__ == "__main__":
    sys.exit(main())
