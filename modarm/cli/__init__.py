"""Command line: ``modarm study | explore | arm | run | demo | ports | emulate``.

Every deliberate error is a :class:`~modarm.errors.ModarmError` and ends as one line on
stderr with exit status 2 (bad input) or 1 (a failed run); no tracebacks for users.
"""
from __future__ import annotations

import argparse
import os
import sys

from ..errors import ModarmError


def cmd_demo(args) -> int:
    """The main job on the embedded default: the paper's cap opening on the simulated
    arm (no hardware), with a rerun recording and the run log written to ``--out``."""
    from .run import run_demo
    return run_demo(args.out)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="modarm", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    from ..hw.cli import add_subcommands as add_hardware
    from . import arm, explore, run, study
    study.add(sub)
    explore.add(sub)
    arm.add(sub)
    run.add(sub)
    from . import calibrate, mocap
    mocap.add(sub)
    calibrate.add(sub)
    add_hardware(sub)
    p = sub.add_parser("demo", help="the main job on the embedded default: the simulated cap opening")
    p.add_argument("--out", default="out", metavar="DIR")
    p.set_defaults(func=cmd_demo)
    return parser


def main(argv: list[str] | None = None) -> int:
    from ..physics import blas
    blas.set_threads(1)   # small dense solves in a loop: threads only compete (physics/blas.py)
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
    except BrokenPipeError:   # `modarm study | head`: before OSError, which it is one of
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 1
    except OSError as exc:   # an output path that cannot be written, say
        where = f"'{exc.filename}': " if exc.filename else ""
        print(f"modarm: cannot use {where}{exc.strerror or exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
