"""Issue 11's property test: damage every file kind modarm reads (arm, sequence,
materials, thread and muscle tables) and give every flag of ``study``, ``arm`` and
``run`` odd values; whatever comes out, the command ends with exit 0, 1 or 2, at most
one line on stderr (plus an optional hint line, each starting ``modarm:``), no
traceback and no warning flood (C-level output of CasADi included), and a file error
names a file and its line.

The commands run in this process (``modarm.cli.main``) with ``MODARM_JIT=0`` (a damaged
file may describe a new graph: built, not compiled by gcc).  Examples are drawn
deterministically (``derandomize``) and their number is bounded so that the file takes
about a minute.
"""
from __future__ import annotations

import contextlib
import io
import os
import re
import shutil
import sys
import tempfile
import warnings
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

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
    old = os.environ.get("MODARM_JIT")
    os.environ["MODARM_JIT"] = "0"
    yield
    if old is None:
        os.environ.pop("MODARM_JIT", None)
    else:
        os.environ["MODARM_JIT"] = old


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


@pytest.mark.slow
@SETTINGS
@given(text=mutated_yaml(ARM_TEXT))
def test_a_damaged_arm_file(workdir, text):
    write_inputs(workdir, arm_yaml=text)
    argv = ["arm", "arm.yaml", "--no-stability", "--pressure", "torsion_1.twist+=0.2"]
    check_file_error(*run_cli(argv, workdir), argv)


@pytest.mark.slow
@SETTINGS
@given(text=mutated_yaml(SEQUENCE_TEXT))
def test_a_damaged_sequence_file(workdir, text):
    write_inputs(workdir, seq_yaml=text)
    argv = ["run", "seq.yaml", "--quiet", "--json", "out/run.json"]
    check_file_error(*run_cli(argv, workdir), argv)


@pytest.mark.slow
@settings(SETTINGS, max_examples=max(SETTINGS.max_examples // 3, 5))
@given(text=mutated_yaml(MATERIALS_TEXT))
def test_a_damaged_materials_file(workdir, text):
    write_inputs(workdir, materials_yaml=text)
    argv = ["study", "--materials", "materials.yaml", "--no-stability", "--quiet"]
    check_file_error(*run_cli(argv, workdir), argv)


@pytest.mark.slow
@settings(SETTINGS, max_examples=max(SETTINGS.max_examples // 3, 5))
@given(text=csv_mutations(THREAD_TEXT))
def test_a_damaged_thread_table(workdir, text):
    write_inputs(workdir, thread_csv=text)
    argv = ["study", "--materials", "materials.yaml", "--no-stability", "--quiet"]
    check_file_error(*run_cli(argv, workdir), argv)


@pytest.mark.slow
@settings(SETTINGS, max_examples=max(SETTINGS.max_examples // 3, 5))
@given(text=csv_mutations(MUSCLE_TEXT))
def test_a_damaged_muscle_table(workdir, text):
    write_inputs(workdir, muscle_csv=text)
    argv = ["study", "--materials", "muscle_materials.yaml", "--no-stability", "--quiet"]
    check_file_error(*run_cli(argv, workdir), argv)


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
