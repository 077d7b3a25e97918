"""``modarm emulate``: a valve bank behind a pseudo-terminal, with a simulated arm behind
its valves (``--plant ARM.yaml``: hardware in the loop, docs/hardware.md)."""
from __future__ import annotations

import argparse
import signal
import sys

from .. import checks, plugins
from ..errors import ConfigError


def add(subparsers) -> None:
    emulate = subparsers.add_parser(
        "emulate", help="emulate a valve bank on a pseudo-terminal (prints its path); "
                        "--plant puts a simulated arm behind it",
        description="Emulate a valve bank behind a pseudo-terminal. The first line printed is "
                    "the port path to give `modarm run --port`. With --plant ARM.yaml the "
                    "device's valves drive that arm, simulated in real time, and its sensors "
                    "answer with the arm's readings (docs/hardware.md). Stop with Ctrl-C.")
    # Names only (an entry-point scan, no import, when the option is read): a broken
    # third-party link must not break `modarm --help`; it fails when chosen, in one line.
    plugins.lazy_choices(emulate.add_argument(
        "--protocol", choices=plugins.InstalledNames(plugins.LINKS), default="firmata",
        metavar="NAME", help="the device's serial protocol, one of the installed ones "
                             "(default: firmata)"))
    emulate.add_argument("--drop", type=int, default=0, metavar="N",
                         help="drop every N-th reply")
    emulate.add_argument("--corrupt", type=int, default=0, metavar="N",
                         help="flip one bit in every N-th reply")
    emulate.add_argument("--delay-ms", type=float, default=0.0, metavar="MS",
                         help="send every reply MS milliseconds late")
    emulate.add_argument("--faults-from", type=float, default=0.0, metavar="S",
                         help="--drop, --corrupt and --delay-ms start S seconds after the "
                              "host's session starts (default: at once)")
    emulate.add_argument("--disconnect-after", type=int, default=0, metavar="N",
                         help="close the port after N commands (the device vanishes)")
    emulate.add_argument("--disconnect-after-s", type=float, default=0.0, metavar="S",
                         help="close the port S seconds after the host's session starts")
    emulate.add_argument("--record", metavar="PATH",
                         help="on exit, write the received-command timeline as JSON (with "
                              "--plant: the plant's true state at every tick too)")
    plant = emulate.add_argument_group("the plant behind the valves (hardware in the loop)")
    plant.add_argument("--plant", metavar="ARM.yaml",
                       help="simulate this arm behind the device's valves (its valve map's "
                            "channels, its sensors on the device's inputs)")
    plant.add_argument("--materials", metavar="M.yaml",
                       help="the plant's materials instead of the arm file's")
    plant.add_argument("--plant-sequence", metavar="SEQ.yaml",
                       help="play this sequence's plant: section (tip loads, sensor faults, "
                            "the noise seed) on the plant's clock")
    plant.add_argument("--dynamics", action="store_true",
                       help="simulate the plant with its dynamics (default: quasi-static)")
    plant.add_argument("--tick-hz", type=float, default=100.0, metavar="HZ",
                       help="the plant's simulation rate (default 100 Hz)")
    plant.add_argument("--sensor-silent", action="append", default=[], metavar="NAME@S",
                       help="sensor NAME stops reporting S seconds into the session")
    plant.add_argument("--sensor-freeze", action="append", default=[], metavar="NAME@S",
                       help="sensor NAME keeps reporting the value it had at S seconds")
    dev = emulate.add_argument_group("the modarm protocol's device")
    dev.add_argument("--protocol-version", type=int, default=None, metavar="N",
                     help="the newest protocol version the controller speaks (default 2; "
                          "1: no sensor frames, as controllers before version 2)")
    dev.add_argument("--clock-offset-s", type=float, default=None, metavar="S",
                     help="the controller's clock reads S at start (default 0)")
    dev.add_argument("--clock-drift-ppm", type=float, default=None, metavar="PPM",
                     help="the controller's clock runs PPM parts per million fast")
    emulate.set_defaults(func=cmd_emulate)


def _fault(text: str, option: str):
    from ..control.sensors import SensorFault
    name, sep, at = text.rpartition("@")
    try:
        t = float(at)
    except ValueError:
        t = float("nan")
    if not sep or not name or not (t == t and 0 <= t < 1e6):
        raise ConfigError(f"expected NAME@SECONDS (e.g. tip_imu@3.0), got {text!r}", field=option)
    if option == "--sensor-silent":
        return SensorFault(name, stops_at_s=t)
    return SensorFault(name, freezes_at_s=t)


def cmd_emulate(args: argparse.Namespace) -> int:
    """Run the emulator in the foreground until Ctrl-C (or its own disconnect)."""
    from ..hw.emulator import DeviceEmulator, Faults

    for name in ("drop", "corrupt", "disconnect_after"):
        if getattr(args, name) < 0:
            raise ConfigError(f"must be >= 0, got {getattr(args, name)}",
                              field=f"--{name.replace('_', '-')}")
    # nan and inf are not delays: nan compares false with everything and slipped through
    args.delay_ms = checks.number(args.delay_ms, "the reply delay", lo=0.0,
                                  hi=checks.MAX_DELAY_MS, unit="ms", field="--delay-ms")
    for name, hi in (("faults_from", 1e6), ("disconnect_after_s", 1e6)):
        setattr(args, name, checks.number(getattr(args, name), "a time", lo=0.0, hi=hi, unit="s",
                                          field=f"--{name.replace('_', '-')}"))
    if args.record:   # found out now, not when the emulator stops
        checks.output_file(args.record, "--record")
    faults = Faults(drop_every=args.drop, corrupt_every=args.corrupt, delay_ms=args.delay_ms,
                    disconnect_after=args.disconnect_after,
                    disconnect_after_s=args.disconnect_after_s, from_s=args.faults_from)
    options = {}
    for name in ("protocol_version", "clock_offset_s", "clock_drift_ppm"):
        if getattr(args, name) is not None:
            options[name] = getattr(args, name)
    plant = None
    plant_only = [o for o in ("materials", "plant_sequence") if getattr(args, o)]
    plant_only += ["sensor_silent"] if args.sensor_silent else []
    plant_only += ["sensor_freeze"] if args.sensor_freeze else []
    if plant_only and not args.plant:
        raise ConfigError("needs --plant ARM.yaml (the arm behind the valves)",
                          field=f"--{plant_only[0].replace('_', '-')}")
    if args.plant:
        from ..api import make_plant
        tick = checks.number(args.tick_hz, "the plant's rate", lo=1.0, hi=10000.0, unit="Hz",
                             field="--tick-hz")
        sensor_faults = ([_fault(t, "--sensor-silent") for t in args.sensor_silent]
                         + [_fault(t, "--sensor-freeze") for t in args.sensor_freeze])
        print(f"building the plant {args.plant} ...", file=sys.stderr, flush=True)
        plant = make_plant(args.plant, materials=args.materials, sequence=args.plant_sequence,
                           dynamics=args.dynamics, tick_hz=tick, faults=sensor_faults)
    emulator = DeviceEmulator(args.protocol, faults=faults, plant=plant, **options)
    # Ctrl-C and `kill` both end the run cleanly (and write --record); set SIGINT
    # explicitly because a shell's background job inherits it ignored.
    signal.signal(signal.SIGINT, _raise_interrupt)
    signal.signal(signal.SIGTERM, _raise_interrupt)
    print(emulator.path, flush=True)
    what = (f"a {args.protocol} controller with {args.plant} behind its valves (inputs "
            f"{', '.join(plant.inputs())})" if plant is not None else
            f"a {args.protocol} valve bank")
    print(f"emulating {what}; Ctrl-C to stop", file=sys.stderr, flush=True)
    # the plant's arm and compiled functions are never garbage: a full collection over
    # them would stall the real-time loop by tens of ms
    import gc
    gc.freeze()
    try:
        emulator.run()
    except KeyboardInterrupt:
        pass
    finally:
        # stopped by itself (its disconnect) or by a signal: a Ctrl-C or `kill` now (a
        # host that stops it on seeing the link go) must not cut its stop and the record
        # short
        _ignore_stops()
        emulator.stop()
        if args.record:
            emulator.write_timeline(args.record)
            print(f"wrote {args.record}", file=sys.stderr)
    return 0


def _raise_interrupt(signum, frame) -> None:
    """The first Ctrl-C or `kill` stops the emulator; the next ones are ignored, so that
    they cannot cut short the stop and the record the first one started."""
    _ignore_stops()
    raise KeyboardInterrupt


def _ignore_stops() -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
