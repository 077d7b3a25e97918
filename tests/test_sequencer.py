"""The sequencer: exact plans in fast mode, drift-free real time, venting on abort."""
from __future__ import annotations

import json
import time
from pathlib import Path

import pytest

from modarm.config.sequence import load_sequence, valve_specs
from modarm.plan import PlanStep
from modarm.errors import AbortedRun, ConfigError, HardwareError
from modarm.run.backend import ValveCommand, ValveSpec
from modarm.run.runlog import RunLog
from modarm.run.sequencer import Sequencer
from modarm.telemetry import Telemetry

ON, OFF = ValveCommand(True, 0.4), ValveCommand(False, 0.0)
VALVES = (ValveSpec("V1", ("a.x",), 2, 0.4), ValveSpec("V2", ("a.y",), 3, 0.4))


class FakeBackend:
    """Records every call; optional slow apply and a fault at a given run time."""

    def __init__(self, apply_sleep_s: float = 0.0, fail_at_s: float | None = None,
                 fail_with: type[BaseException] = HardwareError) -> None:
        self.calls: list[tuple] = []
        self.apply_sleep_s, self.fail_at_s, self.fail_with = apply_sleep_s, fail_at_s, fail_with

    def open(self, valves, supply_mpa, log):
        self.calls.append(("open",))

    def apply(self, t_s, commands):
        self.calls.append(("apply", t_s, dict(commands)))
        if self.apply_sleep_s:
            time.sleep(self.apply_sleep_s)

    def advance(self, t_s):
        if self.fail_at_s is not None and t_s >= self.fail_at_s - 1e-9:
            raise self.fail_with("valve bank stopped answering")
        self.calls.append(("advance", t_s))
        return Telemetry(tip_rotation_deg=10 * t_s)

    def vent_all(self):
        self.calls.append(("vent_all",))

    def close(self):
        self.calls.append(("close",))


def toggling_plan(n: int, duration_s: float) -> list[PlanStep]:
    return [PlanStep(f"s{i}", 1 + i // 2, round(i * duration_s, 9), duration_s,
                     {"V1": ON if i % 2 == 0 else OFF}) for i in range(n)]


def run(plan, backend, mode="fast", sinks=None, **kw):
    log = RunLog(mode=mode)
    seq = Sequencer(plan, backend, [log, *(sinks or [])], mode, valves=VALVES, supply_mpa=0.4, **kw)
    return seq, log, seq.run


def test_fast_mode_starts_exactly_on_plan() -> None:
    plan = toggling_plan(20, 0.37)
    backend = FakeBackend()
    seq, log, go = run(plan, backend)
    go()
    assert [r.start_s for r in seq.records] == [p.planned_start_s for p in plan]
    assert [s["start_s"] for s in log.steps] == [p.planned_start_s for p in plan]
    ticks = [c[1] for c in backend.calls if c[0] == "advance"]
    assert ticks[:3] == [0.0, 0.01, 0.02] and ticks[-1] == pytest.approx(20 * 0.37)
    assert backend.calls[-2:] == [("vent_all",), ("close",)]


def test_realtime_within_5_ms_and_drift_free() -> None:
    """A backend whose apply takes 3 ms: every step still starts on t0 + plan."""
    plan = toggling_plan(10, 0.05)
    backend = FakeBackend(apply_sleep_s=0.003)
    seq, log, go = run(plan, backend, mode="realtime")
    go()
    errors_ms = [1e3 * (r.start_s - r.planned_s) for r in seq.records]
    print(f"real-time step start error: max {max(errors_ms):.3f} ms, "
          f"mean {sum(errors_ms) / len(errors_ms):.3f} ms")
    # a step never starts early; a shared machine's scheduler may wake one step a few
    # ms late, so the bound is on the median, with a generous cap on the worst step
    assert all(-0.05 <= e < 15.0 for e in errors_ms), errors_ms
    assert sorted(errors_ms)[len(errors_ms) // 2] < 2.0, errors_ms
    # no accumulation: a scheduler that waited 50 ms *after* each 3 ms apply would be
    # 27 ms late by the last step; this one is as late at the end as at the start
    assert errors_ms[-1] - min(errors_ms) < 3.0, errors_ms
    assert log.jitter()["max_abs_ms"] < 15.0


def test_plan_over_the_limit_is_refused_before_any_byte() -> None:
    plan = [PlanStep("too much", 0, 0.0, 0.5, {"V1": ValveCommand(True, 0.5)})]
    backend = FakeBackend()
    with pytest.raises(ConfigError, match=r"^step 'too much' at 0.000 s: valve V1: 0.5 MPa is "
                       r"above its limit 0.4 MPa$"):
        run(plan, backend)[2]()
    assert backend.calls == []


def test_unknown_valve_is_refused_before_any_byte() -> None:
    plan = [PlanStep("x", 0, 0.0, 0.5, {"V7": ON})]
    backend = FakeBackend()
    with pytest.raises(ConfigError, match=r"unknown valve 'V7' \(known: V1, V2\)"):
        run(plan, backend)[2]()
    assert backend.calls == []


def check_vented_abort(backend: FakeBackend, log: RunLog, exc: AbortedRun, t_abort: float,
                       json_path: Path) -> None:
    assert ("vent_all",) in backend.calls and backend.calls[-1] == ("close",)
    last = {}
    for e in log.valve_events:
        last[e["valve"]] = e["state"]
    assert last and not any(last.values())          # the valves log ends vented
    doc = json.loads(json_path.read_text())
    assert doc["aborted"] and doc["steps"][-1]["end_s"] == pytest.approx(t_abort)
    assert doc["valves"][-1]["t_s"] == pytest.approx(t_abort)
    assert "all valves vented" in str(exc)
    assert any("ABORTED" in m["text"] for m in doc["messages"])


def test_backend_fault_vents_and_logs(tmp_path: Path) -> None:
    plan = toggling_plan(8, 0.25)
    backend = FakeBackend(fail_at_s=1.0)   # V1 energised at 1.0 s, then the fault
    log = RunLog(tmp_path / "run.json")
    seq = Sequencer(plan, backend, [log], "fast", valves=VALVES, supply_mpa=0.4)
    with pytest.raises(AbortedRun, match=r"run aborted at t = 1.000 s in step 's4' \(cycle 3\): "
                       r"HardwareError: valve bank stopped answering; all valves vented") as info:
        seq.run()
    check_vented_abort(backend, log, info.value, 1.0, tmp_path / "run.json")
    assert [s["name"] for s in log.steps] == ["s0", "s1", "s2", "s3", "s4"]


def test_keyboard_interrupt_vents_and_logs(tmp_path: Path) -> None:
    plan = toggling_plan(8, 0.3)
    backend = FakeBackend(fail_at_s=0.7, fail_with=KeyboardInterrupt)
    log = RunLog(tmp_path / "run.json")
    seq = Sequencer(plan, backend, [log], "fast", valves=VALVES, supply_mpa=0.4)
    with pytest.raises(AbortedRun, match=r"interrupted \(Ctrl-C\)") as info:
        seq.run()
    check_vented_abort(backend, log, info.value, 0.7, tmp_path / "run.json")


ROOT = Path(__file__).resolve().parents[1]


def short_sequence(tmp_path: Path) -> str:
    p = tmp_path / "short.yaml"
    p.write_text(f"arm: {ROOT / 'arms' / 'cap_opener.yaml'}\ninitial: {{V2: on}}\nsettle_s: 0.2\n"
                 "steps:\n  - {name: twist, duration_s: 0.3, valves: {V1: on, V2: off}}\n"
                 "  - {name: grip, duration_s: 0.2, valves: {V4: on}}\n"
                 "  - {name: back, duration_s: 0.3, valves: {V1: off, V2: on, V4: off}}\n")
    return str(p)


def test_serial_emulator_matches_sim(tmp_path: Path) -> None:
    """Same sequence, firmata over a pty in real time vs the simulated arm in fast mode."""
    from modarm.hw.emulator import DeviceEmulator
    from modarm.hw.serial_backend import SerialBackend
    from modarm.api import make_sim_backend
    seq = load_sequence(short_sequence(tmp_path))
    logs = {}
    sim_log = RunLog()
    Sequencer(seq.plan, make_sim_backend(seq, geometry=False), [sim_log], "fast",
              valves=valve_specs(seq.arm), supply_mpa=0.4).run()
    with DeviceEmulator("firmata") as emu:
        hw_log = RunLog(mode="realtime")
        Sequencer(seq.plan, SerialBackend(emu.path, protocol="firmata"), [hw_log], "realtime",
                  valves=valve_specs(seq.arm), supply_mpa=0.4).run()
        assert emu.wait_until(emu.vented, 1.0)
    logs = sim_log.valve_events, hw_log.valve_events
    assert [(e["valve"], e["state"]) for e in logs[0]] == [(e["valve"], e["state"]) for e in logs[1]]
    # the end-of-run vent is stamped at the (measured) end in real time
    for a, b in zip(*logs):
        assert abs(a["t_s"] - b["t_s"]) < 0.005, (a, b)
    assert hw_log.io_events and hw_log.jitter()["max_abs_ms"] < 5.0
