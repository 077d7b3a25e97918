"""Serial protocols from a third-party package plug in exactly like the built-ins.

A test installs a tiny package the way pip leaves an installed one (as in
tests/test_plugins.py): a module on ``sys.path`` beside a ``*.dist-info`` folder whose
``entry_points.txt`` registers it under ``modarm.links``.  The package is a lab's
"Acme" relay board: one ASCII line per valve, ``V<ch>=<0|1>\\n``, no replies, and an
emulated board, so that it runs end to end over a real pseudo-terminal.
"""
from __future__ import annotations

import argparse
import ast
import re
import subprocess
import sys
import time
from pathlib import Path

import pytest
from plugin_package import install, uninstall

from modarm import plugins
from modarm.errors import ConfigError, HardwareError
from modarm.cli.emulate import add as add_subcommands, cmd_emulate
from modarm.hw.emulator import DeviceEmulator, Faults
from modarm.hw.link import Link, TickRequirement
from modarm.hw.links.firmata import FirmataLink
from modarm.hw.links.modarm import ModarmLink
from modarm.hw.serial_backend import SerialBackend, load_link
from modarm.plan import ValveCommand, ValveSpec
from modarm.telemetry import Telemetry

HW = Path(__file__).resolve().parents[1] / "modarm" / "hw"
BUILT_INS = {"firmata": FirmataLink, "modarm": ModarmLink}

ACME = '''
"""Acme relay boards: `V<ch>=<0|1>` lines, channels 0..7, no replies."""
from __future__ import annotations

import re
import time

from modarm.errors import ConfigError
from modarm.hw.device import Device, DeviceEvent
from modarm.hw.link import Link, TickRequirement

LINE = re.compile(rb"V([0-7])=([01])\\n")


class AcmeBoard(Device):
    default_channels = 8

    def __init__(self, channels: int = default_channels):
        super().__init__(channels)
        self.levels = {ch: 0 for ch in range(channels)}
        self._buffer = b""

    def outputs(self):
        return dict(self.levels)

    def vent(self):
        for ch in self.levels:
            self.levels[ch] = 0

    def receive(self, data, now):
        self._buffer += data
        while b"\\n" in self._buffer:
            end = self._buffer.index(b"\\n") + 1
            line, self._buffer = self._buffer[:end], self._buffer[end:]
            if line == b"K\\n":
                yield DeviceEvent("KEEPALIVE", (), line, [])
                continue
            match = LINE.fullmatch(line)
            if match is None:
                yield DeviceEvent("NOISE", (), line, [], is_command=False)
                continue
            ch, level = int(match[1]), int(match[2])
            self.levels[ch] = level
            yield DeviceEvent("V", (ch, level), line, [])


class AcmeLink(Link):
    protocol_name = "acme"
    title = "an Acme relay board"
    default_baud = 9600
    device = AcmeBoard

    def __init__(self, *, keepalive_s: float | None = None):
        self.keepalive_s = keepalive_s
        self._port = None
        self._last_tx = float("-inf")

    def check_valves(self, valves):
        for v in valves:
            if not 0 <= v.channel <= 7:
                raise ConfigError(f"valve {v.valve}: Acme channel {v.channel} outside 0..7",
                                  field=f"valves.{v.valve}.channel")

    def tick_requirement(self):
        if self.keepalive_s is None:
            return None
        return TickRequirement(self.keepalive_s, "its relays drop out when a line is late")

    def open(self, port, valves, supply_mpa, io):
        self._port, self._io = port, io
        self._channels = {v.valve: v.channel for v in valves}
        self.vent_all()

    def write(self, targets):
        self._send(b"".join(b"V%d=%d\\n" % (self._channels[n], p > 0)
                            for n, p in targets.items()), "set")

    def poll(self, read_pressures):
        if self.keepalive_s is not None and time.monotonic() - self._last_tx >= self.keepalive_s:
            self._send(b"K\\n", "keep-alive")
        return None

    def vent_all(self):
        self._send(b"".join(b"V%d=0\\n" % ch for ch in sorted(self._channels.values())),
                   "vent all")

    def _send(self, data, note):
        self._port.write(data)
        self._last_tx = time.monotonic()
        self._io("tx", data, note)


class MuteLink(AcmeLink):
    """The same board without an emulated device."""
    protocol_name = "mute"
    device = None


class HalfLink(Link):
    """Forgot write() and vent_all()."""

    def open(self, port, valves, supply_mpa, io):
        pass


class NotALink:
    """Forgot to derive from Link."""
    protocol_name = "forgot"
'''

ENTRY_POINTS = {"acme": "acme_valves:AcmeLink", "mute": "acme_valves:MuteLink",
                "half": "acme_valves:HalfLink", "forgot": "acme_valves:NotALink"}

SUPPLY = 0.4
VALVES = (ValveSpec("V1", ("torsion_1.twist+",), 2, 0.4),
          ValveSpec("V2", ("lift.contract",), 3, 0.3))   # below the supply: never energised
ON, OFF = ValveCommand(True, SUPPLY), ValveCommand(False, 0.0)


def exactly(message: str) -> str:
    return "^" + re.escape(message) + "$"


class ListSink:
    """The smallest RunSink: remembers I/O and messages."""

    def __init__(self):
        self.io_events: list[tuple[float, str, bytes, str]] = []
        self.messages: list[str] = []

    def io(self, t_s, direction, data, note=""):
        self.io_events.append((t_s, direction, bytes(data), note))

    def message(self, t_s, text):
        self.messages.append(text)

    def tx(self) -> bytes:
        return b"".join(d for _, k, d, _ in self.io_events if k == "tx")


@pytest.fixture
def acme(tmp_path, monkeypatch):
    """The package ``acme-valves`` installed: module ``acme_valves`` + its dist-info."""
    yield install(tmp_path, monkeypatch, "acme_valves", ACME, {"modarm.links": ENTRY_POINTS},
                  dist="acme-valves")
    uninstall("acme_valves")


def settle(emu: DeviceEmulator, sink: ListSink) -> None:
    """Acme never replies: wait until the board has read every byte that was sent."""
    assert emu.wait_until(lambda: len(emu.received) >= len(sink.tx()), 2.0)


def emulate_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="modarm")
    add_subcommands(parser.add_subparsers(dest="command"))
    return parser


# ------------------------------------------------------------------ registry
def test_every_built_in_protocol_is_an_entry_point():
    eps = plugins.available(plugins.LINKS)
    for name, cls in BUILT_INS.items():
        assert eps[name].value == f"modarm.hw.links.{name}:{cls.__name__}"
        assert load_link(name) is cls and cls.protocol_name == name
        assert (HW / "links" / name / "__init__.py").is_file()
        assert cls.device is not None  # both can be rehearsed with `modarm emulate`


def test_the_hardware_layer_never_compares_with_a_protocol_name():
    """The issue's five branches on the protocol name are gone: no `==`/`in` against
    'firmata' or 'modarm' outside the protocols' own folders."""
    for path in (HW / "serial_backend.py", HW / "emulator.py", HW / "cli.py", HW / "link.py",
                 HW / "device.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Compare):
                operands = [node.left, *node.comparators]
                named = [n.value for o in operands for n in ast.walk(o)
                         if isinstance(n, ast.Constant) and n.value in BUILT_INS]
                assert not named, f"{path.name}:{node.lineno} compares with {named}"


def test_links_load_without_the_serial_stack():
    """A link (and its device) imports neither pyserial nor the POSIX terminal modules,
    so the registry can load it anywhere (the emulator's pty is POSIX only)."""
    code = ("import sys, modarm.hw.links.firmata, modarm.hw.links.modarm; "
            "print(sorted(m for m in ('serial', 'pty', 'tty', 'termios') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_device_options_a_device_does_not_take_are_config_errors():
    with pytest.raises(ConfigError, match=exactly(
            "the firmata emulator takes no option 'tau_s' (its options: channels)")):
        DeviceEmulator("firmata", tau_s=0.03)


def test_a_third_party_protocol_is_listed_by_the_registry_and_by_emulate(acme, capsys):
    assert plugins.names(plugins.LINKS) == ["acme", "firmata", "forgot", "half", "modarm", "mute"]
    parser = emulate_parser()
    assert parser.parse_args(["emulate", "--protocol", "acme"]).protocol == "acme"
    with pytest.raises(SystemExit):
        parser.parse_args(["emulate", "--help"])
    assert "--protocol {acme,firmata,forgot,half,modarm,mute}" in capsys.readouterr().out


def test_protocols_not_installed_are_not_offered():
    assert "acme" not in plugins.names(plugins.LINKS)
    with pytest.raises(ConfigError, match=exactly(
            "unknown serial protocol 'acme' (available: firmata, modarm)")):
        SerialBackend("loop://", protocol="acme")
    with pytest.raises(SystemExit):
        emulate_parser().parse_args(["emulate", "--protocol", "acme"])


def test_a_class_not_deriving_from_link_is_refused_in_one_line(acme):
    message = ("serial protocol 'forgot' (acme_valves:NotALink) does not derive from "
               "modarm.hw.link.Link: did you forget to subclass it?")
    with pytest.raises(ConfigError, match=exactly(message)):
        SerialBackend("loop://", protocol="forgot")
    with pytest.raises(ConfigError, match=exactly(message)):
        DeviceEmulator("forgot")


def test_a_link_missing_methods_is_refused_in_one_line(acme):
    with pytest.raises(ConfigError, match=exactly(
            "serial protocol 'half' (acme_valves:HalfLink) does not implement vent_all, write")):
        SerialBackend("loop://", protocol="half")


def test_options_a_link_does_not_take_are_config_errors(acme):
    with pytest.raises(ConfigError, match=exactly(
            "serial protocol 'acme' (acme_valves:AcmeLink) takes no option 'watchdog_ms' "
            "(its options: keepalive_s)")):
        SerialBackend("loop://", protocol="acme", watchdog_ms=200)
    with pytest.raises(ConfigError, match=exactly(
            "serial protocol 'firmata' (modarm.hw.links.firmata:FirmataLink) takes no option "
            "'heartbeat_s' (its options: handshake_timeout_s, write_mode, pins, confirm_timeout_s, "
            "pwm_full_scale_mpa, sampling_interval_ms)")):
        SerialBackend("loop://", protocol="firmata", heartbeat_s=0.1)
    # readback_s belongs to the backend: every protocol accepts it
    assert SerialBackend("loop://", protocol="acme", readback_s=None).readback_s is None
    # a link's options are the link's, and the backend does not pose as the link
    assert SerialBackend("loop://", protocol="acme", keepalive_s=0.5).link.keepalive_s == 0.5
    with pytest.raises(AttributeError, match="keepalive"):
        SerialBackend("loop://", protocol="acme", keepalive_s=0.5).keepalive_s


def test_a_protocol_without_a_device_cannot_be_emulated(acme):
    message = ("serial protocol 'mute' (acme_valves:MuteLink) has no emulated device (its link "
               "sets no 'device'), so it cannot be emulated")
    with pytest.raises(ConfigError, match=exactly(message)):
        DeviceEmulator("mute")
    args = emulate_parser().parse_args(["emulate", "--protocol", "mute"])
    with pytest.raises(ConfigError, match=exactly(message)):
        cmd_emulate(args)


# ------------------------------------------------------------------ end to end
def test_the_backend_drives_a_third_party_link_with_exact_bytes(acme):
    with DeviceEmulator("acme") as emu:
        sink = ListSink()
        backend = SerialBackend(emu.path, protocol="acme")
        assert backend.baud == 9600 and backend.max_tick_period_s is None
        backend.open(VALVES, SUPPLY, sink)
        backend.apply(0.0, {"V1": ON})
        state = backend.advance(0.05)   # Acme cannot measure: no pressures
        assert isinstance(state, Telemetry) and (state.pressures_mpa, state.link) == ({}, "ok")
        backend.apply(0.1, {"V1": OFF})
        backend.close()
        settle(emu, sink)
        expected = b"V2=0\nV3=0\n" b"V2=1\n" b"V2=0\n" b"V2=0\nV3=0\n"
        assert emu.received == expected and sink.tx() == expected
        assert emu.sent == b""
        assert [(e.command, e.args, e.outputs[2]) for e in emu.timeline] == [
            ("V", (2, 0), 0), ("V", (3, 0), 0), ("V", (2, 1), 1), ("V", (2, 0), 0),
            ("V", (2, 0), 0), ("V", (3, 0), 0)]
        assert emu.vented()
    assert sink.messages[0] == (f"serial acme link up on {emu.path} at 9600 Bd; "
                                "2 valves vented")
    stamps = [t for t, _, data, _ in sink.io_events if data == b"V2=1\n"]
    assert stamps == [pytest.approx(0.0, abs=0.01)]


def test_over_limit_and_unmapped_commands_are_refused_before_any_byte(acme):
    with DeviceEmulator("acme") as emu:
        sink = ListSink()
        backend = SerialBackend(emu.path, protocol="acme")
        backend.open(VALVES, SUPPLY, sink)
        settle(emu, sink)
        before, logged = emu.received, len(sink.io_events)
        with pytest.raises(ConfigError, match=exactly(
                "valve V2: supply pressure (on/off valve) 0.4 MPa exceeds its limit 0.3 MPa; "
                "refused before sending anything")):
            backend.apply(0.0, {"V1": ON, "V2": ON})
        with pytest.raises(ConfigError, match=exactly(
                "valve 'V9' is not in the valve map (known: V1, V2)")):
            backend.apply(0.0, {"V1": ON, "V9": ON})
        time.sleep(0.02)
        assert emu.received == before and len(sink.io_events) == logged  # V1 not sent either
        backend.close()
        settle(emu, sink)
        assert emu.received == before + b"V2=0\nV3=0\n" and emu.vented()


def test_valve_maps_are_checked_for_the_link_before_any_port_opens(acme):
    backend = SerialBackend("/dev/nonexistent-modarm", protocol="acme")
    with pytest.raises(ConfigError, match=exactly(
            "valves.V1.channel: valve V1: Acme channel 9 outside 0..7")):
        backend.check_config((ValveSpec("V1", (), 9, 0.4),), SUPPLY)
    # the link says nothing about proportional valves: the backend refuses them for it
    with pytest.raises(ConfigError, match=exactly(
            "valves.P.proportional: valve P is proportional but the acme protocol drives "
            "on/off valves only")) as err:
        backend.open((ValveSpec("P", (), 2, 0.4, proportional=True),), SUPPLY, ListSink())
    assert err.value.field == "valves.P.proportional"
    with pytest.raises(ConfigError, match=exactly("valves.V2.channel: valves V1 and V2 share "
                                                  "channel 2")):
        backend.check_config((ValveSpec("V1", (), 2, 0.4), ValveSpec("V2", (), 2, 0.4)), SUPPLY)
    backend.check_config(VALVES, SUPPLY)  # a good map passes, and still nothing is opened
    with pytest.raises(HardwareError, match="cannot open serial port '/dev/nonexistent-modarm'"):
        backend.open(VALVES, SUPPLY, ListSink())


def test_a_lost_third_party_link_is_one_hardware_error_and_an_undelivered_vent(acme):
    # 2 vent lines at open + V1 on, then the cable goes
    with DeviceEmulator("acme", faults=Faults(disconnect_after=3)) as emu:
        sink = ListSink()
        backend = SerialBackend(emu.path, protocol="acme")
        backend.open(VALVES, SUPPLY, sink)
        backend.apply(0.0, {"V1": ON})
        assert emu.wait_until(lambda: not emu.connected, 2.0)
        with pytest.raises(HardwareError, match=r"^serial link to '/dev/pts/\d+' lost during "
                                                r"apply: .*\(device unplugged or reset\?\)$"):
            backend.apply(0.1, {"V1": OFF})
        assert backend.vent_all() is False  # never raises, never claims a vent
        assert any("vent_all could not reach the device" in m for m in sink.messages)
        backend.close()
        assert emu.timeline[-1].command == "DISCONNECT" and emu.vented()


# ------------------------------------------------------------------ tick requirement
def test_tick_requirement_comes_from_the_link_in_the_run_layers_words(acme):
    backend = SerialBackend("loop://", protocol="acme", keepalive_s=0.5)
    assert backend.max_tick_period_s == 0.5
    assert backend.link.tick_requirement() == TickRequirement(
        0.5, "its relays drop out when a line is late")
    # what the run layer reads: the period and its refusal, protocol named, rate left out
    assert backend.tick_requirement() == (
        0.5, "the acme protocol needs a tick at least every 0.5 s (its relays drop out when "
             "a line is late)")
    assert backend.tick_refusal(2.0) == ("the acme protocol needs a tick at least every 0.5 s "
                                         "(its relays drop out when a line is late), got 2 Hz")
    assert backend.tick_refusal(2.5) is None
    assert SerialBackend("loop://", protocol="acme").tick_refusal(0.01) is None
    assert SerialBackend("loop://", protocol="acme").tick_requirement() is None


def test_built_in_tick_requirements():
    firmata = SerialBackend("loop://", protocol="firmata")
    assert firmata.tick_requirement() is None and firmata.tick_refusal(0.1) is None
    modarm = SerialBackend("loop://", protocol="modarm", watchdog_ms=1000)
    assert modarm.max_tick_period_s == 0.2 and modarm.link.heartbeat_s == 0.2
    assert modarm.tick_refusal(5.0) == (
        "the modarm protocol needs a tick at least every 0.2 s (its heartbeat keeps the "
        "controller's watchdog from venting), got 5 Hz")
    assert modarm.tick_refusal(5.1) is None


def test_the_link_keeps_its_device_alive_from_advance(acme):
    with DeviceEmulator("acme") as emu:
        sink = ListSink()
        backend = SerialBackend(emu.path, protocol="acme", keepalive_s=0.05)
        backend.open(VALVES[:1], SUPPLY, sink)
        time.sleep(0.06)
        backend.advance(0.06)
        backend.close()
        settle(emu, sink)
        assert emu.received == b"V2=0\n" b"K\n" b"V2=0\n"
        assert [e.command for e in emu.timeline] == ["V", "KEEPALIVE", "V"]


def test_link_base_defaults():
    class Minimal(Link):
        def open(self, port, valves, supply_mpa, io): ...
        def write(self, targets): ...
        def vent_all(self): ...

    link = Minimal()
    assert link.tick_requirement() is None and link.max_tick_period_s is None
    assert link.poll(True) is None and not Minimal.supports_proportional
    assert Minimal.device is None
