"""``modarm run`` and the cap-opening demo (``make demo``).

The main CLI calls :func:`add_subcommands` (each subcommand sets ``func`` → exit
code) and :func:`run_demo`.
Errors are :class:`~modarm.errors.ModarmError`: ConfigError → exit 2, others 1.
"""
from __future__ import annotations

import argparse
import os
from pathlib import Path

from modarm.errors import ConfigError

DEFAULT_SEQUENCE = Path(__file__).resolve().parents[2] / "sequences" / "cap_opening.yaml"


def add_subcommands(subparsers: argparse._SubParsersAction) -> None:
    """Add ``run`` to the main parser's subparsers."""
    p = subparsers.add_parser(
        "run", help="run a valve sequence on the simulated arm or real valves",
        description="modarm run [ARM.yaml] SEQ.yaml: the arm defaults to the sequence's `arm:`")
    p.add_argument("files", nargs="+", metavar="[ARM.yaml] SEQ.yaml")
    p.add_argument("--backend", choices=("sim", "serial"), default="sim")
    timing = p.add_mutually_exclusive_group()
    timing.add_argument("--realtime", dest="mode", action="store_const", const="realtime",
                        help="wall-clock timing (default for --backend serial)")
    timing.add_argument("--fast", dest="mode", action="store_const", const="fast",
                        help="simulated time, as fast as possible (default for sim)")
    p.add_argument("--rrd", metavar="PATH", help="write a rerun recording")
    p.add_argument("--spawn", action="store_true", help="start a rerun viewer and stream to it")
    p.add_argument("--connect", metavar="URL", help="stream to a running rerun viewer")
    p.add_argument("--json", metavar="PATH", help="write the run log (JSON)")
    p.add_argument("--port", metavar="URL", help="serial port or pyserial URL (serial backend)")
    p.add_argument("--protocol", choices=("firmata", "modarm"))
    p.add_argument("--baud", type=int)
    p.add_argument("--tick-hz", type=float, default=100.0)
    p.set_defaults(func=cmd_run, mode=None)


def cmd_run(args: argparse.Namespace) -> int:
    """``modarm run``: load, check, run; print a one-line summary."""
    from modarm.config.sequence import load_sequence
    if len(args.files) > 2:
        raise ConfigError(f"expected [ARM.yaml] SEQ.yaml, got {len(args.files)} files",
                          field="run")
    arm_path, seq_path = (args.files if len(args.files) == 2 else (None, args.files[0]))
    seq = load_sequence(seq_path, arm_path)
    for option, path in (("--json", args.json), ("--rrd", args.rrd)):
        if path and not Path(path).parent.is_dir():
            raise ConfigError(f"folder '{Path(path).parent}' does not exist (for {path})", field=option)
    mode = args.mode or ("fast" if args.backend == "sim" else "realtime")
    if args.backend == "serial" and mode == "fast":
        raise ConfigError("real valves run in real time only", field="--fast")
    log = run_sequence(seq, backend=args.backend, mode=mode, rrd=args.rrd, spawn=args.spawn,
                       connect=args.connect, json_path=args.json, port=args.port,
                       protocol=args.protocol, baud=args.baud, tick_hz=args.tick_hz)
    print(summary(log, seq.duration_s))
    return 0


def run_sequence(seq, *, backend: str = "sim", mode: str = "fast", rrd: str | None = None,
                 spawn: bool = False, connect: str | None = None, json_path: str | None = None,
                 port: str | None = None, protocol: str | None = None, baud: int | None = None,
                 tick_hz: float = 100.0, arm=None):
    """Run a :class:`~modarm.config.sequence.LoadedSequence`; return its RunLog.

    Raises AbortedRun (after venting) when the run stops early.
    """
    from modarm.config.sequence import valve_specs
    from modarm.run.runlog import RunLog
    from modarm.run.sequencer import Sequencer
    _check_tick(seq, tick_hz)
    # Build the backend first: a bad port or arm fails before any file is opened, and
    # compiling the arm's energies (first run on a machine) is not counted as run time.
    if backend == "sim":
        be = make_sim_backend(seq, arm=arm, tick_hz=tick_hz)
    elif backend == "serial":
        from modarm.hw.serial_backend import SerialBackend
        hw = seq.arm.spec.hardware
        url = port or (hw.port if hw else None)
        if url is None:
            raise ConfigError("no serial port: give --port or hardware.port in the arm file",
                              field="--port")
        be = SerialBackend(url, baud or (hw.baud if hw and not protocol else None),
                           protocol or (hw.protocol if hw else "firmata"))
        if be.protocol == "modarm" and 1.0 / tick_hz >= be.heartbeat_s:
            raise ConfigError(f"the modarm protocol needs a tick at least every {be.heartbeat_s:g} s "
                              f"(its heartbeat keeps the controller's watchdog from venting), "
                              f"got {tick_hz:g} Hz", field="--tick-hz")
    else:
        raise ConfigError(f"unknown backend {backend!r} (known: sim, serial)", field="--backend")
    sinks: list = []
    if rrd or spawn or connect:
        from modarm.run.rerun_sink import RerunSink
        sinks.append(RerunSink(rrd, spawn=spawn, connect_url=connect,
                               recording_name=Path(seq.path).stem,
                               pmax_mpa=seq.arm.spec.supply_mpa or 0.4))
    log = RunLog(json_path, mode)   # its wall clock starts here: set-up is not run time
    sinks.insert(0, log)
    try:
        Sequencer(seq.plan, be, sinks, mode, valves=valve_specs(seq.arm),
                  supply_mpa=seq.arm.spec.supply_mpa, tick_hz=tick_hz).run()
    finally:
        log.close()  # also on abort; the sequencer has closed it already (idempotent)
    return log


def _check_tick(seq, tick_hz: float) -> None:
    """Ticks must be finer than the shortest step, or steps would fall between them."""
    import math
    if not (math.isfinite(tick_hz) and tick_hz > 0):
        raise ConfigError(f"must be a positive number of Hz, got {tick_hz}", field="--tick-hz")
    shortest = min(step.duration_s for step in seq.plan)
    if 1.0 / tick_hz > shortest + 1e-12:
        raise ConfigError(f"{tick_hz:g} Hz ticks are longer than the shortest step "
                          f"({shortest:g} s); use at least {1.0 / shortest:g} Hz", field="--tick-hz")


def make_sim_backend(seq, arm=None, tick_hz: float = 100.0, geometry: bool = True):
    """The simulated arm of a loaded sequence, with its task (if any)."""
    from modarm.composer import Arm
    from modarm.run.sim import BottleCap, SimBackend
    arm = arm if arm is not None else Arm.from_loaded(seq.arm)
    task = None
    if seq.task is not None and seq.task.bottle_cap is not None:
        task = BottleCap.from_spec(seq.task.bottle_cap)
    return SimBackend(arm, seq.arm, task, tick_hz=tick_hz, geometry=geometry)


def summary(log, run_s: float) -> str:
    d = log.as_dict()
    wall = d["wall_s"] or 1e-9
    text = f"{len(d['steps'])} steps, {run_s:.2f} s of run in {wall:.2f} s wall ({run_s / wall:.1f}× real time)"
    if d["mode"] == "realtime" and d["jitter"]["n"]:
        text += f"; step start error max {d['jitter']['max_abs_ms']:.2f} ms"
    if d["cap"] is not None:
        cap = d["cap"]
        text += (f"; cap removed at {cap['removed_at_s']:.2f} s" if cap["removed"]
                 else f"; cap NOT removed ({cap['rotation_deg']:.0f} deg turned)")
    return text


def run_demo(out_dir: str | os.PathLike = "out") -> int:
    """``make demo``: the cap opening on the simulated arm, fast; files in ``out_dir``."""
    from modarm.config.sequence import load_sequence
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    rrd, js = out / "cap_opening.rrd", out / "cap_opening.json"
    seq = load_sequence(str(DEFAULT_SEQUENCE))
    print(f"cap opening on the simulated arm ({seq.arm.spec.name}), "
          f"{len(seq.plan)} steps, {seq.duration_s:.1f} s of run time, fast mode ...")
    log = run_sequence(seq, rrd=str(rrd), json_path=str(js))
    d = log.as_dict()
    cap_spec = seq.task.bottle_cap
    print(f"cap: {cap_spec.diameter_mm:g} mm, thread torque {cap_spec.torque_nmm:g} N·mm, "
          f"lets go after {cap_spec.release_deg:g} deg")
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
    print(f"wrote {rrd} (rerun {rrd}) and {js}")
    return 0 if cap["removed"] else 1
