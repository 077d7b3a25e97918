"""modarm line protocol: CRC, frames, the worked examples of docs/protocol.md, the session."""
from __future__ import annotations

import pathlib

import pytest
from hypothesis import given, strategies as st

from modarm.errors import HardwareError
from modarm.hw.links.modarm import lineproto as lp

DOC = pathlib.Path(__file__).resolve().parents[1] / "docs" / "protocol.md"


def crc8_bitwise(data: bytes) -> int:
    """Reference CRC-8/SMBUS, bit by bit, straight from the definition."""
    crc = 0
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x07) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc


def test_crc_check_value_of_the_catalogue():
    assert lp.crc8(b"123456789") == 0xF4


@given(st.binary(max_size=100))
def test_table_crc_equals_bitwise_definition(data):
    assert lp.crc8(data) == crc8_bitwise(data)


# The worked examples of docs/protocol.md (the test also checks the doc holds them).
WORKED = [
    (b"$0,HELLO,1,500*27\n", lp.Frame(0, "HELLO", ("1", "500"))),
    (b"$0,ACK,1,16,PR*C3\n", lp.Frame(0, "ACK", ("1", "16", "PR"))),
    (b"$2,SET,2,1*6A\n", lp.Frame(2, "SET", ("2", "1"))),
    (b"$2,ACK*CB\n", lp.Frame(2, "ACK")),
    (b"$5,ACK,2,398.7,3,0.0*E5\n", lp.Frame(5, "ACK", ("2", "398.7", "3", "0.0"))),
    (b"$7,NAK,WDT*A1\n", lp.Frame(7, "NAK", ("WDT",))),
    # version 2
    (b"$0,HELLO,2,500*81\n", lp.Frame(0, "HELLO", ("2", "500"))),
    (b"$0,NAK,ARG*46\n", lp.Frame(0, "NAK", ("ARG",))),
    (b"$1,HELLO,1,500*B3\n", lp.Frame(1, "HELLO", ("1", "500"))),
    (b"$1,ACK,1,16,PR*57\n", lp.Frame(1, "ACK", ("1", "16", "PR"))),
    (b"$0,ACK,2,16,PRS,I0,A0,A1,T0*5B\n", lp.Frame(0, "ACK", ("2", "16", "PRS", "I0", "A0", "A1", "T0"))),
    (b"$9,SENSE*5B\n", lp.Frame(9, "SENSE")),
    (b"$10,SENSE,I0*27\n", lp.Frame(10, "SENSE", ("I0",))),
]

SENSE_REPLY = (b"$9,ACK,4012345,I0,10412,0.86603,0.00000,0.00000,0.50000,0.00,0.00,-3.25,"
               b"A0,412,430,A1,412,102,T0,412,60.125,-1.482,-250.000,0.000*A5\n")


def test_the_sense_example_of_the_doc():
    frame = lp.parse_frame(SENSE_REPLY)
    reply = lp.SenseReply.from_args(frame.args)
    assert reply.t_us == 4012345
    name, age, (w, x, y, z, *rate) = reply.readings[0]
    assert (name, age) == ("I0", 10412) and abs(w - 0.86603) < 1e-12 and z == 0.5
    assert rate == [0.0, 0.0, -3.25]
    assert [r[:2] for r in reply.readings[1:]] == [("A0", 412), ("A1", 412), ("T0", 412)]
    assert lp.encode_frame(9, lp.ACK, *reply.args(), max_line=lp.MAX_LINE_V2) == SENSE_REPLY
    assert SENSE_REPLY.decode().strip() in DOC.read_text()
    assert len(SENSE_REPLY) <= lp.MAX_LINE_V2 and len(SENSE_REPLY) > lp.MAX_LINE


@pytest.mark.parametrize("line, frame", WORKED)
def test_worked_examples(line, frame):
    assert lp.encode_frame(frame.seq, frame.command, *frame.args) == line
    assert lp.parse_frame(line) == frame
    assert lp.crc8(line[1:line.index(b"*")]) == int(line[-3:-1], 16)


def test_protocol_doc_shows_the_worked_examples():
    text = DOC.read_text()
    for line, _ in WORKED:
        assert line.decode().strip() in text
    assert "0x07" in text and "0xF4" in text


def test_crc_of_hello_step_by_step_matches_doc():
    body = b"0,HELLO,1,500"
    assert lp.crc8(body) == 0x27
    assert " ".join(f"{b:02X}" for b in body) in DOC.read_text()


@pytest.mark.parametrize("line, reason, seq", [
    (b"$2,SET,2,1*6B\n", "CRC", 2),
    (b"2,SET,2,1*6A\n", "SYNTAX", None),
    (b"$2,SET,2,1\n", "SYNTAX", None),
    (b"$999,HB*" + b"%02X" % lp.crc8(b"999,HB") + b"\n", "SYNTAX", None),
    (b"$3,set*" + b"%02X" % lp.crc8(b"3,set") + b"\n", "SYNTAX", 3),
])
def test_bad_frames_say_why(line, reason, seq):
    with pytest.raises(lp.FrameError) as err:
        lp.parse_frame(line)
    assert (err.value.reason, err.value.seq) == (reason, seq)


def test_receivers_accept_crlf_but_not_lower_case_hex():
    assert lp.parse_frame(b"$2,ACK*CB\r\n") == lp.Frame(2, "ACK")
    with pytest.raises(lp.FrameError, match="upper-case hex"):
        lp.parse_frame(b"$2,ACK*cb\n")  # a flipped bit 5 must not pass


tokens = st.text("ABCXYZabc0123456789.+-", min_size=1, max_size=6)


@given(st.integers(0, 255), st.sampled_from(lp.COMMANDS + (lp.ACK, lp.NAK)),
       st.lists(tokens, max_size=6))
def test_encode_parse_round_trip(seq, command, args):
    assert lp.parse_frame(lp.encode_frame(seq, command, *args)) == lp.Frame(seq, command,
                                                                            tuple(args))


@given(st.integers(0, 255), st.lists(tokens, max_size=4), st.data())
def test_any_single_bit_flip_is_detected(seq, args, data):
    line = bytearray(lp.encode_frame(seq, "SET", *args))
    i = data.draw(st.integers(1, len(line) - 2))  # not '$' nor '\n'
    line[i] ^= 1 << data.draw(st.integers(0, 7))
    with pytest.raises(lp.FrameError):
        lp.parse_frame(bytes(line))


@given(st.binary(max_size=300))
def test_splitter_and_parser_never_crash(data):
    for line in lp.LineSplitter().feed(data):
        try:
            lp.parse_frame(line)
        except lp.FrameError:
            pass


def test_splitter_drops_overlong_lines_whole():
    splitter = lp.LineSplitter(max_line=10)
    lines = list(splitter.feed(b"$1,HB*00\n" + b"x" * 30 + b"\n$2,HB*00\n"))
    assert lines == [b"$1,HB*00\n", b"$2,HB*00\n"] and splitter.dropped == 1


def test_encode_refuses_unsafe_arguments():
    with pytest.raises(ValueError, match="bad command or argument"):
        lp.encode_frame(1, "SET", "2,1")
    with pytest.raises(ValueError, match="seq 256"):
        lp.encode_frame(256, "HB")


# --------------------------------------------------------------------------- session
class ScriptedPort:
    """A port whose replies are scripted per written frame (no timing)."""

    def __init__(self, answer):
        self.answer, self.written, self._rx = answer, [], b""

    def write(self, data):
        self.written.append(data)
        self._rx += self.answer(lp.parse_frame(data), len(self.written))

    @property
    def in_waiting(self):
        return len(self._rx)

    def read(self, n=1):
        data, self._rx = self._rx[:n], self._rx[n:]
        return data


def test_session_retries_after_timeout_and_reuses_seq():
    port = ScriptedPort(lambda f, n: b"" if n < 3 else lp.encode_frame(f.seq, "ACK"))
    log = []
    session = lp.LineSession(port, reply_timeout_s=0.01, retries=3,
                             on_io=lambda d, data, note: log.append((d, data, note)))
    session.heartbeat()
    assert port.written == [b"$0,HB*" + b"%02X" % lp.crc8(b"0,HB") + b"\n"] * 3
    assert [d for d, _, _ in log] == ["tx", "tx", "tx", "rx"]
    assert "retry 2" in log[2][2] and session.retries_used == 2


def test_session_gives_up_after_the_budget():
    port = ScriptedPort(lambda f, n: b"")
    session = lp.LineSession(port, reply_timeout_s=0.005, retries=2)
    with pytest.raises(lp.NoReplyError, match=r"did not acknowledge HB \(seq 0\) after 3 "):
        session.heartbeat()
    assert len(port.written) == 3


def test_session_retries_corrupted_reply_and_ignores_stale_ones():
    def answer(frame, n):
        good = lp.encode_frame(frame.seq, "ACK")
        stale = lp.encode_frame((frame.seq - 1) % 256, "ACK")
        return stale + (good[:3] + b"X" + good[4:] if n == 1 else good)
    port = ScriptedPort(answer)
    session = lp.LineSession(port, reply_timeout_s=0.01)
    session.vent_all()
    assert len(port.written) == 2


def test_nak_is_a_refusal_except_crc():
    port = ScriptedPort(lambda f, n: lp.encode_frame(f.seq, "NAK", "CRC" if n == 1 else "WDT"))
    session = lp.LineSession(port, reply_timeout_s=0.01)
    with pytest.raises(lp.RefusedError, match="NAK WDT.*watchdog") as err:
        session.set_valves({2: True})
    assert err.value.reason == "WDT" and isinstance(err.value, HardwareError)
    assert len(port.written) == 2


def test_read_pressures_parses_pairs():
    port = ScriptedPort(lambda f, n: lp.encode_frame(f.seq, "ACK", 2, "398.7", 3, "0.0"))
    assert lp.LineSession(port).read_pressures([2, 3]) == {2: 398.7, 3: 0.0}
    assert port.written[0].startswith(b"$0,READ,2,3*")


def test_lost_port_is_a_hardware_error():
    class Broken:
        def write(self, data):
            raise OSError(5, "Input/output error")

        def read(self, n=1):
            return b""
    with pytest.raises(lp.LinkLostError, match="serial link lost while writing HB"):
        lp.LineSession(Broken()).heartbeat()
