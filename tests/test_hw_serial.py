"""SerialBackend over a real pseudo-terminal, against the emulator in a thread.

Every wait has its own timeout (no pytest-timeout plugin here), and every
emulator is stopped by its context manager, so no test can hang.
"""
from __future__ import annotations

import time

import pytest

from modarm.errors import ConfigError, HardwareError
from modarm.hw.emulator import DeviceEmulator, Faults
from modarm.hw.links.modarm import lineproto as lp
from modarm.hw.serial_backend import SerialBackend, list_ports
from modarm.run.backend import Backend, ValveCommand, ValveSpec

SUPPLY = 0.4
VALVES = (ValveSpec("V1", ("torsion_1.twist+",), 2, 0.4),
          ValveSpec("V2", ("torsion_1.twist-",), 3, 0.4))
ON, OFF = ValveCommand(True, SUPPLY), ValveCommand(False, 0.0)


class ListSink:
    """The smallest RunSink: remembers everything."""

    def __init__(self):
        self.io_events: list[tuple[float, str, bytes, str]] = []
        self.messages: list[tuple[float, str]] = []

    def step(self, t_s, name, cycle, planned_s): pass
    def valves(self, t_s, commands): pass
    def state(self, t_s, state): pass
    def close(self): pass

    def io(self, t_s, direction, data, note=""):
        self.io_events.append((t_s, direction, bytes(data), note))

    def message(self, t_s, text):
        self.messages.append((t_s, text))

    def bytes(self, direction):
        return b"".join(d for _, k, d, _ in self.io_events if k == direction)


def run_short_sequence(backend, sink):
    """open, V1 on at 0, V2 on at 0.1, V1 off at 0.2, close (no sleeping: not timing)."""
    backend.open(VALVES, SUPPLY, sink)
    backend.apply(0.0, {"V1": ON})
    backend.apply(0.1, {"V2": ON})
    backend.apply(0.2, {"V1": OFF})
    backend.close()


def settle(emulator, sink):
    """Wait until the emulator has read every byte the backend logged as sent."""
    assert emulator.wait_until(lambda: len(emulator.received) >= len(sink.bytes("tx")), 2.0)


def test_backend_satisfies_the_protocol():
    assert isinstance(SerialBackend("loop://"), Backend)


def test_list_ports_returns_device_description_pairs():
    assert all(isinstance(d, str) and isinstance(s, str) for d, s in list_ports())


# --------------------------------------------------------------------------- exact bytes
FIRMATA_SEQUENCE = bytes.fromhex(
    "f9"                   # version query
    "f4 02 01 f4 03 01"    # pins 2 and 3 OUTPUT
    "90 00 00"             # vent: port 0 all LOW
    "90 04 00"             # V1 (pin 2) on
    "90 0c 00"             # V2 (pin 3) on, pin 2 kept HIGH from the shadow
    "90 08 00"             # V1 off, pin 3 kept HIGH
    "90 00 00"             # close: vent
    "f9")                  # a version query: its answer confirms the vent


def test_firmata_exact_bytes_timeline_and_log():
    with DeviceEmulator("firmata") as emu:
        sink = ListSink()
        run_short_sequence(SerialBackend(emu.path, protocol="firmata"), sink)
        settle(emu, sink)
        assert emu.received == FIRMATA_SEQUENCE
        assert emu.sent == b"\xF9\x02\x05" * 2
        steps = [(e.command, e.args, e.outputs) for e in emu.timeline]
        assert steps == [
            ("VERSION_QUERY", (), {}),
            ("SET_PIN_MODE", (2, 1), {2: 0}),
            ("SET_PIN_MODE", (3, 1), {2: 0, 3: 0}),
            ("DIGITAL_PORT", (0, 0), {2: 0, 3: 0}),
            ("DIGITAL_PORT", (0, 4), {2: 1, 3: 0}),
            ("DIGITAL_PORT", (0, 12), {2: 1, 3: 1}),
            ("DIGITAL_PORT", (0, 8), {2: 0, 3: 1}),
            ("DIGITAL_PORT", (0, 0), {2: 0, 3: 0}),
            ("VERSION_QUERY", (), {2: 0, 3: 0}),
        ]
        assert emu.vented()
    # The run log holds every byte both ways, with run times.
    assert sink.bytes("tx") == FIRMATA_SEQUENCE and sink.bytes("rx") == b"\xF9\x02\x05" * 2
    stamps = {d: t for t, k, d, _ in sink.io_events if k == "tx"}
    assert stamps[b"\x90\x04\x00"] == pytest.approx(0.0, abs=0.01)
    assert stamps[b"\x90\x0c\x00"] == pytest.approx(0.1, abs=0.01)
    assert stamps[b"\x90\x08\x00"] == pytest.approx(0.2, abs=0.01)


def test_firmata_pin_write_mode_uses_F5():
    with DeviceEmulator("firmata") as emu:
        sink = ListSink()
        run_short_sequence(SerialBackend(emu.path, protocol="firmata", write_mode="pin"), sink)
        settle(emu, sink)
        assert emu.received.endswith(bytes.fromhex("f5 02 01 f5 03 01 f5 02 00 90 00 00 f9"))
        assert emu.vented()


def _frames(*commands):
    return b"".join(lp.encode_frame(seq, *cmd) for seq, cmd in enumerate(commands))


MODARM_SEQUENCE = (b"$0,HELLO,2,500*81\n$1,VENT*96\n$2,SET,2,1*6A\n$3,SET,3,1*78\n"
                   b"$4,SET,2,0*7C\n$5,VENT*32\n")


def test_modarm_exact_bytes_timeline_and_log():
    assert MODARM_SEQUENCE == _frames(("HELLO", 2, 500), ("VENT",), ("SET", 2, 1),
                                      ("SET", 3, 1), ("SET", 2, 0), ("VENT",))
    with DeviceEmulator("modarm") as emu:
        sink = ListSink()
        run_short_sequence(SerialBackend(emu.path, protocol="modarm", readback_s=None), sink)
        assert emu.received == MODARM_SEQUENCE
        commands = [(e.command, e.args) for e in emu.timeline]
        assert commands == [("HELLO", ("2", "500")), ("VENT", ()), ("SET", ("2", "1")),
                            ("SET", ("3", "1")), ("SET", ("2", "0")), ("VENT", ())]
        levels = [(e.outputs[2], e.outputs[3]) for e in emu.timeline]
        assert levels == [(0, 0), (0, 0), (1, 0), (1, 1), (0, 1), (0, 0)]
        assert sink.bytes("tx") == MODARM_SEQUENCE
        assert sink.bytes("rx") == emu.sent == _frames(
            ("ACK", 2, 16, "PR"), ("ACK",), ("ACK",), ("ACK",), ("ACK",), ("ACK",))
    # tx then rx per command, each rx stamped no earlier than its tx.
    kinds = [k for _, k, _, _ in sink.io_events]
    assert kinds == ["tx", "rx"] * 6
    times = [t for t, _, _, _ in sink.io_events]
    assert all(b >= a for a, b in zip(times[0::2], times[1::2]))


# --------------------------------------------------------------------------- refusals
@pytest.mark.parametrize("protocol", ["firmata", "modarm"])
@pytest.mark.parametrize("commands, match", [
    ({"V1": ON, "V9": ON}, r"valve 'V9' is not in the valve map \(known: V1, V2, V3\)"),
    ({"V1": ON, "V3": ON}, r"valve V3: supply pressure \(on/off valve\) 0.4 MPa exceeds its "
                           r"limit 0.3 MPa"),
])
def test_bad_commands_are_refused_before_any_byte(protocol, commands, match):
    valves = VALVES + (ValveSpec("V3", ("gripper.close",), 4, 0.3),)
    with DeviceEmulator(protocol) as emu:
        sink = ListSink()
        backend = SerialBackend(emu.path, protocol=protocol, readback_s=None)
        backend.open(valves, SUPPLY, sink)
        settle(emu, sink)
        before, logged = emu.received, len(sink.io_events)
        with pytest.raises(ConfigError, match=match):
            backend.apply(0.0, commands)
        time.sleep(0.02)
        assert emu.received == before and len(sink.io_events) == logged  # V1 not sent either
        assert emu.vented()
        backend.close()


def test_proportional_set_point_above_limit_is_refused():
    valves = (ValveSpec("P1", ("contraction_1.pull",), 5, 0.25, proportional=True),)
    with DeviceEmulator("modarm") as emu:
        sink = ListSink()
        backend = SerialBackend(emu.path, protocol="modarm", readback_s=None)
        backend.open(valves, SUPPLY, sink)
        before = emu.received
        with pytest.raises(ConfigError, match=r"P1: set-point 0.3 MPa exceeds its limit 0.25"):
            backend.apply(0.0, {"P1": ValveCommand(True, 0.3)})
        assert emu.received == before
        backend.apply(0.0, {"P1": ValveCommand(True, 0.2)})
        assert emu.received.endswith(b"$2,PSET,5,200*" + b"%02X" % lp.crc8(b"2,PSET,5,200")
                                     + b"\n")
        backend.close()


def test_bad_valve_maps_are_config_errors():
    with pytest.raises(ConfigError, match="pins 0 and 1 carry the serial link"):
        SerialBackend("loop://").open((ValveSpec("V1", (), 1, 0.4),), SUPPLY, ListSink())
    with pytest.raises(ConfigError, match="V1 and V2 share channel 2"):
        SerialBackend("loop://").open((ValveSpec("V1", (), 2, 0.4), ValveSpec("V2", (), 2, 0.4)),
                                      SUPPLY, ListSink())
    with pytest.raises(ConfigError, match="Firmata drives on/off valves only"):
        SerialBackend("loop://").open((ValveSpec("P", (), 2, 0.4, True),), SUPPLY, ListSink())


def test_missing_port_is_a_hardware_error():
    with pytest.raises(HardwareError, match="cannot open serial port '/dev/nonexistent-modarm'"):
        SerialBackend("/dev/nonexistent-modarm").open(VALVES, SUPPLY, ListSink())


def test_silent_firmata_port_fails_the_handshake():
    with DeviceEmulator("firmata", faults=Faults(drop_every=1)) as emu:
        with pytest.raises(HardwareError, match="no Firmata version report .* within 0.3 s"):
            SerialBackend(emu.path, handshake_timeout_s=0.3).open(VALVES, SUPPLY, ListSink())


# --------------------------------------------------------------------------- faults
def test_firmata_device_vanishing_mid_run():
    # 4 handshake messages (query, 2 pin modes, vent) + V1 on, then the cable goes.
    with DeviceEmulator("firmata", faults=Faults(disconnect_after=5)) as emu:
        sink = ListSink()
        backend = SerialBackend(emu.path, protocol="firmata")
        backend.open(VALVES, SUPPLY, sink)
        backend.apply(0.0, {"V1": ON})
        assert emu.wait_until(lambda: not emu.connected, 2.0)
        with pytest.raises(HardwareError, match=r"serial link to '/dev/pts/\d+' lost during "
                                                r"(apply|advance).*unplugged"):
            backend.advance(0.05)
            backend.apply(0.1, {"V2": ON})
        backend.vent_all()  # best effort: must not raise
        backend.close()
        backend.close()     # idempotent
        assert emu.timeline[-1].command == "DISCONNECT" and emu.vented()
        assert any("could not reach" in text for _, text in sink.messages)


def test_modarm_device_vanishing_mid_run():
    with DeviceEmulator("modarm", faults=Faults(disconnect_after=3)) as emu:
        backend = SerialBackend(emu.path, protocol="modarm", readback_s=None)
        backend.open(VALVES, SUPPLY, ListSink())
        with pytest.raises(HardwareError, match="lost during apply"):
            backend.apply(0.0, {"V1": ON})  # the 3rd command: no ACK ever comes
        backend.close()
        assert emu.timeline[-1].command == "DISCONNECT" and emu.vented()
        with pytest.raises(HardwareError, match="not open"):
            backend.apply(0.1, {"V1": OFF})


@pytest.mark.parametrize("faults", [Faults(drop_every=2), Faults(corrupt_every=2),
                                    Faults(drop_probability=0.3, corrupt_probability=0.2, seed=4),
                                    Faults(delay_ms=70)])
def test_modarm_lost_or_corrupted_replies_are_retried(faults):
    with DeviceEmulator("modarm", faults=faults) as emu:
        sink = ListSink()
        backend = SerialBackend(emu.path, protocol="modarm", readback_s=None, retries=5)
        run_short_sequence(backend, sink)
        assert [e.outputs[2] for e in emu.timeline if e.command == "SET"][-1] == 0
        assert emu.vented()
    assert any("retry" in note for _, k, _, note in sink.io_events if k == "tx")


def test_modarm_retry_budget_exhausted():
    with DeviceEmulator("modarm") as emu:
        backend = SerialBackend(emu.path, protocol="modarm", readback_s=None,
                                reply_timeout_s=0.03, retries=2)
        backend.open(VALVES, SUPPLY, ListSink())
        emu.faults = Faults(drop_every=1)  # from now on the controller never answers
        with pytest.raises(HardwareError, match=r"did not acknowledge SET \(seq 2\) after 3 "
                                                r"attempts of 30 ms"):
            backend.apply(0.0, {"V1": ON})
        assert [e.command for e in emu.timeline].count("SET") == 3
        backend.close()  # its VENT also goes unanswered: close must still not raise


# --------------------------------------------------------------------------- watchdog, readback
def test_heartbeat_keeps_valves_on_and_silence_vents_them():
    watchdog = 0.2
    with DeviceEmulator("modarm") as emu:
        sink = ListSink()
        backend = SerialBackend(emu.path, protocol="modarm", watchdog_ms=200, readback_s=None)
        backend.open(VALVES, SUPPLY, sink)
        backend.apply(0.0, {"V1": ON})
        t0 = time.monotonic()
        while time.monotonic() - t0 < 2.5 * watchdog:  # the sequencer's loop, 100 Hz
            backend.advance(time.monotonic() - t0)
            time.sleep(0.01)
        assert emu.outputs()[2] == 1, "heartbeats should keep the controller alive"
        assert any(d.startswith(b"$") and b",HB*" in d for _, _, d, _ in sink.io_events)
        # The host falls silent: the controller vents on its own.
        last_rx = emu.timeline[-1].t
        assert emu.wait_until(emu.vented, watchdog + 0.2)
        vent = next(e for e in emu.timeline if e.command == "WATCHDOG_VENT")
        assert watchdog <= vent.t - last_rx <= watchdog + 0.02
        with pytest.raises(HardwareError, match="NAK WDT"):
            backend.apply(1.0, {"V2": ON})
        backend.close()


def test_pressure_readback_follows_the_valve():
    with DeviceEmulator("modarm", tau_s=0.03) as emu:
        backend = SerialBackend(emu.path, protocol="modarm", readback_s=0.0)
        backend.open(VALVES, SUPPLY, ListSink())

        def reading(t_s):
            """A READ waits for no one: its answer comes with a later tick."""
            deadline = time.monotonic() + 1.0
            before = backend.advance(t_s).pressures_mpa
            while time.monotonic() < deadline:
                state = backend.advance(t_s)
                if state.pressures_mpa != before or state.pressures_mpa:
                    return state
                time.sleep(0.005)
            raise AssertionError("no reading")
        assert reading(0.0).pressures_mpa == {"V1": 0.0, "V2": 0.0}
        backend.apply(0.0, {"V1": ON})
        time.sleep(0.15)  # five time constants
        backend.advance(0.15)                 # asks (the last reading is older than readback_s)
        time.sleep(0.02)
        state = backend.advance(0.17)         # and takes the answer in
        assert state.link == "ok"
        assert state.pressures_mpa["V1"] == pytest.approx(0.4, abs=0.01)
        assert state.pressures_mpa["V2"] == 0.0
        backend.close()


