"""``modarm mocap``: torsion and height from a motion-capture recording (paper §II-D)."""
from __future__ import annotations

import time

from ..errors import ConfigError
from .common import (add_quiet, materials_arg, positive, write_json,
                     writable, writable_dir)


def _int(option: str, lo: int, hi: int | None = None):
    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise ConfigError(f"expected a whole number, got {text!r}", field=option) from None
        if v < lo or (hi is not None and v > hi):
            raise ConfigError(f"must be {lo} … {hi if hi is not None else 'more'}, got {v}", field=option)
        return v
    return parse


def cmd_mocap(args) -> int:
    from ..api import analyse_recording, load_recording
    from ..experiments import mocap as m
    from ..experiments.module import arrangement_arg
    settings = m.MocapSettings(
        strut_length_mm=positive("--strut-length", "mm")(args.strut_length),
        marker_offset_mm=_non_negative(args.marker_offset_mm),
        reference_frame=None if args.reference_frame is None else _int("--reference-frame", 0)(args.reference_frame),
        min_markers=_int("--min-markers", 6, 12)(args.min_markers),
        units=args.units)
    arrangement = arrangement_arg(args.arrangement) if args.arrangement else None
    for option, path in (("--json", args.json), ("--csv", args.csv), ("--rrd", args.rrd)):
        if path:
            writable(path, option)
    if args.plots:   # before the work, as every output (and matplotlib, which it needs)
        writable_dir(args.plots, "--plots")
        from ..plots import require_matplotlib
        require_matplotlib()
    materials = materials_arg(args.materials)
    t0 = time.perf_counter()
    rec = load_recording(args.file, args.format, args.mapping)
    res = analyse_recording(rec, settings, arrangement=arrangement, materials=materials,
                            progress=False if args.quiet else None)   # the API: a bar on a terminal
    wall = time.perf_counter() - t0
    s = res.summary
    print(f"{rec.source}: {s['frames']} frames ({rec.units}), {s['analysed']} analysed, "
          f"{s['estimated']} estimated from the energy (markers missing), {s['skipped']} skipped "
          f"(fewer than {settings.min_markers} markers); reference frame {s['reference_frame']}, "
          f"h0 = {s['reference_height_mm']:.2f} mm")
    print(f"at {s['max_pressure_mpa']:.3f} MPa: psi {s['psi_at_max_pressure_deg']:+.2f} deg, "
          f"h/h0 {s['height_ratio_at_max_pressure']:.4f}; hysteresis: psi {s['hysteresis_psi_deg']:.2f} deg"
          + (f" (at {s['hysteresis_psi_at_mpa']:.3f} MPa)" if s["hysteresis_psi_at_mpa"] is not None else "")
          + f", h/h0 {s['hysteresis_height_ratio']:.4f}; strut rms {s['strut_rms_mm_median']:.2f} mm (median)")
    if res.model is not None:
        mj = res.model
        print(f"model {mj['arrangement']}: rms difference psi {mj['rms_psi_deg']:.2f} deg, "
              f"h/h0 {mj['rms_height_ratio']:.4f}; model hysteresis psi {mj['hysteresis_psi_deg']:.2f} deg "
              f"(materials: {mj['materials']})")
    print(f"({wall:.2f} s)")
    if args.json:
        write_json(args.json, m.to_json(res))
        print(f"wrote {args.json}")
    if args.csv:
        m.write_csv(res, args.csv)
        print(f"wrote {args.csv}")
    if args.plots:
        from ..experiments.outputs import mocap_figures
        for path in mocap_figures(res, args.plots):
            print(f"wrote {path}")
    if args.rrd:
        from ..experiments.outputs import write_mocap_rrd
        write_mocap_rrd(res, args.rrd)
        print(f"wrote {args.rrd}")
    return 0


def _non_negative(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise ConfigError(f"expected a number, got {text!r}", field="--marker-offset-mm") from None
    if not v >= 0 or v != v or v == float("inf"):
        raise ConfigError(f"must be >= 0 mm, got {text}", field="--marker-offset-mm")
    return v


def add(sub) -> None:
    p = sub.add_parser("mocap", help="torsion and height from a motion-capture recording (paper §II-D)",
                       description="Analyse a recording: each vertex its marker moved back along its "
                                   "strut, torsion and height per frame, loading and unloading, "
                                   "missing markers estimated from the module's energy.")
    p.add_argument("file", metavar="FILE", help="the recording (generic CSV, Motive CSV or C3D)")
    p.add_argument("--format", choices=("csv", "motive", "c3d"),
                   help="default: from the file (.c3d; a Motive export starts 'Format Version')")
    p.add_argument("--mapping", metavar="MAP.yaml", help="marker label -> vertex name, and the pressure source")
    p.add_argument("--marker-offset-mm", default="23.5", metavar="MM",
                   help="marker centre beyond the strut tip (default 23.5: 5.5 mm radius + 18 mm end part)")
    p.add_argument("--strut-length", default="130", metavar="MM")
    p.add_argument("--units", choices=("auto", "mm", "m"), default="auto",
                   help="coordinates' units (default: told by the strut length)")
    p.add_argument("--reference-frame", metavar="N", help="frame ψ and h are relative to "
                                                         "(default: the first at the lowest pressure)")
    p.add_argument("--min-markers", default="8", metavar="N",
                   help="frames with fewer markers are skipped (default 8 of 12)")
    p.add_argument("--arrangement", metavar="NAME", help="the pressurised arrangement: the model's "
                                                         "curve beside the measured one")
    p.add_argument("--materials", metavar="FILE", help="materials YAML (default: the packaged defaults)")
    p.add_argument("--json", metavar="PATH")
    p.add_argument("--csv", metavar="PATH")
    p.add_argument("--plots", metavar="DIR", help="Fig. 11 as PNG (needs matplotlib)")
    p.add_argument("--rrd", metavar="PATH", help="a rerun recording of markers, vertices and model")
    add_quiet(p)
    p.set_defaults(func=cmd_mocap)
