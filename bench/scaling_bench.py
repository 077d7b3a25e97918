"""Long arms: the simulated tick and the static solve of arms of 8, 16 and 32 modules.

    .venv/bin/python bench/scaling_bench.py [--rounds 3] [--model c3|3d] [--baseline COMMIT] [--python PY]

Each arm alternates torsion and contraction modules (the cap opener's module entries,
vertex interfaces, hanging from a free base), generated as an arm file in a temporary
folder.  Measured in fresh processes (one BLAS thread, as the CLI), after a warm-up:

* the tick: the simulator's tick, the mean over a fill (the median of 5 fills, each
  from the same state): the twist valves opened at
  0.40 MPa from the state at 0.30 MPa, filling by the simulator's first-order law at
  100 Hz, each tick from the last one's state with its history (``move_loads``: the
  secant guess from the states before).  On 1c72b79 this gives 5.8-7.4x for a
  32-module tick over an 8-module one (three runs on one machine), about the 6.3x the
  issue measured there;
* the cold tick: the load step 0.30 -> 0.305 MPa from the state at 0.30 MPa without
  history (``keep_previous=False``: Newton from the last state, no secant guess), as this
  bench measured "the tick" before; no simulator tick is made so.  A longer arm turns
  further for the same step and takes one Newton iteration more (4 energy evaluations
  against 3), which is the physics of the step, not the linear algebra: reported, not
  judged;
* the static solve: ``predict`` of every valve group at 0.3 MPa from the resting arm
  (the continuation from rest, as ``modarm arm --pressure`` solves it).

Times are the measuring thread's CPU time by default (``--clock wall`` for wall time):
on a shared machine the neighbours' load moves wall times by tens of percent.

It prints each time per arm length and the ratio of the longest arm's to the shortest's
(the issue's targets: a 32-module tick at most 4.5x an 8-module one, the static solve
at most 5x).  ``--baseline COMMIT`` measures an earlier commit of this repository beside
this tree (its ``git archive`` ahead of this interpreter's packages), ``--python PY``
another interpreter with its own install (``--python /path/to/venv/bin/python``),
alternating processes; the snippet takes the earlier API (``follow`` for ``move_loads``)
where today's is not there.  ``--callgrind``: instructions instead of times, under
``valgrind --tool=callgrind`` (a process with the calls, each made once, less one without, per call; slow, for a
noisy machine; a large copy counts as many instructions as it moves bytes there).  Both
processes hash alike (``PYTHONHASHSEED=0``) and collect no garbage amid the calls; their
start-up still varies by a few million instructions from one process to the next, so
keep the default counts (``--ticks 20`` leaves an 8-module tick's count within ±50 %).
Never fails: it reports.
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import textwrap
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SIZES = (8, 16, 32)
#: the issue's bounds on the longest arm's time over the shortest's
TARGETS = {"tick": 4.5, "static": 5.0}


def arm_yaml(k: int) -> str:
    """An arm file of ``k`` modules alternating torsion and contraction (base first)."""
    kinds = ["torsion" if i % 2 == 0 else "contraction" for i in range(k)]
    names = [f"{kind[0]}{i + 1}" for i, kind in enumerate(kinds)]
    plus = [f"{n}.twist+" for n, kind in zip(names, kinds) if kind == "torsion"]
    minus = [f"{n}.twist-" for n, kind in zip(names, kinds) if kind == "torsion"]
    lift = [f"{n}.contract" for n, kind in zip(names, kinds) if kind == "contraction"]
    lines = [f"name: scaling_{k}", f"description: {k} alternating torsion/contraction modules",
             "mounting: hanging", "base: free", "supply_mpa: 0.4", "payload_g: 0", "modules:"]
    lines += [f"  - {{name: {n}, type: {kind}}}" for n, kind in zip(names, kinds)]
    lines.append(f"interfaces: [{', '.join(['vertex'] * (k - 1))}]")
    lines.append("valves:")
    for v, (groups, ch) in enumerate(((plus, 2), (minus, 3), (lift, 4))):
        lines.append(f"  V{v + 1}: {{groups: [{', '.join(groups)}], channel: {ch}, limit_mpa: 0.4}}")
    return "\n".join(lines) + "\n"


SNIPPET = textwrap.dedent("""
    import gc, json, math, statistics, sys, time
    try:
        from modarm.physics.engine import blas
    except ImportError:
        from modarm.physics import blas
    blas.set_threads(1)
    import modarm
    from modarm.arm import statics
    from modarm.run.sim import FILL_TAU_S
    path, model = sys.argv[1], sys.argv[2]
    ticks, cold_n, statics_n = (int(a) for a in sys.argv[3:6])
    clocks = [c for c in sys.argv[6].split(",") if c]
    FILLS = 5     # fills timed, each from the same state: the median fill
    move = getattr(statics, "move_loads", None) or statics.follow     # earlier: follow
    arm = modarm.load_arm(path, model=model)
    plus = [g for g in arm.group_names if g.endswith("twist+")]
    every = {g: 0.3 for g in arm.group_names if not g.endswith("twist-")}
    _, s = statics.predict(arm, {g: 0.30 for g in plus})
    # the simulator's tick: the twist valves opened at 0.40 MPa from 0.30, filling by the
    # simulator's first-order law at 100 Hz, each tick from the last one's state (its
    # history: the secant guess)
    ramp = [arm.params({g: 0.40 - 0.10 * math.exp(-0.01 * i / FILL_TAU_S) for g in plus})
            for i in range(1, ticks + 1)]
    target = arm.params({g: 0.305 for g in plus})
    assert move(arm, s, target, keep_previous=False).ok          # warm: everything loaded
    assert statics.predict(arm, every)[1].ok
    def fill():
        state = s
        for p in ramp:
            state = move(arm, state, p)
        assert state.ok
    cold = lambda: move(arm, s, target, keep_previous=False)
    static = lambda: statics.predict(arm, every)
    # (the call, ticks per call, calls): each call timed, the median per tick
    calls = {"tick": (fill, ticks, FILLS if ticks else 0), "cold_tick": (cold, 1, cold_n),
             "static": (static, 1, statics_n)}
    out = {"n": arm.model.n}
    for name, clock in (("cpu", time.thread_time), ("wall", time.perf_counter)):
        if name not in clocks:
            continue
        for what, (f, per, k) in calls.items():
            ts = []
            for _ in range(k):
                t = clock(); f(); ts.append(clock() - t)
            if ts:
                out[f"{what}_{name}_s"] = statistics.median(ts) / per
    if not clocks:              # counted from outside (callgrind): one fill, each call once
        # no collection amid the calls: where a full one falls differs between the process
        # with the calls and the one without, and one is worth many calls of a short run
        gc.collect()
        gc.disable()
        if ticks:
            fill()
        for f, k in ((cold, cold_n), (static, statics_n)):
            for _ in range(k):
                f()
    print(json.dumps(out))
""")


def interpreter_label(python: str) -> str:
    """``<commit> (its own install)`` for a tree's ``.venv/bin/python`` (a report names
    no local path), else the interpreter as given."""
    tree = Path(python).parent.parent.parent          # not resolved: .venv's link
    if (tree / ".git").exists():
        out = subprocess.run(["git", "-C", str(tree), "rev-parse", "--short=7", "HEAD"],
                             capture_output=True, text=True)
        if out.returncode == 0:
            return f"{out.stdout.strip()} (its own install)"
    return python


def bare_interpreter(folder: Path) -> str:
    """An interpreter that sees this one's installed packages but not its editable
    modarm (whose import hook would win over ``PYTHONPATH``): a venv without pip whose
    one ``.pth`` line is this interpreter's site-packages (a path added that way has its
    own ``.pth`` files, the editable hook among them, left unread)."""
    import site
    import venv
    venv.EnvBuilder(with_pip=False).create(folder)
    lib = next((folder / "lib").glob("python*")) / "site-packages" if (folder / "lib").is_dir() \
        else folder / "Lib" / "site-packages"
    (lib / "modarm-deps.pth").write_text("\n".join(site.getsitepackages()) + "\n")
    return str(folder / ("Scripts/python.exe" if os.name == "nt" else "bin/python"))


class Tree:
    """Where a measurement runs: an interpreter, and a source tree put ahead of its
    installed modarm (None: the interpreter's own)."""

    def __init__(self, label: str, python: str, tree: Path | None = None):
        self.label, self.python, self.tree = label, python, tree

    def command(self, folder: Path, k: int, model: str, counts: tuple[int, int, int],
                clocks: str = "cpu,wall") -> tuple[list, dict]:
        """The measuring process: ``counts`` (ticks of the fill, cold ticks, static
        solves), each timed by ``clocks`` ("": each done once, untimed)."""
        env = dict(os.environ, CI="1", PYTHONDONTWRITEBYTECODE="1")
        if self.tree is not None:
            env["PYTHONPATH"] = str(self.tree) + os.pathsep + env.get("PYTHONPATH", "")
        return ([self.python, "-c", SNIPPET, str(folder / f"scaling_{k}.yaml"), model,
                 *map(str, counts), clocks], env)

    def run(self, folder: Path, k: int, model: str, counts: tuple[int, int, int]) -> dict:
        cmd, env = self.command(folder, k, model, counts)
        out = subprocess.run(cmd, env=env, capture_output=True, text=True, cwd=str(folder), timeout=3600)
        if out.returncode != 0:
            raise RuntimeError(f"{self.label} ({k} modules) failed:\n{out.stderr[-2000:]}")
        return json.loads(out.stdout.strip().splitlines()[-1])

    def instructions(self, folder: Path, k: int, model: str, counts: tuple[int, int, int]) -> int:
        """Instructions of the whole process under callgrind, each call made once."""
        cmd, env = self.command(folder, k, model, counts, clocks="")
        env["PYTHONHASHSEED"] = "0"      # the same hashing in both processes: the same work
        out_file = folder / f"callgrind.{k}.{'.'.join(map(str, counts))}.out"
        subprocess.run(["valgrind", "--tool=callgrind", f"--callgrind-out-file={out_file}"] + cmd,
                       env=env, capture_output=True, text=True, cwd=str(folder), timeout=7200)
        for line in out_file.read_text().splitlines():
            if line.startswith(("summary:", "totals:")):
                return int(line.split()[1])
        raise RuntimeError(f"{self.label} ({k} modules): no callgrind summary")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=3, help="alternating rounds of fresh processes")
    ap.add_argument("--ticks", type=int, default=100, help="ticks of the fill (and cold ticks) per process")
    ap.add_argument("--statics", type=int, default=5, help="static solves timed per process")
    ap.add_argument("--model", default="c3", choices=("c3", "3d"))
    ap.add_argument("--sizes", default=",".join(map(str, SIZES)))
    ap.add_argument("--python", action="append", default=[],
                    help="another interpreter (its own install) to measure beside this tree")
    ap.add_argument("--baseline", action="append", default=[], metavar="COMMIT",
                    help="an earlier commit of this repository (git archive), run with this interpreter")
    ap.add_argument("--only", action="store_true", help="leave this tree out")
    ap.add_argument("--clock", default="cpu", choices=("cpu", "wall"),
                    help="the measuring thread's CPU time (default: what a loaded machine's "
                         "neighbours steal is left out) or wall time")
    ap.add_argument("--callgrind", action="store_true",
                    help="count instructions (a process with the calls less one without) instead of timing")
    args = ap.parse_args()
    sizes = [int(s) for s in args.sizes.split(",")]
    trees = [] if args.only else [Tree("this tree", sys.executable)]
    trees += [Tree(interpreter_label(py), py) for py in args.python]
    folder = Path(tempfile.mkdtemp(prefix="modarm-scaling-"))
    if args.baseline:
        sys.path.insert(0, str(Path(__file__).parent))
        from baseline import baseline_tree
        python = bare_interpreter(folder / "venv")
        trees += [Tree(commit, python, baseline_tree(commit)) for commit in args.baseline]
    whats = ("tick", "cold_tick", "static")
    try:
        for k in sizes:
            (folder / f"scaling_{k}.yaml").write_text(arm_yaml(k))
        results = {t.label: {k: {w: [] for w in whats} for k in sizes} for t in trees}
        n_of = {}
        if args.callgrind:
            if shutil.which("valgrind") is None:
                sys.exit("scaling_bench: --callgrind needs valgrind on PATH")
            for t in trees:
                for k in sizes:
                    t.run(folder, k, args.model, (1, 1, 1))     # compiled first: no gcc under valgrind
                    none = t.instructions(folder, k, args.model, (0, 0, 0))
                    for i, (w, count) in enumerate(zip(whats, (args.ticks, args.ticks, args.statics))):
                        counts = tuple(count if j == i else 0 for j in range(3))
                        calls = t.instructions(folder, k, args.model, counts)
                        results[t.label][k][w].append((calls - none) / count)
            unit, factor = "instructions", 1.0
        else:
            for _ in range(args.rounds):
                for k in sizes:
                    for t in trees:        # alternating: a slow phase hits every tree alike
                        r = t.run(folder, k, args.model, (args.ticks, args.ticks, args.statics))
                        for w in whats:
                            results[t.label][k][w].append(r[f"{w}_{args.clock}_s"])
                        n_of[k] = r["n"]
            unit, factor = "ms", 1e3
        how = ("callgrind instructions per call" if args.callgrind else
               f"{args.clock} time, medians of {args.rounds} alternating processes, each the "
               f"median of 5 fills of {args.ticks} ticks (per tick), {args.ticks} cold ticks, {args.statics} static solves")
        print(f"arms of {', '.join(map(str, sizes))} alternating torsion/contraction modules, "
              f"model {args.model}; {how}")
        med = {t.label: {k: {w: statistics.median(results[t.label][k][w]) for w in whats} for k in sizes}
               for t in trees}
        for t in trees:
            print(f"  {t.label}")
            for k in sizes:
                n = f" ({n_of[k]} coordinates)" if k in n_of else ""
                cells = "   ".join(f"{w} {med[t.label][k][w] * factor:11.4g} {unit}" for w in whats)
                print(f"    {k:3d} modules{n:<19} {cells}")
            lo, hi = sizes[0], sizes[-1]
            for w in whats:
                ratio = med[t.label][hi][w] / med[t.label][lo][w]
                bound = TARGETS.get(w)
                judged = ("(no target: a load step without history, as no simulator tick is)"
                          if bound is None else
                          f"(target <= {bound:g}x: {'met' if ratio <= bound else 'MISSED'})")
                print(f"    {w:<9} {hi} / {lo} modules: {ratio:5.2f}x   {judged}")
        if len(trees) > 1:
            first = trees[0].label
            for t in trees[1:]:
                cells = "   ".join(f"{k}: " + " ".join(f"{w} {med[t.label][k][w] / med[first][k][w]:.2f}x"
                                                   for w in whats) for k in sizes)
                print(f"  {t.label} / {first}:   {cells}")
    finally:
        shutil.rmtree(folder, ignore_errors=True)


if __name__ == "__main__":
    main()
