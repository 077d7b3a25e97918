"""Firmata with sensors and proportional valves: pressure transducers on analog pins
(REPORT_ANALOG, SAMPLING_INTERVAL, ANALOG_MESSAGE), modarm's sysex for an IMU and the
truth, PWM pins as proportional valves, the emulated board with a plant behind it, and
the closed loop over ``modarm emulate --protocol firmata --plant`` against the
in-process run.  Also the reference sketch of the modarm protocol's controller side
(docs/examples/modarm_controller), checked against lineproto (no Arduino compiler here).
"""
from __future__ import annotations

import json
import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import modarm
from modarm.errors import ConfigError, HardwareError
from modarm.hw.emulator import DeviceEmulator
from modarm.hw.links.firmata import codec as fm
from modarm.hw.links.firmata.device import FirmataBoard
from modarm.hw.links.firmata.link import FirmataLink
from modarm.hw.links.modarm import lineproto as lp
from modarm.hw.sensing import DeviceReading
from modarm.hw.serial_backend import SerialBackend
from modarm.run.backend import ValveCommand, ValveSpec
from hil_gap import zoh_gaps
from realtime import priority, realtime
from test_hw_serial import ListSink

ROOT = Path(__file__).resolve().parents[1]
SUPPLY = 0.4
QUERIES = bytes.fromhex("f0 6b f7  f0 69 f7  f0 0d 51 f7  f0 79 f7")


def settle(emu, sink):
    assert emu.wait_until(lambda: len(emu.received) >= len(sink.bytes("tx")), 2.0)


# --------------------------------------------------------------------------- exact bytes
def test_exact_bytes_of_the_sensor_and_pwm_messages():
    assert fm.encode_report_analog(0, True) == b"\xC0\x01"
    assert fm.encode_report_analog(5, False) == b"\xC5\x00"
    assert fm.encode_sampling_interval(10) == b"\xF0\x7A\x0A\x00\xF7"
    assert fm.encode_sampling_interval(1000) == b"\xF0\x7A\x68\x07\xF7"     # 1000 = 7*128 + 104
    # a board's report of A1 at 1023 counts: 1023 = 7*128 + 127
    assert fm.encode_analog_message(1, 1023) == b"\xE1\x7F\x07"
    assert fm.decode(b"\xE1\x7F\x07", from_host=False) == [fm.AnalogMessage(1, 1023)]
    # a PWM valve: pin mode 3, then its duty in an analog message (128 = 1*128 + 0)
    assert fm.encode_set_pin_mode(9, fm.MODE_PWM) == b"\xF4\x09\x03"
    assert fm.encode_pwm(9, 128) == b"\xE9\x00\x01"
    assert fm.encode_pwm(10, 255) == b"\xEA\x7F\x01"
    # above pin 15 the analog message has no room: extended analog
    assert fm.encode_pwm(44, 255) == b"\xF0\x6F\x2C\x7F\x01\xF7"
    assert fm.decode(b"\xF0\x6F\x2C\x7F\x01\xF7", from_host=True) == [fm.ExtendedAnalog(44, 255)]
    assert fm.encode_capability_query() == b"\xF0\x6B\xF7"
    assert fm.encode_analog_mapping_query() == b"\xF0\x69\xF7"
    with pytest.raises(ValueError, match="PWM duty 256 out of range 0..255"):
        fm.encode_pwm(9, 256)
    with pytest.raises(ValueError, match="sampling interval 0 ms out of range 1..16383"):
        fm.encode_sampling_interval(0)


def test_capability_and_mapping_responses_decode():
    # pin 0: INPUT, OUTPUT; pin 1: + PWM 8 bit; pin 2: ANALOG 10 bit (channel 0)
    caps = bytes.fromhex("f0 6c 00 01 01 01 7f 00 01 01 01 03 08 7f 02 0a 7f f7")
    assert fm.encode_capability_response([((0, 1), (1, 1)), ((0, 1), (1, 1), (3, 8)),
                                          ((2, 10),)]) == caps
    [msg] = fm.decode(caps, from_host=False)
    assert msg.pins_with(fm.MODE_PWM) == (1,) and msg.pins_with(fm.MODE_ANALOG) == (2,)
    mapping = bytes.fromhex("f0 6a 7f 7f 00 f7")
    assert fm.encode_analog_mapping_response([None, None, 0]) == mapping
    assert fm.decode(mapping, from_host=False)[0].analog_pins() == {0: 2}


def test_modarm_sysex_both_ways():
    """0x0D, then an ASCII kind letter and ASCII text: 7-bit safe without any packing."""
    assert fm.encode_modarm(fm.MODARM_QUERY) == b"\xF0\x0D\x51\xF7"                  # "Q"
    assert fm.encode_modarm(fm.MODARM_INPUTS, "I0,T0") == b"\xF0\x0D\x49I0,T0\xF7"   # "I"
    assert fm.encode_modarm(fm.MODARM_GET, "I0,T0") == b"\xF0\x0D\x47I0,T0\xF7"      # "G"
    values = (0.86603, 0.0, 0.0, 0.5, 1.25, -0.5, 12.5)
    text = fm.reading_text(4294967295, "I0", 10000, values)
    # the same numbers and formats as the line protocol's SENSE reply
    assert text == ",".join(lp.SenseReply(4294967295, (("I0", 10000, values),)).args())
    assert text == "4294967295,I0,10000,0.86603,0.00000,0.00000,0.50000,1.25,-0.50,12.50"
    raw = fm.encode_modarm(fm.MODARM_READING, text)
    assert raw == b"\xF0\x0D\x52" + text.encode() + b"\xF7" and all(b < 0x80 for b in raw[1:-1])
    for direction in (True, False):
        assert fm.decode(raw, from_host=direction) == [fm.ModarmSysex(b"R", text)]
    assert fm.parse_reading(text) == (4294967295, "I0", 10000, values)
    assert fm.parse_reading(fm.reading_text(7, "T0", 0, (60.0, -115.8, -250.0, 0.0))) == (
        7, "T0", 0, (60.0, -115.8, -250.0, 0.0))
    with pytest.raises(ValueError, match="needs its age and 7 values"):
        fm.parse_reading("5,I0,0,1.0")
    with pytest.raises(ValueError, match="printable ASCII"):
        fm.encode_modarm(fm.MODARM_READING, "caf\u00e9")
    # split anywhere, the stream still decodes
    parser = fm.FirmataParser(from_host=False)
    got = [m for b in raw + b"\xE0\x05\x01" for m in parser.feed(bytes([b]))]
    assert got == [fm.ModarmSysex(b"R", text), fm.AnalogMessage(0, 133)]


# --------------------------------------------------------------------------- the board
class FakePlant:
    """A duck-typed DevicePlant with fixed readings (the emulated board's side, exact)."""

    supply_mpa, tick_hz = 0.4, 100.0

    def __init__(self):
        self.epoch = None
        self.commands: list[tuple[float, dict]] = []
        self.steps: list[tuple[float, bool]] = []
        self.t = 0.0

    def inputs(self):
        return ("I0", "A0", "A1", "T0")

    def start(self, now):
        self.epoch = now

    def step(self, now, setpoints, asked=False):
        self.steps.append((now, asked))
        self.t = now

    def command(self, now, setpoints):
        self.commands.append((now, dict(setpoints)))

    def latest(self, now):
        t = round(self.t, 2)      # a tick every 10 ms
        return {"I0": (t - 0.01, (1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 2.5)), "A0": (t, (512.0,)),
                "T0": (t, (60.0, -115.8, 0.0, 0.0))}

    def pressures_kpa(self):
        return {}


def _board_with(plant):
    board = FirmataBoard()
    board.plant = plant
    board.created = 0.0          # its micros() count from host time 0
    return board


def _replies(board, data, now):
    return [r for e in board.receive(data, now) for r in e.replies]


def test_board_with_a_plant_answers_modarm_and_reports_from_it():
    plant = FakePlant()
    board = _board_with(plant)
    assert _replies(board, b"\xF9", 1.0) == [b"\xF9\x02\x05"] and plant.epoch == 1.0
    assert _replies(board, fm.encode_modarm(fm.MODARM_QUERY), 1.0) == [b"\xF0\x0D\x49I0,T0\xF7"]
    _replies(board, fm.encode_set_pin_mode(4) + fm.encode_set_pin_mode(9, fm.MODE_PWM)
             + fm.encode_sampling_interval(10) + fm.encode_report_analog(0, True), 1.0)
    # nothing energised yet: the arm rests, no tick, no report
    assert board.tick(1.001) is None and plant.steps == [] and board.pushed() == []
    # pin 4 HIGH is its valve at the supply; PWM pin 9 at duty 51 is 51/255 of it: 80 kPa
    _replies(board, fm.encode_digital_port(0, 1 << 4) + fm.encode_pwm(9, 51), 1.002)
    assert plant.commands[-1] == (1.002, {4: 400.0, 9: pytest.approx(80.0)})
    assert board.outputs() == {4: 1, 9: 1}
    board.tick(1.004)
    # the host's command came, the plant's next tick (a tick after its newest, at 0 s) is
    # overdue: asked at once, 2 ms ahead
    assert plant.steps == [(pytest.approx(1.004 + 0.002, abs=1e-6), True)]
    assert board.pushed() == [b"\xE0\x00\x04"]          # A0 = 512 counts
    board.tick(1.0045)
    assert board.pushed() == []                          # the same sample: not again
    board.tick(1.016)     # no command since: 2 ms ahead of the plant's own half tick
    assert plant.steps[-1] == (pytest.approx(1.018), True)
    # a command at 1.0165, the newest tick at 1.02: the next (1.03) is computed at once,
    # asked just inside its half tick
    _replies(board, fm.encode_pwm(9, 52), 1.0165)
    board.tick(1.0166)
    assert plant.steps[-1] == (pytest.approx(1.025 + 1e-6), True)
    assert board.pushed() == [b"\xE0\x00\x04"] * 2        # the samples at 1.02 and 1.03
    # G: the newest IMU and truth, at once, stamped with the board's micros() now; the
    # IMU measured 10 ms before the tick at 1.02 s, the truth at it
    replies = _replies(board, fm.encode_modarm(fm.MODARM_GET, "I0,T0,L0"), 1.0215)
    assert plant.steps[-1] == (1.0215, True)          # the tick that is due, first
    assert replies == [
        fm.encode_modarm(fm.MODARM_READING,
                         "1021500,I0,11500,1.00000,0.00000,0.00000,0.00000,0.00,0.00,2.50"),
        fm.encode_modarm(fm.MODARM_READING, "1021500,T0,1500,60.000,-115.800,0.000,0.000")]
    # a vent: duty 0 and LOW reach the plant
    _replies(board, fm.encode_digital_port(0, 0) + fm.encode_pwm(9, 0), 1.03)
    assert plant.commands[-1][1] == {4: 0.0, 9: 0.0} and board.outputs() == {4: 0, 9: 0}


def test_plain_board_ignores_modarm_sysex_and_reports_zero_counts():
    board = FirmataBoard()
    assert _replies(board, fm.encode_modarm(fm.MODARM_QUERY), 0.0) == []   # StandardFirmata
    _replies(board, fm.encode_sampling_interval(20) + fm.encode_report_analog(2, True), 0.0)
    board.tick(0.0)
    assert board.pushed() == [b"\xE2\x00\x00"]
    board.tick(0.01)
    assert board.pushed() == []                         # 20 ms interval
    board.tick(0.0201)
    assert board.pushed() == [b"\xE2\x00\x00"]
    # a PWM mode on a pin without PWM is ignored, as StandardFirmata does
    _replies(board, fm.encode_set_pin_mode(2, fm.MODE_PWM), 0.0)
    assert 2 not in board.modes


# --------------------------------------------------------------------------- the link
def test_plain_standard_firmata_has_analog_inputs_only():
    with DeviceEmulator("firmata") as emu:
        sink = ListSink()
        backend = SerialBackend(emu.path, protocol="firmata")
        backend.open((ValveSpec("V3", ("lift.contract",), 4, 0.4),), SUPPLY, sink)
        link = backend.link
        assert link.inputs() == ("A0", "A1", "A2", "A3", "A4", "A5")
        assert sink.bytes("tx").endswith(QUERIES)
        assert link.describe() == {
            "firmata_version": "2.5", "firmware": "StandardFirmata.ino 2.5",
            "analog_pins": {f"A{i}": 14 + i for i in range(6)},
            "pwm_pins": [3, 5, 6, 9, 10, 11], "modarm_inputs": [], "modarm_sysex": False}
        before = len(sink.bytes("tx"))
        link.start_sensing(("A0", "A2"))
        assert sink.bytes("tx")[before:] == bytes.fromhex("f0 7a 0a 00 f7 c0 01 c2 01")
        deadline, got = time.monotonic() + 2.0, []
        while len(got) < 3 and time.monotonic() < deadline:
            got += link.readings()
            time.sleep(0.005)
        assert {r.input for r in got} == {"A0", "A2"}
        assert all(r.values == (0.0,) and r.device_s is None and r.reply_s is None for r in got)
        backend.close()
        settle(emu, sink)
        assert emu.received.endswith(bytes.fromhex("90 00 00 f9 c0 00 c2 00"))  # reports off
        assert emu.device.reporting == set()


def test_a_run_needing_the_imu_is_refused_before_any_valve_on_standard_firmata():
    valves = (ValveSpec("V3", ("lift.contract",), 4, 0.4),)
    with DeviceEmulator("firmata") as emu:
        backend = SerialBackend(emu.path, protocol="firmata")
        backend.sense({"I0": "tip_imu", "A0": "p1"})
        with pytest.raises(ConfigError) as err:
            backend.open(valves, SUPPLY, ListSink())
        assert str(err.value) == (
            f"sensor 'tip_imu' needs input I0, which the controller on {emu.path} does not "
            "have (the controller reports A0, A1, A2, A3, A4, A5)")
        time.sleep(0.05)
        assert not any(any(e.outputs.values()) for e in emu.timeline)   # never energised
        assert emu.device.reporting == set()


PWM_VALVES = (ValveSpec("V1", ("torsion_1.twist+",), 9, 0.4, proportional=True),
              ValveSpec("V3", ("lift.contract",), 4, 0.4))


def test_a_proportional_valve_is_a_pwm_pin():
    with DeviceEmulator("firmata") as emu:
        sink = ListSink()
        backend = SerialBackend(emu.path, protocol="firmata", readback_s=None)
        backend.open(PWM_VALVES, SUPPLY, sink)
        backend.apply(0.0, {"V1": ValveCommand(True, 0.2), "V3": ValveCommand(True, SUPPLY)})
        settle(emu, sink)
        assert emu.device.duties[9] == 128 and emu.outputs() == {4: 1, 9: 1}
        with pytest.raises(ConfigError, match=r"V1: set-point 0.45 MPa exceeds its limit 0.4"):
            backend.apply(0.1, {"V1": ValveCommand(True, 0.45)})
        backend.apply(0.2, {"V1": ValveCommand(True, 0.4)})
        backend.close()
        settle(emu, sink)
        assert emu.received == (
            b"\xF9" + QUERIES
            + bytes.fromhex("f4 04 01  f4 09 03  90 00 00  e9 00 00")   # OUTPUT, PWM, vent
            + bytes.fromhex("e9 00 01  90 10 00")     # V1 0.2 MPa: duty 128; V3 on (pin 4)
            + bytes.fromhex("e9 7f 01")               # V1 0.4 MPa: duty 255
            + bytes.fromhex("90 00 00  e9 00 00  f9"))  # vent, confirmed
        assert emu.vented() and emu.device.duties[9] == 0
    assert "V1 0.2 MPa (duty 128)" in [n for _, k, _, n in sink.io_events if k == "tx"]


def test_full_scale_option_sets_the_duty():
    link = FirmataLink(pwm_full_scale_mpa=0.5)
    link._full_scale = 0.5
    assert [link.duty(p) for p in (0.0, 0.1, 0.25, 0.4)] == [0, 51, 128, 204]


@pytest.mark.parametrize("valves, options, message, field", [
    ((ValveSpec("V1", (), 2, 0.4, True),), {},
     "valve V1 is proportional but pin 2 has no PWM output on an Uno or a Nano (PWM pins: 3, 5, "
     "6, 9, 10, 11); on its other pins Firmata drives on/off valves only", "valves.V1.channel"),
    ((ValveSpec("V1", (), 14, 0.4, True),), {"pins": 70},
     "valve V1 is proportional but pin 14 has no PWM output on a Mega 2560 (PWM pins: 2, 3, 4, "
     "5, 6, 7, 8, 9, 10, 11, 12, 13, 44, 45, 46); on its other pins Firmata drives on/off "
     "valves only", "valves.V1.channel"),
    ((ValveSpec("V1", (), 9, 0.4, True),), {"pwm_full_scale_mpa": 0.3},
     "valve V1: its limit 0.4 MPa is above the PWM full scale 0.3 MPa (pwm_full_scale_mpa, "
     "default the supply): a set-point above it cannot be sent", "valves.V1.limit_mpa"),
])
def test_valves_firmata_cannot_drive_are_refused_before_the_port(valves, options, message,
                                                                  field):
    backend = SerialBackend("/dev/nonexistent-modarm", protocol="firmata", **options)
    with pytest.raises(ConfigError) as err:   # not the HardwareError of opening the port
        backend.open(valves, SUPPLY, ListSink())
    assert err.value.detail == message and err.value.field == field


def test_a_board_without_pwm_on_the_pin_is_refused_at_open():
    """A board modarm does not know by its size: its capability response decides."""
    with DeviceEmulator("firmata", channels=30) as emu:
        sink = ListSink()
        backend = SerialBackend(emu.path, protocol="firmata", pins=30)
        with pytest.raises(ConfigError) as err:
            backend.open((ValveSpec("V1", (), 9, 0.4, True),), SUPPLY, sink)
        assert err.value.detail == ("valve V1 is proportional but pin 9 has no PWM output on "
                                    "this board (it reports PWM on no pin); on its other pins "
                                    "Firmata drives on/off valves only")
        assert not any(any(e.outputs.values()) for e in emu.timeline)


def test_modarm_readings_carry_the_board_clock_unwrapped():
    link = FirmataLink()
    link._modarm_on = ("I0",)
    link._get_sent = 12.5

    class Port:
        port, baudrate = "test", 57600

        def __init__(self, data):
            self.data = data

        @property
        def in_waiting(self):
            return len(self.data)

        def read(self, n=1):
            out, self.data = self.data[:n], self.data[n:]
            return out

    q = (1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    data = b"".join(fm.encode_modarm(fm.MODARM_READING, fm.reading_text(t, "I0", 10000, q))
                    for t in (4294960000, 3000))     # micros() wrapped in between
    link._port, link._io = Port(data), lambda *a: None
    a, b = link.readings()
    assert a.input == b.input == "I0" and a.values == q
    assert a.reply_s == pytest.approx(4294.960000) and a.device_s == pytest.approx(4294.95)
    assert b.reply_s == pytest.approx(4294.967296 + 0.003) and b.sent_s == 12.5
    link._port = Port(fm.encode_modarm(fm.MODARM_READING, "12,I0,5,1.0"))
    with pytest.raises(HardwareError, match="board sent a malformed modarm reading "
                                            "'12,I0,5,1.0': input I0 needs its age and 7 values"):
        link.readings()


# --------------------------------------------------------------------------- closed loop
MODARM = [sys.executable, "-m", "modarm"]


def firmata_arm(folder: Path) -> Path:
    """arms/cap_opener_sensed.yaml on a Firmata board: the proportional V1 and V2 on its
    PWM pins 9 and 10, at 115200 Bd (an IMU reading at 100 Hz is about 80 bytes every
    10 ms: more than 57600 Bd carries)."""
    text = (ROOT / "arms" / "cap_opener_sensed.yaml").read_text()
    # the shipped file, its hardware section on Firmata (V1 and V2 are on PWM pins already)
    assert "channel: 9, limit_mpa: 0.4, proportional" in text
    text = text.replace("protocol: modarm", "protocol: firmata")   # 115200 Bd: the IMU at 100 Hz
    path = folder / "cap_opener_sensed_firmata.yaml"
    path.write_text(text)
    return path


class HilRun:
    """``modarm emulate --protocol firmata --plant ARM`` in a process of its own (as an
    operator runs it) and the run on its pty in this one, at an operator's real-time
    priority (the in-process runs' feedforward tables are reused)."""

    def __init__(self, folder: Path, arm: Path, seq: Path):
        self.log = folder / f"{seq.stem}.json"
        self.emu = subprocess.Popen([*MODARM, "emulate", "--protocol", "firmata", "--plant",
                                     str(arm), "--plant-sequence", str(seq)],
                                    stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                    preexec_fn=priority)
        self.arm, self.seq = arm, seq

    def run(self) -> dict:
        try:
            port = self.emu.stdout.readline().strip()     # printed once the plant is built
            assert port.startswith("/dev/"), self.emu.stderr.read()
            seq = modarm.load_sequence(self.seq, arm=self.arm)
            with realtime():
                modarm.run_sequence(seq, modarm.RunOptions(backend="serial", port=port,
                                                           json_path=str(self.log),
                                                           progress=False))
        finally:
            self.emu.terminate()
            self.emu.communicate(timeout=20)
        return json.loads(self.log.read_text())


def in_process(arm: Path, seq: Path, folder: Path) -> dict:
    """The in-process (simulated, fast) run of ``seq``."""
    out = folder / f"{seq.stem}.inproc.json"
    modarm.run_sequence(modarm.load_sequence(seq, arm=arm),
                        modarm.RunOptions(json_path=str(out), progress=False))
    return json.loads(out.read_text())


def test_hold_and_track_twist_over_firmata_match_the_in_process_run(tmp_path):
    """The must-show: both closed-loop sequences over the emulator's pty, the plant behind
    a StandardFirmata board with modarm's sysex (IMU, truth) and pressure transducers on
    A0 and A1: tip rotation within 2 deg of the in-process run after the first second,
    at the plant's time for all but 1 % of the control samples and within a control
    period for every one (tests/hil_gap.py), and the same error bounds."""
    arm = firmata_arm(tmp_path)
    seqs = [ROOT / "sequences" / "hold_twist.yaml", ROOT / "sequences" / "track_twist.yaml"]
    refs = [in_process(arm, seq, tmp_path) for seq in seqs]
    # one at a time: two real-time runs would compete for the cores
    hils = [HilRun(tmp_path, arm, seq).run() for seq in seqs]
    for seq, hil, ref in zip(seqs, hils, refs):
        s = hil["signals"]
        t = np.array(s["t_s"])
        for name in ("truth", "sensed", "estimate"):     # the log holds all three
            assert np.isfinite(np.array(s[name])[t >= 1.0]).all(), name
        gaps = zoh_gaps(hil, ref)
        assert len(gaps.t_s) > 0.95 * 100 * (t[-1] - 1.0)     # every control sample
        assert gaps.worst()[0] < 2.0, (seq.name, gaps.worst())
        assert gaps.aligned_share_above(2.0) <= 0.01, (seq.name, gaps.aligned_share_above(2.0))
        for a, b in zip(hil["control"], ref["control"]):
            assert a["step"] == b["step"] and a["error_of"] == b["error_of"] == "truth"
            assert a["rms_error"] == pytest.approx(b["rms_error"], rel=0.1, abs=0.2), seq.name
            # a single sample's extreme: no worse than in process, give or take a degree
            assert a["max_error"] <= b["max_error"] + 1.0, seq.name
            # the IMU and both transducers came over Firmata, none dropped as late
            assert a["readings"]["dropped_late"] == {"tip_imu": 0, "p1": 0, "p2": 0}
        io = bytes.fromhex("".join(e["hex"] for e in hil["io"] if e["dir"] == "tx"))
        assert bytes.fromhex("f4 09 03 f4 0a 03") in io          # V1, V2: PWM pins
        assert bytes.fromhex("f0 7a 0a 00 f7 c0 01 c1 01") in io  # 10 ms, A0 and A1 on
        assert b"\xF0\x0D\x47I0,T0\xF7" in io                     # the IMU and the truth


# --------------------------------------------------------------------------- the sketch
SKETCH = ROOT / "docs" / "examples" / "modarm_controller" / "modarm_controller.ino"
ARDUINO_H = r'''// A PC stand-in for the Arduino core: what modarm_controller.ino uses, nothing more.
#pragma once
#include <cctype>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <string>
using std::isfinite;
#define HIGH 1
#define LOW 0
#define OUTPUT 1
enum { A0 = 14, A1, A2, A3, A4, A5 };
unsigned long millis();
unsigned long micros();
void pinMode(uint8_t pin, uint8_t mode);
void digitalWrite(uint8_t pin, uint8_t level);
void analogWrite(uint8_t pin, int duty);
int analogRead(uint8_t pin);
struct SerialPort {
  std::string in;
  void begin(long) {}
  int available() { return (int)in.size(); }
  int read() { if (in.empty()) return -1; int c = (unsigned char)in[0]; in.erase(0, 1); return c; }
  size_t write(uint8_t c) { std::fputc(c, stdout); return 1; }
  size_t write(const uint8_t *p, size_t n) { std::fwrite(p, 1, n, stdout); return n; }
};
extern SerialPort Serial;
#define MODARM_HOST_TEST 1
extern const bool HAS_IMU;
bool readImu(float q[4], float rate_dps[3], unsigned long *measured_us);
'''
DRIVER = r'''// Drives the sketch from stdin: "t <us>" sets the clock, "s <frame>" sends a line,
// "a <pin> <counts>" sets an analog pin, "q w x y z rx ry rz <us>" is the IMU's next
// sample, "l" runs loop() once, "p" prints the valve pins.
#include "Arduino.h"
#include <iostream>
#include <map>
#include <sstream>
void setup();
void loop();
SerialPort Serial;
static unsigned long now_us = 0;
static std::map<int, int> levels, duties, analog, modes;
static float imu[7] = {1, 0, 0, 0, 0, 0, 0};
static unsigned long imu_at = 0;
static bool imu_new = false;
const bool HAS_IMU = true;
unsigned long millis() { return now_us / 1000; }
unsigned long micros() { return now_us; }
void pinMode(uint8_t pin, uint8_t mode) { modes[pin] = mode; }
void digitalWrite(uint8_t pin, uint8_t level) { levels[pin] = level; }
void analogWrite(uint8_t pin, int duty) { duties[pin] = duty; }
int analogRead(uint8_t pin) { return analog[pin]; }
bool readImu(float q[4], float rate[3], unsigned long *at) {
  if (!imu_new) return false;
  for (int i = 0; i < 4; i++) q[i] = imu[i];
  for (int i = 0; i < 3; i++) rate[i] = imu[4 + i];
  *at = imu_at;
  imu_new = false;
  return true;
}
int main() {
  setup();
  std::string cmd;
  while (std::getline(std::cin, cmd)) {
    std::istringstream in(cmd.substr(cmd.size() > 1 ? 2 : 1));
    switch (cmd[0]) {
      case 't': in >> now_us; break;
      case 'a': { int pin, v; in >> pin >> v; analog[pin] = v; break; }
      case 'q': for (int i = 0; i < 7; i++) in >> imu[i]; in >> imu_at; imu_new = true; break;
      case 's': Serial.in += cmd.substr(2) + "\n"; while (Serial.available()) loop(); break;
      case 'l': loop(); break;
      case 'p':
        std::printf("PINS");
        for (auto &kv : levels) std::printf(" d%d=%d", kv.first, kv.second);
        for (auto &kv : duties) std::printf(" pwm%d=%d", kv.first, kv.second);
        std::printf("\n");
        break;
    }
    std::fflush(stdout);
  }
}
'''


def test_the_sketch_has_the_line_protocols_tables():
    """What the sketch hard-codes is what lineproto says (no Arduino compiler here)."""
    text = SKETCH.read_text()
    table = re.search(r"COMMANDS\[\] = \{([^}]*)\}", text).group(1)
    assert tuple(re.findall(r'"([A-Z]+)"', table)) == lp.COMMANDS
    reasons = dict(re.findall(r"NAK_([A-Z]+) = \"([A-Z]+)\"", text))
    assert reasons == {r: r for r in (lp.NAK_CRC, lp.NAK_SYNTAX, lp.NAK_CMD, lp.NAK_ARG,
                                      lp.NAK_CHAN, lp.NAK_NOHELLO, lp.NAK_WDT)}
    assert f"MAX_LINE = {lp.MAX_LINE_V2};" in text
    assert f"MAX_VERSION = {max(lp.VERSIONS)};" in text
    assert (f"MIN_WATCHDOG_MS = {lp.MIN_WATCHDOG_MS}, MAX_WATCHDOG_MS = {lp.MAX_WATCHDOG_MS};"
            in text)
    decimals = re.search(r"IMU_DECIMALS\[7\] = \{([^}]*)\}", text).group(1)
    assert tuple(int(d) for d in decimals.split(",")) == lp._DECIMALS["I"]
    assert f"ANALOG_DECIMALS = {lp._DECIMALS['A'][0]};" in text
    assert "(uint8_t)((crc << 1) ^ 0x07)" in text          # CRC-8/SMBUS


@pytest.fixture(scope="module")
def controller(tmp_path_factory):
    """The sketch compiled for this PC (g++, a stand-in Arduino core and a driver that
    feeds it lines and sets its clock, analog pins and IMU)."""
    folder = tmp_path_factory.mktemp("sketch")
    (folder / "Arduino.h").write_text(ARDUINO_H)
    (folder / "driver.cpp").write_text(DRIVER)
    exe = folder / "controller"
    build = subprocess.run(["g++", "-std=c++17", "-Wall", "-Wextra", "-Werror", f"-I{folder}",
                            "-x", "c++", str(SKETCH), "-x", "none", str(folder / "driver.cpp"),
                            "-o", str(exe)], capture_output=True, text=True)
    assert build.returncode == 0, build.stderr

    def run(script: list[str]) -> list[bytes]:
        out = subprocess.run([str(exe)], input=("\n".join(script) + "\n").encode(),
                             capture_output=True, timeout=30)
        return out.stdout.splitlines(keepends=True)
    return run


def _frame(seq, *fields):
    return "s " + lp.encode_frame(seq, *fields, max_line=lp.MAX_LINE_V2).decode().strip()


def test_the_sketch_answers_as_lineproto_says(controller):
    q60 = (np.cos(np.radians(30)), 0, 0, np.sin(np.radians(30)))     # 60 deg about z
    q90 = (np.cos(np.radians(45)), 0, 0, np.sin(np.radians(45)))
    out = controller([
        "t 1000000", _frame(0, "HELLO", 1, 500), _frame(1, "SENSE"),
        f"q {' '.join(map(str, q60))} 0 0 0 900000",                  # the pose at HELLO
        _frame(2, "HELLO", 2, 500),
        "a 14 512", "a 15 100", f"q {' '.join(map(str, q90))} 1.5 -2.25 40 1990000",
        "t 2000000", _frame(3, "SENSE"), _frame(4, "SENSE", "A1"), _frame(5, "SENSE", "L0"),
        _frame(6, "SET", 2, 1), _frame(7, "PSET", 1, 200), "p",
        _frame(8, "READ", 1, 3), "t 2700000", "l", "p", _frame(9, "HB"),
        "s " + "$10,HB*" + "%02x" % lp.crc8(b"10,HB"),            # lower-case hex
        "s $11,HB*00", "s $" + "1" * 200 + "*00"])                  # bad CRC, too long
    frames = [lp.parse_frame(line) for line in out if line.startswith(b"$")]
    pins = [line.decode().split()[1:] for line in out if line.startswith(b"PINS")]
    assert out[0] == lp.encode_frame(0, "ACK", 1, 8, "PR")
    assert frames[1] == lp.Frame(1, "NAK", ("CMD",))              # version 1: no SENSE
    hello = lp.HelloReply.from_args(frames[2].args)
    assert hello == lp.HelloReply(2, 8, True, True, ("I0", "A0", "A1"))
    sense = lp.SenseReply.from_args(frames[3].args)
    q30 = (np.cos(np.radians(15)), 0.0, 0.0, np.sin(np.radians(15)))  # relative to HELLO's
    assert sense.t_us == 2000000
    assert [(n, age) for n, age, _ in sense.readings] == [("I0", 10000), ("A0", 0), ("A1", 0)]
    assert frames[3].args[3:10] == tuple(lp.format_value("I0", v, i) for i, v in
                                         enumerate((*q30, 1.5, -2.25, 40.0)))
    assert sense.readings[1][2] == (512.0,) and sense.readings[2][2] == (100.0,)
    assert lp.SenseReply.from_args(frames[4].args).readings == (("A1", 0, (100.0,)),)
    assert frames[5] == lp.Frame(5, "NAK", ("ARG",))              # no L0 on this controller
    assert frames[6:8] == [lp.Frame(6, "ACK"), lp.Frame(7, "ACK")]
    assert "d4=1" in pins[0] and "pwm3=128" in pins[0]           # channel 2 on; 200/400 kPa
    kpa = lp.pressures_of(frames[8])
    assert kpa == {1: pytest.approx(1000 * (512 - 102.3) / 818.4, abs=0.05),
                   3: pytest.approx(1000 * (100 - 102.3) / 818.4, abs=0.05)}
    # 700 ms without a valid frame: the watchdog vents everything and refuses HB
    assert "d4=0" in pins[1] and "pwm3=0" in pins[1]
    assert frames[9] == lp.Frame(9, "NAK", ("WDT",))
    assert frames[10:12] == [lp.Frame(10, "NAK", ("SYNTAX",)), lp.Frame(11, "NAK", ("CRC",))]
    assert len(frames) == 12                                      # the long line: dropped


def test_the_sketch_refuses_as_the_emulated_controller_does(controller):
    """The same frames to the sketch and to modarm's emulated controller (8 channels, PSET
    and READ): the same replies, byte for byte (SENSE and READ aside, whose values differ)."""
    from modarm.hw.links.modarm.device import ModarmController
    frames = [("SET", 2, 1), ("HELLO", 1, 49), ("HELLO", 3, 500), ("HELLO", "+1", 500),
              ("SET", 2, 1), ("SET", 2, 2), ("SET", 9, 1), ("SET", 2, 2, 9, 1), ("SET", 2),
              ("SET",), ("PSET", 1, -5), ("PSET", 1, "nan"), ("PSET", 1, 150, 3, 9000),
              ("SET", "-1", 1), ("SET", "x", 1), ("VENT",), ("HB",), ("FOO",), ("READ", 9),
              ("READ", "a")]
    lines = [lp.encode_frame(k, *f) for k, f in enumerate(frames)]
    lines += [b"$77,SET,2,1*00\n", b"$78,SET,,1*" + b"%02X" % lp.crc8(b"78,SET,,1") + b"\n",
              b"garbage\n"]
    device = ModarmController(8)
    expected = [r for line in lines for e in device.receive(line, 1.0) for r in e.replies]
    got = controller(["t 1000000", *("s " + line.decode().strip() for line in lines)])
    assert got == expected
