"""Exact Firmata bytes, the stream parser and the port shadow."""
from __future__ import annotations

import pytest
from hypothesis import given, strategies as st

from modarm.hw.links.firmata import codec as fm


def test_exact_bytes_of_every_message():
    assert fm.encode_version_query() == b"\xF9"
    assert fm.encode_version_report(2, 5) == b"\xF9\x02\x05"
    assert fm.encode_firmware_query() == b"\xF0\x79\xF7"
    assert fm.encode_firmware_report(2, 5, "AB") == b"\xF0\x79\x02\x05\x41\x00\x42\x00\xF7"
    assert fm.encode_set_pin_mode(13, fm.MODE_OUTPUT) == b"\xF4\x0D\x01"
    assert fm.encode_set_digital_pin(13, 1) == b"\xF5\x0D\x01"
    # Port 1 = pins 8..15; pin 15 HIGH is bit 7, which travels in the second data byte.
    assert fm.encode_digital_port(1, 0b1000_0001) == b"\x91\x01\x01"
    assert fm.encode_digital_port(0, 0b0000_1100) == b"\x90\x0C\x00"


@pytest.mark.parametrize("call, match", [
    (lambda: fm.encode_set_pin_mode(128), "7-bit"),
    (lambda: fm.encode_digital_port(16, 0), "port 16"),
    (lambda: fm.encode_digital_port(0, 256), "mask 256"),
    (lambda: fm.encode_set_digital_pin(3, 2), "0 or 1"),
])
def test_out_of_range_values_are_refused(call, match):
    with pytest.raises(ValueError, match=match):
        call()


def test_parser_direction_decides_what_F9_means():
    assert fm.decode(b"\xF9", from_host=True) == [fm.VersionQuery()]
    assert fm.decode(b"\xF9\x02\x05", from_host=False) == [fm.VersionReport(2, 5)]


def test_parser_reassembles_split_messages_and_skips_noise():
    parser = fm.FirmataParser(from_host=True)
    stream = b"\x05\x90\x04" + b"\x00\xF0\x79" + b"\xF7\xF4\x02\x01"
    got = []
    for i in range(len(stream)):  # one byte at a time, like a slow serial line
        got += list(parser.feed(stream[i:i + 1]))
    assert got == [fm.DigitalPortMessage(0, 4), fm.FirmwareQuery(), fm.SetPinMode(2, 1)]
    assert parser.skipped == 1  # the leading stray data byte


def test_firmware_report_round_trip():
    data = fm.encode_firmware_report(2, 5, "StandardFirmata.ino")
    assert fm.decode(data, from_host=False) == [fm.FirmwareReport(2, 5, "StandardFirmata.ino")]


messages = st.one_of(
    st.builds(fm.SetPinMode, st.integers(0, 127), st.integers(0, 127)),
    st.builds(fm.DigitalPortMessage, st.integers(0, 15), st.integers(0, 255)),
    st.builds(fm.SetDigitalPinValue, st.integers(0, 127), st.integers(0, 1)),
    st.just(fm.VersionQuery()),
    st.just(fm.FirmwareQuery()),
)


@given(st.lists(messages, max_size=20))
def test_encode_then_decode_is_identity(msgs):
    assert fm.decode(b"".join(fm.encode(m) for m in msgs), from_host=True) == msgs


@given(st.binary(max_size=200))
def test_parser_never_crashes_on_garbage(data):
    list(fm.FirmataParser(from_host=True).feed(data))
    list(fm.FirmataParser(from_host=False).feed(data))


def test_port_shadow_keeps_neighbours_when_one_valve_changes():
    shadow = fm.PortShadow(frozenset({2, 3, 9}))
    assert shadow.ports() == [0, 1]
    assert shadow.message(shadow.set(2, True)) == b"\x90\x04\x00"
    assert shadow.message(shadow.set(3, True)) == b"\x90\x0C\x00"  # pin 2 still HIGH
    assert shadow.message(shadow.set(2, False)) == b"\x90\x08\x00"  # pin 3 still HIGH
    assert shadow.message(shadow.set(9, True)) == b"\x91\x02\x00"
    assert shadow.level(3) == 1 and shadow.level(2) == 0
    assert shadow.clear() == [0, 1]
    assert [shadow.message(p) for p in (0, 1)] == [b"\x90\x00\x00", b"\x91\x00\x00"]
    with pytest.raises(ValueError, match="pin 4 is not owned"):
        shadow.set(4, True)
