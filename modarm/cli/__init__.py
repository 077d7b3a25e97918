"""Command line: modarm study | explore | arm | run | mocap | calibrate | inverse | export | materials | list | demo | ports | emulate.

Every deliberate error is a :class:`~modarm.errors.ModarmError` and ends as one line on
stderr with exit status 2 (bad input) or 1 (a failed run); no tracebacks for users.
A mistyped option or value is one line too (argparse's usage block is not printed:
``modarm COMMAND --help`` shows it).
"""
from __future__ import annotations

import argparse
import os
import re
import sys

from .. import progress
from ..checks import one_line, shorten
from ..errors import ConfigError, ModarmError


class Parser(argparse.ArgumentParser):
    """argparse with one-line errors: ``--protocol: invalid choice: 'x' (choose from
    firmata, modarm)`` as a ConfigError (exit 2), the usage block left to ``--help``."""

    def error(self, message: str):
        match = re.match(r"argument (\S+?)(?:/\S+)?: (.*)", message, re.S)
        field, text = (match.group(1), match.group(2)) if match else (None, message)
        text = text.replace("'", "") if text.startswith("invalid choice") and "(choose from" in text \
            else text
        raise ConfigError(f"{text} (see {self.prog} --help)", field=field)


def cmd_demo(args) -> int:
    """The main job on the embedded default: the paper's cap opening on the simulated
    arm (no hardware), with a rerun recording and the run log written to ``--out``."""
    _demo_out(args.out)
    from .run import run_demo
    return run_demo(args.out, args.engine)


def _demo_out(path: str) -> None:
    """``--out`` is a folder the demo can write into, or one it can make (missing parents
    included, as before): checked before the run, so that a file in its place, a folder
    that cannot be made or a name too long is ``--out: ...`` in one line, not the OS's
    bare complaint about some path."""
    from pathlib import Path

    from ..checks import output_dir
    p = Path(path)
    try:
        ancestor = next(a for a in (p, *p.parents) if a.exists())
        if ancestor != p and not ancestor.is_dir():
            raise ConfigError(f"'{shorten(ancestor)}' is a file, not a folder (for "
                              f"{shorten(p)})", field="--out")
        output_dir(ancestor, "--out")   # a folder, and a file can be made in it
        if ancestor != p:
            os.makedirs(p, exist_ok=True)
    except OSError as exc:   # a name too long for the file system, say
        raise ConfigError(f"cannot use '{shorten(p)}': {exc.strerror or exc}",
                          field="--out") from None


#: the subcommands in the order help lists them: (names, module, the function that adds them)
SUBCOMMANDS = ((("study",), ".study", "add"), (("explore",), ".explore", "add"),
               (("arm",), ".arm_command", "add"), (("run",), ".run", "add"), (("mocap",), ".mocap", "add"),
               (("calibrate",), ".calibrate", "add"), (("inverse",), ".inverse", "add"),
               (("export",), ".export", "add"),
               (("materials",), ".materials", "add"),
               (("list", "shipped"), ".listing", "add"),
               (("ports",), "..hw.cli", "add_subcommands"), (("emulate",), ".emulate", "add"))
COMMANDS = tuple(n for names, _, _ in SUBCOMMANDS for n in names) + ("demo",)


def build_parser(argv: list[str] | None = None) -> argparse.ArgumentParser:
    """The `modarm` parser.  Given the command line ``argv`` that names a subcommand
    first, only that subcommand is added: each one's module is imported to add it (~25 to
    45 ms for all of them, which e.g. `modarm study` would pay for nothing); help, usage
    and a mistyped command (``argv`` None or without one) get them all."""
    import importlib
    from .. import __version__
    parser = Parser(prog="modarm", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=f"modarm {__version__}",
                        help="print modarm's version and exit")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=Parser)
    named = argv[0] if argv and argv[0] in COMMANDS else None

    def wanted(*names: str) -> bool:
        return named is None or named in names
    for names, module, adder in SUBCOMMANDS:
        if wanted(*names):
            getattr(importlib.import_module(module, __name__), adder)(sub)
    if wanted("demo"):
        p = sub.add_parser("demo", help="the main job on the embedded default: the simulated cap opening")
        p.add_argument("--out", default="out", metavar="DIR",
                       help="folder for the recording and the run log (default out, made if missing)")
        p.set_defaults(func=cmd_demo)
    return parser


#: a value that starts like a negative number (``-0.01,0,0``, ``-.5``, ``-inf``)
_NEGATIVE = re.compile(r"-(\d|\.\d|inf\b|nan\b)", re.I)


def negative_values(parser: argparse.ArgumentParser, argv: list[str]) -> list[str]:
    """``argv`` with every negative value joined to the flag before it where that flag
    takes a value: ``--force -0.01,0,0`` is ``--force=-0.01,0,0`` (argparse would take
    ``-0.01,0,0`` for an option, since it is not a plain number)."""
    takes: set[str] = set()
    parsers = [parser]
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction) and argv and argv[0] in action.choices:
            parsers.append(action.choices[argv[0]])
    for p in parsers:
        takes |= {o for a in p._actions if a.option_strings and a.nargs in (None, 1)
                  for o in a.option_strings}
    out: list[str] = []
    i = 0
    while i < len(argv):
        if argv[i] in takes and i + 1 < len(argv) and _NEGATIVE.match(argv[i + 1]):
            out.append(f"{argv[i]}={argv[i + 1]}")
            i += 2
        else:
            out.append(argv[i])
            i += 1
    return out


def _compile_notice():
    """Say once per kind what the compile cache does that explains a run's speed, on a
    terminal (as progress is shown): the first run on a machine uses the energies
    interpreted while they compile in the background; a policy ``wait`` compiles before
    use.  A damaged cached file that is rebuilt is said wherever stderr goes."""
    told: set[str] = set()

    def tell(message: str, kind: str) -> None:
        if kind in told or (kind != "rebuild" and not progress.showing()):
            return
        told.add(kind)
        print(f"modarm: {message}", file=sys.stderr, flush=True)
    return tell


def main(argv: list[str] | None = None) -> int:
    if "numpy" not in sys.modules:
        # numpy's OpenBLAS starts a thread per core as it loads, and they spin between
        # calls; modarm's solves are small and want one (physics/engine/blas.py): none
        # started at all saves a quarter of `modarm study`'s CPU time.  A user's own
        # OPENBLAS_NUM_THREADS stands.
        os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    from ..physics.engine import blas
    from ..physics.engine import defaults as engine_defaults
    from ..physics.engine import notify_compilation
    blas.set_threads(1)   # small dense solves in a loop: threads only compete (physics/engine/blas.py)
    if argv is None:
        argv = sys.argv[1:]
    parser = build_parser(argv)
    try:
        args = parser.parse_args(negative_values(parser, argv))
        # the environment's engine options, read once: every command passes them down
        args.engine = engine_defaults()
        if not getattr(args, "quiet", False):
            notify_compilation(_compile_notice())
        return int(args.func(args) or 0)
    except ModarmError as exc:
        progress.close_all()   # a bar left open would share the error's line
        print(f"modarm: {one_line(str(exc))}", file=sys.stderr)
        return exc.exit_status
    except KeyboardInterrupt:
        progress.close_all()
        print("modarm: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:   # `modarm study | head`: before OSError, which it is one of
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 1
    except OSError as exc:   # an output path that cannot be written, say
        progress.close_all()
        where = f"'{shorten(exc.filename)}': " if exc.filename else ""   # 5000 characters: cut
        print(f"modarm: cannot use {where}{one_line(exc.strerror or str(exc))}", file=sys.stderr)
        return 2
    finally:
        notify_compilation(None)


if __name__ == "__main__":
    sys.exit(main())
