"""Issue 11, "Loses data or lies" and "Hangs, tracebacks, floods": each problem reported,
reproduced here the way a user meets it (the command line, mostly in-process through
``modarm.cli.main``), and the answer it must get: one line on stderr, exit 2 for bad
input before anything runs, exit 1 for a run that failed, never a lost log.
"""
from __future__ import annotations

import json
import shutil
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from modarm import checks
from modarm.cli import main
from modarm.config import loader
from modarm.config import sequence as sequence_module
from modarm.config.sequence import load_sequence
from modarm.errors import ConfigError, HardwareError
from modarm.run.options import RunOptions

ROOT = Path(__file__).resolve().parents[1]
ARM = ROOT / "arms" / "cap_opener.yaml"
CAP = ROOT / "sequences" / "cap_opening.yaml"


def cli(capsys, *argv):
    status = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return status, out, err


def one_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert "Traceback" not in err and lines[0].startswith("modarm: "), err
    return lines[0]


def short_sequence(folder: Path, steps: str = "", **top) -> Path:
    """Two 0.1 s steps on the paper's arm, no task: a run of 0.3 s."""
    head = "".join(f"{k}: {v}\n" for k, v in top.items())
    text = (f"arm: {ARM}\n{head}settle_s: 0.1\nsteps:\n"
            + (steps or "  - {name: twist, duration_s: 0.1, valves: {V1: on}}\n"
                        "  - {name: back, duration_s: 0.1, valves: {V1: off}}\n"))
    path = folder / "short.yaml"
    path.write_text(text)
    return path


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


# ---------------------------------------------------------------- the run log
def test_a_json_log_into_a_folder_is_refused_before_the_run(tmp_path, capsys):
    folder = tmp_path / "logs"
    folder.mkdir()
    status, out, err = cli(capsys, "run", short_sequence(tmp_path), "--json", folder)
    assert status == 2 and out == ""
    assert one_line(err) == f"modarm: --json: '{folder}' is a folder; give a file name"
    assert sorted(tmp_path.iterdir()) == [folder, tmp_path / "short.yaml"]   # no logs.tmp


@pytest.mark.parametrize("option", ["--json", "--rrd"])
def test_outputs_that_cannot_be_written_are_refused_before_the_run(tmp_path, capsys, option):
    seq = short_sequence(tmp_path)
    status, out, err = cli(capsys, "run", seq, option, "/proc/modarm-cannot-write-here")
    assert status == 2 and out == ""
    assert one_line(err).startswith(f"modarm: {option}: cannot write '/proc/modarm-cannot-write-here'")
    status, out, err = cli(capsys, "run", seq, option, tmp_path / "missing" / "x")
    assert status == 2
    assert one_line(err) == (f"modarm: {option}: folder '{tmp_path / 'missing'}' does not exist "
                             f"(for {tmp_path / 'missing' / 'x'})")


def test_arm_rrd_into_a_folder_is_one_line(tmp_path, capsys):
    status, out, err = cli(capsys, "arm", ARM, "--rrd", tmp_path, "--no-stability")
    assert status == 2 and out == ""
    assert one_line(err) == f"modarm: --rrd: '{tmp_path}' is a folder; give a file name"


def test_a_log_whose_folder_vanishes_during_the_run_is_saved_elsewhere(tmp_path, capsys,
                                                                        monkeypatch):
    """The path passed the check before the run; the folder is removed while the run
    goes (a planted fault): exit 1, one line, the log in the temporary folder, whole."""
    from modarm.run import sequencer
    out_dir = tmp_path / "out"
    out_dir.mkdir()
    log_path = out_dir / "run.json"
    real = sequencer.Sequencer._run_plan

    def vanish_then_run(self):
        shutil.rmtree(out_dir)      # the run's lock file (.run.json.lock) is in it
        real(self)
    monkeypatch.setattr(sequencer.Sequencer, "_run_plan", vanish_then_run)
    spare_dir = tmp_path / "spare"
    spare_dir.mkdir()
    monkeypatch.setenv("TMPDIR", str(spare_dir))
    monkeypatch.setattr("tempfile.tempdir", None)
    status, out, err = cli(capsys, "run", short_sequence(tmp_path), "--json", log_path)
    assert status == 1 and out == ""
    line = one_line(err)
    spare = list(spare_dir.glob("modarm-run-*.json"))
    assert len(spare) == 1
    assert line == (f"modarm: the run completed (all valves vented), but could not write the "
                    f"run log to '{log_path}': No such file or directory; saved it as '{spare[0]}'")
    log = json.loads(spare[0].read_text())
    assert [s["name"] for s in log["steps"]] == ["initial", "twist", "back"]
    # the journal had nowhere to go either: the log says so, and was written from memory
    assert [m["text"] for m in log["messages"][-2:]] == [
        "run complete; all valves vented",
        f"the journal '{log_path}.journal' could not be written (removed during the run): "
        f"the log is written from memory"]
    assert not out_dir.exists()


def test_a_log_lost_during_an_aborted_run_is_named_in_the_abort(tmp_path):
    """Abort and lost log together: both in the one message, the log saved."""
    from modarm import api
    from modarm.errors import AbortedRun
    from modarm.run.backend import NullSink

    class Fault(NullSink):
        def step(self, t_s, name, cycle, planned_s):
            if name == "back":
                shutil.rmtree(tmp_path / "out")   # with the run's lock file and journal
                raise RuntimeError("planted fault")

    (tmp_path / "out").mkdir()
    log_path = tmp_path / "out" / "run.json"
    with pytest.raises(AbortedRun) as info:
        api.run_sequence(load_sequence(str(short_sequence(tmp_path))),
                         RunOptions(json_path=str(log_path), progress=False), sinks=[Fault()])
    text = str(info.value)
    assert text.startswith("run aborted at t = 0.200 s in step 'back': RuntimeError: planted "
                           "fault; all valves vented; could not write the run log to ")
    saved = Path(text.rsplit("saved it as '", 1)[1].rstrip("'"))
    assert json.loads(saved.read_text())["aborted"] == "RuntimeError: planted fault"
    saved.unlink()


# ---------------------------------------------------------------- the viewer
def test_connect_to_a_viewer_that_is_not_there_is_exit_1_at_once(tmp_path, capsys):
    port = free_port()
    log = tmp_path / "run.json"
    status, out, err = cli(capsys, "run", short_sequence(tmp_path), "--json", log,
                           "--connect", f"rerun+http://127.0.0.1:{port}/proxy")
    assert status == 1 and out == ""
    assert one_line(err) == (f"modarm: no rerun viewer at 127.0.0.1:{port} (connection refused): "
                             f"start one (`{Path(sys.executable).with_name('rerun')}`) or write "
                             f"a file with --rrd PATH")
    assert not log.exists()      # nothing ran: no log that claims a run


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="DISPLAY is X11/Wayland's")
def test_spawn_without_a_display_is_exit_1_at_once(tmp_path, capsys, monkeypatch):
    for name in ("DISPLAY", "WAYLAND_DISPLAY", "WAYLAND_SOCKET"):
        monkeypatch.delenv(name, raising=False)
    from modarm.run import rerun_sink
    monkeypatch.setattr(rerun_sink, "_listening", lambda host, port, timeout_s: "refused")
    status, out, err = cli(capsys, "run", short_sequence(tmp_path), "--spawn")
    assert status == 1
    assert one_line(err) == ("modarm: cannot start the rerun viewer: no display (DISPLAY and "
                             "WAYLAND_DISPLAY are not set); write the recording with --rrd PATH "
                             "and open it where there is a screen")


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="an X display that is not there")
def test_a_viewer_that_exits_at_start_is_exit_1(monkeypatch):
    """A display that does not answer: the real viewer starts and dies; said in one line."""
    from modarm.run import rerun_sink
    monkeypatch.setenv("DISPLAY", ":97")   # no X server there
    port = free_port()
    with pytest.raises(HardwareError, match=r"^the rerun viewer exited at start: .*(X server|display)"):
        rerun_sink.spawn_viewer(port=port)


@pytest.fixture
def grpc_server():
    """A real rerun gRPC server (the viewer's, without a window) on a free port."""
    port = free_port()
    rerun = Path(sys.executable).with_name("rerun")
    proc = subprocess.Popen([str(rerun), "--serve-grpc", "--port", str(port)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            env={**os.environ, "CI": "1"}, start_new_session=True)
    deadline = time.monotonic() + 20
    while time.monotonic() < deadline:
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                break
        time.sleep(0.05)
    yield proc, f"rerun+http://127.0.0.1:{port}/proxy"
    _kill(proc)


def _kill(proc) -> None:
    """The `rerun` script and the viewer binary it starts: the whole process group."""
    if proc.poll() is None:
        os.killpg(proc.pid, 9)
    proc.wait()


def test_a_viewer_that_goes_away_during_the_run_is_exit_1_and_the_file_is_whole(
        tmp_path, grpc_server):
    from modarm import api
    from modarm.run.backend import NullSink
    proc, url = grpc_server
    assert api.run_sequence(load_sequence(str(short_sequence(tmp_path))),
                            RunOptions(connect=url, progress=False)).aborted is None   # there: streamed, exit 0

    class KillViewer(NullSink):
        def step(self, t_s, name, cycle, planned_s):
            if name == "back":
                _kill(proc)

    rrd = tmp_path / "run.rrd"
    with pytest.raises(checks.OutputError) as info:
        api.run_sequence(load_sequence(str(short_sequence(tmp_path))),
                         RunOptions(connect=url, rrd=str(rrd), progress=False), sinks=[KillViewer()])
    assert str(info.value).startswith(f"the run completed (all valves vented), but the rerun "
                                      f"viewer at {url} did not receive the whole recording")
    assert str(info.value).endswith(f"'{rrd}' has all of it")
    verify = subprocess.run([str(Path(sys.executable).with_name("rerun")), "rrd", "verify", str(rrd)],
                            capture_output=True, text=True, env={**os.environ, "CI": "1"})
    assert verify.returncode == 0, verify.stderr


# ---------------------------------------------------------------- serial configuration
def _arm_variant(tmp_path, old, new, name="arm.yaml"):
    text = ARM.read_text()
    assert old in text
    path = tmp_path / name
    path.write_text(text.replace(old, new))
    return path, path.read_text()


def _line(text, anchor):
    return next(i for i, ln in enumerate(text.splitlines(), 1) if anchor in ln)


@pytest.mark.parametrize("old, new, anchor, message", [
    ("V2: {groups: [torsion_1.twist-, torsion_2.twist-], channel: 3, limit_mpa: 0.4}",
     "V2: {groups: [torsion_1.twist-, torsion_2.twist-], limit_mpa: 0.4}", "V2:",
     "valves.V2.channel: valve V2 has no channel: the serial backend needs one per valve"),
    ("channel: 5", "channel: 40", "V4:",
     "valves.V4.channel: valve V4: pin 40 is not on the board: it has 20 digital pins (2..19 for "
     "valves); for a bigger board set hardware.options.pins (a Mega: 70)"),
    ("channel: 4, limit_mpa: 0.4}", "channel: 4, limit_mpa: 0.4, proportional: true}", "V3:",
     "valves.V3.channel: valve V3 is proportional but pin 4 has no PWM output on an Uno or a "
     "Nano (PWM pins: 3, 5, 6, 9, 10, 11); on its other pins Firmata drives on/off valves only"),
    ("baud: 57600", "baud: 57600\n  options: {pins: many}", "options:",
     "hardware.options.pins: expected a whole number, got 'many'"),
    ("baud: 57600", "baud: 57600\n  options: {pins: 200}", "options:",
     "hardware.options.pins: must be 3 .. 128 (Firmata numbers pins 0..127), got 200"),
    ("baud: 57600", "baud: 9000000", "baud:", "hardware.baud: must be 50 .. 4000000 Bd, got 9000000"),
])
def test_serial_configuration_errors_are_bad_input_before_the_port(tmp_path, capsys, old, new,
                                                                   anchor, message):
    arm, text = _arm_variant(tmp_path, old, new)
    # a port that does not exist: opening it would be a different message
    status, out, err = cli(capsys, "run", arm, CAP, "--backend", "serial", "--port",
                           "/nonexistent/ttyACM9")
    assert status == 2 and out == ""
    assert one_line(err) == f"modarm: {arm}:{_line(text, anchor)}: {message}"
    assert "vented" not in err


def test_a_bigger_board_takes_the_pin(tmp_path):
    from modarm import api
    arm, _ = _arm_variant(tmp_path, "baud: 57600", "baud: 57600\n  options: {pins: 70}")
    text = arm.read_text().replace("channel: 5", "channel: 40")
    arm.write_text(text)
    backend = api.make_serial_backend(load_sequence(str(CAP), str(arm)))
    assert backend.link.pins == 70 and backend.port_url == "/dev/ttyACM0"


@pytest.mark.parametrize("baud, message", [
    ("0", "--baud: must be 50 .. 4000000 Bd, got 0"),
    ("-5", "--baud: must be 50 .. 4000000 Bd, got -5"),
    ("abc", "--baud: invalid int value: 'abc' (see modarm run --help)"),
])
def test_baud_rates_are_checked_not_replaced(capsys, baud, message):
    status, out, err = cli(capsys, "run", ARM, CAP, "--backend", "serial", "--port",
                           "/nonexistent/ttyACM9", f"--baud={baud}")
    assert status == 2
    assert one_line(err) == f"modarm: {message}"


def test_a_device_that_never_answers_did_not_start_and_energised_nothing(capsys):
    status, out, err = cli(capsys, "run", ARM, CAP, "--backend", "serial", "--port", "loop://",
                           "--protocol", "modarm", "--quiet")
    assert status == 1 and out == ""
    line = one_line(err)
    assert line.startswith("modarm: run did not start at t = 0.000 s: NoReplyError: controller "
                           "did not acknowledge HELLO")
    assert line.endswith("; no valve was energised") and "vented" not in line


# ---------------------------------------------------------------- hangs
def _bomb(levels: int, fan: int = 10, repeat: str = "") -> str:
    lines = [f"arm: {ARM}", "steps:", "  - &a0 {name: s, duration_s: 0.1, valves: {V1: on}}"]
    for k in range(1, levels + 1):
        lines.append(f"  - &a{k} {{{repeat}steps: [{', '.join([f'*a{k - 1}'] * fan)}]}}")
    return "\n".join(lines) + "\n"


def test_an_alias_bomb_is_counted_not_expanded(tmp_path, monkeypatch):
    """10^12 steps from 14 lines: refused from the count, the plan never expanded and
    every aliased node read once."""
    path = tmp_path / "bomb.yaml"
    path.write_text(_bomb(12))
    expanded, visits = [], []
    monkeypatch.setattr(sequence_module, "_flatten", lambda *a: expanded.append(a))
    real = loader._Reader._convert

    def counted(self, *args, **kw):
        visits.append(1)
        return real(self, *args, **kw)
    monkeypatch.setattr(loader._Reader, "_convert", counted)
    with pytest.raises(ConfigError) as info:
        load_sequence(str(path))
    assert str(info.value) == (f"{path}:9: steps[6]: the sequence flattens to more than 1000000 "
                               f"steps; split it into several runs")
    assert expanded == []
    assert len(visits) < 200      # the document's nodes, not their 10^12 paths


def test_a_repeated_bomb_points_at_the_repeat(tmp_path):
    path = tmp_path / "bomb.yaml"
    path.write_text(_bomb(8, fan=2, repeat="repeat: 10, "))
    with pytest.raises(ConfigError, match=r"bomb.yaml:8: steps\[5\].repeat: the sequence flattens "
                                          r"to more than 1000000 steps"):
        load_sequence(str(path))


def test_a_document_too_large_to_read_is_refused(monkeypatch, tmp_path):
    monkeypatch.setattr(loader, "MAX_NODES", 50)
    path = short_sequence(tmp_path, "".join(f"  - {{duration_s: 0.1, valves: {{V1: on}}}}\n"
                                            for _ in range(30)))
    with pytest.raises(ConfigError, match=r"short.yaml:\d+: steps\[\d+\].*: more than 50 values in one file"):
        load_sequence(str(path))


@pytest.mark.parametrize("argv, message", [
    (["run", "{seq_long}"], "{seq_long}:4: steps[0].duration_s: must be > 0 and at most 604800 s "
                            "(7 days), got 1e30"),
    (["run", "{seq_settle}"], "{seq_settle}:2: settle_s: must be >= 0 and at most 604800 s (7 days), "
                              "got 1e30"),
    (["run", "{seq_days}"], "{seq_days}:4: steps[0]: the sequence lasts more than 604800 s (7 days) "
                            "by here; split it into several runs"),
    (["run", "{seq}", "--tick-hz", "1e9"], "--tick-hz: the tick rate must be at most 1000 Hz, got 1e+09"),
    (["run", "{seq}", "--tick-hz", "nan"], "--tick-hz: the tick rate must be a finite number, got nan"),
    (["study", "--pmax", "1e300"], "--pmax: p_max must be at most 1 MPa, got 1e+300"),
    (["study", "--dp", "1e-9"], "--dp: 0.4 / 1e-09 MPa is 4e+08 pressure steps; at most 1000 per "
                                "study (dp >= 0.0004 MPa)"),
    (["study", "--pmax", "inf"], "--pmax: must be > 0 MPa, got inf"),
    # the flag typed, not the arm's parameter (issue 23)
    (["arm", "{arm}", "--torque", "1e300"], "--torque: at most 1e+07 N·mm in magnitude, got 1e+300"),
    (["arm", "{arm}", "--force=-1e9"], "--force: at most 10000 N in magnitude, got -1e+09"),
    (["arm", "{arm_payload}"], "{arm_payload}:8: payload_g: must be >= 0 and at most 100000 g, got 1e12"),
    (["arm", "{arm_contact}"], "{arm_contact}:8: contact_mm: must be below the rest strut distance "
                               "L/4 = 32.5 mm (struts of 130 mm), got 40 (module 'torsion_1')"),
    (["emulate", "--delay-ms", "nan"], "--delay-ms: the reply delay must be a finite number, got nan"),
    (["emulate", "--delay-ms", "inf"], "--delay-ms: the reply delay must be a finite number, got inf"),
    (["emulate", "--delay-ms", "1e9"], "--delay-ms: the reply delay must be at most 60000 ms, got 1e+09"),
    (["emulate", "--record", "{missing}"], "--record: folder '{missing_dir}' does not exist (for {missing})"),
])
def test_every_bound_is_one_line_with_the_bound(tmp_path, capsys, argv, message):
    """Inputs that hung, crashed or were silently accepted: refused before any work,
    the bound in the message."""
    seq_text = CAP.read_text().replace("../arms/cap_opener.yaml", str(ARM))
    names = {"seq": short_sequence(tmp_path), "arm": ARM, "missing": tmp_path / "no" / "t.json",
             "missing_dir": tmp_path / "no"}
    variants = {"seq_long": ("duration_s: 0.1, valves: {V1: on}", "duration_s: 1e30, valves: {V1: on}"),
                "seq_days": ("duration_s: 0.1, valves: {V1: on}", "duration_s: 604800, valves: {V1: on}")}
    for key, (old, new) in variants.items():
        p = tmp_path / f"{key}.yaml"
        p.write_text(short_sequence(tmp_path).read_text().replace(old, new))
        names[key] = p
    settle = tmp_path / "seq_settle.yaml"
    settle.write_text(short_sequence(tmp_path).read_text().replace("settle_s: 0.1", "settle_s: 1e30"))
    names["seq_settle"] = settle
    names["arm_payload"], _ = _arm_variant(tmp_path, "payload_g: 0 ", "payload_g: 1e12 ", "pay.yaml")
    names["arm_contact"], _ = _arm_variant(tmp_path, "payload_g: 0 ", "contact_mm: 40\npayload_g: 0 ",
                                           "contact.yaml")
    assert seq_text   # the shipped sequence is not touched
    status, out, err = cli(capsys, *[a.format(**names) for a in argv])
    assert status == 2, err
    assert one_line(err) == "modarm: " + message.format(**names)


# ---------------------------------------------------------------- floods and long lines
@pytest.mark.parametrize("argv, message", [
    (["run", "{seq}", "--protocol", "foo"],
     "--protocol: invalid choice: foo (choose from firmata, modarm) (see modarm run --help)"),
    (["run", "{seq}", "--backend", "foo"],
     "--backend: invalid choice: foo (choose from sim, serial) (see modarm run --help)"),
    (["run", "{seq}", "--tick-hz", "fast"], "--tick-hz: invalid float value: 'fast' (see modarm run --help)"),
    (["run", "{seq}", "--baud", "fast"], "--baud: invalid int value: 'fast' (see modarm run --help)"),
    (["run", "{seq}", "--model", "4d"],
     "--model: invalid choice: 4d (choose from c3, 3d) (see modarm run --help)"),
    (["arm", "{arm}", "--mounting", "sideways"],
     "--mounting: invalid choice: sideways (choose from hanging, standing, horizontal) "
     "(see modarm arm --help)"),
    # a negative value is taken as typed (--torque -1e3); a missing one is said
    (["arm", "{arm}", "--torque"], "--torque: expected one argument (see modarm arm --help)"),
    (["emulate", "--protocol", "x"],
     "--protocol: invalid choice: x (choose from firmata, modarm) (see modarm emulate --help)"),
    (["emulate", "--drop", "x"], "--drop: invalid int value: 'x' (see modarm emulate --help)"),
    (["study", "--frobnicate"], "unrecognized arguments: --frobnicate (see modarm --help)"),
    (["fly"], "command: invalid choice: fly (choose from study, explore, arm, run, mocap, calibrate, "
              "inverse, export, materials, list, shipped, ports, emulate, demo) (see modarm --help)"),
])
def test_argparse_errors_are_one_line(tmp_path, capsys, argv, message):
    names = {"seq": short_sequence(tmp_path), "arm": ARM}
    status, out, err = cli(capsys, *[a.format(**names) for a in argv])
    assert status == 2
    assert one_line(err) == "modarm: " + message


def test_a_5000_character_key_is_shown_by_its_start(tmp_path, capsys):
    key = "k" * 5000
    arm, text = _arm_variant(tmp_path, "payload_g: 0 ", f"? {key}\n: 1\npayload_g: 0 ")
    status, _, err = cli(capsys, "arm", arm)
    line = one_line(err)
    assert status == 2 and len(line) < 400
    assert line.startswith(f"modarm: {arm}:8: unknown key '{'k' * 57}... (5000 characters)' (known: name,")


def test_messages_are_cut_to_one_bounded_line(capsys, monkeypatch):
    from modarm.cli import study as study_cli

    def noisy(args):
        raise ConfigError("first line\nsecond line " + "x" * 5000)
    monkeypatch.setattr(study_cli, "cmd_study", noisy)
    status, _, err = cli(capsys, "study")
    line = one_line(err)
    assert status == 2 and len(line) == len("modarm: ") + checks.MESSAGE_CHARS
    assert line.startswith("modarm: first line second line xxx") and line.endswith("...")


def test_a_thread_load_of_1e300_is_one_message(tmp_path, capsys):
    table = (ROOT / "modarm" / "data" / "thread_default.csv").read_text().splitlines()
    row = next(i for i, ln in enumerate(table) if ln and ln[0].isdigit())
    cells = table[row].split(",")
    cells[1] = "1e300"
    table[row] = ",".join(cells)
    (tmp_path / "thread.csv").write_text("\n".join(table) + "\n")
    mats = tmp_path / "m.yaml"
    mats.write_text("thread: {natural_length_mm: 60, table: thread.csv}\nmuscle: {model: tondu_lopez}\n")
    status, _, err = cli(capsys, "study", "--materials", mats)
    assert status == 2
    assert one_line(err) == (f"modarm: {tmp_path / 'thread.csv'}:{row + 1}: load_n: must be at "
                             f"most 10000 N in magnitude (a rubber thread), got 1e+300")


def test_compiling_says_what_it_is_doing_once(capsys, monkeypatch, tmp_path):
    """A first run on a machine (a fresh cache), on a terminal: one line, however many
    Functions, that they run interpreted while they compile in the background; with the
    policy ``wait`` one line per kind before the first compilation; none with --quiet,
    none where stderr is not a terminal (a log, a pipe)."""
    import casadi as ca
    from modarm import progress
    from modarm.cli import study as study_cli
    from modarm.physics.engine import EngineOptions
    from modarm.physics.engine import cache as compiled

    def compiles_two(policy, folder):
        def cmd(args):
            x = ca.SX.sym("x")
            opts = EngineOptions(compile=policy, cache_dir=tmp_path / folder)
            for k in (1, 2):
                key = compiled.cache_key("hardening-notice", k, str(tmp_path))
                compiled.compiled(f"notice{k}", key, lambda: ca.Function(f"notice{k}", [x], [k * x]),
                                  engine=opts)
            return 0
        return cmd
    monkeypatch.setattr(study_cli, "cmd_study", compiles_two("background", "log"))
    status, out, err = cli(capsys, "study")
    assert status == 0 and err == ""            # stderr is not a terminal here
    monkeypatch.setattr(progress, "showing", lambda show=None, stream=None: True)
    monkeypatch.setattr(study_cli, "cmd_study", compiles_two("background", "a"))
    status, out, err = cli(capsys, "study")
    assert status == 0
    assert err == ("modarm: first run on this machine: the module energies run interpreted (slower) "
                   f"while they compile in the background for the next runs (cached in "
                   f"{tmp_path / 'a' / 'jit'})\n")
    monkeypatch.setattr(study_cli, "cmd_study", compiles_two("wait", "b"))
    status, out, err = cli(capsys, "study")
    assert status == 0
    assert err == (f"modarm: compiling notice1 (once per machine; cached in {tmp_path / 'b' / 'jit'})\n")
    monkeypatch.setattr(study_cli, "cmd_study", compiles_two("wait", "c"))
    status, out, err = cli(capsys, "study", "--quiet")
    assert status == 0 and err == ""


# ---------------------------------------------------------------- --materials
@pytest.mark.parametrize("argv", [
    ["study", "--no-stability"],
    ["mocap", "{missing_data}"],
    ["calibrate", "{missing_data}", "--arrangement", "(A11 A21, A12 C22)", "--fit", "thread.scale"],
])
def test_a_missing_materials_file_is_named_by_its_flag(tmp_path, capsys, argv):
    """A --materials file that is not there (or a folder) is the flag's error, before the
    data files are read; an error inside a materials file keeps its file:line."""
    names = {"missing_data": tmp_path / "no_data.csv"}
    argv = [a.format(**names) for a in argv]
    missing = tmp_path / "no.yaml"
    status, out, err = cli(capsys, *argv, "--materials", missing)
    assert status == 2 and out == ""
    assert one_line(err) == (f"modarm: --materials: {missing}: cannot read file: "
                             f"No such file or directory")
    status, out, err = cli(capsys, *argv, "--materials", tmp_path)
    assert status == 2
    assert one_line(err) == f"modarm: --materials: {tmp_path}: cannot read file: Is a directory"
    mats = tmp_path / "m.yaml"
    mats.write_text("thread: {natural_length_mm: 60, table: gone.csv}\nmuscle: {model: tondu_lopez}\n")
    status, out, err = cli(capsys, *argv, "--materials", mats)
    assert status == 2
    assert one_line(err) == (f"modarm: {mats}:1: thread.table: cannot read "
                             f"'gone.csv': No such file or directory")


# ---------------------------------------------------------------- mocap's outputs and progress
@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    from modarm.config.materials import default_materials
    from modarm.experiments.module import measured_module
    from modarm.experiments.recording import write_generic_csv
    from modarm.experiments.synthetic import make_recording
    from modarm.physics.arrangements import lookup
    module = measured_module(lookup("(A11 A21, A12 C22)"), default_materials())
    path = tmp_path_factory.mktemp("mocap") / "rec.csv"
    rec = make_recording(module, [0.0, 0.1, 0.2], seed=3, missing={1: ("A11",), 2: ("B12", "C22")})
    write_generic_csv(rec.recording, path)   # two frames to estimate: mocap's long work
    return path


def test_mocap_plots_are_checked_before_the_analysis(recording, tmp_path, capsys):
    """--plots into a file or /proc was found only after the analysis, the --json
    already written, without the flag's name; now refused first, as --json is."""
    log = tmp_path / "o.json"
    for bad, message in ((recording, f"'{recording}' is a file, not a folder"),
                         ("/proc/modarm-x", "cannot write '/proc/modarm-x'")):
        status, out, err = cli(capsys, "mocap", recording, "--json", log, "--plots", bad)
        assert status == 2 and out == "" and not log.exists()
        assert one_line(err).startswith(f"modarm: --plots: {message}"), err


def test_mocap_is_quiet_on_request(recording, tmp_path, capsys, monkeypatch):
    """mocap's bar is the project's (modarm.progress: a terminal only, after a second),
    and --quiet turns it off as in study, calibrate and explore."""
    from modarm import progress
    made = []
    monkeypatch.setattr(progress, "bar", lambda *a, **k: made.append((a, k)) or progress._NoBar())
    monkeypatch.setattr(progress, "showing", lambda show=None, stream=None: True)
    status, out, err = cli(capsys, "mocap", recording, "--quiet")
    assert status == 0 and err == "" and made == []
    status, out, err = cli(capsys, "mocap", recording)
    assert status == 0 and err == ""
    assert [a[:3] for a, _ in made] == [(2, "estimating frames", "frame")]


# ---------------------------------------------------------------- plugin authors
PLUGIN_MISTAKES = '''
import math
from dataclasses import dataclass

from modarm_modules.torsion import TorsionModule


@dataclass
class LooseParams:
    strut_length_mm: float = 130.0
    mass_g: float = 80.0


class Loose(TorsionModule):
    """Params that are not frozen."""
    type_name = "loose"
    Params = LooseParams


class PythonMath(TorsionModule):
    """math.sqrt on a CasADi symbol: nan, not an error."""
    type_name = "python_math"

    def extra_energy(self, q, V, extra):
        return 0.01 * math.sqrt(q[6])
'''


@pytest.mark.parametrize("type_name, start", [
    ("loose", "{arm}:5: modules[0].type: module type 'loose' (labmistakes:Loose): its Params "
              "dataclass must be frozen (@dataclass(frozen=True))"),
    # the mistake is in the plugin's code, which the message names (module.class), at
    # the arm file's line that uses the type
    ("python_math", "{arm}:5: modules[0].type: module type 'python_math' (labmistakes.PythonMath): "
                    "its extra_energy gives a "
                    "NaN or infinite energy on CasADi symbols: math.sqrt, math.sin, math.exp, ... "
                    "turn a symbol into nan; use casadi.sqrt"),
])
def test_a_plugin_authors_mistake_is_one_line_naming_the_plugin(tmp_path, monkeypatch, capsys,
                                                                type_name, start):
    """Issue 11, "Plugin authors": a non-frozen Params was a traceback, math.sqrt on a
    symbol a NaN that ended in 'line search failed'; both are one line naming the
    plugin, exit 2, before anything is solved."""
    import plugin_package
    plugin_package.install(tmp_path, monkeypatch, "labmistakes", PLUGIN_MISTAKES,
                           {"modarm.modules": {"loose": "labmistakes:Loose",
                                               "python_math": "labmistakes:PythonMath"}})
    try:
        arm = tmp_path / "arm.yaml"
        arm.write_text(f"name: x\nmounting: hanging\nsupply_mpa: 0.4\nmodules:\n"
                       f"  - {{name: m, type: {type_name}}}\nvalves:\n  V1: {{groups: [m.twist+]}}\n")
        status, out, err = cli(capsys, "arm", arm, "--no-stability")
        assert status == 2 and out == ""
        assert one_line(err).startswith("modarm: " + start.format(arm=arm)), err
    finally:
        plugin_package.uninstall("labmistakes")


# ---------------------------------------------------------------- progress on long work
def test_calibration_reports_ipopt_iterations(materials):
    """The calibration's long stage is one IPOPT solve (18 s for three parameters on
    41 points, and silent: its bar had nothing to show until it ended); each iteration
    is now reported, counted from 1 in every call (the solver is cached)."""
    import numpy as np
    from modarm.experiments.calibrate import DataSet, calibrate
    from modarm.experiments.module import measured_module, sweep
    from modarm.physics.arrangements import lookup
    opt = lookup("(A11 A21, A12 C22)")
    m = measured_module(opt, materials)
    P = np.linspace(0.0, 0.4, 9)
    sw = sweep(m, P, design={"thread.scale": 1.2})
    data = DataSet("synthetic", opt, P, sw.psi_deg, sw.height_mm / m.rest.height, ("loading",) * P.size)
    for _ in range(2):
        seen = []
        fit = calibrate([data], ["thread.scale"], materials, progress=lambda *a: seen.append(a))
        assert fit.values["thread.scale"] == pytest.approx(1.2, rel=1e-5)
        iterations = [w for d, t, w in seen if w.startswith("IPOPT iteration ")]
        assert seen[0] == (0, 2, "IPOPT") and seen[-2:] == [(1, 2, "verifying"), (2, 2, "done")]
        assert len(iterations) >= 3 and iterations[0] == "IPOPT iteration 1"
        assert iterations == [f"IPOPT iteration {n}" for n in range(1, len(iterations) + 1)]
        assert all(d == 0 for d, _, w in seen if w.startswith("IPOPT"))


def test_an_error_closes_the_bar_before_its_line(capsys, monkeypatch):
    """A bar open when the work fails is closed (erased: leave=False) before the error's
    one line, which on a terminal was printed after the bar, on its line."""
    from modarm import progress
    from modarm.cli import study as study_cli
    made = []

    def fails(args):
        made.append(progress.bar(10, "study", "arrangement", show=True, delay_s=0.0))
        made[-1].update(3)
        raise ConfigError("no good", field="--pmax")
    monkeypatch.setattr(study_cli, "cmd_study", fails)
    status, out, err = cli(capsys, "study")
    assert status == 2 and made and made[0].disable   # tqdm's own mark of a closed bar
    assert err.splitlines()[-1] == "modarm: --pmax: no good"
    assert not list(progress._OPEN)
