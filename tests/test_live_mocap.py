"""Live motion capture (modarm/experiments/live.py, docs/live-mocap.md): a replayed
Motive CSV gives what ``modarm mocap`` gives on the file, frames come when they are due,
the NatNet package's frames convert, and the readings are the model's MarkerSensor's."""
from __future__ import annotations

import math
import sys
import threading
from dataclasses import dataclass
from typing import Any, Optional, Tuple

import numpy as np
import pytest

from modarm.errors import ConfigError
from modarm.experiments.live import (NATNET_HINT, LiveTwistHeight, MocapFrame, MocapSensors,
                                     MocapSource, NatNetSource, ReplaySource, live_twist_height,
                                     mocap_mapping, mocap_source, natnet_frame, natnet_labels,
                                     open_mocap, rotation_of)
from modarm.experiments.mocap import MocapSettings, analyse
from modarm.experiments.recording import (read_recording, write_motive_csv, write_pressure_csv)
from modarm.physics.topology import VERTEX_NAMES

LABELS = [f"Tensegrity:Marker{k + 1}" for k in range(12)]
#: a replayed recording names its markers by vertex (the recording's mapping decides which)
VERTEX_LABELS = {"top": {"markers": ""}, "base": {"markers": ""}}


class Clock:
    """A host clock the test moves by hand."""

    def __init__(self, t: float = 100.0) -> None:
        self.t = t

    def __call__(self) -> float:
        return self.t


@pytest.fixture(scope="module")
def motive_take(tmp_path_factory):
    """The shipped torsion recording as a Motive CSV export (markers labelled
    Tensegrity:Marker1..12, not by vertex) with its mapping file and pressure CSV."""
    folder = tmp_path_factory.mktemp("take")
    rec = read_recording("torsion_up_down")
    take, pressure, mapping = folder / "take.csv", folder / "pressure.csv", folder / "map.yaml"
    write_motive_csv(rec, take, LABELS)
    write_pressure_csv(rec, pressure)
    mapping.write_text("markers:\n" + "".join(f'  "{lab}": {v}\n' for lab, v in zip(LABELS, VERTEX_NAMES))
                       + "pressure: {csv: pressure.csv}\n")
    return take, mapping


def _replay_all(src: ReplaySource, sensors: MocapSensors, clock: Clock, tracker: LiveTwistHeight,
                step_s: float = 1e-3):
    """Run the replay to its end on the hand clock: (frames, readings, twist-heights)."""
    frames, readings, th = [], [], []
    while not src.finished:
        clock.t += step_s
        readings += sensors.take()
        for fr in sensors.frames:
            frames.append(fr)
            th.append(tracker.update(fr))
    return frames, readings, th


# ------------------------------------------------------------------ must show
def test_a_replayed_motive_csv_gives_the_twist_and_height_of_modarm_mocap(motive_take):
    take, mapping = motive_take
    settings = MocapSettings(reference_frame=0)
    res = analyse(read_recording(take, mapping=mapping), settings)
    complete = res.markers_seen == 12
    assert res.recording.n_frames == 85 and 0 < (~complete).sum() < 10   # some frames incomplete

    clock = Clock()
    src = ReplaySource(take, mapping=mapping, speed=20.0, clock=clock, settings=settings)
    cam = mocap_mapping("cam", VERTEX_LABELS)
    sensors = MocapSensors(src, [cam], clock=clock, settings=settings)
    frames, readings, th = _replay_all(src, sensors, clock, LiveTwistHeight(cam, settings))
    assert len(frames) == 85
    np.testing.assert_array_equal([f.t_s for f in frames], res.recording.time_s)
    for f in range(85):
        if not complete[f]:
            assert th[f] is None          # modarm mocap estimates it; live does not
            continue
        assert th[f].psi_deg == pytest.approx(res.psi_deg[f], abs=1e-9)
        assert th[f].height_mm == pytest.approx(res.height_mm[f], abs=1e-9)
        assert th[f].height_ratio == pytest.approx(res.height_ratio[f], abs=1e-12)
    # the torsion does change over the take (a comparison of zeros would show nothing)
    assert np.nanmax(np.abs(res.psi_deg[complete])) > 10
    # one reading per complete frame: the top vertices in the base frame, whose centroid
    # is the module's height from the base centroid (the base frame's origin)
    assert [r.sensor for r in readings] == ["cam"] * int(complete.sum())
    assert sensors.missed == {"cam": int((~complete).sum())}
    for r, f in zip(readings, np.flatnonzero(complete)):
        top = np.array(r.value).reshape(3, 3)
        assert float(np.linalg.norm(top.mean(axis=0))) == pytest.approx(res.height_mm[f], abs=1e-9)
        assert top.mean(axis=0)[2] > 0.99 * res.height_mm[f]   # z along the module's axis


def test_with_modarm_mocaps_own_reference_the_twist_differs_by_a_constant(motive_take):
    """``modarm mocap`` without --reference-frame takes every frame at the lowest
    pressure at the start as the reference: the live twist (relative to the first
    frame) differs from it by one constant, the height not at all."""
    take, mapping = motive_take
    res = analyse(read_recording(take, mapping=mapping))
    src = ReplaySource(take, mapping=mapping, realtime=False)
    src.open()
    cam = mocap_mapping("cam", VERTEX_LABELS)
    tracker = LiveTwistHeight(cam)
    th = [tracker.update(fr) for fr in src.poll()]
    ok = [f for f in range(85) if res.markers_seen[f] == 12]
    d = np.array([th[f].psi_deg - res.psi_deg[f] for f in ok])
    assert np.ptp(d) < 1e-9
    np.testing.assert_allclose([th[f].height_mm for f in ok], res.height_mm[ok], atol=1e-9)


# ------------------------------------------------------------------ pacing
def test_a_replay_releases_each_frame_when_it_is_due_and_none_early(motive_take):
    take, mapping = motive_take
    clock = Clock(50.0)
    src = ReplaySource(take, mapping=mapping, speed=2.0, clock=clock)
    src.open()
    t = src.recording.time_s
    due = (t - t[0]) / 2.0
    assert [f.t_s for f in src.poll()] == [t[0]]          # frame 0 is due at once
    clock.t = 50.0 + due[1] - 1e-6
    assert src.poll() == []                                # not yet
    clock.t = 50.0 + due[1]
    got = src.poll()
    assert [f.t_s for f in got] == [t[1]] and got[0].received_s == pytest.approx(50.0 + due[1])
    clock.t = 50.0 + due[10] + 1e-7                        # a late poll: all that came, in order
    got = src.poll()
    assert [f.t_s for f in got] == list(t[2:11])
    np.testing.assert_allclose([f.received_s for f in got], 50.0 + due[2:11])
    assert src.poll() == [] and not src.finished
    clock.t = 1e6
    assert len(src.poll()) == 85 - 11 and src.finished and src.poll() == []


def test_readings_are_stamped_with_their_arrival_in_run_time(motive_take):
    """The run clock is another clock than the source's host clock: a reading's time
    is its frame's arrival carried over to the run clock."""
    take, mapping = motive_take
    host = Clock(1000.0)
    src = ReplaySource(take, mapping=mapping, speed=1.0, clock=host)
    sensors = MocapSensors(src, [mocap_mapping("cam", VERTEX_LABELS)],
                           clock=lambda: host.t - 1000.0 + 3.0)   # the run started 3 s earlier
    sensors.open()
    t = src.recording.time_s
    host.t = 1000.0 + (t[3] - t[0]) + 0.004
    readings = sensors.take()
    np.testing.assert_allclose([r.t_s for r in readings], 3.0 + t[:4] - t[0], atol=1e-9)
    assert all(r.received_s == r.t_s for r in readings)


def test_realtime_false_gives_every_frame_at_once(motive_take):
    take, mapping = motive_take
    src = ReplaySource(take, mapping=mapping, realtime=False, clock=Clock())
    src.open()
    assert len(src.poll()) == 85 and src.poll() == []
    assert isinstance(src, MocapSource)


# ------------------------------------------------------------------ errors
def test_a_label_the_source_does_not_have_names_the_sensor_and_the_label(motive_take):
    take, mapping = motive_take
    cam = mocap_mapping("lift_cam", {"top": "lift:", "base": {"markers": ""}})
    with pytest.raises(ConfigError) as err:
        open_mocap(f"replay:{take},mapping={mapping}@4", [cam], clock=Clock())
    msg = str(err.value)
    assert "\n" not in msg
    assert msg.startswith("sensors.lift_cam.mocap.top: sensor 'lift_cam': label 'lift:A21' (A21) "
                          f"is not in replay {take} (its markers: A11, A12, A21, A22, B11, B12, B21, "
                          "B22 ...)")


def test_opening_natnet_without_the_package_says_how_to_install_it(monkeypatch):
    monkeypatch.setitem(sys.modules, "natnet", None)       # import natnet -> ImportError
    with pytest.raises(ConfigError) as err:
        NatNetSource("192.168.1.20").open()
    assert str(err.value) == "--mocap: " + NATNET_HINT
    assert "pip install 'modarm[mocap]'" in NATNET_HINT
    cam = mocap_mapping("cam", VERTEX_LABELS)
    with pytest.raises(ConfigError, match=r"^--mocap: live motion capture over NatNet needs the "
                                          r"natnet package: pip install 'modarm\[mocap\]'$"):
        open_mocap("natnet://192.168.1.20:1510", [cam])


@pytest.mark.parametrize("spec, message", [
    ("vicon://10.0.0.1", r"--mocap: unknown source 'vicon://10.0.0.1' \(expected natnet://HOST"),
    ("natnet://", r"--mocap: no host in 'natnet://'"),
    ("natnet://host:99999", r"--mocap: port '99999' is not a number in 1 … 65535"),
    ("replay:take.csv@fast", r"--mocap: speed 'fast' is not a number"),
    ("replay:take.csv@0", r"--mocap: speed 0 must be > 0"),
    ("replay:take.csv,map=m.yaml", r"--mocap: unknown option 'map=m.yaml'"),
    ("replay:", r"--mocap: no recording in 'replay:'"),
])
def test_a_bad_mocap_spec_is_one_line_naming_the_option(spec, message):
    with pytest.raises(ConfigError, match=message):
        mocap_source(spec)


def test_mocap_specs_name_their_sources(tmp_path):
    s = mocap_source("natnet://192.168.1.20")
    assert isinstance(s, NatNetSource) and s.command_port == 1510 and s.multicast
    assert s.client_address == "0.0.0.0"
    s = mocap_source("natnet+unicast://127.0.0.1:1600")
    assert (s.server, s.command_port, s.multicast, s.client_address) == ("127.0.0.1", 1600, False,
                                                                         "127.0.0.1")
    (tmp_path / "rec.csv").write_text("x")
    (tmp_path / "m.yaml").write_text("x")
    s = mocap_source("replay:rec.csv,mapping=m.yaml@2.5", arm_dir=tmp_path)
    assert isinstance(s, ReplaySource) and s.speed == 2.5
    assert (s.path, s.mapping) == (str(tmp_path / "rec.csv"), str(tmp_path / "m.yaml"))


@pytest.mark.parametrize("node, message", [
    ([1, 2], r"^sensors.cam.mocap: expected a mapping with top and base, got \[1, 2\]$"),
    ({"top": "a:"}, r"^sensors.cam.mocap: missing 'base'"),
    ({"top": "a:", "base": "b:", "side": 1}, r"^sensors.cam.mocap.side: unknown key"),
    ({"top": {"markers": {"A22": "x"}}, "base": "b:"},
     r"^sensors.cam.mocap.top.markers: no label for A21, B21, B22, C21, C22 \(each vertex needs"),
    ({"top": {"markers": {"A11": "x"}}, "base": "b:"},
     r"^sensors.cam.mocap.top.markers.A11: not a marker of the top triangle's struts \(expected A21"),
    ({"top": {"markers": dict.fromkeys(("A21", "A22", "B21", "B22", "C21", "C22"), "m")}, "base": "b:"},
     r"^sensors.cam.mocap.top.markers: label 'm' is given to two vertices$"),
    ({"top": {"rigid_body": "Lift"}, "base": "b:"},
     r"^sensors.cam.mocap.top: rigid_body needs vertices_mm"),
    ({"top": {"rigid_body": "Lift", "vertices_mm": [[0, 0, 0], [1, 0]]}, "base": "b:"},
     r"^sensors.cam.mocap.top.vertices_mm: expected three \[x, y, z\] in mm"),
    ({"top": {"rigid_body": "L", "markers": "a:", "vertices_mm": []}, "base": "b:"},
     r"^sensors.cam.mocap.top: give exactly one of markers"),
    ({"top": "a:", "base": 7}, r"^sensors.cam.mocap.base: expected a label prefix"),
])
def test_a_bad_mocap_mapping_names_its_field(node, message):
    with pytest.raises(ConfigError, match=message):
        mocap_mapping("cam", node, "sensors.cam.mocap")


def test_a_mapping_error_carries_the_callers_file_and_line():
    with pytest.raises(ConfigError) as err:
        mocap_mapping("cam", {"top": "a:"}, "sensors.cam.mocap", file="arms/x.yaml", line=14)
    assert str(err.value).startswith("arms/x.yaml:14: sensors.cam.mocap: missing 'base'")


# ------------------------------------------------------------------ NatNet
# Shaped like natnet 0.3.0's classes (natnet/data_frame.py, data_descriptions.py), with
# their field names; the package itself is not needed for the conversion.
@dataclass(frozen=True)
class MarkerSet:
    model_name: str
    marker_pos_list: Tuple[Tuple[float, float, float], ...]


@dataclass(frozen=True)
class RigidBody:
    id_num: int
    pos: Tuple[float, float, float]
    rot: Tuple[float, float, float, float]
    markers: Optional[tuple]
    tracking_valid: Optional[bool]
    marker_error: Optional[float]


@dataclass(frozen=True)
class FrameSuffix:
    timecode: int
    timecode_sub: int
    timestamp: float
    stamp_camera_mid_exposure: Optional[int] = None
    stamp_data_received: Optional[int] = None
    stamp_transmit: Optional[int] = None
    param: int = 0
    is_recording: bool = False
    tracked_models_changed: bool = False


@dataclass(frozen=True)
class DataFrame:
    prefix: object
    marker_sets: tuple
    unlabeled_marker_pos: tuple
    rigid_bodies: tuple
    skeletons: tuple
    assets: tuple
    labeled_markers: tuple
    force_plates: tuple
    devices: tuple
    suffix: FrameSuffix


@dataclass(frozen=True)
class MarkerSetDescription:
    name: str
    marker_names: Tuple[str, ...]


@dataclass(frozen=True)
class RigidBodyDescription:
    name: Optional[str]
    id_num: int
    parent_id: int
    pos: Tuple[float, float, float]
    quat: Optional[tuple]
    markers: tuple


@dataclass(frozen=True)
class DataDescriptions:
    marker_sets: tuple
    rigid_bodies: tuple
    skeletons: tuple = ()
    force_plates: tuple = ()
    devices: tuple = ()
    cameras: tuple = ()
    assets: tuple = ()


def _natnet(markers_m: np.ndarray, t: float, body=None):
    """A NatNet data frame and its descriptions: the 12 markers (metres) as the marker
    set 'Tensegrity' (Marker1..12), Motive's 'all' set, a tracked and an untracked body."""
    names = tuple(f"Marker{k + 1}" for k in range(12))
    desc = DataDescriptions(
        (MarkerSetDescription("Tensegrity", names), MarkerSetDescription("all", names)),
        (RigidBodyDescription("Lift", 3, -1, (0, 0, 0), None, ()),
         RigidBodyDescription("Lost", 4, -1, (0, 0, 0), None, ())))
    pos = tuple(tuple(float(v) for v in m) if np.isfinite(m).all() else (0.0, 0.0, 0.0)
                for m in markers_m)
    p, q = body if body is not None else ((0.1, 0.2, 0.3), (0.0, 0.0, 0.0, 1.0))
    bodies = (RigidBody(3, tuple(p), tuple(q), None, True, 0.0),
              RigidBody(4, (1.0, 1.0, 1.0), (0, 0, 0, 1), None, False, 0.0))
    frame = DataFrame(None, (MarkerSet("Tensegrity", pos), MarkerSet("all", pos)), (), bodies, (), (),
                      (), (), (), FrameSuffix(0, 0, t))
    return frame, desc


def test_a_natnet_frame_converts_metres_labels_and_quaternions():
    M = np.arange(36, dtype=float).reshape(12, 3) / 1000.0 + 0.25
    M[5] = np.nan                                            # Motive did not see Marker6
    s = math.sqrt(0.5)
    frame, desc = _natnet(M, 12.345, body=((0.1, -0.2, 0.5), (0.0, 0.0, s, s)))   # x y z w
    fr = natnet_frame(frame, desc, received_s=7.0)
    assert fr.t_s == 12.345 and fr.received_s == 7.0
    assert sorted(fr.markers) == sorted(f"Tensegrity:Marker{k + 1}" for k in range(12) if k != 5)
    np.testing.assert_allclose(fr.markers["Tensegrity:Marker1"], 1000.0 * M[0], atol=1e-9)
    np.testing.assert_allclose(fr.markers["Tensegrity:Marker12"], [283.0, 284.0, 285.0], atol=1e-9)
    assert list(fr.rigid_bodies) == ["Lift"]                 # the untracked one is left out
    p, q = fr.rigid_bodies["Lift"]
    np.testing.assert_allclose(p, [100.0, -200.0, 500.0])
    np.testing.assert_allclose(q, [s, 0.0, 0.0, s])          # w x y z: 90° about z
    np.testing.assert_allclose(rotation_of(q) @ [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], atol=1e-12)
    labels, bodies = natnet_labels(desc)
    assert labels == {f"Tensegrity:Marker{k + 1}" for k in range(12)} and bodies == {"Lift", "Lost"}


def test_natnet_frames_reach_poll_through_the_queue_from_the_packages_thread():
    clock = Clock(5.0)
    src = NatNetSource("127.0.0.1", clock=clock)
    frame, desc = _natnet(np.ones((12, 3)), 1.0)
    src._on_frame(frame)                   # before the descriptions: nothing can be named
    assert src.poll() == [] and src.unnamed == 1 and src.labels is None
    src._on_descriptions(desc)
    threads = [threading.Thread(target=src._on_frame, args=(_natnet(np.ones((12, 3)), 1.0 + k)[0],))
               for k in range(1, 4)]
    for th in threads:
        th.start()
        th.join()
    got = src.poll()
    assert [f.t_s for f in got] == [2.0, 3.0, 4.0] and all(f.received_s == 5.0 for f in got)
    assert src.poll() == [] and "Tensegrity:Marker1" in src.labels


def test_a_recording_streamed_as_natnet_frames_gives_modarm_mocaps_twist(motive_take):
    """The NatNet path end to end without Motive: the take's frames in metres as the
    package delivers them, through the source's queue, to the twist and the readings."""
    take, mapping = motive_take
    settings = MocapSettings(reference_frame=0)
    res = analyse(read_recording(take, mapping=mapping), settings)
    clock = Clock(0.0)
    src = NatNetSource("127.0.0.1", clock=clock)
    labels = {v: f"Tensegrity:Marker{k + 1}" for k, v in enumerate(VERTEX_NAMES)}
    cam = mocap_mapping("cam", {"top": {"markers": {v: labels[v] for v in ("A21", "A22", "B21", "B22",
                                                                            "C21", "C22")}},
                                "base": {"markers": {v: labels[v] for v in ("A11", "A12", "B11",
                                                                             "B12", "C11", "C12")}}})
    sensors = MocapSensors(src, [cam], clock=clock, settings=settings)
    sensors._opened = True                 # no Motive to connect to: the callbacks are driven here
    tracker = LiveTwistHeight(cam, settings)
    rec = res.recording
    for f in range(rec.n_frames):
        frame, desc = _natnet(rec.markers_mm[f] / 1000.0, float(rec.time_s[f]))
        if f == 0:
            src._on_descriptions(desc)
        clock.t = float(rec.time_s[f]) + 0.002
        src._on_frame(frame)
        readings = sensors.take()
        (fr,) = sensors.frames
        th = tracker.update(fr)
        if res.markers_seen[f] < 12:
            assert th is None and readings == []
            continue
        # float32 on the wire is not modelled: the positions go through in float64
        assert th.psi_deg == pytest.approx(res.psi_deg[f], abs=1e-9)
        assert th.height_mm == pytest.approx(res.height_mm[f], abs=1e-9)
        assert [r.t_s for r in readings] == [round(clock.t, 9)]


# ------------------------------------------------------------------ against the model
@pytest.fixture(scope="module")
def sensed_arm():
    import modarm
    from modarm.arm.drawing import drawing
    from modarm.arm.loads import Loads
    from modarm.arm.statics import predict
    from modarm.control.model import ControlModel
    from modarm.control.sensors import MarkerSensor
    seq = modarm.load_sequence(modarm.__path__[0] + "/../sequences/hold_twist.yaml")
    arm = modarm.build_arm_file(seq.arm)
    cam = MarkerSensor("cam", MarkerSensor.Params(type="markers", module="lift"))
    cm = ControlModel(arm, seq.valves, seq.arm.group_valve, 0.4, [cam])
    _, state = predict(arm, cm.group_pressures({"V1": 0.25, "V3": 0.4, "V4": 0.4}),
                       Loads(torque_nmm=-150, force_n=-1.5))
    names = [m.name for m in arm.modules]
    return arm, state, cam, drawing(arm, state).vertices, names


def _placed(points: np.ndarray) -> np.ndarray:
    """Points in a capture frame turned and moved away from the base frame."""
    R = rotation_of(np.array([0.9, 0.2, -0.3, 0.25]))
    return points @ R.T + np.array([812.0, -95.0, 1430.0])


def test_the_readings_are_the_marker_sensors_values_on_the_model(sensed_arm):
    """Markers made from the model's vertices (each ``offset`` beyond its strut's end),
    seen from a capture frame that is neither the base frame nor level: the reading is
    what MarkerSensor.measure says, in the arm's base frame."""
    from modarm.experiments.estimate import markers_of
    arm, state, cam, V, names = sensed_arm
    offset = MocapSettings().marker_offset_mm
    k = names.index("lift")
    markers = {}
    for module, prefix in ((0, "base:"), (k, "lift:")):
        M = _placed(markers_of(V[12 * module:12 * module + 12], offset))
        markers.update({f"{prefix}{v}": M[i] for i, v in enumerate(VERTEX_NAMES)})

    class One:
        name, clock, labels, bodies = "one frame", staticmethod(lambda: 0.0), set(markers), set()

        def open(self): pass

        def poll(self): return [MocapFrame(0.0, markers, {}, 0.0)]

        def close(self): pass

    m = mocap_mapping("cam", {"top": "lift:", "base": "base:"})
    readings = MocapSensors(One(), [m], clock=lambda: 0.0).take()
    expected = cam.measure(arm, state.x, {})
    np.testing.assert_allclose(readings[0].value, expected, atol=1e-9)
    assert np.ptp(expected) > 50                      # a real shape, not zeros

    # the same top triangle from a rigid body on its plate
    from modarm.physics.topology import TOP
    top = _placed(V[12 * k:12 * k + 12][list(TOP)])
    p, q = np.array([700.0, 10.0, 1500.0]), np.array([0.5, 0.5, 0.5, 0.5])
    local = (top - p) @ rotation_of(q)                # the vertices in the body's frame
    rb = mocap_mapping("cam", {"top": {"rigid_body": "Lift", "vertices_mm": local.tolist()},
                               "base": "base:"})
    fr = MocapFrame(0.0, markers, {"Lift": (p, q)}, 0.0)
    from modarm.experiments.live import sensor_value
    np.testing.assert_allclose(sensor_value(fr, rb, offset), expected, atol=1e-9)
    assert sensor_value(MocapFrame(0.0, markers, {}), rb, offset) is None   # the body not seen
    assert live_twist_height(MocapFrame(0.0, {}, {}), m) is None


@dataclass(frozen=True)
class Params:
    """A markers sensor's arm-file entry with ``mocap:`` kept as plain YAML."""

    type: str
    module: str = "tip"
    mocap: Any = None


def test_a_sensor_with_the_arm_files_plain_mocap_node_is_parsed_at_its_line():
    """The arm-file loader may keep ``mocap:`` as plain YAML (a field typed Any): the
    mapping is parsed when the sensors open, its errors at the arm file's line."""
    from types import SimpleNamespace

    from modarm.config.loader import load_text
    good = load_text('type: markers\nmocap:\n  top: "lift:"\n  base: "base:"\n', Params, "arm.yaml")
    (m,) = MocapSensors(None, [SimpleNamespace(name="cam", params=good)], clock=lambda: 0.0).mappings
    assert m.sensor == "cam" and m.top.labels[0] == ("A21", "lift:A21")
    src = ReplaySource("torsion_up_down", realtime=False)
    with pytest.raises(ConfigError, match=r"^arm.yaml:2: sensors.cam.mocap.top: sensor 'cam': label "
                                          r"'lift:A21' \(A21\) is not in replay torsion_up_down"):
        MocapSensors(src, [SimpleNamespace(name="cam", params=good)], clock=lambda: 0.0).open()
    bad = load_text('type: markers\nmodule: lift\nmocap:\n  top: "lift:"\n', Params, "arm.yaml")
    with pytest.raises(ConfigError, match=r"^arm.yaml:3: sensors.cam.mocap: missing 'base'"):
        MocapSensors(None, [SimpleNamespace(name="cam", params=bad)], clock=lambda: 0.0)
    imu = SimpleNamespace(name="tip_imu", params=SimpleNamespace(type="imu"))
    assert MocapSensors(None, [imu, SimpleNamespace(name="cam", params=good)],
                        clock=lambda: 0.0).mappings == [m]   # not motion capture's: left out
    with pytest.raises(ConfigError, match=r"^sensors.cam.mocap: sensor 'cam' has no mocap: mapping"):
        MocapSensors(None, [SimpleNamespace(name="cam", params=Params("markers"))], clock=lambda: 0.0)


def test_a_natnet_frame_that_cannot_be_read_fails_the_next_poll_not_the_thread():
    src = NatNetSource("127.0.0.1", clock=Clock())
    frame, desc = _natnet(np.ones((12, 3)), 1.0)
    src._on_descriptions(desc)
    src._on_frame(frame)
    src._on_frame(object())                # not a data frame: the conversion fails
    from modarm.errors import HardwareError
    with pytest.raises(HardwareError, match=r"^natnet://127.0.0.1:1510: a frame could not be read "
                                            r"\(AttributeError: "):
        src.poll()


# ------------------------------------------------------------------ the natnet package itself
def test_the_natnet_package_streams_a_take_from_a_fake_motive_over_loopback(motive_take):
    """The real client (sockets, its threads, its decoding) against a stand-in for Motive
    (tests/fake_motive.py): descriptions, then the take's frames in metres as float32,
    give modarm mocap's twist and height to what float32 keeps."""
    import time

    from fake_motive import FakeMotive
    take, mapping = motive_take
    settings = MocapSettings(reference_frame=0)
    res = analyse(read_recording(take, mapping=mapping), settings)
    rec = res.recording
    labels = {v: f"Tensegrity:Marker{k + 1}" for k, v in enumerate(VERTEX_NAMES)}
    cam = mocap_mapping("cam", {"top": {"markers": {v: labels[v] for v in ("A21", "A22", "B21", "B22",
                                                                            "C21", "C22")}},
                                "base": {"markers": {v: labels[v] for v in ("A11", "A12", "B11",
                                                                             "B12", "C11", "C12")}}})
    motive = FakeMotive("Tensegrity", [f"Marker{k + 1}" for k in range(12)])
    sensors = None
    try:
        sensors = open_mocap(f"natnet+unicast://127.0.0.1:{motive.port}", [cam], clock=time.monotonic,
                             settings=settings)
        src = sensors.source
        deadline = time.monotonic() + 5
        while src.labels is None and time.monotonic() < deadline:
            time.sleep(0.01)
        assert src.labels == set(labels.values()) and src.bodies == {"Lift"}
        frames, readings = [], []
        for f in range(rec.n_frames):
            M = np.nan_to_num(rec.markers_mm[f] / 1000.0, nan=0.0)     # Motive: 0, 0, 0 unseen
            motive.send_frame(f, M, float(rec.time_s[f]), body_pos_m=(0.5, 0.25, 1.0))
            time.sleep(0.001)
        while len(frames) < rec.n_frames and time.monotonic() < deadline + 5:
            readings += sensors.take()
            frames += sensors.frames
            time.sleep(0.005)
        assert [fr.t_s for fr in frames] == list(rec.time_s)
        np.testing.assert_allclose(frames[0].rigid_bodies["Lift"][0], [500.0, 250.0, 1000.0])
        tracker = LiveTwistHeight(cam, settings)
        for f, fr in enumerate(frames):
            th = tracker.update(fr)
            if res.markers_seen[f] < 12:
                assert th is None
                continue
            assert th.psi_deg == pytest.approx(res.psi_deg[f], abs=2e-3)      # float32 on the wire
            assert th.height_mm == pytest.approx(res.height_mm[f], abs=2e-3)
        assert len(readings) == int((res.markers_seen == 12).sum())
        # a label this stream does not have, once its descriptions are in
        other = MocapSensors(src, [mocap_mapping("lift_cam", {"top": "lift:", "base": "base:"})],
                             clock=time.monotonic)
        other._opened = True
        with pytest.raises(ConfigError, match=rf"sensor 'lift_cam': label 'lift:A21' \(A21\) is not "
                                              rf"in natnet://127.0.0.1:{motive.port} \(its markers: "
                                              rf"Tensegrity:Marker1, Tensegrity:Marker10"):
            other.take()
    finally:
        if sensors is not None:
            sensors.close()
        motive.close()


def test_no_answer_from_motive_is_one_line_naming_the_address():
    import socket
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]              # bound, never answering
    try:
        with pytest.raises(ConfigError, match=rf"^--mocap: no answer from Motive at 127.0.0.1:{port} "
                                              rf"within 0.3 s: is streaming on"):
            NatNetSource("127.0.0.1", multicast=False, command_port=port, timeout_s=0.3).open()
    finally:
        s.close()


def test_a_client_address_this_machine_does_not_have_is_one_line():
    with pytest.raises(ConfigError, match=r"^--mocap: cannot reach Motive at 127.0.0.1:1510 \(.+; "
                                          r"unicast from 192.0.2.77\)$"):
        NatNetSource("127.0.0.1", client_address="192.0.2.77", multicast=False, timeout_s=0.3).open()


def test_a_replayed_c3d_gives_the_twist_and_height_of_modarm_mocap(tmp_path):
    from modarm.experiments.recording import write_c3d
    path = tmp_path / "take.c3d"
    write_c3d(read_recording("torsion_up_down"), path, list(VERTEX_NAMES))
    settings = MocapSettings(reference_frame=0)
    res = analyse(read_recording(path), settings)
    src = ReplaySource(path, realtime=False, settings=settings)
    src.open()
    tracker = LiveTwistHeight(mocap_mapping("cam", VERTEX_LABELS), settings)
    th = [tracker.update(fr) for fr in src.poll()]
    ok = np.flatnonzero(res.markers_seen == 12)
    assert len(th) == 85 and len(ok) == 80
    np.testing.assert_allclose([th[f].psi_deg for f in ok], res.psi_deg[ok], atol=1e-9)
    np.testing.assert_allclose([th[f].height_mm for f in ok], res.height_mm[ok], atol=1e-9)
