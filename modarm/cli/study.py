"""``modarm study``: the paper's study of the 27 arrangements (§II-C)."""
from __future__ import annotations

import time

from ..errors import ConfigError
from .common import positive, write_json, writable


def _config(args):
    from ..config.materials import load_materials
    from ..study import StudyConfig
    strut = positive("--strut-length", "mm")(args.strut_length)
    contact = positive("--contact-mm", "mm")(args.contact_mm)
    pmax = positive("--pmax", "MPa")(args.pmax)
    dp = positive("--dp", "MPa")(args.dp)
    if dp > pmax:
        raise ConfigError(f"must not exceed --pmax ({pmax} MPa), got {dp}", field="--dp")
    if contact >= strut / 4:
        raise ConfigError(f"must be below the rest strut distance L/4 = {strut / 4:g} mm, got {contact:g}",
                          field="--contact-mm")
    return StudyConfig(load_materials(args.materials), strut, contact, pmax, dp)


def cmd_study(args) -> int:
    from .. import study
    from ..physics.arrangements import lookup
    for name in args.arrangement or []:
        try:
            lookup(name)
        except ConfigError as exc:
            raise ConfigError(exc.detail, field="--arrangement") from None
    cfg = _config(args)
    for option, path in (("--json", args.json), ("--csv", args.csv)):
        if path:
            writable(path, option)
    t0 = time.perf_counter()
    res = study.run_study(cfg, progress=study.terminal_progress(), check_3d=not args.no_stability)
    wall = time.perf_counter() - t0
    if args.arrangement:
        wanted = {lookup(n).name for n in args.arrangement}
        wanted |= {lookup(n).mirror().name for n in args.arrangement}
        print(study.format_table(res, wanted))
    else:
        print(study.format_table(res))
    print(f"({len(res.results)} arrangements, {res.solves} equilibria, {wall:.2f} s; "
          f"materials: {cfg.materials.source})")
    if args.json:
        write_json(args.json, study.to_json(res))
        print(f"wrote {args.json}")
    if args.csv:
        study.write_csv(res, args.csv)
        print(f"wrote {args.csv}")
    if args.plots:
        for path in study.write_plots(res, args.plots):
            print(f"wrote {path}")
    return 0


def add(sub) -> None:
    p = sub.add_parser("study", help="sweep the 27 muscle arrangements (paper §II-C)")
    p.add_argument("--json", metavar="PATH")
    p.add_argument("--csv", metavar="PATH")
    p.add_argument("--plots", metavar="DIR", help="write Fig. 6 and Fig. 7 as PNG (needs matplotlib)")
    p.add_argument("--materials", metavar="FILE", help="materials YAML (default: the packaged defaults)")
    p.add_argument("--strut-length", metavar="MM", default="130")
    p.add_argument("--contact-mm", metavar="MM", default="9")
    p.add_argument("--pmax", metavar="MPA", default="0.4")
    p.add_argument("--dp", metavar="MPA", default="0.05")
    p.add_argument("--no-stability", action="store_true",
                   help="skip the 3D stability check of every state (physics.md §10)")
    p.add_argument("--arrangement", metavar="NAME", action="append",
                   help="print only this arrangement and its mirror (repeatable)")
    p.set_defaults(func=cmd_study)
