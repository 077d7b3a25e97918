"""``modarm run`` and the cap-opening demo (``make demo``)."""
from __future__ import annotations

import argparse
import os
from pathlib import Path

from .. import plugins
from ..errors import ConfigError
from ..shipped import shipped
from .common import model_option

DEFAULT_SEQUENCE = shipped("sequences", "cap_opening.yaml")


def add(subparsers: argparse._SubParsersAction) -> None:
    """Add ``run`` to the main parser's subparsers."""
    p = subparsers.add_parser(
        "run", help="run a valve sequence on the simulated arm or real valves",
        usage="%(prog)s [ARM] SEQ [--json PATH] [--rrd PATH] [options]\n"
              "       %(prog)s --recover JOURNAL [--json PATH]",
        description="Run the valve sequence SEQ on the arm its `arm:` names, or on ARM. Either "
                    "is a file or the name of one shipped with modarm (modarm list): "
                    "`modarm run cap_opener cap_opening` is `modarm run arms/cap_opener.yaml "
                    "sequences/cap_opening.yaml` in a source checkout.")
    p.add_argument("files", nargs="*", metavar="[ARM] SEQ",
                   help="the sequence (SEQ.yaml or a shipped sequence's name), after the arm "
                        "to run it on (ARM.yaml or a shipped arm's name) when it is not the "
                        "sequence's `arm:`")
    p.add_argument("--recover", metavar="JOURNAL",
                   help="rebuild the JSON log of a killed run from its journal (PATH.journal, "
                        "beside the log) into PATH, or --json; no sequence is run")
    p.add_argument("--backend", choices=("sim", "serial"), default="sim",
                   help="sim: the simulated arm (default); serial: real valves on --port")
    timing = p.add_mutually_exclusive_group()
    timing.add_argument("--realtime", dest="mode", action="store_const", const="realtime",
                        help="wall-clock timing (default for --backend serial)")
    timing.add_argument("--fast", dest="mode", action="store_const", const="fast",
                        help="simulated time, as fast as possible (default for sim)")
    p.add_argument("--rrd", metavar="PATH", help="write a rerun recording of the run (docs/rerun.md)")
    p.add_argument("--spawn", action="store_true", help="start a rerun viewer and stream to it")
    p.add_argument("--connect", metavar="URL", help="stream to a running rerun viewer")
    p.add_argument("--json", metavar="PATH",
                   help="write the run log (JSON, schema modarm.run: docs/schemas.md)")
    p.add_argument("--port", metavar="URL", help="serial port or pyserial URL (serial backend)")
    plugins.lazy_choices(p.add_argument(
        "--protocol", choices=plugins.InstalledNames(plugins.LINKS), metavar="NAME",
        help="the valve controller's serial protocol (default: the arm file's)"))
    p.add_argument("--baud", type=int, metavar="BAUD",
                   help="serial baud rate (default: the arm file's)")
    p.add_argument("--mocap", metavar="SOURCE",
                   help="live motion capture for the arm file's markers sensors (serial backend): "
                        "natnet://HOST[:PORT], natnet+unicast://HOST[:PORT] or "
                        "replay:REC[@SPEED][,mapping=MAP.yaml] (docs/live-mocap.md)")
    p.add_argument("--tick-hz", type=float, default=100.0, metavar="HZ",
                   help="state updates per second (default 100)")
    p.add_argument("--dynamics", action="store_true",
                   help="simulate the motion within each step (masses, damping, valve and tube "
                        "flow; the arm file's dynamics: section) instead of an equilibrium per tick")
    model_option(p, help="the simulated arm's model (default: c3, or 3d for an arm that "
                        "needs it: a 3D-only module type or a mounting off the axis)")
    p.add_argument("--plots", metavar="DIR",
                   help="write the run's figure, DIR/run.png: valves, pressures, psi per module, "
                        "tip rotation and cap angle against time (needs matplotlib)")
    p.add_argument("--quiet", action="store_true",
                   help="no progress: no step lines (real time), no bar (fast)")
    p.set_defaults(func=cmd_run, mode=None)


def cmd_run(args: argparse.Namespace) -> int:
    """``modarm run``: load, check, run; print a one-line summary."""
    from ..api import load_sequence, run_sequence
    from ..run.options import RunOptions
    if args.recover is not None:
        return cmd_recover(args)
    if not 1 <= len(args.files) <= 2:
        raise ConfigError(f"expected [ARM] SEQ, got {len(args.files)} files", field="run")
    arm_path, seq_path = (args.files if len(args.files) == 2 else (None, args.files[0]))
    seq = load_sequence(seq_path, arm_path, engine=args.engine)
    for option, path in (("--json", args.json), ("--rrd", args.rrd)):
        if path and not Path(path).parent.is_dir():
            raise ConfigError(f"folder '{Path(path).parent}' does not exist (for {path})", field=option)
    options = RunOptions(backend=args.backend, mode=args.mode, tick_hz=args.tick_hz,
                         model=args.model, dynamics=args.dynamics, json_path=args.json,
                         rrd=args.rrd, spawn=args.spawn, connect=args.connect, plots=args.plots,
                         progress=False if args.quiet else None, port=args.port,
                         protocol=args.protocol, baud=args.baud, mocap=args.mocap)
    from ..errors import AbortedRun
    try:
        log = run_sequence(seq, options, engine=args.engine)
    except AbortedRun:   # the log and the recording are complete up to the abort: say so
        _wrote(args, ())
        raise
    print(summary(log, seq.duration_s))
    for entry in log.as_dict().get("control", []):
        print(control_line(entry))
    _wrote(args, log.figures)
    return 0


def cmd_recover(args: argparse.Namespace) -> int:
    """``modarm run --recover JOURNAL [--json PATH]``: the killed run's log, written."""
    from ..api import recover_run_log
    if args.files:
        raise ConfigError("--recover runs no sequence: give the journal only", field="--recover")
    log = recover_run_log(args.recover, args.json)
    d = log.as_dict()
    where = ""
    if d["steps"]:
        last = d["steps"][-1]
        where = f" (it stopped in step '{last['name']}' at t = {d['run_s']:.2f} s)"
    state = "a killed run" if log.recovered_from else "a run that closed it"
    print(f"recovered {len(d['steps'])} steps of {state}{where} from {args.recover} "
          f"into {log.json_path}")
    return 0


def _wrote(args, figures) -> None:
    """``wrote PATH`` for every output of the run that exists."""
    if args.json and Path(args.json).is_file():
        print(f"wrote {args.json}", flush=True)
    if args.rrd and Path(args.rrd).is_file():
        print(f"wrote {args.rrd} (open it: {viewer_command(args.rrd)})", flush=True)
    for path in figures:
        print(f"wrote {path}", flush=True)


def control_line(entry: dict) -> str:
    """One control step's result, as ``modarm run`` prints it."""
    u = entry["unit"]

    def num(key, fmt):
        v = entry[key]
        return "n/a" if v is None else format(v, fmt)
    settle = entry["settling_s"]
    return (f"control '{entry['step']}' ({entry['controller']} on {entry['quantity']}): RMS "
            f"{num('rms_error', '.2f')} {u}, max {num('max_error', '.2f')} {u}, final "
            f"{num('final_error', '+.2f')} {u}, settled "
            f"{'never' if settle is None else f'after {settle:.2f} s'}, saturated "
            f"{100 * (entry['saturated_fraction'] or 0):.0f} %")


def summary(log, run_s: float) -> str:
    d = log.as_dict()
    wall = d["wall_s"] or 1e-9
    text = f"{len(d['steps'])} steps, {run_s:.2f} s of run in {wall:.2f} s wall ({run_s / wall:.1f}× real time)"
    if d["mode"] == "realtime" and d.get("lateness"):   # commands applied, acknowledged
        text += f"; step start error max {d['lateness']['max_ms']:.2f} ms"
    elif d["mode"] == "realtime" and d["jitter"]["n"]:
        text += f"; step start error max {d['jitter']['max_abs_ms']:.2f} ms"
    return text + (f"; {log.outcome}" if log.outcome else "")


def viewer_command(path) -> str:
    """How to open a recording here: ``rerun`` on PATH, else the venv's, else the module."""
    import shutil
    import sys
    if shutil.which("rerun"):
        return f"rerun {path}"
    beside = Path(sys.executable).parent / "rerun"
    if not beside.exists():
        return f"{sys.executable} -m rerun_cli {path}"
    rel = os.path.relpath(beside)   # .venv/bin/rerun in a checkout, the full path elsewhere
    return f"{rel if len(rel) <= len(str(beside)) else beside} {path}"


def run_demo(out_dir: str | os.PathLike = "out", engine=None) -> int:
    """``make demo``: the cap opening on the simulated arm, fast; files in ``out_dir``;
    ``engine``: EngineOptions (None: the process's defaults)."""
    from ..api import load_sequence, run_sequence
    from ..run.options import RunOptions
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    rrd, js = out / "cap_opening.rrd", out / "cap_opening.json"
    seq = load_sequence(DEFAULT_SEQUENCE, engine=engine)
    print(f"cap opening on the simulated arm ({seq.arm.spec.name}), "
          f"{len(seq.plan)} steps, {seq.duration_s:.1f} s of run time, fast mode ...")
    log = run_sequence(seq, RunOptions(rrd=str(rrd), json_path=str(js)), engine=engine)
    d = log.as_dict()
    print(seq.task.describe())
    print(" cycle  tip rotation  cap turned  cap angle")
    for c in d["cycles"]:
        turned = c["cap_rotation_deg"] or 0.0
        angle = c["cap_angle_deg"] or 0.0
        print(f" {c['cycle']:5d}  {c['tip_rotation_deg']:8.1f} deg  {turned:6.1f} deg  "
              f"{angle:6.1f} deg")
    cap = d["cap"]
    if cap["removed"]:
        step = next((s for s in reversed(d["steps"]) if s["start_s"] <= cap["removed_at_s"]), None)
        print(f"cap removed at t = {cap['removed_at_s']:.2f} s"
              + (f" (step '{step['name']}')" if step else "")
              + f" after {cap['rotation_deg']:.0f} deg")
    else:
        print(f"cap NOT removed ({cap['rotation_deg']:.0f} deg turned)")
    wall = d["wall_s"]
    print(f"{seq.duration_s:.1f} s of run in {wall:.2f} s wall: {seq.duration_s / wall:.1f}× real time")
    print(f"wrote {rrd} (open it: {viewer_command(rrd)}) and {js}")
    return 0 if cap["removed"] else 1
