"""A stand-in for OptiTrack Motive's NatNet server (unicast, protocol 3.1) on loopback,
so that the natnet package's real client, sockets and threads run in the tests.

It answers a client's ``NAT_CONNECT`` with ``NAT_SERVERINFO`` and ``NAT_REQUEST_MODELDEF``
with ``NAT_MODELDEF`` (one marker set, one rigid body), and sends ``NAT_FRAMEOFDATA``
packets to the client on :meth:`send_frame`.  The byte layout is NatNet's as the natnet
package (0.3.0) decodes it: little-endian, strings NUL-terminated, positions float32 in
metres, rotations (x, y, z, w).
"""
from __future__ import annotations

import socket
import struct
import threading

NAT_CONNECT, NAT_SERVERINFO, NAT_REQUEST_MODELDEF, NAT_MODELDEF = 0, 1, 4, 5
NAT_FRAMEOFDATA, NAT_KEEPALIVE = 7, 10
VERSION = (3, 1, 0, 0)


def _string(s: str) -> bytes:
    return s.encode() + b"\0"


def _packet(message_id: int, payload: bytes) -> bytes:
    return struct.pack("<HH", message_id, len(payload)) + payload


def server_info() -> bytes:
    name = b"Motive".ljust(256, b"\0")
    return _packet(NAT_SERVERINFO, name + bytes((3, 1, 0, 0)) + bytes(VERSION))


def model_definitions(marker_set: str, marker_names: list[str], body: str, body_id: int) -> bytes:
    out = struct.pack("<I", 2)
    out += struct.pack("<I", 0) + _string(marker_set) + struct.pack("<I", len(marker_names))
    out += b"".join(_string(n) for n in marker_names)
    # a rigid body (protocol 3: name, id, parent, offset, its markers: none here)
    out += struct.pack("<I", 1) + _string(body) + struct.pack("<Ii3f", body_id, -1, 0, 0, 0)
    out += struct.pack("<I", 0)
    return _packet(NAT_MODELDEF, out)


def frame_of_data(number: int, marker_set: str, markers_m, body_id: int, body_pos_m, body_xyzw,
                  timestamp_s: float) -> bytes:
    out = struct.pack("<I", number)
    out += struct.pack("<I", 1) + _string(marker_set) + struct.pack("<I", len(markers_m))
    out += b"".join(struct.pack("<3f", *m) for m in markers_m)
    out += struct.pack("<I", 0)                                   # unlabelled markers
    out += struct.pack("<I", 1) + struct.pack("<I3f4f", body_id, *body_pos_m, *body_xyzw)
    out += struct.pack("<fH", 0.0, 1)                             # marker error, tracking valid
    out += struct.pack("<I", 0) * 3                               # skeletons, labelled, force plates
    out += struct.pack("<I", 0)                                   # devices
    out += struct.pack("<IId", 0, 0, timestamp_s)                 # timecode, sub, timestamp
    out += struct.pack("<QQQH", 0, 0, 0, 0)                       # hi-res stamps, params
    return _packet(NAT_FRAMEOFDATA, out)


class FakeMotive:
    """Motive on ``127.0.0.1:<port>`` (its command port; unicast frames go back to the
    client's command socket, as Motive sends them)."""

    def __init__(self, marker_set: str, marker_names: list[str], body: str = "Lift", body_id: int = 3):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.05)
        self.port = self.sock.getsockname()[1]
        self.definitions = model_definitions(marker_set, marker_names, body, body_id)
        self.marker_set, self.body_id = marker_set, body_id
        self.client: tuple | None = None
        self.connected = threading.Event()
        self.described = threading.Event()
        self._stop = False
        self._thread = threading.Thread(target=self._serve, daemon=True)
        self._thread.start()

    def _serve(self) -> None:
        while not self._stop:
            try:
                data, addr = self.sock.recvfrom(65536)
            except (socket.timeout, OSError):
                continue
            (message_id,) = struct.unpack_from("<H", data)
            if message_id == NAT_CONNECT:
                self.client = addr
                self.sock.sendto(server_info(), addr)
                self.connected.set()
            elif message_id == NAT_REQUEST_MODELDEF:
                self.sock.sendto(self.definitions, addr)
                self.described.set()

    def send_frame(self, number: int, markers_m, timestamp_s: float,
                   body_pos_m=(0.0, 0.0, 0.0), body_xyzw=(0.0, 0.0, 0.0, 1.0)) -> None:
        self.sock.sendto(frame_of_data(number, self.marker_set, markers_m, self.body_id, body_pos_m,
                                       body_xyzw, timestamp_s), self.client)

    def close(self) -> None:
        self._stop = True
        self._thread.join()
        self.sock.close()
