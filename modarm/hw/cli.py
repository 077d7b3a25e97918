"""Hardware subcommands: ``modarm ports`` and ``modarm emulate``.

The main CLI (``modarm``) calls :func:`add_subcommands`.
"""
from __future__ import annotations

import argparse
import signal
import sys

from modarm import plugins
from modarm.errors import ConfigError


def add_subcommands(subparsers: argparse._SubParsersAction) -> None:
    """Add ``ports`` and ``emulate`` to ``subparsers``; each sets ``func(args) -> int``."""
    ports = subparsers.add_parser("ports", help="list the serial ports pyserial sees")
    ports.set_defaults(func=cmd_ports)

    emulate = subparsers.add_parser(
        "emulate", help="emulate a valve bank on a pseudo-terminal (prints its path)",
        description="Emulate a valve bank behind a pseudo-terminal. The first line printed is "
                    "the port path to give `modarm run --port`. Stop with Ctrl-C.")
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
    emulate.add_argument("--disconnect-after", type=int, default=0, metavar="N",
                         help="close the port after N commands (the device vanishes)")
    emulate.add_argument("--record", metavar="PATH",
                         help="on exit, write the received-command timeline as JSON")
    emulate.set_defaults(func=cmd_emulate)


def cmd_ports(args: argparse.Namespace) -> int:
    """Print ``device<TAB>description`` per port, or ``no serial ports found``."""
    from modarm.hw.serial_backend import list_ports

    found = list_ports()
    for device, description in found:
        print(f"{device}\t{description}")
    if not found:
        print("no serial ports found")
    return 0


def cmd_emulate(args: argparse.Namespace) -> int:
    """Run the emulator in the foreground until Ctrl-C (or its own disconnect)."""
    from modarm.hw.emulator import DeviceEmulator, Faults

    from modarm import checks
    for name in ("drop", "corrupt", "disconnect_after"):
        if getattr(args, name) < 0:
            raise ConfigError(f"must be >= 0, got {getattr(args, name)}",
                              field=f"--{name.replace('_', '-')}")
    # nan and inf are not delays: nan compares false with everything and slipped through
    args.delay_ms = checks.number(args.delay_ms, "the reply delay", lo=0.0,
                                  hi=checks.MAX_DELAY_MS, unit="ms", field="--delay-ms")
    if args.record:   # found out now, not when the emulator stops
        checks.output_file(args.record, "--record")
    faults = Faults(drop_every=args.drop, corrupt_every=args.corrupt, delay_ms=args.delay_ms,
                    disconnect_after=args.disconnect_after)
    emulator = DeviceEmulator(args.protocol, faults=faults)  # ConfigError: no device
    # Ctrl-C and `kill` both end the run cleanly (and write --record); set SIGINT
    # explicitly because a shell's background job inherits it ignored.
    signal.signal(signal.SIGINT, signal.default_int_handler)
    signal.signal(signal.SIGTERM, _raise_interrupt)
    print(emulator.path, flush=True)
    print(f"emulating a {args.protocol} valve bank; Ctrl-C to stop", file=sys.stderr, flush=True)
    try:
        emulator.run()
    except KeyboardInterrupt:
        pass
    finally:
        emulator.stop()
        if args.record:
            try:
                emulator.write_timeline(args.record)
            except OSError as exc:
                raise checks.OutputError(f"could not write the timeline to '{args.record}': "
                                         f"{exc.strerror or exc}") from None
            print(f"timeline written to {args.record}", file=sys.stderr)
    return 0


def _raise_interrupt(signum, frame) -> None:
    raise KeyboardInterrupt
