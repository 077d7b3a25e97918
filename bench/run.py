"""``make bench``: today's modarm against an earlier commit built beside it; writes docs/speed.md.

    make bench                          # against HEAD~1 (on main: main before the last merge)
    make bench BASE=1c72b79             # against a given commit
    make bench BASE_TREE=/path/to/tree  # against a checked-out tree (its .venv, built if absent)
    make bench QUICK=1                  # one round of the quick benchmarks: a smoke test
    make bench ROUNDS=7                 # more alternating rounds (default 5)

    .venv/bin/python bench/run.py [--base REV | --base-tree DIR] [--rounds N] [--quick]
                                  [--only NAME ...] [--out docs/speed.md] [--legacy]

The base commit is checked out as a git worktree in ``build/bench-base/<commit>`` with its
own ``.venv`` (``pip install -e .``), built once and reused.  Every measurement is a fresh
process of one tree's installed ``modarm``: after one warm-up process per tree (compiled
energies loaded or built, files cached), the two trees alternate, A B A B, for ``--rounds``
rounds, and the page reports each benchmark's medians and their ratio, with the machine it
ran on.  Absolute figures vary about 2x between machines of the same kind and from one
minute to the next on a shared one: judge by the ratios, measured in the same run.

Two kinds of benchmark, each a table below that is easy to extend:

* ``PROBES``: one ``modarm`` command, timed here.  Its figure is the process's wall time
  or, for ``modarm run``, the run log's real-time factor (``run_s / wall_s``: simulated
  seconds per wall second, the same definition in every commit since the run log has had
  it).  The outcome (cap removal time and per-cycle tip rotation, or the study's branch
  ends) is compared between the trees, to 1e-9 (relative; absolute for values below 1).
* ``SCRIPTS``: a script in bench/ that alternates interpreters itself when given
  ``--python BASE_PYTHON`` (e.g. ``scaling_bench.py``); its report is copied into the page.
  A script that is not present is listed as such.

``--legacy`` runs the older scripts (``LEGACY``) one after another, as this file did
before, printing their reports (they compare against the commits they name themselves).
Benchmarks report; they never fail the run (exit status 0 unless a tree cannot be built).
"""
from __future__ import annotations

import argparse
import datetime as dt
import json
import math
import os
import platform
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent

#: the commit issue 22's targets are stated against
TARGET_BASE = "1c72b79"

CAP_ARM = "{tree}/arms/cap_opener.yaml"
CAP_SEQ = "{tree}/sequences/cap_opening.yaml"


def _run_outcome(tmp: Path) -> list[float]:
    """What a cap opening's run log says happened: removal time, rotation per cycle."""
    log = json.loads((tmp / "run.json").read_text())
    cap = log.get("cap") or {}
    return ([float(cap.get("removed_at_s") or math.nan), float(cap.get("rotation_deg") or math.nan)]
            + [float(c["tip_rotation_deg"]) for c in log.get("cycles", [])])


def _run_realtime(tmp: Path) -> float:
    log = json.loads((tmp / "run.json").read_text())
    return float(log["run_s"]) / float(log["wall_s"])


def _study_outcome(tmp: Path) -> list[float]:
    """Each arrangement's branch end: pressure, ψ and height ratio."""
    data = json.loads((tmp / "study.json").read_text())
    out: list[float] = []
    for a in sorted(data["arrangements"], key=lambda a: a["name"]):
        end = a["end"]
        out += [float(end.get(k) if end.get(k) is not None else math.nan)
                for k in ("pressure_mpa", "psi_deg", "height_ratio")]
    return out


def _arm_outcome(tmp: Path) -> list[float]:
    data = json.loads((tmp / "arm.json").read_text())
    return [float(data["tip"]["rotation_deg"])] + [float(m["psi_deg"]) for m in data["modules"]]


@dataclass(frozen=True)
class Probe:
    """One ``modarm`` command measured in fresh processes of both trees."""
    name: str
    argv: tuple[str, ...]             # after ``modarm``; {tree} and {tmp} are filled in
    unit: str                         # "s" (process wall) or "x real time" (the run log's)
    figure: Callable[[Path], float] | None = None   # None: the process's wall time
    outcome: Callable[[Path], list[float]] | None = None
    quick: bool = True                # part of QUICK=1
    target: str = ""                  # issue 22's bound, stated against 1c72b79

    @property
    def higher_is_better(self) -> bool:
        return self.figure is not None


PROBES: tuple[Probe, ...] = (
    Probe("modarm study (whole command)", ("study", "--quiet", "--json", "{tmp}/study.json"),
          "s", outcome=_study_outcome, target="<= 0.6x"),
    Probe("cap opening, C3, no recording",
          ("run", CAP_ARM, CAP_SEQ, "--fast", "--quiet", "--json", "{tmp}/run.json"),
          "x real time", _run_realtime, _run_outcome, target=">= 2x"),
    Probe("cap opening, C3, writing the .rrd",
          ("run", CAP_ARM, CAP_SEQ, "--fast", "--quiet", "--json", "{tmp}/run.json",
           "--rrd", "{tmp}/run.rrd"),
          "x real time", _run_realtime, _run_outcome, target=">= 2x"),
    Probe("dynamic cap opening (--dynamics)",
          ("run", CAP_ARM, CAP_SEQ, "--fast", "--quiet", "--dynamics", "--json", "{tmp}/run.json"),
          "x real time", _run_realtime, _run_outcome, quick=False, target=">= 2x"),
    Probe("cap opening, 3D model (--model 3d)",
          ("run", CAP_ARM, CAP_SEQ, "--fast", "--quiet", "--model", "3d", "--json", "{tmp}/run.json"),
          "x real time", _run_realtime, _run_outcome, quick=False),
    Probe("modarm arm, both torsion modules at 0.4 MPa",
          ("arm", CAP_ARM, "--pressure", "torsion_1.twist+=0.4", "--pressure", "torsion_2.twist+=0.4",
           "--json", "{tmp}/arm.json"),
          "s", outcome=_arm_outcome, quick=False),
)


@dataclass(frozen=True)
class Script:
    """A bench script that alternates today's interpreter with ``--python BASE`` itself."""
    file: str
    title: str
    args: tuple[str, ...] = ()
    quick_args: tuple[str, ...] = ()
    base_args: tuple[str, ...] = ("--python", "{base_python}")


SCRIPTS: tuple[Script, ...] = (
    Script("scaling_bench.py", "Long arms: 8, 16 and 32 modules (tick and static solve)",
           args=("--rounds", "5"), quick_args=("--rounds", "1", "--ticks", "20", "--statics", "2")),
    Script("sink_share.py", "The .rrd's share of a tick, inside one process",
           args=("--rounds", "5", "--pairs", "4"), quick_args=("--rounds", "1", "--pairs", "1")),
    Script("native_share.py", "What the native call bounds: a run with no time outside it",
           args=("--rounds", "5", "--runs", "4"), quick_args=("--rounds", "1", "--runs", "1")),
    Script("study_floor.py", "modarm study against a process that imports numpy",
           args=("--rounds", "11"), quick_args=("--rounds", "1")),
)

#: the scripts ``--legacy`` runs, each against the commits it names itself
LEGACY = ("study_bench.py", "sim_bench.py", "rerun_sink_bench.py", "serial_latency.py",
          "architecture_bench.py", "explore_bench.py", "experiments_bench.py", "full3d_bench.py",
          "inverse_bench.py", "dynamics_bench.py", "native_bench.py")


# ----------------------------------------------------------------------------- trees

@dataclass
class Tree:
    label: str
    path: Path
    python: Path
    commit: str

    @property
    def modarm(self) -> Path:
        return self.python.parent / "modarm"


def git(*args: str, cwd: Path = ROOT) -> str:
    return subprocess.run(["git", *args], cwd=cwd, check=True, capture_output=True,
                          text=True).stdout.strip()


def describe(path: Path) -> str:
    """``<short sha> <subject>``, and whether the work tree differs from it."""
    try:
        line = git("log", "-1", "--format=%h %s", cwd=path)
        dirty = git("status", "--porcelain", "--untracked-files=no", cwd=path)
    except (subprocess.CalledProcessError, FileNotFoundError):
        return "(not a git tree)"
    return line + (" (with uncommitted changes)" if dirty else "")


def build_venv(tree: Path) -> Path:
    """``tree/.venv`` with ``tree`` installed (editable), built if absent; its python."""
    venv = tree / ".venv"
    py = venv / "bin" / "python"
    stamp = venv / ".installed"
    if stamp.exists() and py.exists():
        return py
    base_python = getattr(sys, "_base_executable", None) or sys.executable
    print(f"building {venv} (once) ...", flush=True)
    if not py.exists():
        subprocess.run([base_python, "-m", "venv", str(venv)], check=True)
    subprocess.run([str(py), "-m", "pip", "install", "--quiet", "-e", str(tree)], check=True)
    bytecode(tree, py)
    stamp.touch()
    return py


def bytecode(tree: Path, python: Path) -> None:
    """The tree's sources compiled to bytecode, as an installed package has them: where
    ``PYTHONDONTWRITEBYTECODE`` is set, a tree edited since its last compile would
    otherwise compile its changed modules in every measured process (tens of ms)."""
    subprocess.run([str(python), "-m", "compileall", "-q", *(str(tree / d) for d in
                    ("modarm", "modules", "tasks") if (tree / d).is_dir())],
                   check=False, stdout=subprocess.DEVNULL)


def base_tree(rev: str | None, tree: str | None) -> Tree:
    if tree:
        path = Path(tree).resolve()
        if not (path / "modarm").is_dir():
            raise SystemExit(f"bench: BASE_TREE {path} has no modarm/ folder")
        return Tree("base", path, build_venv(path), describe(path))
    rev = rev or "HEAD~1"
    try:
        sha = git("rev-parse", "--short=12", f"{rev}^{{commit}}")
    except subprocess.CalledProcessError:
        raise SystemExit(f"bench: BASE={rev} is not a commit of this repository") from None
    path = ROOT / "build" / "bench-base" / sha
    if not (path / "modarm").is_dir():
        path.parent.mkdir(parents=True, exist_ok=True)
        git("worktree", "prune")
        print(f"checking out {rev} ({sha}) in {path} ...", flush=True)
        git("worktree", "add", "--detach", str(path), sha)
    return Tree("base", path, build_venv(path), describe(path))


# ----------------------------------------------------------------------------- measuring

def child_env() -> dict[str, str]:
    """The environment of every measured process.  ``MODARM_COMPILE=wait``: a Function not
    yet compiled is compiled before it is used (in the warm-up), never left interpreted
    for a background compile to finish later; a commit from before that variable compiles
    before use anyway.  Other ``MODARM_*`` settings of the caller pass through."""
    env = dict(os.environ)
    env.update(RERUN_ANALYTICS="false", CI="true", MPLBACKEND="Agg")
    env.setdefault("MODARM_COMPILE", "wait")
    env.pop("PYTHONPATH", None)
    return env


@dataclass
class Sample:
    value: float | None = None       # the figure (None: the process failed)
    wall_s: float = 0.0
    cpu_s: float = 0.0
    outcome: list[float] | None = None
    error: str = ""


def measure(probe: Probe, tree: Tree) -> Sample:
    with tempfile.TemporaryDirectory(prefix="modarm-bench-") as tmp_name:
        tmp = Path(tmp_name)
        argv = [a.format(tree=tree.path, tmp=tmp) for a in probe.argv]
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        t0 = time.perf_counter()
        proc = subprocess.run([str(tree.modarm), *argv], cwd=tmp, env=child_env(),
                              capture_output=True, text=True)
        wall = time.perf_counter() - t0
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
        if proc.returncode != 0:
            last = (proc.stderr.strip().splitlines() or ["no output"])[-1]
            return Sample(None, wall, cpu, None, f"exit {proc.returncode}: {last}")
        value = probe.figure(tmp) if probe.figure else wall
        outcome = probe.outcome(tmp) if probe.outcome else None
        return Sample(value, wall, cpu, outcome)


def same_outcome(a: list[float] | None, b: list[float] | None) -> str:
    if a is None or b is None:
        return "—"
    if len(a) != len(b):
        return f"**no** ({len(a)} against {len(b)} values)"
    worst = 0.0
    for x, y in zip(a, b):
        if math.isnan(x) and math.isnan(y):
            continue
        # relative, and absolute below 1 (a self-mirror arrangement's psi is 0 to rounding)
        worst = max(worst, abs(x - y) / max(abs(x), abs(y), 1.0))
    return "yes" if worst <= 1e-9 else f"**no** (difference up to {worst:.1e}, relative)"


@dataclass
class Result:
    probe: Probe
    samples: dict[str, list[Sample]] = field(default_factory=lambda: {"today": [], "base": []})

    def median(self, label: str, attr: str = "value") -> float | None:
        vals = [getattr(s, attr) for s in self.samples[label] if s.value is not None]
        return statistics.median(vals) if vals else None

    def ratio(self) -> float | None:
        a, b = self.median("today"), self.median("base")
        return a / b if a and b else None


def run_probes(probes: list[Probe], trees: dict[str, Tree], rounds: int) -> list[Result]:
    results = []
    for probe in probes:
        res = Result(probe)
        print(f"\n{probe.name}", flush=True)
        for label, tree in trees.items():          # warm-up: compiles, file caches
            s = measure(probe, tree)
            print(f"  warm-up {label}: {s.error or 'done'}", flush=True)
        for r in range(rounds):
            for label, tree in trees.items():      # A B A B ...
                s = measure(probe, tree)
                res.samples[label].append(s)
                shown = s.error or f"{s.value:.3f} {probe.unit} (CPU {s.cpu_s:.2f} s)"
                print(f"  round {r + 1} {label}: {shown}", flush=True)
        results.append(res)
    return results


def run_script(script: Script, trees: dict[str, Tree], quick: bool) -> str:
    path = HERE / script.file
    if not path.exists():
        return f"(bench/{script.file} is not present in this tree)"
    args = [*(script.quick_args if quick else script.args),
            *(a.format(base_python=trees["base"].python) for a in script.base_args)]
    print(f"\n{script.title}: bench/{script.file} {' '.join(args)}", flush=True)
    proc = subprocess.run([sys.executable, str(path), *args], cwd=ROOT, env=child_env(),
                          capture_output=True, text=True)
    print(proc.stdout, end="", flush=True)
    text = proc.stdout.rstrip()
    if proc.returncode != 0:
        text += f"\n(exit {proc.returncode}: {(proc.stderr.strip().splitlines() or [''])[-1]})"
    return text


# ----------------------------------------------------------------------------- the page

def machine() -> dict[str, str]:
    model = "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.lower().startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    usable = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return {"cpu": model, "cores": f"{os.cpu_count()} ({usable} usable by this process)",
            "os": f"{platform.system()} {platform.release()}",
            "python": platform.python_version()}


def load() -> str:
    try:
        return " / ".join(f"{x:.2f}" for x in os.getloadavg())
    except OSError:
        return "unknown"


def fmt(x: float | None, unit: str) -> str:
    if x is None:
        return "failed"
    return f"{x:.3f} s" if unit == "s" else f"{x:.1f}x"


def rerun_share(results: list[Result], targets_apply: bool) -> list[str]:
    """The .rrd writer's share of a tick from two rows of separate processes: 1 - (real
    time with it) / (without it).  Too coarse to judge by (processes differ by more than
    the share); ``bench/sink_share.py`` measures it inside one process and is judged."""
    by = {r.probe.name: r for r in results}
    plain, rec = by.get(PROBES[1].name), by.get(PROBES[2].name)
    if not plain or not rec:
        return []
    shares = {}
    for label in ("today", "base"):
        a, b = plain.median(label), rec.median(label)
        shares[label] = 1.0 - b / a if a and b else None
    if None in shares.values():
        return []
    t, b = shares["today"], shares["base"]
    ratio = t / b if b > 0 else None
    target = "<= 0.5x: judged by bench/sink_share.py below" if targets_apply else "—"
    return [f"| the .rrd's share of a tick (1 − rows 3 / 2, across processes) | — | {t:.0%} | {b:.0%} "
            f"| {'—' if ratio is None else f'{ratio:.2f}'} | {target} | — |"]


def judged(target: str, ratio: float | None) -> str:
    """``'>= 2x'`` and the ratio: ``'>= 2x: met'`` or ``'>= 2x: not met'``."""
    if not target:
        return "—"
    if ratio is None:
        return f"{target}: not measured"
    op, bound = target.split()
    ok = ratio >= float(bound.rstrip("x")) if op == ">=" else ratio <= float(bound.rstrip("x"))
    return f"{target}: {'met' if ok else '**not met**'}"


def write_page(out: Path, results: list[Result], scripts: list[tuple[Script, str]],
               trees: dict[str, Tree], rounds: int, quick: bool, started: str,
               load0: str) -> None:
    m = machine()
    targets_apply = trees["base"].commit.startswith(TARGET_BASE)
    lines = [
        "# Speed",
        "",
        "Generated by `make bench` (`bench/run.py`); do not edit by hand: run it again.",
        "Each figure is the median of fresh processes alternating between today's tree and",
        "the base commit's, built beside it; judge by the ratios (absolute figures vary about",
        "2x between machines of the same kind, and from minute to minute on a shared one).",
        "",
    ]
    if quick:
        lines += ["**Quick mode (`QUICK=1`): one round of the quick benchmarks, a smoke test "
                  "of the bench, not a measurement to judge by.**", ""]
    lines += [
        "## The run",
        "",
        f"- date (UTC): {started}",
        f"- CPU: {m['cpu']}; cores: {m['cores']}",
        f"- OS: {m['os']}; Python {m['python']}",
        f"- load average (1/5/15 min) at the start: {load0}; at the end: {load()}",
        f"- today: {trees['today'].commit}",
        f"- base: {trees['base'].commit}",
        f"- rounds: {rounds} alternating (A B A B ...), after one warm-up process per tree",
        f"- compile policy: MODARM_COMPILE={child_env()['MODARM_COMPILE']} (the warm-up compiles;"
        " nothing measured runs interpreted while a compile is pending)",
        "",
        "## Commands",
        "",
        "Real time: the run log's simulated seconds per wall second (higher is faster);",
        "s: the whole process's wall time (lower is faster). The ratio is today over base.",
        f"`target`: issue 22's bound on the ratio, judged only against {TARGET_BASE}; same outcome: the",
        "results of both trees agree to 1e-9 (relative; absolute below 1).",
        "",
        "| benchmark | unit | today | base | ratio | target | same outcome |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in results:
        ratio = r.ratio()
        target = judged(r.probe.target, ratio) if targets_apply else "—"
        outcome = same_outcome(
            next((s.outcome for s in r.samples["today"] if s.outcome is not None), None),
            next((s.outcome for s in r.samples["base"] if s.outcome is not None), None))
        lines.append(f"| {r.probe.name} | {r.probe.unit} | {fmt(r.median('today'), r.probe.unit)} "
                     f"| {fmt(r.median('base'), r.probe.unit)} "
                     f"| {'—' if ratio is None else f'{ratio:.2f}'} | {target} "
                     f"| {outcome} |")
    lines += rerun_share(results, targets_apply)
    lines += ["", "CPU time of the same processes (medians, s):", "",
              "| benchmark | today | base | ratio |", "|---|---|---|---|"]
    for r in results:
        a, b = r.median("today", "cpu_s"), r.median("base", "cpu_s")
        lines.append(f"| {r.probe.name} | {a:.2f} | {b:.2f} | {a / b:.2f} |" if a and b
                     else f"| {r.probe.name} | — | — | — |")
    errors = [(r.probe.name, lab, s.error) for r in results for lab, ss in r.samples.items()
              for s in ss if s.error]
    if errors:
        lines += ["", "Failed processes:", ""]
        lines += [f"- {name} ({lab}): {err}" for name, lab, err in errors]
    lines += ["", "Every process's figure, in the order run (today, base, today, ...):", ""]
    for r in results:
        vals = [f"{s.value:.3g}" if s.value is not None else "failed"
                for pair in zip(r.samples["today"], r.samples["base"]) for s in pair]
        lines.append(f"- {r.probe.name} ({r.probe.unit}): {', '.join(vals)}")
    lines += ["", "Each command, as run (in a temporary folder, `{tree}` the tree's root):", ""]
    lines += [f"- {r.probe.name}: `modarm {' '.join(r.probe.argv)}`" for r in results]
    for script, text in scripts:
        lines += ["", f"## {script.title}", "", f"`bench/{script.file}`, its own report:", "",
                  "```", text, "```"]
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text("\n".join(lines) + "\n")
    print(f"\nwrote {out}")


def legacy() -> int:
    status = 0
    for name in LEGACY:
        path = HERE / name
        if not path.exists():
            print(f"\n===== {name}: not present, skipped", flush=True)
            continue
        print(f"\n===== {name} ({sys.executable})", flush=True)
        t0 = time.perf_counter()
        rc = subprocess.call([sys.executable, str(path)], cwd=ROOT)
        print(f"===== {name}: exit {rc}, {time.perf_counter() - t0:.1f} s", flush=True)
        status = status or (rc != 0)
    return int(status)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    src = ap.add_mutually_exclusive_group()
    src.add_argument("--base", metavar="REV", help="the commit to compare with (default HEAD~1)")
    src.add_argument("--base-tree", metavar="DIR", help="a checked-out tree to compare with")
    ap.add_argument("--rounds", type=int, default=None, help="alternating rounds (default 5; quick 1)")
    ap.add_argument("--quick", action="store_true", help="one round of the quick benchmarks")
    ap.add_argument("--only", action="append", default=[], metavar="TEXT",
                    help="only the benchmarks whose name contains TEXT (repeatable)")
    ap.add_argument("--no-scripts", action="store_true", help="skip the SCRIPTS table")
    ap.add_argument("--out", default=str(ROOT / "docs" / "speed.md"), help="the page to write")
    ap.add_argument("--legacy", action="store_true", help="run the older bench scripts instead")
    args = ap.parse_args(argv)
    if args.legacy:
        return legacy()
    rounds = args.rounds or (1 if args.quick else 5)
    started = dt.datetime.now(dt.timezone.utc).strftime("%Y-%m-%d %H:%M")
    load0 = load()
    today = Tree("today", ROOT, Path(sys.executable), describe(ROOT))
    if not today.modarm.exists():
        raise SystemExit(f"bench: no modarm beside {sys.executable}: run it with the venv's python")
    trees = {"today": today, "base": base_tree(args.base, args.base_tree)}
    for tree in trees.values():
        bytecode(tree.path, tree.python)
    print(f"today: {today.commit}\nbase:  {trees['base'].commit} ({trees['base'].path})", flush=True)
    probes = [p for p in PROBES if (p.quick or not args.quick)
              and (not args.only or any(t.lower() in p.name.lower() for t in args.only))]
    results = run_probes(probes, trees, rounds)
    scripts = [] if args.no_scripts or args.only else \
        [(s, run_script(s, trees, args.quick)) for s in SCRIPTS]
    write_page(Path(args.out), results, scripts, trees, rounds, args.quick, started, load0)
    return 0


if __name__ == "__main__":
    sys.exit(main())
