"""Issue 11's property test: damage every file kind modarm reads (arm, sequence,
materials, thread and muscle tables) and give every flag of ``study``, ``arm`` and
``run`` odd values; whatever comes out, the command ends with exit 0, 1 or 2, at most
one line on stderr (plus an optional hint line, each starting ``modarm:``), no
traceback and no warning flood (C-level output of CasADi included), and a file error
names a file and its line.

The commands run in this process (``modarm.cli.main``) with the compile policy ``off`` (a
damaged file may describe a new graph: built, not compiled by gcc).  Examples are drawn
deterministically (``derandomize``) and their number is bounded so that the file takes
about a minute.
"""
from __future__ import annotations

import contextlib
import functools
import io
import os
import re
import shutil
import signal
import sys
import tempfile
import warnings
from pathlib import Path
from unittest import mock

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from modarm.checks import MESSAGE_CHARS
from modarm.cli import main
from yaml_mutations import PAYLOADS, mutated_yaml

ROOT = Path(__file__).resolve().parents[1]
ARM_TEXT = (ROOT / "arms" / "cap_opener.yaml").read_text()
THREAD_TEXT = (ROOT / "modarm" / "data" / "thread_default.csv").read_text()
MUSCLE_TEXT = (ROOT / "docs" / "examples" / "muscle_table.csv").read_text()
MATERIALS_TEXT = (ROOT / "modarm" / "data" / "materials.yaml").read_text().replace(
    "table: thread_default.csv", "table: thread.csv")
MUSCLE_MATERIALS = ("thread: {natural_length_mm: 60, table: thread.csv}\n"
                    "muscle: {model: table, table: muscle.csv}\n")
SEQUENCE_TEXT = """\
arm: arm.yaml
description: three short steps
initial: {V2: on}
settle_s: 0.1
steps:
  - name: cycle
    repeat: 2
    steps:
      - {name: twist, duration_s: 0.1, valves: {V1: on, V2: off}}
      - {name: back, duration_s: 0.1, valves: {V1: off, V2: on}}
  - {name: grip, duration_s: 0.1, valves: {hand.grip: on}}
"""

SETTINGS = settings(max_examples=int(os.environ.get("MODARM_PROPERTY_EXAMPLES", "30")),
                    deadline=None, derandomize=True, database=None,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                                           HealthCheck.filter_too_much])
#: a file's error names some file and its line: ``path:12: field: ...``
FILE_LINE = re.compile(r"^modarm: \S+:\d+: ")


@pytest.fixture(scope="module")
def workdir():
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        (folder / "out").mkdir()
        yield folder


@pytest.fixture(scope="module", autouse=True)
def interpreted():
    """The process's engine options with the compile policy ``off`` while these run (the
    CLI takes the process's defaults, read once: they are what is replaced here)."""
    from modarm.physics.engine import options
    real = options.defaults
    off = real().replace(compile="off")
    options.defaults = lambda: off
    yield
    options.defaults = real


def write_inputs(folder: Path, **texts: str) -> None:
    """The valid set of files, with the given ones replaced, in an emptied folder (what
    one example writes must not be another's input)."""
    for child in folder.iterdir():
        shutil.rmtree(child) if child.is_dir() else child.unlink()
    (folder / "out").mkdir()
    files = {"arm.yaml": ARM_TEXT, "seq.yaml": SEQUENCE_TEXT, "materials.yaml": MATERIALS_TEXT,
             "muscle_materials.yaml": MUSCLE_MATERIALS, "thread.csv": THREAD_TEXT,
             "muscle.csv": MUSCLE_TEXT}
    files.update({k.replace("_", ".", 1) if k.endswith(("_yaml", "_csv")) else k: v
                  for k, v in texts.items()})
    for name, text in files.items():
        (folder / name).write_text(text, encoding="utf-8")


@contextlib.contextmanager
def captured():
    """stdout and stderr of the command, Python's and the C libraries' (fd 2) alike, and
    every warning raised."""
    out, err = io.StringIO(), io.StringIO()
    sys.stderr.flush()
    saved = os.dup(2)
    with tempfile.TemporaryFile() as c_err, warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        os.dup2(c_err.fileno(), 2)
        result: dict = {}
        try:
            with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
                yield result
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            c_err.seek(0)
            result["err"] = err.getvalue() + c_err.read().decode("utf-8", "replace")
            result["out"] = out.getvalue()
            result["warnings"] = [str(w.message) for w in caught]


def run_cli(argv: list[str], folder: Path) -> tuple[int, str]:
    cwd = os.getcwd()
    os.chdir(folder)
    try:
        with captured() as res:
            status = main(argv)
    finally:
        os.chdir(cwd)
    err = res["err"]
    assert status in (0, 1, 2), (argv, status, err)
    lines = err.strip().splitlines()
    assert len(lines) <= 2, (argv, err)
    assert all(ln.startswith("modarm: ") for ln in lines), (argv, err)
    assert "Traceback" not in err, (argv, err)
    assert all(len(ln) <= len("modarm: ") + MESSAGE_CHARS for ln in lines), (argv, err)
    assert not res["warnings"], (argv, res["warnings"])
    return status, lines[0] if lines else ""


def check_file_error(status: int, line: str, argv) -> None:
    """Bad input names a file and its line, or the flag; a file that is not there has no
    line to point at."""
    if status == 2:
        assert (FILE_LINE.search(line) or re.match(r"modarm: --[a-z-]+: ", line)
                or re.match(r"modarm: \S+: cannot read file: ", line)), (argv, line)


# ---------------------------------------------------------------- damaged files
def csv_mutations(text: str) -> st.SearchStrategy[str]:
    """A table with 1-3 edits: a cell replaced, a row deleted, duplicated or cut short."""
    cells = st.sampled_from(["", "x", "-1", "0", "1e300", "-1e300", "nan", "inf", "1.5", "999",
                             "loading", "unloading", "0.4", "\t", '"', ",,"])

    def edit(lines: list[str], op: str, where: int, cell: str) -> list[str]:
        i = where % len(lines)
        row = lines[i].split(",")
        if op == "cell":
            row[where % len(row)] = cell
            lines[i] = ",".join(row)
        elif op == "delete":
            del lines[i]
        elif op == "duplicate":
            lines.insert(i, lines[i])
        elif op == "short":
            lines[i] = ",".join(row[:-1])
        return lines or [""]

    ops = st.tuples(st.sampled_from(["cell", "cell", "delete", "duplicate", "short"]),
                    st.integers(0, 1 << 16), cells)

    def apply(edits):
        lines = text.splitlines()
        for op, where, cell in edits:
            lines = edit(lines, op, where, cell)
        return "\n".join(lines) + "\n"
    return st.lists(ops, min_size=1, max_size=3).map(apply)


def damaged(strategy, name: str, argv: list, fraction: int = 1):
    """A property test: the input file ``name`` (a :func:`write_inputs` keyword) drawn
    from ``strategy``, the command ``argv`` run on it, its error checked.  ``fraction``
    divides the example count (the study-driven ones cost more per example)."""
    @pytest.mark.slow
    @settings(SETTINGS, max_examples=max(SETTINGS.max_examples // fraction, 5))
    @given(text=strategy)
    def test(workdir, text):
        write_inputs(workdir, **{name: text})
        check_file_error(*run_cli(argv, workdir), argv)
    return test


STUDY = ["study", "--materials", "materials.yaml", "--no-stability", "--quiet"]
test_a_damaged_arm_file = damaged(
    mutated_yaml(ARM_TEXT), "arm_yaml",
    ["arm", "arm.yaml", "--no-stability", "--pressure", "torsion_1.twist+=0.2"])
test_a_damaged_sequence_file = damaged(
    mutated_yaml(SEQUENCE_TEXT), "seq_yaml", ["run", "seq.yaml", "--quiet", "--json", "out/run.json"])
test_a_damaged_materials_file = damaged(mutated_yaml(MATERIALS_TEXT), "materials_yaml", STUDY, 3)
test_a_damaged_thread_table = damaged(csv_mutations(THREAD_TEXT), "thread_csv", STUDY, 3)
test_a_damaged_muscle_table = damaged(
    csv_mutations(MUSCLE_TEXT), "muscle_csv",
    ["study", "--materials", "muscle_materials.yaml", "--no-stability", "--quiet"], 3)


# ---------------------------------------------------------------- every flag
VALUES = ("0", "-1", "1", "0.05", "0.4", "9", "130", "1e300", "-1e300", "1e-300", "nan", "inf",
          "abc", "", "out", "out/x.json", "missing/x.json", "/proc/modarm-x", "k" * 5000,
          "torsion_1.twist+=0.2", "torsion_1.twist+=nan", "nope=0.1", "1,2,3", "3d", "c3",
          "sim", "serial", "hanging", "horizontal", "(A11 A21, A12 C22)", "materials.yaml",
          "rerun+http://127.0.0.1:1/proxy", "/nonexistent/tty", "firmata", "modarm",
          *(p for p in PAYLOADS if p.strip() and "\x00" not in p))
#: every flag of the three commands a user runs most; switches have no value
FLAGS = {
    "study": {"--json": True, "--csv": True, "--plots": True, "--materials": True,
              "--strut-length": True, "--contact-mm": True, "--pmax": True, "--dp": True,
              "--arrangement": True, "--quiet": False},
    "arm": {"--pressure": True, "--torque": True, "--force": True, "--model": True,
            "--mounting": True, "--hold-axis": False, "--no-gravity": False, "--json": True,
            "--rrd": True},
    "run": {"--backend": True, "--realtime": False, "--fast": False, "--rrd": True,
            "--spawn": False, "--connect": True, "--json": True, "--port": True,
            "--protocol": True, "--baud": True, "--tick-hz": True, "--model": True,
            "--plots": True},
}
#: what keeps an example short: the study without its 3D check, a run quiet
BASE = {"study": ["study", "--no-stability"], "arm": ["arm", "arm.yaml", "--no-stability"],
        "run": ["run", "seq.yaml", "--quiet"]}


@st.composite
def command_lines(draw):
    command = draw(st.sampled_from(sorted(FLAGS)))
    flags = draw(st.lists(st.sampled_from(sorted(FLAGS[command])), min_size=1, max_size=3,
                          unique=True))
    argv = list(BASE[command])
    for flag in flags:
        if FLAGS[command][flag]:
            value = draw(st.sampled_from(VALUES))
            argv.append(f"{flag}={value}")   # `=`: a value may start with '-'
        else:
            argv.append(flag)
    return argv


@pytest.mark.slow
@settings(SETTINGS, max_examples=2 * SETTINGS.max_examples)
@given(argv=command_lines())
def test_every_flag_with_odd_values(workdir, argv):
    write_inputs(workdir)
    if "--dp=1e-300" in argv or ("--realtime" in argv and "--backend=serial" not in argv):
        argv = [a for a in argv if a != "--realtime"]   # real time is covered elsewhere
    run_cli(argv, workdir)    # the files are valid: any refusal is the flags'


# ---------------------------------------------------------------- the other commands
#: a recording (5 frames, generic CSV), calibration points, a one-design sweep
OPT_NAME = "(A11 A21, A12 C22)"
POINTS_TEXT = "pressure_mpa,psi_deg,height_ratio\n0.1,10,0.99\n0.2,20,0.98\n"
SPEC_TEXT = f'axes:\n  muscle.r0_mm: [1.4]\narrangements: ["{OPT_NAME}"]\n'


@functools.cache
def recording_text() -> str:
    """5 frames of the torsion module from 0 to 0.2 MPa and back, as a generic CSV."""
    from modarm.config.materials import load_materials
    from modarm.experiments.module import measured_module
    from modarm.experiments.recording import write_generic_csv
    from modarm.experiments.synthetic import make_recording, up_and_down
    from modarm.physics.arrangements import lookup
    module = measured_module(lookup(OPT_NAME), load_materials(None))
    with tempfile.TemporaryDirectory() as tmp:
        write_generic_csv(make_recording(module, up_and_down(0.2, 0.1, 1), seed=7).recording,
                          Path(tmp) / "rec.csv")
        return (Path(tmp) / "rec.csv").read_text()


def write_all_inputs(folder: Path, **texts: str) -> None:
    """:func:`write_inputs` and the other commands' files: rec.csv, points.csv, spec.yaml."""
    files = {"rec_csv": recording_text(), "points_csv": POINTS_TEXT, "spec_yaml": SPEC_TEXT}
    files.update(texts)
    write_inputs(folder, **files)


#: the command's file (FILE, DATA, SPEC.yaml, ARM.yaml) replaced, or a stray word
POSITIONAL = "POSITIONAL"
OTHER_FLAGS = {
    "mocap": {"--format": True, "--mapping": True, "--marker-offset-mm": True,
              "--strut-length": True, "--units": True, "--reference-frame": True,
              "--min-markers": True, "--arrangement": True, "--materials": True, "--json": True,
              "--csv": True, "--plots": True, "--rrd": True, "--quiet": False, POSITIONAL: True},
    "calibrate": {"--arrangement": True, "--fit": True, "--materials": True,
                  "--strut-length": True, "--out": True, "--json": True, "--plots": True,
                  "--quiet": False, POSITIONAL: True},
    "explore": {"--workers": True, "--scheduler": True, "--scheduler-timeout": True,
                "--out": True, "--resume": False, "--limit": True, "--batch": True,
                "--csv": True, "--json": True, "--plots": True, "--quiet": False,
                POSITIONAL: True},
    "inverse": {"--target": True, "--torque": True, "--force": True, "--model": True,
                "--use": True, "--fix": True, "--proportional": False, "--tolerance-deg": True,
                "--tolerance-mm": True, "--json": True, POSITIONAL: True},
    "emulate": {"--protocol": True, "--drop": True, "--corrupt": True, "--delay-ms": True,
                "--disconnect-after": True, "--record": True, POSITIONAL: True},
    "ports": {POSITIONAL: True, "--zz-unknown": True, "--quiet": False},
}
#: valid command lines that are quick: the one-design sweep in this process, a rotation the
#: cap opener reaches
OTHER_BASE = {
    "mocap": ["mocap", "rec.csv", "--quiet"],
    "calibrate": ["calibrate", "points.csv", f"--arrangement={OPT_NAME}", "--fit=thread.scale",
                  "--quiet"],
    "explore": ["explore", "spec.yaml", "--workers=1", "--limit=1", "--quiet",
                "--out=out/r.parquet"],
    "inverse": ["inverse", "arm.yaml", "--target=tip.rotation_deg=3"],
    "emulate": ["emulate"],
    "ports": ["ports"],
}
#: values that mean something to one command
OTHER_VALUES = {
    "mocap": ("csv", "motive", "c3d", "auto", "m", "mm", "rec.csv", "points.csv", "seq.yaml",
              "12", "6", "5", "23.5", OPT_NAME, "thread.csv"),
    "calibrate": ("thread.scale", "muscle.k", "thread.scale,muscle.k", "thread.nope", "muscle",
                  "points.csv", "rec.csv", "out/fitted.yaml", OPT_NAME, "muscle_materials.yaml"),
    "explore": ("1", "2", "tcp://", "tcp://host", "spec.yaml", "out/r.csv", "out/r.parquet"),
    "inverse": ("tip.rotation_deg=nan", "tip.rotation_deg=1e300", "tip.position_mm=1,2",
                "tip.position_mm=0,0,100", "tip.nope=1", "rotation_deg=3", "V1", "V9",
                "V1=on", "V1=off", "V1=0.2", "V1=-0.2", "V1=nan", "V2=maybe", "hand.grip",
                "torsion_1.twist", "torsion_1.twist=on", "=on", "c3", "3d"),
    "emulate": ("firmata", "modarm", "3", "1e3", "2.5", "out/timeline.json"),
    "ports": (),
}


def other_command_lines(command: str) -> st.SearchStrategy[list[str]]:
    flags_of = OTHER_FLAGS[command]
    values = st.sampled_from(VALUES + OTHER_VALUES[command])

    @st.composite
    def lines(draw):
        argv = list(OTHER_BASE[command])
        for flag in draw(st.lists(st.sampled_from(sorted(flags_of)), min_size=1, max_size=3,
                                  unique=True)):
            if flag == POSITIONAL and command in ("ports", "emulate"):
                argv.append(draw(values))        # a stray word: they take none
            elif flag == POSITIONAL:
                argv[1] = draw(values)           # the command's file: missing, a folder, ...
            elif flags_of[flag]:
                argv.append(f"{flag}={draw(values)}")
            else:
                argv.append(flag)
        return argv
    return lines()


def other_settings(n: int):
    return settings(SETTINGS, max_examples=max(SETTINGS.max_examples * n // 30, 3))


@pytest.mark.slow
@pytest.mark.parametrize("command, examples", [
    ("mocap", 20), ("calibrate", 15), ("explore", 12), ("inverse", 12),
    ("ports", 5),                    # ports takes no flag: stray arguments only
])
def test_every_flag_of_the_other_commands(workdir, command, examples):
    @other_settings(examples)
    @given(argv=other_command_lines(command))
    def check(argv):
        write_all_inputs(workdir)
        run_cli(argv, workdir)
    check()


@contextlib.contextmanager
def emulator_stops_at_once():
    """``modarm emulate`` with a device whose loop ends as if Ctrl-C came at once: every
    flag is read and the emulator made (a pseudo-terminal, then stopped), never run; the
    signal handlers it sets are put back."""
    from modarm.hw.emulator import DeviceEmulator

    def interrupted(self):
        raise KeyboardInterrupt
    handlers = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        with mock.patch.object(DeviceEmulator, "run", interrupted):
            yield
    finally:
        for s, h in handlers.items():
            signal.signal(s, h)


#: what ``modarm emulate`` tells on stderr when it runs (not errors)
EMULATOR_NOTES = re.compile(r"^(emulating a \S+ valve bank; Ctrl-C to stop|wrote .*)$")


@pytest.mark.slow
@other_settings(20)
@given(argv=other_command_lines("emulate"))
def test_every_emulate_flag(workdir, argv):
    write_all_inputs(workdir)
    cwd = os.getcwd()
    os.chdir(workdir)
    try:
        with emulator_stops_at_once(), captured() as res:
            status = main(argv)
    finally:
        os.chdir(cwd)
    err = "\n".join(ln for ln in res["err"].strip().splitlines()
                    if not (status == 0 and EMULATOR_NOTES.match(ln)))
    assert status in (0, 1, 2), (argv, status, err)
    lines = err.splitlines()
    assert len(lines) <= 2 and all(ln.startswith("modarm: ") for ln in lines), (argv, err)
    assert "Traceback" not in err and not res["warnings"], (argv, err, res["warnings"])


#: ``--out`` values demo cannot use: a file, a folder under a file, a name too long, a
#: folder that cannot be made (a good value would run the whole demo)
BAD_DEMO_OUT = ("arm.yaml", "arm.yaml/sub", "k" * 5000, "out/" + "k" * 300, "/proc/modarm-x",
                "/proc/modarm-x/y")   # no NUL: a command line cannot hold one


@pytest.mark.slow
@pytest.mark.parametrize("out", BAD_DEMO_OUT, ids=range(len(BAD_DEMO_OUT)))
def test_demo_with_an_out_it_cannot_use(workdir, out):
    write_all_inputs(workdir)
    status, line = run_cli(["demo", f"--out={out}"], workdir)
    assert status == 2 and re.match(r"modarm: --out: ", line), line
