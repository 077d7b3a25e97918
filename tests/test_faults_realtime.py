"""A real-time run keeps to its plan or stops (issue 28, item 1).

Against ``modarm emulate --protocol modarm --delay-ms 80`` (a controller whose every
reply comes 80 ms late) a run aborts, vented, as soon as a step's valve command is
acknowledged more than the sequence's bound (50 ms by default) after its planned time;
at 30 ms it warns once and keeps to its plan.  The heartbeat and the pressure readings
wait for no answer, so a slow controller delays only what needs its answer.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from modarm.config.sequence import load_sequence
from modarm.errors import AbortedRun, ConfigError
from modarm.plan import PlanStep
from modarm.run.runlog import RunLog
from modarm.run.sequencer import Sequencer
from realtime import priority

ROOT = Path(__file__).resolve().parents[1]
MODARM = [sys.executable, "-m", "modarm"]


def sequence(folder: Path, extra: str = "") -> Path:
    path = folder / "seq.yaml"
    path.write_text(f"arm: {ROOT / 'arms' / 'cap_opener.yaml'}\nsettle_s: 0.3\n{extra}steps:\n"
                    "  - {name: s0, duration_s: 0.3, valves: {V1: on, V3: on}}\n"
                    "  - {name: s1, duration_s: 0.3, valves: {V1: off}}\n"
                    "  - {name: s2, duration_s: 0.3, valves: {V1: on}}\n"
                    "  - {name: s3, duration_s: 0.3, valves: {V1: off, V3: off}}\n")
    return path


class Emulator:
    """``modarm emulate`` in a process of its own (as an operator runs it), recording
    what it received; stopped with SIGTERM, which writes the timeline."""

    def __init__(self, folder: Path, *args: str):
        self.record = folder / "timeline.json"
        self.proc = subprocess.Popen([*MODARM, "emulate", *args, "--record", str(self.record)],
                                     stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                     preexec_fn=priority)
        self.port = self.proc.stdout.readline().strip()
        assert self.port.startswith("/dev/"), self.proc.stderr.read()

    def stop(self) -> list[dict]:
        if self.proc.poll() is None:
            self.proc.terminate()
        self.proc.communicate(timeout=20)
        return json.loads(self.record.read_text())["events"]


def run_against(tmp_path: Path, delay_ms: int):
    emu = Emulator(tmp_path, "--protocol", "modarm", "--delay-ms", str(delay_ms))
    log_path = tmp_path / "run.json"
    try:
        run = subprocess.run([*MODARM, "run", str(sequence(tmp_path)), "--backend", "serial",
                              "--protocol", "modarm", "--port", emu.port, "--json", str(log_path),
                              "--quiet"], capture_output=True, text=True, timeout=120,
                             env=dict(os.environ, CI="true"), preexec_fn=priority)
        exited = time.monotonic()
    finally:
        events = emu.stop()
    return run, exited, json.loads(log_path.read_text()), events


def test_a_controller_80_ms_late_aborts_within_a_second_vented_and_logged(tmp_path):
    run, exited, log, events = run_against(tmp_path, 80)
    assert run.returncode == 1, run.stderr
    err = run.stderr.strip()
    assert len(err.splitlines()) == 1 and err.startswith("modarm: run aborted at t = "), err
    assert " in step 's0': LateStepError: step 's0' started " in err, err
    assert err.endswith(" ms of it applying its valve commands); the sequence allows 50 ms "
                        "(realtime: max_lateness_ms): the run cannot keep to its plan; "
                        "all valves vented"), err
    # the cause and the measured latency, in the log too
    late = log["steps"][-1]
    assert [s["name"] for s in log["steps"]] == ["initial", "s0"]
    lateness_ms = 1e3 * (late["confirmed_s"] - late["planned_s"])
    assert 80 <= lateness_ms < 400
    assert f"started {lateness_ms:.1f} ms late" in log["aborted"]
    assert log["messages"][-1]["text"].startswith("ABORTED in step 's0': LateStepError: ")
    assert log["lateness"]["max_ms"] == pytest.approx(lateness_ms) and log["lateness"]["max_step"] == "s0"
    assert {e["valve"]: e["state"] for e in log["valves"]} == {"V1": False, "V3": False}
    # within 1 s of the late step's command reaching the controller, the run has ended
    sets = [e for e in events if e["command"] == "SET"]
    assert exited - sets[-1]["t"] < 1.0, exited - sets[-1]["t"]
    # and the controller ends vented, by the host's VENT (not by its watchdog)
    assert events[-1]["command"] == "VENT" and not any(events[-1]["outputs"].values())
    assert not any(e["command"] == "WATCHDOG_VENT" for e in events)


def test_a_controller_30_ms_late_is_warned_about_and_the_plan_is_kept(tmp_path):
    run, exited, log, events = run_against(tmp_path, 30)
    assert run.returncode == 0, run.stderr
    warnings = run.stderr.strip().splitlines()
    assert len(warnings) == 1, warnings
    assert warnings[0].startswith("modarm: warning: step '") and warnings[0].endswith(
        " ms of it applying its valve commands): more than half the 50 ms the sequence allows "
        "(realtime: max_lateness_ms); a slower link aborts the run"), warnings
    assert [s["name"] for s in log["steps"]] == ["initial", "s0", "s1", "s2", "s3"]
    assert log["aborted"] is None
    assert 25 < log["lateness"]["max_ms"] < 50, log["lateness"]
    # the controller saw every command on its planned time, 30 ms of reply apart
    sets = [e["t"] for e in events if e["command"] == "SET"]
    assert len(sets) == 4
    planned = [0.3, 0.6, 0.9, 1.2]
    assert all(abs((t - sets[0]) - (p - 0.3)) < 0.030 for t, p in zip(sets, planned)), sets
    assert any(m["text"].startswith("warning: ") for m in log["messages"])


# ---------------------------------------------------------------- the bound, unit by unit
class SlowBackend:
    """Applies take ``apply_s`` (a link whose acknowledgement takes that long)."""

    def __init__(self, apply_s):
        self.apply_s = apply_s

    def open(self, valves, supply_mpa, log): pass
    def advance(self, t_s): return None
    def vent_all(self): return True
    def close(self): pass

    def apply(self, t_s, commands):
        time.sleep(self.apply_s)


def plan_of(n=4, duration_s=0.1):
    from modarm.run.backend import ValveCommand
    return [PlanStep(f"s{k}", 0, round(k * duration_s, 9), duration_s,
                     {"V1": ValveCommand(k % 2 == 0, 0.4 if k % 2 == 0 else 0.0)})
            for k in range(n)]


def valves():
    from modarm.run.backend import ValveSpec
    return (ValveSpec("V1", ("a.x",), 2, 0.4),)


def test_the_bound_comes_from_the_sequence_and_a_late_step_aborts(tmp_path):
    seq = load_sequence(str(sequence(tmp_path, "realtime: {max_lateness_ms: 20}\n")))
    assert seq.max_lateness_s == 0.02
    assert load_sequence(str(sequence(tmp_path))).max_lateness_s == 0.05
    log = RunLog(mode="realtime")
    with pytest.raises(AbortedRun, match=r"^run aborted at t = 0\.\d+ s in step 's0': LateStepError: "
                                         r"step 's0' started 3\d\.\d ms late \(3\d\.\d ms of it "
                                         r"applying its valve commands\); the sequence allows 20 ms"):
        Sequencer(plan_of(), SlowBackend(0.03), [log], "realtime", valves=valves(),
                  supply_mpa=0.4, max_lateness_s=seq.max_lateness_s).run()
    assert [s["name"] for s in log.steps] == ["s0"]


def test_fast_mode_knows_no_lateness():
    log = RunLog()
    Sequencer(plan_of(), SlowBackend(0.03), [log], "fast", valves=valves(), supply_mpa=0.4,
              max_lateness_s=0.001).run()
    assert len(log.steps) == 4 and log.as_dict()["lateness"] is None


@pytest.mark.parametrize("value, message", [
    ("0", "realtime.max_lateness_ms: must be > 0 and at most 60000 ms, got 0"),
    ("-5", "realtime.max_lateness_ms: must be > 0 and at most 60000 ms, got -5"),
    ("1e6", "realtime.max_lateness_ms: must be > 0 and at most 60000 ms, got 1e6"),
])
def test_a_bad_bound_is_refused_with_its_line(tmp_path, value, message):
    path = sequence(tmp_path, f"realtime: {{max_lateness_ms: {value}}}\n")
    with pytest.raises(ConfigError) as info:
        load_sequence(str(path))
    assert str(info.value) == f"{path}:3: {message}"
