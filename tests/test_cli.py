"""The `modarm` command: outputs of the study and one-line errors with exit status 2."""
from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from modarm.cli import main


def run(capsys, *argv):
    status = main(list(argv))
    out, err = capsys.readouterr()
    return status, out, err


def test_study_json_csv_interface(tmp_path, capsys):
    status, out, _ = run(capsys, "study", "--json", str(tmp_path / "s.json"), "--csv", str(tmp_path / "s.csv"))
    assert status == 0
    assert "optimum (|psi| > 30 deg, smallest height change): (A11 A21, A12 C22) and its mirror (A11 B21, A12 A22)" in out
    data = json.loads((tmp_path / "s.json").read_text())
    assert set(data["rest"]) >= {"r1_mm", "theta1_deg", "phi1_deg", "r2_mm", "theta2_deg", "phi2_deg",
                                 "h_mm", "psi_deg", "min_strut_distance_mm"}
    assert len(data["arrangements"]) == 27
    a = data["arrangements"][0]
    assert set(a) >= {"name", "mirror", "self_mirror", "degenerate", "points", "end"}
    assert set(a["points"][0]) == {"pressure_mpa", "psi_deg", "height_ratio", "min_strut_distance_mm",
                                   "stable_3d", "min_eigenvalue_3d", "min_asymmetric_3d"}
    assert set(a["end"]) >= {"reason", "pressure_mpa", "psi_deg", "height_ratio"}
    assert data["optimum"] == {"positive": "(A11 A21, A12 C22)", "negative": "(A11 B21, A12 A22)"}
    assert {e["end"]["reason"] for e in data["arrangements"]} <= {"full", "contact", "snap", "degenerate"}
    header = (tmp_path / "s.csv").read_text().splitlines()[0]
    assert header.startswith("name,mirror,self_mirror,degenerate,pressure_mpa,psi_deg")


def test_study_options_change_the_physics(capsys):
    status, out, _ = run(capsys, "study", "--pmax", "0.2", "--dp", "0.1",
                         "--arrangement", "(A_1^1 A_2^1, A_1^2 C_2^2)")
    assert status == 0
    row = next(line for line in out.splitlines() if line.startswith("(A11 A21, A12 C22)"))
    assert "full" in row and "0.2000" in row


@pytest.mark.parametrize("argv,message", [
    (["study", "--strut-length", "-130"], "modarm: --strut-length: must be > 0 mm, got -130"),
    (["study", "--strut-length", "abc"], "modarm: --strut-length: expected a number, got 'abc'"),
    (["study", "--pmax", "0"], "modarm: --pmax: must be > 0 MPa, got 0"),
    (["study", "--dp", "0.5"], "modarm: --dp: must not exceed p_max (0.4 MPa), got 0.5"),
    (["study", "--contact-mm", "40"], "modarm: --contact-mm: must be below the rest strut distance L/4 = 32.5 mm "
                                        "(struts of 130 mm), got 40"),
    (["study", "--arrangement", "(A11 A21, A12 X22)"],
     "modarm: --arrangement: cannot read '(A11 A21, A12 X22)' as an arrangement"),
    (["study", "--arrangement", "(A11 B11, A12 C22)"],
     "modarm: --arrangement: '(A11 B11, A12 C22)' is not one of the 27 arrangements"),
])
def test_bad_command_line_is_one_line_exit_2(capsys, argv, message):
    status, out, err = run(capsys, *argv)
    assert status == 2
    assert err.startswith(message), err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err


def write(path, text):
    path.write_text(text)
    return str(path)


def test_malformed_materials_file(tmp_path, capsys):
    bad = write(tmp_path / "m.yaml", "thread:\n  natural_length_mm: sixty\n  table: default\nmuscle: {model: tondu_lopez}\n")
    status, _, err = run(capsys, "study", "--materials", bad)
    assert status == 2
    assert err.strip() == f"modarm: {bad}:2: thread.natural_length_mm: expected a number, got 'sixty'"


def test_non_monotone_and_short_thread_tables(tmp_path, capsys):
    rows = ["normalised_length,load_n,branch"] + [f"{1 + 0.1 * k:.1f},{k * 1.0:.1f},loading" for k in range(8)]
    rows[5] = "1.4,2.0,loading"            # load falls from 3.0 to 2.0 N
    table = write(tmp_path / "t.csv", "\n".join(rows) + "\n")
    mats = write(tmp_path / "m.yaml", "thread:\n  natural_length_mm: 60\n  table: t.csv\nmuscle: {model: tondu_lopez}\n")
    status, _, err = run(capsys, "study", "--materials", mats)
    assert status == 2
    assert re.match(rf"modarm: {re.escape(table)}:6: load_n: not monotone: load falls from 3.00 to 2.00 N", err), err
    write(tmp_path / "t.csv", "normalised_length,load_n,branch\n1.0,0,loading\n1.2,1,loading\n1.4,2,loading\n")
    status, _, err = run(capsys, "study", "--materials", mats)
    assert status == 2
    assert f"{table}:4: load_n: too few points in branch 'loading' (3; need at least 5)" in err


def test_run_with_a_bad_sequence_is_one_line(tmp_path, capsys):
    seq = write(tmp_path / "s.yaml", "arm: ../nowhere.yaml\nsteps: []\n")
    status, _, err = run(capsys, "run", seq)
    assert status == 2 and len(err.strip().splitlines()) == 1 and "Traceback" not in err


def test_an_unwritable_output_is_one_line(capsys):
    status, _, err = run(capsys, "study", "--plots", "/dev/null/figures")
    assert status == 2 and err.strip() == ("modarm: --plots: folder '/dev/null' is not a folder "
                                           "(for /dev/null/figures)")


def test_a_controller_that_never_answers_is_reported_without_alarm(capsys):
    """No handshake, nothing energised: say so rather than 'valves may be energised'."""
    seq = str(Path(__file__).resolve().parents[1] / "sequences" / "cap_opening.yaml")
    status, _, err = run(capsys, "run", seq, "--backend", "serial",
                         "--port", "loop://", "--protocol", "modarm")
    assert status == 1
    assert err.strip().endswith("controller did not acknowledge HELLO (seq 0) after 4 attempts of "
                                "50 ms each (last: timeout); check the cable, the baud rate and the "
                                "controller firmware; no valve was energised"), err


@pytest.mark.skipif(not Path("/proc/self/task").is_dir(), reason="counts threads in /proc")
@pytest.mark.parametrize("preset, threads", [(None, 1), ("2", 2)])
def test_the_command_starts_no_blas_threads_unless_told(preset, threads, tmp_path):
    """numpy's OpenBLAS starts a thread per core as it loads (they spin between calls):
    the command loads it with one, and a user's own OPENBLAS_NUM_THREADS stands."""
    import os
    import subprocess
    import sys
    env = {k: v for k, v in os.environ.items() if k != "OPENBLAS_NUM_THREADS"}
    if preset is not None:
        env["OPENBLAS_NUM_THREADS"] = preset
    code = ("import os, sys\nfrom modarm.cli import main\nassert main(['list']) == 0\n"
            "import numpy\nprint(len(os.listdir('/proc/self/task')), file=sys.stderr)\n")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                         cwd=str(tmp_path), timeout=120)
    assert out.returncode == 0, out.stderr
    if (os.cpu_count() or 1) < 2 and preset is not None:
        return                  # one core: OpenBLAS starts no second thread either way
    assert int(out.stderr.strip().splitlines()[-1]) == threads
