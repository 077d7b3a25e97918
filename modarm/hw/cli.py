"""Hardware subcommands: ``modarm ports`` (``modarm emulate`` is in
:mod:`modarm.cli.emulate`: its plant is a simulated arm, a layer above this one).

The main CLI (``modarm``) calls :func:`add_subcommands`.
"""
from __future__ import annotations

import argparse


def add_subcommands(subparsers: argparse._SubParsersAction) -> None:
    """Add ``ports`` to ``subparsers``; it sets ``func(args) -> int``."""
    ports = subparsers.add_parser("ports", help="list the serial ports pyserial sees")
    ports.set_defaults(func=cmd_ports)



def cmd_ports(args: argparse.Namespace) -> int:
    """Print ``device<TAB>description`` per port, or ``no serial ports found``."""
    from modarm.hw.serial_backend import list_ports

    found = list_ports()
    for device, description in found:
        print(f"{device}\t{description}")
    if not found:
        print("no serial ports found")
    return 0
