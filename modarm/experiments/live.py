"""Live motion capture as a sensor source (docs/live-mocap.md).

A *source* (:class:`MocapSource`) delivers :class:`MocapFrame` s: labelled markers (mm)
and rigid bodies (position mm, quaternion w x y z) at the capture system's time.  Two
sources:

* :class:`NatNetSource`: OptiTrack Motive's NatNet stream through the ``natnet`` package
  (the ``mocap`` extra, imported when the source opens); frames arrive on its thread and
  wait in a queue for :meth:`~MocapSource.poll`;
* :class:`ReplaySource`: a recorded Motive CSV, C3D or modarm's generic CSV, read by
  :func:`~.recording.read_recording` exactly as ``modarm mocap`` reads it (the same
  mapping file), streamed in real time (or faster, or all at once).

:class:`MocapSensors` turns frames into the arm file's ``markers`` sensors' readings
(:class:`~modarm.control.sensors.Reading`: a module's top-triangle vertices, mm, in the
arm's base frame, which the bottom triangle of the base module gives), with ``take()``
like :class:`~modarm.control.sensors.SimulatedSensors`, so that a control loop takes
them unchanged.  Which markers or rigid body feed which sensor is the sensor entry's
``mocap:`` mapping (:func:`mocap_mapping`).  :func:`live_twist_height` gives a frame's
torsion and height with the functions ``modarm mocap`` uses
(:func:`~.mocap.vertices_from_markers`, :func:`~.mocap.psi_height`).

Time: a reading's ``t_s`` and ``received_s`` are both the frame's arrival on the host
clock, in run time; the capture system's own time stays on the frame (``t_s``) and
is not mixed into the run's.  Units: mm, s, rad/deg as named.
"""
from __future__ import annotations

import math
import os
import queue
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterable, Protocol, Sequence, runtime_checkable

import numpy as np

from ..control.sensors import Reading
from ..errors import ConfigError, HardwareError
from ..physics.topology import BOTTOM, TOP, VERTEX_INDEX, VERTEX_NAMES
from .mocap import MocapSettings, psi_height, vertices_from_markers
from .recording import Recording, check_six_bar, detect_units, read_recording

#: what opening a NatNet source without the ``natnet`` package says
NATNET_HINT = "live motion capture over NatNet needs the natnet package: pip install 'modarm[mocap]'"


# ---------------------------------------------------------------- frames and sources
@dataclass(frozen=True, eq=False)
class MocapFrame:
    """One frame of a motion-capture system.

    Attributes
    ----------
    t_s : float, s
        The capture system's time (Motive's timestamp, a recording's time column).
    markers : dict label -> (3,) ndarray, mm
        The labelled markers seen in this frame (one not seen is absent).
    rigid_bodies : dict name -> ((3,) ndarray mm, (4,) ndarray)
        Position and unit quaternion (w, x, y, z) of each tracked rigid body, in the
        capture system's frame.
    received_s : float, s
        When it arrived, on the source's host clock (NaN: not stamped).
    """

    t_s: float
    markers: dict[str, np.ndarray]
    rigid_bodies: dict[str, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)
    received_s: float = math.nan


@runtime_checkable
class MocapSource(Protocol):
    """Where frames come from.  ``poll()`` never blocks: it returns the frames that
    arrived since the last call (oldest first).  ``labels`` is the set of marker labels
    the source has (None while it does not know yet), ``bodies`` the rigid bodies'
    names; ``clock`` the host clock that ``received_s`` is on."""

    name: str
    clock: Callable[[], float]

    def open(self) -> None: ...

    def poll(self) -> list[MocapFrame]: ...

    def close(self) -> None: ...


def _quat_wxyz(q) -> np.ndarray:
    q = np.asarray(q, float)
    n = float(np.linalg.norm(q))
    return q / n if n > 0 else q


def rotation_of(q_wxyz) -> np.ndarray:
    """(3, 3) rotation matrix of a unit quaternion (w, x, y, z)."""
    w, x, y, z = _quat_wxyz(q_wxyz)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


# ---------------------------------------------------------------- NatNet
#: NatNet streams metres
NATNET_MM = 1000.0


def natnet_frame(data_frame, descriptions, received_s: float = math.nan) -> MocapFrame:
    """A :class:`MocapFrame` from the ``natnet`` package's ``DataFrame`` and the
    ``DataDescriptions`` that name its contents (checked against natnet 0.3.0, the
    package of TimSchneider42/python-natnet-client).

    Fields used: ``data_frame.suffix.timestamp`` (s since Motive started);
    ``data_frame.marker_sets[i].model_name`` and ``.marker_pos_list`` (metres, in the
    order of the description's ``MarkerSetDescription.marker_names``), labelled here
    ``"<model_name>:<marker_name>"`` as a Motive CSV export names them (Motive's
    ``all`` set of every labelled marker is skipped; a marker at exactly 0, 0, 0 is one
    Motive did not see); ``data_frame.rigid_bodies[i].id_num``, ``.pos`` (metres),
    ``.rot`` (x, y, z, w) and ``.tracking_valid`` (an untracked body is left out),
    named by ``RigidBodyDescription.name`` with the same ``id_num``.
    """
    names = {d.name: tuple(d.marker_names) for d in (descriptions.marker_sets or ())}
    markers: dict[str, np.ndarray] = {}
    for ms in data_frame.marker_sets or ():
        if ms.model_name.lower() == "all":
            continue
        labels = names.get(ms.model_name)
        if labels is None:
            continue
        for label, pos in zip(labels, ms.marker_pos_list):
            p = np.asarray(pos, float)
            if p.shape == (3,) and np.isfinite(p).all() and np.any(p != 0.0):
                markers[f"{ms.model_name}:{label}"] = p * NATNET_MM
    bodies_by_id = {d.id_num: d.name for d in (descriptions.rigid_bodies or ())}
    bodies: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    for rb in data_frame.rigid_bodies or ():
        name = bodies_by_id.get(rb.id_num)
        if name is None or rb.tracking_valid is False:
            continue
        x, y, z, w = (float(v) for v in rb.rot)
        bodies[name] = (np.asarray(rb.pos, float) * NATNET_MM, _quat_wxyz((w, x, y, z)))
    return MocapFrame(float(data_frame.suffix.timestamp), markers, bodies, received_s)


def natnet_labels(descriptions) -> tuple[set[str], set[str]]:
    """(marker labels, rigid-body names) a NatNet stream's descriptions announce."""
    labels = {f"{d.name}:{m}" for d in (descriptions.marker_sets or ()) if d.name.lower() != "all"
              for m in d.marker_names}
    return labels, {d.name for d in (descriptions.rigid_bodies or ()) if d.name}


class NatNetSource:
    """OptiTrack Motive's NatNet stream (docs/live-mocap.md).

    Parameters
    ----------
    server : str
        The address of the machine running Motive.
    client_address : str, optional
        This machine's address on the capture network (default: ``127.0.0.1`` when
        ``server`` is local, else ``0.0.0.0``).
    multicast : bool
        Motive's *Transmission Type* (Multicast, the default, or Unicast).
    command_port, data_port : int
        Motive's ports (1510, 1511 by default).
    multicast_address : str
    timeout_s : float
        How long :meth:`open` waits for Motive's answer.
    clock : callable
        The host clock that stamps each frame's arrival (s).
    """

    def __init__(self, server: str, *, client_address: str | None = None, multicast: bool = True,
                 command_port: int = 1510, data_port: int = 1511,
                 multicast_address: str = "239.255.42.99", timeout_s: float = 5.0,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.server, self.multicast = server, multicast
        local = server in ("127.0.0.1", "localhost")
        self.client_address = client_address or ("127.0.0.1" if local else "0.0.0.0")
        self.command_port, self.data_port = command_port, data_port
        self.multicast_address, self.timeout_s, self.clock = multicast_address, timeout_s, clock
        self.name = f"natnet://{server}:{command_port}"
        self.labels: set[str] | None = None
        self.bodies: set[str] | None = None
        #: frames that came before the descriptions naming their contents (dropped)
        self.unnamed = 0
        self._queue: queue.SimpleQueue[MocapFrame] = queue.SimpleQueue()
        #: the first frame the conversion failed on (raised by the next poll: the
        #: package's thread would otherwise end silently)
        self._failed: str | None = None
        self._descriptions = None
        self._client = None
        self._lock = threading.Lock()

    def open(self) -> None:
        try:
            import natnet
        except ImportError:
            raise ConfigError(NATNET_HINT, field="--mocap") from None
        client = natnet.NatNetClient(server_ip_address=self.server,
                                     local_ip_address=self.client_address,
                                     multicast_address=self.multicast_address,
                                     command_port=self.command_port, data_port=self.data_port,
                                     use_multicast=self.multicast)
        client.on_data_description_received_event.handlers.append(self._on_descriptions)
        client.on_data_frame_received_event.handlers.append(self._on_frame)
        try:
            client.connect(timeout=self.timeout_s)
        except TimeoutError:
            raise ConfigError(f"no answer from Motive at {self.server}:{self.command_port} within "
                              f"{self.timeout_s:g} s: is streaming on (Motive: Edit > Settings > "
                              f"Streaming, Enable), and the transmission type "
                              f"{'multicast' if self.multicast else 'unicast'}?",
                              field="--mocap") from None
        except (OSError, natnet.NatNetError) as err:
            client.shutdown()
            inner = getattr(err, "inner_error", err)      # NatNetNetworkError wraps the socket's
            why = getattr(inner, "strerror", None) or str(inner).splitlines()[0]
            raise ConfigError(f"cannot reach Motive at {self.server}:{self.command_port} ({why}; "
                              f"{'multicast' if self.multicast else 'unicast'} from "
                              f"{self.client_address})", field="--mocap") from None
        self._client = client
        client.request_modeldef()
        client.run_async()

    def _on_descriptions(self, descriptions) -> None:
        labels, bodies = natnet_labels(descriptions)
        with self._lock:
            self._descriptions = descriptions
            self.labels, self.bodies = labels, bodies

    def _on_frame(self, data_frame) -> None:
        arrived = self.clock()
        with self._lock:
            descriptions = self._descriptions
        if descriptions is None:
            self.unnamed += 1
            return
        try:
            frame = natnet_frame(data_frame, descriptions, arrived)
        except Exception as err:  # noqa: BLE001 - reported on the caller's thread by poll()
            self._failed = self._failed or f"{type(err).__name__}: {err}"
            return
        self._queue.put(frame)

    def poll(self) -> list[MocapFrame]:
        if self._failed is not None:
            raise HardwareError(f"{self.name}: a frame could not be read ({self._failed})")
        out = []
        while True:
            try:
                out.append(self._queue.get_nowait())
            except queue.Empty:
                return out

    def close(self) -> None:
        client, self._client = self._client, None
        if client is not None:
            client.shutdown()


# ---------------------------------------------------------------- replay
class ReplaySource:
    """A recording streamed as if live: a Motive CSV, a C3D or the generic CSV, read by
    :func:`~.recording.read_recording` (``mapping``: the mapping file of ``modarm mocap
    --mapping``) with its units checked as ``modarm mocap`` checks them
    (:func:`~.recording.detect_units`, :func:`~.recording.check_six_bar`, with
    ``settings``).  A frame's markers are named by the vertex the recording's mapping
    gave them (``A11`` … ``C22``).

    Parameters
    ----------
    path : str or path
        A file, or the name of a shipped recording.
    mapping : str or path, optional
    realtime : bool
        True: :meth:`poll` returns the frames whose time (from the first frame, divided
        by ``speed``) has come on ``clock`` since :meth:`open`; False: every frame at
        the first call.
    speed : float
        How much faster than recorded (> 0).
    clock : callable
        The host clock (s); a test injects its own.
    settings : MocapSettings
        Strut length, marker offset and units, as for ``modarm mocap``.
    fmt : str, optional
        ``csv``, ``motive`` or ``c3d`` (default: from the file).
    """

    def __init__(self, path: str | os.PathLike, *, mapping: str | os.PathLike | None = None,
                 realtime: bool = True, speed: float = 1.0, clock: Callable[[], float] = time.monotonic,
                 settings: MocapSettings = MocapSettings(), fmt: str | None = None) -> None:
        if not (isinstance(speed, (int, float)) and math.isfinite(speed) and speed > 0):
            raise ConfigError(f"the replay speed must be a number > 0, got {speed!r}", field="speed")
        self.path, self.mapping, self.fmt = path, mapping, fmt
        self.realtime, self.speed, self.clock, self.settings = realtime, float(speed), clock, settings
        self.name = f"replay {os.fspath(path)}"
        self.labels: set[str] | None = None
        self.bodies: set[str] | None = None
        self.recording: Recording | None = None
        self._next = 0
        self._t0 = 0.0

    def open(self) -> None:
        s = self.settings
        rec = read_recording(self.path, self.fmt, self.mapping)
        rec = detect_units(rec, s.strut_length_mm, s.marker_offset_mm, s.units)
        check_six_bar(rec, s.strut_length_mm, s.marker_offset_mm)
        self.recording = rec
        self.labels, self.bodies = set(VERTEX_NAMES), set()
        self._next = 0
        self._t0 = self.clock()

    def frame(self, f: int, received_s: float = math.nan) -> MocapFrame:
        """The recording's frame ``f`` as a :class:`MocapFrame`."""
        rec = self.recording
        M = rec.markers_mm[f]
        seen = np.isfinite(M).all(axis=1)
        return MocapFrame(float(rec.time_s[f]),
                          {VERTEX_NAMES[k]: M[k].copy() for k in range(12) if seen[k]}, {},
                          received_s)

    def due_s(self, f: int) -> float:
        """When frame ``f`` is due on the clock (s after :meth:`open`)."""
        t = self.recording.time_s
        return float(t[f] - t[0]) / self.speed

    def poll(self) -> list[MocapFrame]:
        if self.recording is None:
            raise RuntimeError("ReplaySource.poll before open")
        F = self.recording.n_frames
        if not self.realtime:
            out = [self.frame(f, self._t0) for f in range(self._next, F)]
            self._next = F
            return out
        elapsed = self.clock() - self._t0
        out = []
        while self._next < F and self.due_s(self._next) <= elapsed + 1e-12:
            out.append(self.frame(self._next, self._t0 + self.due_s(self._next)))
            self._next += 1
        return out

    @property
    def finished(self) -> bool:
        return self.recording is not None and self._next >= self.recording.n_frames

    def close(self) -> None:
        pass


# ---------------------------------------------------------------- the arm file's mapping
#: the markers that give a top triangle's vertices (each strut's two ends) and a base's
TOP_MARKERS = ("A21", "A22", "B21", "B22", "C21", "C22")
BASE_MARKERS = ("A11", "A12", "B11", "B12", "C11", "C12")
_ENDS = {"top": (TOP_MARKERS, TOP), "base": (BASE_MARKERS, BOTTOM)}


@dataclass(frozen=True)
class MocapEnd:
    """How one end triangle (a module's top, the base module's bottom) is seen.

    Either ``labels``: the markers on its three struts, vertex name -> stream label
    (``A21`` … ``C22`` for a top, ``A11`` … ``C12`` for a base; each vertex is its marker
    moved back along its strut, as ``modarm mocap`` does); or ``rigid_body`` with
    ``vertices_mm``: the three vertices (A, B, C) in the rigid body's own frame, mm.
    """

    end: str
    labels: tuple[tuple[str, str], ...] = ()
    rigid_body: str | None = None
    vertices_mm: np.ndarray | None = None

    @property
    def wanted(self) -> tuple[str, ...]:
        return tuple(label for _, label in self.labels)


@dataclass(frozen=True)
class MocapMapping:
    """A ``markers`` sensor's ``mocap:`` entry: where its top triangle and the base come
    from in the stream."""

    sensor: str
    top: MocapEnd
    base: MocapEnd
    #: where the entry was read (the arm file and line), for the errors found later
    file: str | None = field(default=None, compare=False)
    line: int | None = field(default=None, compare=False)


def mocap_mapping(sensor_name: str, node, where: str = "mocap", *, file: str | None = None,
                  line: int | None = None) -> MocapMapping:
    """Parse a ``markers`` sensor's ``mocap:`` entry (plain YAML values).

    .. code-block:: yaml

        mocap:
          top: "lift:"                  # labels lift:A21, lift:A22, ... lift:C22
          base: {markers: {A11: Base1, A12: Base2, B11: Base3, B12: Base4, C11: Base5, C12: Base6}}

    Each of ``top`` and ``base``: a string (the labels' prefix, the vertex name after
    it), ``{markers: PREFIX}``, ``{markers: {vertex: label, ...}}`` (all six of that
    end's strut markers), or ``{rigid_body: NAME, vertices_mm: [[x, y, z], x3]}``.

    Raises
    ------
    ConfigError
        Naming the field (``where`` is the node's YAML path, e.g.
        ``sensors.cam.mocap``; ``file``/``line`` where the caller knows them).
    """
    def fail(path: str, message: str):
        raise ConfigError(message, file=file, line=line, field=f"{where}.{path}" if path else where)

    if not isinstance(node, dict):
        fail("", f"expected a mapping with top and base, got {_shown(node)}")
    unknown = [k for k in node if k not in ("top", "base")]
    if unknown:
        fail(str(unknown[0]), "unknown key (expected top and base)")
    ends = {}
    for end in ("top", "base"):
        if end not in node:
            fail("", f"missing '{end}' (where the {'top triangle' if end == 'top' else 'base'} "
                     f"comes from: a label prefix, markers or a rigid_body)")
        ends[end] = _end(end, node[end], lambda p, m, e=end: fail(f"{e}.{p}" if p else e, m))
    return MocapMapping(sensor_name, ends["top"], ends["base"], file, line)


def _shown(value) -> str:
    text = repr(value)
    return text if len(text) <= 40 else text[:37] + "..."


def _end(end: str, node, fail) -> MocapEnd:
    vertices, _ = _ENDS[end]
    if isinstance(node, str):
        node = {"markers": node}
    if not isinstance(node, dict):
        fail("", f"expected a label prefix, {{markers: ...}} or {{rigid_body: ...}}, got {_shown(node)}")
    unknown = [k for k in node if k not in ("markers", "rigid_body", "vertices_mm")]
    if unknown:
        fail(str(unknown[0]), "unknown key (expected markers, or rigid_body and vertices_mm)")
    if ("markers" in node) == ("rigid_body" in node):
        fail("", "give exactly one of markers (its struts' markers) or rigid_body")
    if "markers" in node:
        if "vertices_mm" in node:
            fail("vertices_mm", "goes with rigid_body, not markers")
        m = node["markers"]
        if isinstance(m, str):
            return MocapEnd(end, tuple((v, f"{m}{v}") for v in vertices))
        if not isinstance(m, dict):
            fail("markers", f"expected a label prefix or vertex -> label, got {_shown(m)}")
        for v, label in m.items():
            if v not in vertices:
                fail(f"markers.{v}", f"not a marker of the {end} triangle's struts (expected "
                                     f"{', '.join(vertices)})")
            if not isinstance(label, str) or not label:
                fail(f"markers.{v}", f"expected a label, got {_shown(label)}")
        missing = [v for v in vertices if v not in m]
        if missing:
            fail("markers", f"no label for {', '.join(missing)} (each vertex needs both markers of "
                            f"its strut: {', '.join(vertices)})")
        labels = [m[v] for v in vertices]
        dup = next((x for x in labels if labels.count(x) > 1), None)
        if dup is not None:
            fail("markers", f"label '{dup}' is given to two vertices")
        return MocapEnd(end, tuple((v, m[v]) for v in vertices))
    body = node["rigid_body"]
    if not isinstance(body, str) or not body:
        fail("rigid_body", f"expected a rigid body's name, got {_shown(body)}")
    if "vertices_mm" not in node:
        fail("", "rigid_body needs vertices_mm: the triangle's vertices A, B, C in the rigid "
                 "body's frame, mm")
    try:
        V = np.array(node["vertices_mm"], float)
    except (TypeError, ValueError):
        V = None
    if V is None or V.shape != (3, 3) or not np.isfinite(V).all():
        fail("vertices_mm", f"expected three [x, y, z] in mm (A, B, C), got {_shown(node['vertices_mm'])}")
    sides = np.linalg.norm(V - V[[1, 2, 0]], axis=1)
    if sides.min() <= 1e-6:
        fail("vertices_mm", "two vertices coincide: not a triangle")
    V.setflags(write=False)
    return MocapEnd(end, (), body, V)


# ---------------------------------------------------------------- vertices and base frame
def end_vertices(frame: MocapFrame, end: MocapEnd, offset_mm: float) -> np.ndarray | None:
    """(3, 3) vertices (A, B, C) of ``end`` in the capture frame, mm; None when a marker
    or the rigid body is not in the frame."""
    if end.rigid_body is not None:
        body = frame.rigid_bodies.get(end.rigid_body)
        if body is None:
            return None
        p, q = body
        return end.vertices_mm @ rotation_of(q).T + np.asarray(p, float)
    M = np.full((1, 12, 3), np.nan)
    for vertex, label in end.labels:
        m = frame.markers.get(label)
        if m is None:
            return None
        M[0, VERTEX_INDEX[vertex]] = m
    _, rows = _ENDS[end.end]
    return vertices_from_markers(M, offset_mm)[0, list(rows)]


def base_frame(bottom: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(R, c) of the arm's base frame from the base triangle's vertices A11, B11, C11
    (capture frame, mm): origin ``c`` the centroid, x from A11 towards B11, z the
    normal (A11→B11 × A11→C11, towards the arm at rest), rows of R its axes; a point's
    base-frame coordinates are ``(p - c) @ R.T`` (the model's base module has its bottom
    triangle there, docs/conventions.md)."""
    a, b, c3 = bottom
    x = (b - a) / np.linalg.norm(b - a)
    z = np.cross(b - a, c3 - a)
    z = z / np.linalg.norm(z)
    y = np.cross(z, x)
    return np.vstack([x, y, z]), bottom.mean(axis=0)


def sensor_value(frame: MocapFrame, mapping: MocapMapping, offset_mm: float) -> np.ndarray | None:
    """The ``markers`` sensor's 9 values (top vertices A22, B22, C22 in the base frame,
    x0 y0 z0 x1 …, mm) from one frame; None when something it needs is not seen."""
    top = end_vertices(frame, mapping.top, offset_mm)
    bottom = end_vertices(frame, mapping.base, offset_mm)
    if top is None or bottom is None:
        return None
    R, c = base_frame(bottom)
    return ((top - c) @ R.T).ravel()


# ---------------------------------------------------------------- twist and height
@dataclass(frozen=True)
class TwistHeight:
    """One frame's torsion and height, as ``modarm mocap`` computes them.

    Attributes
    ----------
    t_s : float, s
        The frame's capture time.
    psi_abs_rad : float
        Absolute torsion between the base and top triangles (docs/conventions.md §9).
    height_mm : float
        Distance of their centroids.
    psi_deg, height_ratio : float
        Relative to the reference (NaN without one): ``wrap(ψ − ψ_ref)`` and ``h / h_ref``.
    """

    t_s: float
    psi_abs_rad: float
    height_mm: float
    psi_deg: float = math.nan
    height_ratio: float = math.nan


def live_twist_height(frame: MocapFrame, mapping: MocapMapping,
                      settings: MocapSettings = MocapSettings(),
                      reference: TwistHeight | None = None) -> TwistHeight | None:
    """Torsion and height of one frame: each vertex from its marker
    (:func:`~.mocap.vertices_from_markers`, ``settings.marker_offset_mm``), the
    torsion and height of the base and top triangles (:func:`~.mocap.psi_height`),
    relative to ``reference`` as :func:`~.mocap.analyse` makes them relative; None when
    a marker it needs is not in the frame (``modarm mocap`` would estimate it)."""
    top = end_vertices(frame, mapping.top, settings.marker_offset_mm)
    bottom = end_vertices(frame, mapping.base, settings.marker_offset_mm)
    if top is None or bottom is None:
        return None
    V = np.full((1, 12, 3), np.nan)
    V[0, list(BOTTOM)] = bottom
    V[0, list(TOP)] = top
    psi, h = psi_height(V)
    psi_abs, height = float(psi[0]), float(h[0])
    if reference is None:
        return TwistHeight(frame.t_s, psi_abs, height)
    rel = float(np.degrees(np.angle(np.exp(1j * (psi_abs - reference.psi_abs_rad)))))
    return TwistHeight(frame.t_s, psi_abs, height, rel, height / reference.height_mm)


class LiveTwistHeight:
    """:func:`live_twist_height` frame after frame, relative to the stream's frame
    ``settings.reference_frame`` (counted from 0 over every frame the tracker is given;
    default the first), or the first complete frame after it: as ``modarm mocap
    --reference-frame N`` on the recorded stream.  Frames before the reference get no
    relative values (NaN)."""

    def __init__(self, mapping: MocapMapping, settings: MocapSettings = MocapSettings()) -> None:
        self.mapping, self.settings = mapping, settings
        self.reference: TwistHeight | None = None
        self._seen = 0

    def update(self, frame: MocapFrame) -> TwistHeight | None:
        """This frame's torsion and height (None: a marker it needs is not seen)."""
        index, self._seen = self._seen, self._seen + 1
        th = live_twist_height(frame, self.mapping, self.settings, self.reference)
        if th is None or self.reference is not None or index < (self.settings.reference_frame or 0):
            return th
        self.reference = th
        return live_twist_height(frame, self.mapping, self.settings, th)


# ---------------------------------------------------------------- readings
def _mappings(sensors) -> list[MocapMapping]:
    """The mappings of ``sensors``: MocapMapping items as they are; a ``markers`` sensor
    (``name``, ``params``) whose ``params.mocap`` is one, or the arm file's plain
    ``mocap:`` node (parsed here, its errors at the arm file's line).  Sensors of other
    types are not motion capture's: they are left out."""
    from ..locations import where as where_of
    out = []
    for s in sensors:
        if isinstance(s, MocapMapping):
            out.append(s)
            continue
        name = getattr(s, "name", str(s))
        params = getattr(s, "params", None)
        if getattr(params, "type", "markers") != "markers":
            continue
        m = getattr(params, "mocap", None)
        if isinstance(m, dict):
            file, line = where_of(params, "mocap")
            m = mocap_mapping(name, m, f"sensors.{name}.mocap", file=file, line=line)
        if not isinstance(m, MocapMapping):
            raise ConfigError(f"sensor '{name}' has no mocap: mapping (which markers or rigid "
                              f"body it reads, docs/live-mocap.md)", field=f"sensors.{name}.mocap")
        out.append(m)
    return out


class MocapSensors:
    """The arm file's ``markers`` sensors read from a motion-capture source.

    Every frame gives one :class:`~modarm.control.sensors.Reading` per sensor whose
    markers (or rigid bodies) it has all (the 9 values of
    :class:`~modarm.control.sensors.MarkerSensor`); a frame missing one gives that
    sensor no reading, and :attr:`missed` counts it.  A label the source does not have
    at all is a :class:`~modarm.errors.ConfigError` naming the sensor and the label, as
    soon as the source says what it has.

    Parameters
    ----------
    source : MocapSource
    sensors : sequence of MocapMapping, or of sensors
        The ``markers`` sensors among them (their ``params.mocap``: a MocapMapping or
        the arm file's plain ``mocap:`` entry); sensors of other types are left out.
    clock : callable
        The run's clock (s): a reading's ``t_s`` and ``received_s`` are the frame's
        arrival (``frame.received_s`` on the source's clock, carried over to this one;
        the arrival at :meth:`take` where the source does not stamp).
    settings : MocapSettings
        The marker offset (mm).
    """

    def __init__(self, source: MocapSource, sensors: Iterable, *, clock: Callable[[], float],
                 settings: MocapSettings = MocapSettings()) -> None:
        self.source, self.clock, self.settings = source, clock, settings
        self.mappings = _mappings(sensors)
        self.missed = {m.sensor: 0 for m in self.mappings}
        #: the frames of the last :meth:`take` (for a caller that also wants ψ and h)
        self.frames: list[MocapFrame] = []
        self._checked = False
        self._opened = False

    def open(self) -> None:
        if not self._opened:
            self.source.open()
            self._opened = True
        self._check()

    def _check(self) -> None:
        labels = getattr(self.source, "labels", None)
        bodies = getattr(self.source, "bodies", None)
        if self._checked or labels is None:
            return
        for m in self.mappings:
            for end in (m.top, m.base):
                if end.rigid_body is not None:
                    if bodies is not None and end.rigid_body not in bodies:
                        raise ConfigError(
                            f"sensor '{m.sensor}': rigid body '{end.rigid_body}' is not in "
                            f"{self.source.name} (its rigid bodies: {_listed(bodies)})",
                            file=m.file, line=m.line, field=f"sensors.{m.sensor}.mocap.{end.end}.rigid_body")
                    continue
                for vertex, label in end.labels:
                    if label not in labels:
                        raise ConfigError(
                            f"sensor '{m.sensor}': label '{label}' ({vertex}) is not in "
                            f"{self.source.name} (its markers: {_listed(labels)})",
                            file=m.file, line=m.line, field=f"sensors.{m.sensor}.mocap.{end.end}")
        self._checked = True

    def take(self) -> list[Reading]:
        """The readings of the frames that arrived since the last call."""
        if not self._opened:
            self.open()
        frames = self.source.poll()
        self._check()
        now = self.clock()
        src_clock = getattr(self.source, "clock", None)
        shift = now - src_clock() if src_clock is not None else 0.0
        out = []
        offset = self.settings.marker_offset_mm
        for fr in frames:
            t = fr.received_s + shift if math.isfinite(fr.received_s) else now
            t = round(min(t, now), 9)
            for m in self.mappings:
                value = sensor_value(fr, m, offset)
                if value is None:
                    self.missed[m.sensor] += 1
                    continue
                out.append(Reading(m.sensor, t, t, tuple(float(v) for v in value)))
        self.frames = frames
        return out

    def close(self) -> None:
        if self._opened:
            self._opened = False
            self.source.close()


def _listed(names) -> str:
    names = sorted(names)
    return (", ".join(names[:8]) + (" ..." if len(names) > 8 else "")) or "none"


# ---------------------------------------------------------------- --mocap SPEC
def open_mocap(spec: str, sensors: Sequence, *, arm_dir: str | os.PathLike | None = None,
               clock: Callable[[], float] = time.monotonic,
               settings: MocapSettings = MocapSettings()) -> MocapSensors:
    """The sensors of ``modarm run --mocap SPEC``, opened.

    ``spec``: ``natnet://HOST[:PORT]`` (Motive's command port, default 1510; unicast with
    ``natnet+unicast://``) or ``replay:PATH[@SPEED][,mapping=MAP.yaml]`` (a recording,
    ``modarm mocap``'s file or shipped name; a relative path is tried in the current
    folder first, then beside the arm file, ``arm_dir``).  ``clock`` is the run's clock:
    the source's host clock and the readings' time.
    """
    source = mocap_source(spec, arm_dir=arm_dir, clock=clock, settings=settings)
    ms = MocapSensors(source, sensors, clock=clock, settings=settings)
    try:
        ms.open()
    except BaseException:
        ms.close()
        source.close()
        raise
    return ms


def mocap_source(spec: str, *, arm_dir=None, clock: Callable[[], float] = time.monotonic,
                 settings: MocapSettings = MocapSettings()) -> MocapSource:
    """The source a ``--mocap`` spec names (not opened)."""
    def bad(why: str):
        raise ConfigError(f"{why} (expected natnet://HOST[:PORT], natnet+unicast://HOST[:PORT] "
                          f"or replay:PATH[@SPEED][,mapping=MAP.yaml])", field="--mocap")

    if not isinstance(spec, str) or not spec:
        bad(f"got {_shown(spec)}")
    for scheme, multicast in (("natnet://", True), ("natnet+unicast://", False)):
        if spec.startswith(scheme):
            rest = spec[len(scheme):]
            host, _, port = rest.partition(":")
            if not host or "/" in rest:
                bad(f"no host in '{spec}'")
            if port:
                if not port.isdigit() or not 0 < int(port) < 65536:
                    bad(f"port '{port}' is not a number in 1 … 65535")
                return NatNetSource(host, multicast=multicast, command_port=int(port), clock=clock)
            return NatNetSource(host, multicast=multicast, clock=clock)
    if spec.startswith("replay:"):
        rest = spec[len("replay:"):]
        rest, mapping = _option(rest, "mapping", bad)
        path, speed = rest, 1.0
        if "@" in rest:
            path, _, text = rest.rpartition("@")
            try:
                speed = float(text)
            except ValueError:
                bad(f"speed '{text}' is not a number")
            if not (math.isfinite(speed) and speed > 0):
                bad(f"speed {text} must be > 0")
        if not path:
            bad(f"no recording in '{spec}'")
        return ReplaySource(_beside(path, arm_dir), mapping=_beside(mapping, arm_dir) if mapping else None,
                            speed=speed, clock=clock, settings=settings)
    bad(f"unknown source '{spec[:60]}'")


def _option(rest: str, key: str, bad) -> tuple[str, str | None]:
    head, sep, tail = rest.partition(",")
    if not sep:
        return rest, None
    k, eq, v = tail.partition("=")
    if k != key or not eq or not v:
        bad(f"unknown option '{tail}' (the replay takes ,mapping=MAP.yaml)")
    # the speed may follow the mapping too: replay:REC.csv,mapping=M.yaml@4
    if "@" in v:
        v, _, speed = v.rpartition("@")
        head = f"{head}@{speed}"
    return head, v


def _beside(path: str, arm_dir) -> str:
    p = Path(path)
    if p.is_absolute() or p.exists() or arm_dir is None:
        return path
    there = Path(arm_dir) / p
    return os.fspath(there) if there.exists() else path


__all__ = ["MocapFrame", "MocapSource", "NatNetSource", "ReplaySource", "natnet_frame",
           "natnet_labels", "NATNET_HINT", "MocapEnd", "MocapMapping", "mocap_mapping",
           "end_vertices", "base_frame", "sensor_value", "TwistHeight", "live_twist_height",
           "LiveTwistHeight", "MocapSensors", "open_mocap", "mocap_source", "rotation_of",
           "TOP_MARKERS", "BASE_MARKERS"]
