"""Closed-loop control (docs/control.md): sensors, the energy estimator, the control laws
and valve drive, the YAML sections and their errors, and the shipped sequences in
motion (--dynamics): hold_twist (a torque step the controller is not told of),
track_twist, the plant on other materials, the on/off cap opener by PWM, and an IMU that
stops."""
from __future__ import annotations

import dataclasses
import json
import math
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

import modarm
from modarm.arm.loads import Loads
from modarm.arm.statics import predict
from modarm.errors import AbortedRun, ConfigError
from modarm.plan import ValveCommand

ROOT = Path(__file__).resolve().parents[1]
SENSED = ROOT / "arms" / "cap_opener_sensed.yaml"
HOLD = ROOT / "sequences" / "hold_twist.yaml"
TRACK = ROOT / "sequences" / "track_twist.yaml"


def _write(tmp_path, name, text):
    p = tmp_path / name
    p.write_text(textwrap.dedent(text))
    return p


def _sequence(tmp_path, body: str, arm: Path = SENSED, name: str = "seq.yaml") -> Path:
    return _write(tmp_path, name, f"arm: {arm}\n" + textwrap.dedent(body))


def _model():
    from modarm.control.model import ControlModel
    seq = modarm.load_sequence(HOLD)
    arm = modarm.build_arm_file(seq.arm)
    sensors = [cls(name, params) for name, cls, params in seq.control.sensors]
    return seq, arm, ControlModel(arm, seq.valves, seq.arm.group_valve, seq.arm.spec.supply_mpa,
                                  sensors)


# ------------------------------------------------------------------ the estimator
def test_energy_estimator_finds_an_unknown_tip_torque_from_the_imu():
    from modarm.control.sensors import Reading
    seq, arm, cm = _model()
    est = seq.control.estimator_cls(seq.control.estimator_params)
    est.start(cm)
    valves = {"V1": 0.3, "V3": 0.4, "V4": 0.4}
    _, state = predict(arm, cm.group_pressures(valves), Loads(torque_nmm=-250))
    imu = cm.sensors[0]
    y = imu.measure(arm, state.x, valves)
    latest = {"tip_imu": Reading("tip_imu", 0.0, 0.0, tuple(y)),
              "p1": Reading("p1", 0.0, 0.0, (0.3,)), "p2": Reading("p2", 0.0, 0.0, (0.0,))}
    first = est.update(0.0, latest, valves)
    for k in range(1, 200):   # the filter converges on a steady reading
        e = est.update(0.01 * k, latest, valves)
    assert e.converged
    assert e.torque_nmm == pytest.approx(-250.0, abs=1.0)
    assert e.quantities["rotation_deg"] == pytest.approx(y[0], abs=0.05)
    # the covariance from the Hessian: one reading's σ (the 2° floor) over the arm's
    # torsional compliance, which the statics give by finite differences
    rot = [cm.quantities.value("rotation_deg", predict(arm, cm.group_pressures(valves),
                                                       Loads(torque_nmm=t))[1].x) for t in (-260, -240)]
    compliance = (rot[1] - rot[0]) / 20.0          # deg per N·mm
    R = (2.0 / compliance) ** 2
    assert first.torque_std_nmm == pytest.approx(math.sqrt(R), rel=0.05)
    # ... and the filter's steady state: P² + PQ − QR = 0 with Q = rate² · dt
    Q = 7.0 ** 2 * 0.01
    assert e.torque_std_nmm == pytest.approx(math.sqrt((-Q + math.sqrt(Q * Q + 4 * Q * R)) / 2), rel=0.05)
    # the state is the model's equilibrium under the estimated load
    _, g, _ = arm.model.problem.engine.evaluate(e.x, cm.params({"V1": 0.3, "V3": 0.4, "V4": 0.4},
                                                               e.torque_nmm))
    assert np.max(np.abs(g * arm.model.problem.scale)) < 1e-3


def test_imu_reads_zero_at_the_resting_pose_and_the_quantities_agree():
    from modarm.arm.statics import resting
    seq, arm, cm = _model()
    rest = resting(arm)
    assert cm.sensors[0].measure(arm, rest.x, {})[0] == pytest.approx(0.0, abs=1e-9)
    _, state = predict(arm, {"torsion_1.twist+": 0.2, "torsion_2.twist+": 0.2})
    q = cm.quantities.value("rotation_deg", state.x)
    assert q == pytest.approx(cm.sensors[0].measure(arm, state.x, {})[0], abs=1e-9)
    assert q == pytest.approx(modarm.solve(arm, {"torsion_1.twist+": 0.2,
                                                 "torsion_2.twist+": 0.2}).tip.rotation_deg, abs=1e-6)


# ------------------------------------------------------------ valves and laws
def test_a_proportional_valve_is_never_commanded_above_its_limit():
    from modarm.control.controllers import PwmParams, ValveDrive
    _, _, cm = _model()
    drive = ValveDrive(cm, ["V1", "V2"], PwmParams(), 0.0, {})
    for k, effort in enumerate([10.0, 0.25, -3.0, 1e9, -1e9, 0.0]):
        out = drive.command(0.01 * k, effort)
        for v, c in drive.last.items():
            assert c.pressure_mpa <= 0.4 + 1e-12
    assert drive.last["V1"] == ValveCommand(False, 0.0) and drive.last["V2"] == ValveCommand(False, 0.0)
    assert drive.effort_range == (-0.4, 0.4)


def test_the_pressure_loop_commands_beyond_the_demand_within_the_limit():
    from modarm.control.controllers import PressureLoopParams, PwmParams, ValveDrive
    _, _, cm = _model()
    assert PressureLoopParams().kp == 0.0                  # off by default (docs/control.md)
    drive = ValveDrive(cm, ["V1", "V2"], PwmParams(), 0.0, {}, PressureLoopParams(kp=2.0))
    drive.command(0.01, 0.3, {"V1": 0.25, "V2": 0.0})     # 0.3 + 2 (0.3 - 0.25)
    assert drive.last["V1"] == ValveCommand(True, pytest.approx(0.4))
    drive.command(0.02, 0.3, {"V1": 0.1, "V2": 0.0})      # 0.7 asked: the 0.4 MPa limit
    assert drive.last["V1"] == ValveCommand(True, 0.4)
    drive.command(0.03, 0.3, {"V1": 0.35, "V2": 0.0})     # above the demand: below it
    assert drive.last["V1"].pressure_mpa == pytest.approx(0.2)
    drive.command(0.04, 0.1, {"V1": 0.35, "V2": 0.0})     # a demand is never a vent
    assert drive.last["V1"] == ValveCommand(True, 0.001)
    drive.command(0.05, 0.0, {"V1": 0.35, "V2": 0.0})     # no demand: vented
    assert drive.last["V1"] == ValveCommand(False, 0.0)
    drive.command(0.06, 0.3, {"V2": 0.0})                 # no reading of V1: the demand
    assert drive.last["V1"] == ValveCommand(True, 0.3)
    off = ValveDrive(cm, ["V1", "V2"], PwmParams(), 0.0, {})
    off.command(0.01, 0.3, {"V1": 0.1})                  # kp 0: the demand itself
    assert off.last["V1"] == ValveCommand(True, 0.3)


def test_the_derivative_by_default_only_in_motion_on_a_sensed_rate_and_proportional_valves():
    from modarm.control.controllers import KD_DEFAULT, PidController, default_kd
    seq, _, cm = _model()
    step = seq.control.steps[0]                          # rotation_deg, V1 V2 proportional
    assert cm.dynamic_plant is None and default_kd(None, cm, step) == 0.0   # plant unknown
    cm.dynamic_plant = False                             # quasi-static: no inertia
    assert default_kd(None, cm, step) == 0.0
    cm.dynamic_plant = True                              # in motion
    assert KD_DEFAULT == 1e-4 and default_kd(None, cm, step) == KD_DEFAULT
    assert default_kd(3e-4, cm, step) == 3e-4 and default_kd(0.0, cm, step) == 0.0
    twist = dataclasses.replace(step, quantity="torsion_1.twist_deg")   # no sensor's rate
    assert default_kd(None, cm, twist) == 0.0
    from modarm.control.model import ControlModel
    onoff = modarm.load_sequence(HOLD, ROOT / "arms" / "cap_opener_imu.yaml")   # on/off valves
    arm = modarm.build_arm_file(onoff.arm)
    cm2 = ControlModel(arm, onoff.valves, onoff.arm.group_valve, 0.4, cm.sensors,
                       dynamic_plant=True)
    assert default_kd(None, cm2, onoff.control.steps[0]) == 0.0
    law = PidController()
    law.prepare(cm, step)
    law.start(0.0, 0.1, (-0.4, 0.4))
    u0, _ = law.step(0.01, 0.01, 60.0, 60.0, None, rate=0.0)
    u1, _ = law.step(0.02, 0.01, 60.0, 60.0, None, rate=100.0)   # rising at 100 deg/s
    assert u0 - u1 == pytest.approx(KD_DEFAULT * 100.0)         # held back, unfiltered


def test_pwm_keeps_minimum_on_off_times_and_the_switching_rate():
    from modarm.control.controllers import PwmParams, ValveDrive
    from modarm.control.model import ControlModel
    seq = modarm.load_sequence(HOLD, ROOT / "arms" / "cap_opener_imu.yaml")
    arm = modarm.build_arm_file(seq.arm)
    cm = ControlModel(arm, seq.valves, seq.arm.group_valve, 0.4, [])
    pwm = PwmParams(period_s=0.05, min_on_s=0.03, min_off_s=0.02, max_switch_hz=10.0)
    assert pwm.period == pytest.approx(0.2)     # two switches a period: 10 per second
    drive = ValveDrive(cm, ["V1"], pwm, 0.0, {})
    states, dt = [], 0.001
    for k in range(4000):
        drive.command(k * dt, 0.1)               # duty 0.25 of the 0.4 MPa supply
        states.append(drive.last["V1"].energised)
    s = np.array(states)
    edges = np.flatnonzero(np.diff(s.astype(int)))
    runs = np.diff(edges) * dt
    assert drive.switches["V1"] <= 10 * 4 + 1
    assert runs.min() >= 0.02 - 1e-9
    assert drive.duty(4.0)["V1"] == pytest.approx(0.25, abs=0.01)
    # a duty below half the minimum on-time is no pulse at all
    drive2 = ValveDrive(cm, ["V1"], pwm, 0.0, {})
    for k in range(1000):
        drive2.command(k * dt, 0.4 * 0.01 / 0.2)
    assert drive2.switches["V1"] == 0


def test_pi_does_not_wind_up_while_saturated():
    from modarm.control.controllers import _PiCore
    core = _PiCore(0.0, 1.0)
    core.reset(0.0, 0.0, 0.0, 0.4)
    for _ in range(1000):                         # 10 s far below the target
        u, sat = core(0.01, 50.0, 0.0, 0.0)
    assert u == 0.4 and sat
    assert core.integral <= 0.4 + 0.01 * 50.0     # not 500
    u, _ = core(0.01, -1.0, 0.0, 0.0)             # the error turns: at once off the limit
    assert u < 0.4


def test_simulated_sensors_are_seeded_delayed_and_faulted():
    from modarm.control.sensors import SensorFault, SimulatedSensors
    _, arm, cm = _model()

    def run(seed, faults=()):
        bank = SimulatedSensors(cm.sensors, seed, faults)
        out = []
        for k in range(50):
            bank.sample(0.01 * k, arm, arm.model.x_rest, {"V1": 0.1})
            out += bank.take()
        return out
    a, b, c = run(1), run(1), run(2)
    assert [r.value for r in a] == [r.value for r in b]
    assert [r.value for r in a] != [r.value for r in c]
    imu = [r for r in a if r.sensor == "tip_imu"]
    assert all(r.received_s == pytest.approx(r.t_s + 0.010) for r in imu)
    stopped = [r for r in run(1, [SensorFault("tip_imu", stops_at_s=0.2)]) if r.sensor == "tip_imu"]
    assert max(r.t_s for r in stopped) == pytest.approx(0.19)


# -------------------------------------------------------------- the YAML sections
def test_sensor_errors_name_the_line(tmp_path):
    text = SENSED.read_text().replace("valve: V2, rate_hz", "valve: V9, rate_hz")
    p = _write(tmp_path, "arm.yaml", text)
    line = next(i for i, t in enumerate(text.splitlines(), 1) if "V9" in t)
    with pytest.raises(ConfigError, match=rf"arm.yaml:{line}: sensors.p2.valve: unknown valve "
                                          rf"'V9' \(valves: V1, V2, V3, V4\)"):
        modarm.load_sequence(HOLD, p)
    text2 = SENSED.read_text().replace("type: imu", "type: sonar")
    with pytest.raises(ConfigError, match=r"sensors.tip_imu.type: unknown sensor type 'sonar' "
                                          r"\(available: imu, length, markers, pressure\)"):
        modarm.load_sequence(HOLD, _write(tmp_path, "arm2.yaml", text2))
    text3 = SENSED.read_text().replace("noise: 0.5,", "noise: -1,")
    with pytest.raises(ConfigError, match=r"sensors.tip_imu.noise: must be a finite number >= 0"):
        modarm.load_sequence(HOLD, _write(tmp_path, "arm3.yaml", text3))


@pytest.mark.parametrize("control, message", [
    ("{controller: lqr, target: 60, valves: [V1]}",
     r"steps\[0\].control.controller: unknown controller 'lqr' \(available: inverse_pi, mpc, pid\)"),
    ("{controller: mpc, target: 60, valves: [V1], horizon_s: 0.01}",
     r"steps\[0\].control.horizon_s: horizon_s / dt_s must be 1 .. 100 steps, got 0.333333"),
    ("{controller: pid, target: 60, valves: [V1, V3]}\n    valves: {V3: 'on'}",
     r"steps\[0\].control.valves\[1\]: valve V3 is driven by the controller and also set"),
    ("{controller: pid, target: {sine: {amplitude: 3}}, valves: [V1]}",
     r"steps\[0\].control.target: sine: \{offset, amplitude, period_s\} \(period_s required\)"),
    ("{controller: pid, target: 60, quantity: tip.twist, valves: [V1]}",
     r"steps\[0\].control.quantity: unknown quantity 'tip.twist' \(known: rotation_deg, height_mm, "
     r"torsion_1.twist_deg"),
    ("{controller: inverse_pi, target: 60, quantity: height_mm, valves: [V3]}",
     r"steps\[0\].control.quantity: controller inverse_pi controls rotation_deg only, not height_mm"),
    ("{controller: pid, target: 60, valves: [V1], kp: -1}",
     r"steps\[0\].control.kp: must be a finite number >= 0, got -1"),
    ("{controller: pid, target: 60, valves: [V1], gain: 2}",
     r"steps\[0\].control: unknown key 'gain' \(known: controller, target, quantity, valves, source, "
     r"pwm, pressure_loop, abort_error, abort_after_s, max_unconverged, kp, ki, kd, d_filter_s\)"),
    ("{controller: inverse_pi, target: 60, valves: [V1], kd: -0.001}",
     r"steps\[0\].control.kd: must be a finite number >= 0, got -0.001"),
    ("{controller: pid, target: 60, valves: [V1], pressure_loop: {kp: -1}}",
     r"steps\[0\].control.pressure_loop.kp: must be a number in 0 .. 20, got -1"),
])
def test_control_step_errors_name_the_line(tmp_path, control, message):
    p = _write(tmp_path, "seq.yaml", f"arm: {SENSED}\nsteps:\n  - name: hold\n    duration_s: 1\n"
                                     f"    control: {control}\n")
    with pytest.raises(ConfigError, match=rf"seq.yaml:\d+: {message}"):
        modarm.load_sequence(p)


def test_plant_faults_name_a_sensor_of_the_arm(tmp_path):
    p = _sequence(tmp_path, """\
        plant:
          faults: [{sensor: camera, stops_at_s: 1}]
        steps:
          - {name: hold, duration_s: 1, control: {controller: pid, target: 60, valves: [V1]}}
        """)
    with pytest.raises(ConfigError, match=r"seq.yaml:3: plant.faults\[0\].sensor: unknown sensor "
                                          r"'camera' \(the arm's: tip_imu, p1, p2\)"):
        modarm.load_sequence(p)


# --------------------------------------------------------- in motion (--dynamics)
def _run(path, arm=None, **opts):
    seq = modarm.load_sequence(path, arm)
    return modarm.run_sequence(seq, modarm.RunOptions(dynamics=True, progress=False, **opts))


def _hold_results(log):
    from modarm.control.results import recovery, rms_over
    s = log.as_dict()["signals"]
    t = np.asarray(s["t_s"])
    load = np.asarray(s["estimated_load"])[t >= t[-1] - 2.0]
    return recovery(s, 2.0, 2.0), rms_over(s, t[-1] - 2.0), float(np.mean(load)), s


@pytest.mark.slow
@pytest.mark.parametrize("controller, back_within_s", [
    ("inverse_pi", 0.5), ("pid", 0.5),    # the bound
    ("mpc", 0.6)])                         # docs/control.md: 0.56 s, no derivative
def test_hold_twist_rejects_an_unknown_torque(tmp_path, controller, back_within_s):
    text = HOLD.read_text().replace("../arms", str(ROOT / "arms"))
    p = _write(tmp_path, "hold.yaml", text.replace("controller: inverse_pi",
                                                   f"controller: {controller}"))
    log = _run(p)
    rec, rms, load, s = _hold_results(log)
    entry = log.as_dict()["control"][0]
    assert entry["controller"] == controller and entry["quantity"] == "rotation_deg"
    assert entry["unit"] == "deg" and entry["error_of"] == "truth"
    assert rms <= 1.0
    assert abs(load - -250.0) <= 25.0
    # back within ±2° of 60° after the step (docs/control.md)
    assert rec["back_within_s"] is not None and rec["back_within_s"] <= back_within_s
    assert max(max(s["V1"]), max(s["V2"])) <= 0.4


@pytest.mark.slow
@pytest.mark.parametrize("controller, back_within_s", [
    ("inverse_pi", 0.5),
    ("pid", 0.6)])       # docs/control.md: 0.53 s, the estimate's bias on other materials
def test_hold_twist_on_a_plant_of_other_materials(tmp_path, controller, back_within_s):
    text = HOLD.read_text().replace("../arms", str(ROOT / "arms"))
    text = text.replace("  seed: 1\n", "  seed: 1\n  materials: paper\n")
    p = _write(tmp_path, "hold.yaml", text.replace("controller: inverse_pi",
                                                   f"controller: {controller}"))
    rec, rms, load, _ = _hold_results(_run(p))
    assert rec["back_within_s"] is not None and rec["back_within_s"] <= back_within_s
    assert rms <= 1.0
    assert abs(load - -250.0) <= 25.0
    assert load < -260.0    # -273 (-247 on the model's own): the plant's compliance is not the model's


@pytest.mark.slow
def test_track_twist_on_a_plant_of_other_materials(tmp_path):
    text = TRACK.read_text().replace("../arms", str(ROOT / "arms"))
    p = _write(tmp_path, "track.yaml", text.replace("  seed: 2\n", "  seed: 2\n  materials: paper\n"))
    entry = [e for e in _run(p).as_dict()["control"] if e["step"] == "track"][0]
    assert entry["rms_error"] <= 1.5


@pytest.mark.slow
def test_without_the_derivative_the_twist_mode_rings_past_half_a_second(tmp_path):
    # what the default kd is for: the 4-5 Hz ringing after the step, damped from the IMU's
    # rate (docs/control.md); with kd 0 inverse_pi is back within ±2° only after ~0.7 s
    text = HOLD.read_text().replace("../arms", str(ROOT / "arms"))
    p = _write(tmp_path, "hold.yaml", text.replace("valves: [V1, V2]", "valves: [V1, V2]\n      kd: 0"))
    rec, rms, _, _ = _hold_results(_run(p))
    assert rec["back_within_s"] is not None and rec["back_within_s"] > 0.6
    assert rms <= 1.0


@pytest.mark.slow
def test_hold_twist_open_loop_misses_by_more_than_10_degrees():
    from modarm.run.trace import TraceSink
    trace = TraceSink()
    seq = modarm.load_sequence(ROOT / "sequences" / "hold_twist_open.yaml")
    assert seq.control is not None and not seq.control.steps   # a plant, no control step
    log = modarm.run_sequence(seq, modarm.RunOptions(dynamics=True, progress=False), sinks=[trace])
    resolved = log.as_dict()["resolved"][0]
    assert resolved["error"]["rotation_deg"] == pytest.approx(0.0, abs=0.1)  # 60° without the load
    tr = trace.trace()
    rot = tr.tip_rotation_deg - tr.tip_rotation_deg[0]    # from the resting pose (t = 0)
    before = rot[(tr.t_s > 1.5) & (tr.t_s < 2.0)]
    after = rot[tr.t_s > 4.0]
    assert abs(float(np.mean(before)) - 60.0) < 3.0
    assert 60.0 - float(np.max(after)) > 10.0


@pytest.mark.slow
def test_track_twist_rms():
    log = _run(TRACK)
    entry = [e for e in log.as_dict()["control"] if e["step"] == "track"][0]
    assert entry["rms_error"] <= 1.5
    assert entry["saturated_fraction"] < 0.05


@pytest.mark.slow
def test_the_imu_stops_and_the_run_aborts_vented(tmp_path):
    text = HOLD.read_text().replace("../arms", str(ROOT / "arms")).replace(
        "    - {at_s: 2.0, torque_nmm: -250}",
        "    - {at_s: 2.0, torque_nmm: -250}\n  faults:\n    - {sensor: tip_imu, stops_at_s: 3.0}")
    p = _write(tmp_path, "fault.yaml", text)
    out = tmp_path / "run.json"
    r = subprocess.run([sys.executable, "-m", "modarm", "run", str(p), "--dynamics", "--json",
                        str(out)], capture_output=True, text=True, timeout=900)
    assert r.returncode == 1
    assert "ControlFault: sensor 'tip_imu' silent since t = 3.000 s (3 of its 10 ms periods)" in r.stderr
    assert "all valves vented" in r.stderr
    d = json.loads(out.read_text())
    assert d["aborted"].startswith("ControlFault: sensor 'tip_imu' silent")
    assert d["run_s"] <= 3.0 + 3 * 0.010 + 1e-9
    vents = [v for v in d["valves"] if v["t_s"] == d["run_s"]]
    assert {v["valve"] for v in vents} >= {"V1", "V3", "V4"} and not any(v["state"] for v in vents)
    assert d["control"][0]["step"] == "hold" and d["signals"]["t_s"][-1] <= d["run_s"]


def test_targets_constant_breakpoints_and_sine():
    from modarm.control.steps import parse_target
    bp = parse_target([[0, 10], [2, 30], [3, 30]])
    assert [bp.at(t) for t in (-1, 0, 1, 2.5, 9)] == [10, 10, 20, 30, 30]
    assert bp.range() == (10, 30)
    sine = parse_target({"sine": {"offset": 30, "amplitude": 30, "period_s": 5}})
    assert sine.at(1.25) == pytest.approx(60) and sine.at(3.75) == pytest.approx(0)
    assert sine.range() == (0, 60)
    with pytest.raises(ConfigError, match=r"breakpoints' times must not decrease"):
        parse_target([[1, 0], [0, 1]])


def test_markers_and_length_read_the_top_triangle_and_estimate_torque_and_force():
    from modarm.arm.drawing import drawing
    from modarm.control.estimators import EnergyEstimator, EnergyParams
    from modarm.control.model import ControlModel
    from modarm.control.sensors import (ImuSensor, LengthSensor, MarkerSensor, Reading)
    from modarm.physics.topology import TOP
    seq, arm, _ = _model()
    imu = ImuSensor("imu", ImuSensor.Params(type="imu", noise=0.5))
    cam = MarkerSensor("cam", MarkerSensor.Params(type="markers", module="lift", noise=0.3))
    wire = LengthSensor("wire", LengthSensor.Params(type="length", noise=0.1))
    cm = ControlModel(arm, seq.valves, seq.arm.group_valve, 0.4, [imu, cam, wire])
    valves = {"V1": 0.25, "V3": 0.4, "V4": 0.4}
    _, state = predict(arm, cm.group_pressures(valves), Loads(torque_nmm=-150, force_n=-1.5))
    V = drawing(arm, state).vertices
    np.testing.assert_allclose(cam.measure(arm, state.x, {}), V[24:36][list(TOP)].ravel(), atol=1e-9)
    top = V[36:48][list(TOP)].mean(axis=0)
    assert wire.measure(arm, state.x, {})[0] == pytest.approx(float(np.linalg.norm(top)), abs=1e-9)
    est = EnergyEstimator(EnergyParams(loads=["torque", "force"], noise_floor=0.01))
    est.start(cm)
    latest = {s.name: Reading(s.name, 0.0, 0.0, tuple(s.measure(arm, state.x, valves)))
              for s in (imu, cam, wire)}
    for k in range(30):
        e = est.update(0.01 * k, latest, valves)
    assert e.converged and e.residual < 1e-3
    assert e.torque_nmm == pytest.approx(-150.0, abs=0.5)
    assert e.force_n == pytest.approx(-1.5, abs=0.02)


def _quasi_static(tmp_path, body: str, **opts):
    p = _sequence(tmp_path, body)
    return modarm.run_sequence(modarm.load_sequence(p), modarm.RunOptions(progress=False, **opts))


def test_the_truth_estimator_gives_the_plant_and_plots_are_drawn(tmp_path):
    log = _quasi_static(tmp_path, """\
        initial: {V3: on, V4: on}
        settle_s: 0.2
        estimator: {truth: {}}
        plant: {loads: [{at_s: 0.5, torque_nmm: -100}]}
        steps:
          - name: hold
            duration_s: 0.6
            control: {controller: pid, target: 30, valves: [V1, V2]}
        """, plots=tmp_path / "plots")
    s = log.as_dict()["signals"]
    np.testing.assert_allclose(s["estimate"], s["truth"], atol=1e-12)
    t = np.asarray(s["t_s"])
    np.testing.assert_allclose(np.asarray(s["estimated_load"])[t >= 0.5], -100.0)
    np.testing.assert_allclose(np.asarray(s["estimated_load"])[t < 0.5], 0.0)
    assert (tmp_path / "plots" / "control.png").stat().st_size > 10000
    assert any(f.endswith("control.png") for f in log.figures)


@pytest.mark.parametrize("extra, cause", [
    ("plant: {faults: [{sensor: tip_imu, nan_at_s: 0.4}]}",
     r"ControlFault: sensor 'tip_imu' read nan, nan at t = 0.400 s"),
    ("plant: {loads: [{at_s: 0.3, torque_nmm: -400}]}",
     r"ControlFault: rotation_deg off its target by -\d+\.\d\d deg for 0.20 s \(bound 5 for 0.2 s\)"),
])
def test_the_loop_aborts_vented_naming_the_cause(tmp_path, extra, cause):
    with pytest.raises(AbortedRun, match=rf"run aborted at t = \d\.\d+ s in step 'hold': {cause}; "
                                         rf"all valves vented"):
        _quasi_static(tmp_path, f"""\
            initial: {{V3: on, V4: on}}
            settle_s: 0.2
            {extra}
            steps:
              - name: hold
                duration_s: 1.0
                control: {{controller: pid, target: 30, valves: [V1, V2], abort_error: 5, abort_after_s: 0.2}}
            """)


def test_modarm_run_prints_each_control_step(tmp_path):
    p = _sequence(tmp_path, """\
        initial: {V3: on, V4: on}
        settle_s: 0.2
        steps:
          - name: hold
            duration_s: 0.5
            control: {controller: pid, target: 20, valves: [V1, V2]}
        """)
    r = subprocess.run([sys.executable, "-m", "modarm", "run", str(p), "--quiet", "--json",
                        str(tmp_path / "run.json")], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    entry = json.loads((tmp_path / "run.json").read_text())["control"][0]
    line = (f"control 'hold' (pid on rotation_deg): RMS {entry['rms_error']:.2f} deg, max "
            f"{entry['max_error']:.2f} deg, final {entry['final_error']:+.2f} deg")
    assert line in r.stdout


def test_a_sequence_switches_controller_without_a_bump(tmp_path):
    log = _quasi_static(tmp_path, """\
        initial: {V3: on, V4: on}
        settle_s: 0.2
        steps:
          - name: first
            duration_s: 0.5
            control: {controller: pid, target: 40, valves: [V1, V2]}
          - name: second
            duration_s: 0.5
            control: {controller: inverse_pi, target: 40, valves: [V1, V2]}
          - {name: open, duration_s: 0.2, valves: {V1: 'off'}}
        """)
    d = log.as_dict()
    assert [(e["step"], e["controller"]) for e in d["control"]] == [("first", "pid"),
                                                                    ("second", "inverse_pi")]
    s = d["signals"]
    k = s["step"].index("second")
    assert abs(s["V1"][k] - s["V1"][k - 1]) < 0.01     # bumpless: the integral takes over
    # the open-loop step after them is not controlled: no signals, its own valve state
    assert "open" not in s["step"] and d["valves"][-1]["valve"] in ("V1", "V2", "V3", "V4")


def test_a_control_step_after_a_target_step_keeps_its_resolved_valves(tmp_path):
    p = _sequence(tmp_path, """\
        initial: {V4: on}
        settle_s: 0.2
        steps:
          - {name: lift, duration_s: 0.3, target: {tip.rotation_deg: 1.129, use: [V3], tolerance_deg: 0.5}}
          - name: hold
            duration_s: 0.3
            control: {controller: pid, target: 30, valves: [V1, V2]}
        """)
    seq = modarm.load_sequence(p)
    modarm.run_sequence(seq, modarm.RunOptions(progress=False))
    assert seq.control.steps[0].fixed == {"V4": ValveCommand(True, 0.4), "V3": ValveCommand(True, 0.4)}


def test_mpc_holds_its_target_without_offset_within_the_limits(tmp_path):
    log = _quasi_static(tmp_path, """\
        initial: {V3: on, V4: on}
        settle_s: 0.2
        plant: {loads: [{at_s: 1.0, torque_nmm: -150}]}
        steps:
          - name: hold
            duration_s: 2.0
            control: {controller: mpc, target: 40, valves: [V1, V2]}
        """)
    entry = log.as_dict()["control"][0]
    s = log.as_dict()["signals"]
    assert entry["controller"] == "mpc"
    assert abs(entry["final_error"]) < 0.5
    assert max(s["V1"]) <= 0.4 and max(s["V2"]) <= 0.4
    assert np.mean(np.asarray(s["estimated_load"])[-20:]) == pytest.approx(-150.0, abs=15.0)


def test_pid_controls_a_module_twist(tmp_path):
    log = _quasi_static(tmp_path, """\
        initial: {V3: on, V4: on}
        settle_s: 0.2
        steps:
          - name: twist
            duration_s: 1.5
            control: {controller: pid, quantity: torsion_1.twist_deg, target: 15, valves: [V1, V2]}
        """)
    entry = log.as_dict()["control"][0]
    assert entry["quantity"] == "torsion_1.twist_deg" and entry["unit"] == "deg"
    assert abs(entry["final_error"]) < 0.5
