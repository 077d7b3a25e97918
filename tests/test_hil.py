"""Hardware in the loop (docs/hardware.md): the modarm protocol's version 2, the plant
behind ``modarm emulate --plant``, the controller's clock, and closed-loop runs over the
pseudo-terminal against the same runs in process."""
from __future__ import annotations

import json
import math
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import modarm
from modarm.errors import AbortedRun, ConfigError
from modarm.hw.emulator import DeviceEmulator
from modarm.hw.links.modarm import lineproto as lp
from modarm.hw.serial_backend import SerialBackend
from modarm.plan import ValveCommand, ValveSpec
from hil_gap import zoh_gaps
from realtime import priority, realtime

ROOT = Path(__file__).resolve().parents[1]
SENSED = ROOT / "arms" / "cap_opener_sensed.yaml"
HOLD = ROOT / "sequences" / "hold_twist.yaml"
TRACK = ROOT / "sequences" / "track_twist.yaml"
OPEN_LOOP = ROOT / "sequences" / "cap_opening.yaml"


class _Sink:
    def __init__(self):
        self.events = []

    def io(self, t_s, direction, data, note=""):
        self.events.append((direction, bytes(data)))

    def message(self, t_s, text):
        self.events.append(("msg", text))


# ------------------------------------------------------------------ the protocol, v2
def test_version_2_frames_exact_bytes():
    hello = lp.HelloReply(2, 16, True, True, ("I0", "A0", "A1", "T0"))
    assert lp.encode_frame(0, lp.ACK, *hello.args()) == b"$0,ACK,2,16,PRS,I0,A0,A1,T0*5B\n"
    assert lp.HelloReply.from_args(("2", "16", "PRS", "I0", "A0", "A1", "T0")) == hello
    # a version-1 reply has exactly three arguments, and no S
    assert lp.HelloReply(1, 16, True, True, ("I0",)).args() == ("1", "16", "PR")
    with pytest.raises(ValueError, match="lists inputs I0 without feature S"):
        lp.HelloReply.from_args(("2", "16", "PR", "I0"))
    assert lp.encode_frame(7, lp.SENSE) == b"$7,SENSE*7D\n"
    reply = lp.SenseReply(123456789, (("I0", 2000, (0.8660254, 0.0, 0.0, 0.5, 0.0, 0.0, -12.345)),
                                      ("A0", 0, (430.0,))))
    frame = lp.encode_frame(7, lp.ACK, *reply.args(), max_line=lp.MAX_LINE_V2)
    assert frame == (b"$7,ACK,123456789,I0,2000,0.86603,0.00000,0.00000,0.50000,0.00,0.00,"
                     b"-12.35,A0,0,430*2A\n")
    back = lp.SenseReply.from_args(lp.parse_frame(frame).args)
    assert back.t_us == 123456789 and back.readings[1] == ("A0", 0, (430.0,))
    assert back.readings[0][2][3] == 0.5 and back.readings[0][2][6] == -12.35
    with pytest.raises(ValueError, match="input I0 needs its age and 7 values"):
        lp.SenseReply.from_args(("1", "I0", "0", "1", "0"))
    # the host splits its SENSE so that every reply fits a version-2 line
    groups = lp.sense_groups(["I0", "I1", "I2", "A0", "A1", "T0"])
    assert [n for g in groups for n in g] == ["I0", "I1", "I2", "A0", "A1", "T0"]
    assert all(sum(lp.READING_BYTES[n[0]] for n in g) <= lp.MAX_LINE_V2 - 23 for g in groups)


def test_a_version_2_host_negotiates_down_and_runs_a_version_1_controller_unchanged():
    valves = (ValveSpec("V1", ("bench",), 2, 0.4),)
    with DeviceEmulator("modarm", protocol_version=1) as emu:
        sink = _Sink()
        be = SerialBackend(emu.path, protocol="modarm", readback_s=None)
        be.open(valves, 0.4, sink)
        be.apply(0.0, {"V1": ValveCommand(True, 0.4)})
        be.close()
        # offered 2, refused, offered 1: the rest is today's version-1 session
        assert emu.received.startswith(b"$0,HELLO,2,500*81\n$1,HELLO,1,500*B3\n$2,VENT*ED\n"
                                       b"$3,SET,2,1*13\n")
        assert emu.sent.startswith(b"$0,NAK,ARG*46\n$1,ACK,1,16,PR*57\n")


def _closed_loop_refusal(emu_options, arm=None):
    seq = modarm.load_sequence(HOLD, arm)
    with DeviceEmulator("modarm", **emu_options) as emu:
        # the arm file's protocol (modarm) and its options
        opts = modarm.RunOptions(backend="serial", port=emu.path, progress=False)
        with pytest.raises(ConfigError) as info:
            modarm.run_sequence(seq, opts)
        energised = [e for e in emu.timeline if any(e.outputs.values())]
        return str(info.value), energised


def test_a_closed_loop_on_a_version_1_controller_is_refused_before_any_valve_moves():
    message, energised = _closed_loop_refusal({"protocol_version": 1})
    assert ("sensor 'tip_imu' needs input I0, which the controller on /dev/pts/" in message
            and "does not have (the controller speaks protocol version 1, which has no sensor "
                "frames)" in message)
    assert message.endswith("; the run did not start, no valve was energised") and energised == []


def test_a_version_1_host_and_a_version_2_controller(tmp_path):
    # the other way round: a host that offers 1 gets a version-1 session, open loop runs
    valves = (ValveSpec("V1", ("bench",), 2, 0.4),)
    with DeviceEmulator("modarm") as emu:
        be = SerialBackend(emu.path, protocol="modarm", readback_s=None, protocol_version=1)
        be.open(valves, 0.4, _Sink())
        be.apply(0.0, {"V1": ValveCommand(True, 0.4)})
        assert emu.outputs()[2] == 1
        be.close()
        assert emu.received.startswith(b"$0,HELLO,1,500*27\n") and b"$0,ACK,1,16,PR*C3\n" in emu.sent
    arm = tmp_path / "v1_host.yaml"
    arm.write_text(SENSED.read_text().replace("  baud: 115200", "  baud: 115200\n  options: {protocol_version: 1}"))
    message, energised = _closed_loop_refusal({"plant": _CountingPlant()}, arm)
    assert "the controller speaks protocol version 1, which has no sensor frames" in message
    assert energised == []


# ------------------------------------------------------------------ the clock
class _CountingPlant:
    """A plant with one analog input that reads its own tick count (no arm)."""

    def __init__(self):
        self.n = 0

    def start(self, now):
        self.t0 = now

    def step(self, now, setpoints, asked=False):
        self.n += 1

    def command(self, now, setpoints):
        pass

    def inputs(self):
        return ("A0",)

    def latest(self, now):
        return {"A0": (now - 0.002, (float(self.n % 1000),))}

    def pressures_kpa(self):
        return {}


def test_the_host_recovers_the_controllers_clock_offset_and_drift():
    offset, drift = 12.345, 200.0
    with DeviceEmulator("modarm", plant=_CountingPlant(), clock_offset_s=offset,
                        clock_drift_ppm=drift) as emu:
        be = SerialBackend(emu.path, protocol="modarm", readback_s=None)
        be.sense({"A0": "p"})
        be.open((ValveSpec("V1", ("bench",), 2, 0.4),), 0.4, _Sink())
        t_end = time.monotonic() + 4.0
        k = 0
        while time.monotonic() < t_end:
            be.advance(0.01 * k)
            be.take_readings()
            k += 1
            time.sleep(0.005)
        be.clock.fit()
        created = emu.device.created
        h = be.clock.h_ref
        true_offset = offset + (h - created) * (1 + drift * 1e-6) - h
        be.close()
    assert abs(be.clock.offset_s() - true_offset) < 1e-3
    assert abs(be.clock.drift_ppm - drift) < 100.0
    assert be.link_report()["clock"]["exchanges"] >= 200


# ------------------------------------------------------------- runs over the pty
def _emulator(tmp_path, protocol, seq, *extra):
    record = tmp_path / "plant.json"
    p = subprocess.Popen([sys.executable, "-m", "modarm", "emulate", "--protocol", protocol,
                          "--plant", str(SENSED), "--plant-sequence", str(seq), "--record",
                          str(record), *extra], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         text=True, preexec_fn=priority)
    port = p.stdout.readline().strip()
    assert port.startswith("/dev/pts/"), p.stderr.read()
    return p, port, record


def _stop(p):
    p.terminate()
    p.communicate(timeout=20)


def _over_pty(tmp_path, protocol, seq_path, *extra, expect_abort=False):
    """The sequence run on the serial backend (in this process: the in-process run's
    feedforward tables are reused) against ``modarm emulate --plant`` (a process of its
    own, as an operator runs it)."""
    p, port, record = _emulator(tmp_path, protocol, seq_path, *extra)
    out = tmp_path / "hil.json"
    abort = None
    try:
        seq = modarm.load_sequence(seq_path)
        opts = modarm.RunOptions(backend="serial", port=port, protocol=protocol,
                                 json_path=str(out), progress=False)
        with realtime():
            if expect_abort:
                with pytest.raises(AbortedRun) as info:
                    modarm.run_sequence(seq, opts)
                abort = str(info.value)
            else:
                modarm.run_sequence(seq, opts)
    finally:
        _stop(p)
    return json.loads(out.read_text()), json.loads(record.read_text()), abort


def _in_process(seq_path, tmp_path):
    out = tmp_path / "inproc.json"
    modarm.run_sequence(modarm.load_sequence(seq_path),
                        modarm.RunOptions(json_path=str(out), progress=False))
    return json.loads(out.read_text())


@pytest.mark.slow
@pytest.mark.parametrize("seq_path", [HOLD, TRACK], ids=["hold_twist", "track_twist"])
def test_the_closed_loop_over_the_pty_matches_the_run_in_process(tmp_path, seq_path):
    ref = _in_process(seq_path, tmp_path)
    hil, record, _ = _over_pty(tmp_path, "modarm", seq_path)
    gaps = zoh_gaps(hil, ref)
    assert len(gaps.t_s) > 400 and gaps.worst()[0] < 2.0, gaps.worst()
    assert gaps.aligned_share_above(2.0) <= 0.01, gaps.aligned_share_above(2.0)
    s = hil["signals"]
    for column in ("truth", "sensed", "estimate", "truth_t_s"):
        assert np.all(np.isfinite(np.asarray(s[column], float)[np.asarray(s["t_s"]) >= 1.0]))
    plant = hil["plant"]
    assert plant["kind"] == "serial" and plant["protocol_version"] == 2
    assert plant["inputs"] == ["I0", "A0", "A1", "T0"] and plant["reports_truth"] is True
    assert record["plant"]["truth"]["columns"][:4] == ["session", "t_s", "rotation_deg", "height_mm"]
    entries = {e["step"]: e for e in hil["control"]}
    refs = {e["step"]: e for e in ref["control"]}
    for name, e in entries.items():
        # a host that stalls (a busy machine) makes a reading late now and then: counted
        age = e["readings"]["age"]
        assert sum(e["readings"]["dropped_late"].values()) <= 0.01 * age["n"], e["readings"]
        assert age["max_ms"] <= 10 + 10 + 10 + 1e-6    # latency, one period, max_late_ms
    if seq_path == HOLD:
        r_hil = modarm.control_summary(hil, disturbance_s=2.0)
        r_ref = modarm.control_summary(ref, disturbance_s=2.0)
        assert r_hil["rms_last_deg"] <= 1.0 and r_ref["rms_last_deg"] <= 1.0
        assert abs(r_hil["estimated_load_nmm"] + 250.0) <= 25.0
        assert r_hil["recovery"]["back_within_s"] <= 1.2
    else:
        assert entries["track"]["rms_error"] <= 1.5 and refs["track"]["rms_error"] <= 1.5


# ------------------------------------------------------------- faults over the pty
PID_HOLD = """\
arm: {arm}
description: hold 40 deg by PID (the faults' test)
initial: {{V3: on, V4: on}}
settle_s: 0.5
estimator:
  energy: {{}}
plant:
  seed: 3
steps:
  - name: hold
    duration_s: 4.0
    control: {{controller: pid, quantity: rotation_deg, target: 40, valves: [V1, V2]}}
"""


def _fault_run(tmp_path, *extra):
    seq = tmp_path / "pid_hold.yaml"
    seq.write_text(PID_HOLD.format(arm=SENSED))
    hil, record, abort = _over_pty(tmp_path, "modarm", seq, *extra, expect_abort=True)
    events = record["events"]
    epoch = next(e["t"] for e in events if any(e["outputs"].values()))   # the run's t = 0
    vent = next((e["t"] for e in events if e["command"] in ("VENT", "DISCONNECT", "WATCHDOG_VENT")
                 and e["t"] > epoch + 1.0), None)
    return hil, abort, epoch, vent


@pytest.mark.slow
def test_a_silent_sensor_over_the_pty_aborts_vented_within_100_ms(tmp_path):
    hil, abort, epoch, vent = _fault_run(tmp_path, "--sensor-silent", "tip_imu@2.0")
    assert "ControlFault: sensor 'tip_imu' silent since t = 2.0" in abort
    assert hil["aborted"].startswith("ControlFault: sensor 'tip_imu' silent")
    assert vent - (epoch + 2.0 + 0.030) < 0.100       # detectable 3 periods after its last
    assert hil["control"][0]["step"] == "hold"


@pytest.mark.slow
def test_replies_30_ms_late_over_the_pty_abort_vented_within_100_ms(tmp_path):
    hil, abort, epoch, vent = _fault_run(tmp_path, "--delay-ms", "30", "--faults-from", "2.0")
    # the readings stop coming in time: the sensor is silent 3 periods after its last
    # reading in time (and a late reply that came before that is named and counted)
    assert "ControlFault: sensor 'tip_imu' silent since t = " in abort
    assert vent - (epoch + 2.0 + 0.030) < 0.100


def test_late_but_valid_readings_are_dropped_and_counted_never_used(tmp_path):
    """The loop's own rule, on readings whose ages are set: a valid reading older on arrival
    than its sensor's latency, one period and max_late_ms is counted, never used."""
    from modarm.api import make_control_loop, make_sim_backend
    from modarm.control.sensors import Reading
    seq_path = tmp_path / "pid_hold.yaml"
    seq_path.write_text(PID_HOLD.format(arm=SENSED))
    seq = modarm.load_sequence(seq_path)
    loop = make_control_loop(seq, make_sim_backend(seq))

    class Source:
        items: list = []

        def take(self):
            out, self.items = self.items, []
            return out

    loop.source, loop.truth = (src := Source()), None   # no plant: the readings alone
    step = seq.control.steps[0]
    loop.begin(0.5, step.index, {})
    # tip_imu: latency 10 ms, 10 ms period, max_late_ms 10: 30 ms old on arrival is the most
    good = [Reading("tip_imu", 0.475, 0.505, (39.0, 0.0)), Reading("p1", 0.505, 0.505, (0.1,)),
            Reading("p2", 0.505, 0.505, (0.0,))]
    src.items = good + [Reading("tip_imu", 0.470, 0.5051, (-99.0, 0.0))]     # 35.1 ms old
    loop.tick(0.51, None)
    assert loop.dropped == {"tip_imu": 1, "p1": 0, "p2": 0}
    assert loop.latest["tip_imu"].value == (39.0, 0.0)          # the late one is not used
    loop.close()
    entry = loop.control_section()[0]
    assert entry["readings"]["dropped_late"] == {"tip_imu": 1, "p1": 0, "p2": 0}
    assert entry["readings"]["age"]["n"] == 3 and entry["readings"]["age"]["max_ms"] == pytest.approx(30.0)


@pytest.mark.slow
def test_corrupted_replies_over_the_pty_abort_vented(tmp_path):
    hil, abort, epoch, vent = _fault_run(tmp_path, "--corrupt", "1", "--faults-from", "2.0")
    assert "controller did not acknowledge" in abort and "(last: corrupted reply)" in abort
    assert abort.endswith("; vent sent (its every answer to it came back garbled)")
    assert vent is not None
    assert vent - (epoch + 2.0) < 0.100


@pytest.mark.slow
def test_a_lost_link_over_the_pty_aborts(tmp_path):
    hil, abort, epoch, vent = _fault_run(tmp_path, "--disconnect-after-s", "2.0")
    assert "serial link to '/dev/pts/" in abort and "lost during" in abort
    gone = vent                               # the emulator's DISCONNECT: the cable pulled
    assert hil["aborted"] is not None and epoch + hil["run_s"] - gone < 0.100


# ------------------------------------------------------------- the host's readings
class _Backend:
    def __init__(self, readings):
        self.readings, self._reading_inputs = readings, ("I0", "A0", "T0")

    def sense(self, inputs, optional=()):
        self.inputs = dict(inputs)

    def take_readings(self):
        out, self.readings = self.readings, []
        return out

    def run_time(self, mono):
        return mono - 100.0


def test_the_host_turns_device_readings_into_sensor_readings():
    from modarm.config.arm_file import load_arm
    from modarm.hil.host import DeviceSensors
    from modarm.hil.plant import wire_values
    from modarm.hw.sensing import DeviceReading
    loaded = load_arm(str(SENSED))
    sensors = {n: cls(n, p) for n, cls, p in loaded.sensors}
    imu, p1 = sensors["tip_imu"], sensors["p1"]
    # the plant's wire values, and back: a rotation past 180 deg unwraps from the last one
    q170, q190 = wire_values(imu, (170.0, 5.0)), wire_values(imu, (190.0, 5.0))
    assert wire_values(p1, (0.4,)) == (round(102.3 + 0.4 * 818.4),)
    be = _Backend([DeviceReading("I0", q170, 10.0, 100.02, host_s=100.01),
                   DeviceReading("A0", (430.0,), 10.0, 100.02, host_s=100.01),
                   DeviceReading("I0", q170, 10.0 + 2e-7, 100.03, host_s=100.01),   # again
                   DeviceReading("I0", q190, 10.01, 100.04, host_s=100.02),
                   DeviceReading("T0", (60.0, -1.5, -250.0, 0.0), 10.01, 100.04, host_s=100.02)])
    ds = DeviceSensors(be, loaded.sensors)
    assert be.inputs == {"I0": "tip_imu", "A0": "p1", "A1": "p2"}
    got = ds.take()
    assert [(r.sensor, r.t_s, r.received_s) for r in got] == [
        ("tip_imu", 0.01, 0.02), ("p1", 0.01, 0.02), ("tip_imu", 0.02, 0.04)]
    assert got[0].value == pytest.approx((170.0, 5.0)) and got[2].value == pytest.approx((190.0, 5.0))
    assert got[1].value == pytest.approx(((430.0 - 102.3) / 818.4,))
    q, tq, f = ds.truth()
    assert (q["rotation_deg"], q["height_mm"], tq, f) == (60.0, -1.5, -250.0, 0.0)
    assert math.isnan(q["lift.twist_deg"]) and ds.truth_time() == pytest.approx(0.02)


def test_live_motion_capture_is_for_a_run_on_the_serial_backend():
    seq = modarm.load_sequence(HOLD)
    with pytest.raises(ConfigError, match=r"^--mocap: live motion capture feeds a closed loop on "
                                          r"the serial backend \(--backend serial\)"):
        modarm.run_sequence(seq, modarm.RunOptions(mocap="replay:torsion_up_down"))
    # a markers sensor on the serial backend without a source is refused at the step's line
    arm = ROOT / "arms" / "cap_opener_sensed.yaml"
    text = arm.read_text().replace(
        "  p2: {type: pressure", "  top: {type: markers, module: hand}\n  p2: {type: pressure")
    from modarm.api import make_control_loop, make_serial_backend
    import tempfile
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "arm.yaml"
        p.write_text(text)
        seq = modarm.load_sequence(HOLD, p)
        with pytest.raises(ConfigError, match=r"hold_twist.yaml:\d+: steps\[0\].control: step "
                                              r"'hold' is closed-loop and needs sensor 'top', a "
                                              r"markers sensor, which no serial controller reads: "
                                              r"give live motion capture \(--mocap"):
            make_control_loop(seq, make_serial_backend(seq, "/dev/null"))


def test_sense_on_a_controller_with_no_sensors_answers_its_clock_only():
    with DeviceEmulator("modarm") as emu:
        import serial
        port = serial.serial_for_url(emu.path, baudrate=115200, timeout=0.005)
        s = lp.LineSession(port)
        hello = s.hello()
        assert hello == lp.HelloReply(2, 16, True, True, ())     # no S, no inputs
        reply = lp.SenseReply.from_args(s.request(lp.SENSE).args)
        assert reply.readings == ()
        with pytest.raises(lp.RefusedError, match="NAK ARG"):
            s.request(lp.SENSE, "I0")
        port.close()


def test_repeated_stops_leave_the_emulators_record_whole(tmp_path):
    """A host that stops the emulator as the link goes, and an operator's second Ctrl-C:
    only the first stops it, the rest are ignored while it closes and writes --record,
    which is complete JSON (written beside and renamed, never half a file)."""
    import signal
    p, port, record = _emulator(tmp_path, "modarm", HOLD)
    time.sleep(0.5)
    for k in range(40):                  # over the stop and the write: some land there
        p.send_signal(signal.SIGINT if k % 3 == 2 else signal.SIGTERM)
        time.sleep(0.003)
    out, err = p.communicate(timeout=30)
    assert p.returncode == 0, err
    doc = json.loads(record.read_text())
    assert doc["schema"] == "modarm.emulator_timeline/1" and "truth" in doc["plant"]
    assert f"wrote {record}" in err
    assert not list(tmp_path.glob(".plant.json.*"))       # no temporary file left behind
