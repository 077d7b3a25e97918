"""Sensors: what a reading is, where a sensor sits, and what it would read on the model.

A :class:`Reading` is a timestamped value from any source: the simulated backend makes
them from the true state (:class:`SimulatedSensors`), a device would send them over a
serial port.  Estimators and controllers see readings only, never where they came from.

A sensor plugin (entry-point group ``modarm.sensors``, base class :class:`Sensor`)
says where it sits (its ``Params``, read from the arm file's ``sensors:`` section) and
what it reads on the model (:meth:`Sensor.measure`: the value without noise, from the
arm's coordinates and the valves' pressures).  The same function makes the simulated
readings (plus noise, bias, latency and dropouts) and is the estimator's measurement
model.  Built-ins: ``pressure`` (a valve's gauge pressure, MPa), ``imu`` (rotation about
the arm axis and its rate, deg and deg/s, at a module's top plate or the tip),
``markers`` (a module's top-triangle vertices, mm, base frame, as motion capture gives
them), ``length`` (a draw-wire from the base centroid to a module's top centroid, mm).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, ClassVar, Mapping, Sequence

import numpy as np

from ..errors import ConfigError
from ..physics.topology import TOP
from ..plugins import Kind, load


SENSORS = Kind("modarm.sensors", "sensor type", "modarm.control.sensors.Sensor")


@dataclass(frozen=True)
class Reading:
    """One sensor's value at one time, from any source.

    Attributes
    ----------
    sensor : str
        The sensor's name (the arm file's ``sensors:`` key).
    t_s : float, s
        When it was measured (run time).
    received_s : float, s
        When it arrived (``t_s`` plus the sensor's latency).
    value : tuple of float
        In the sensor's units (:attr:`Sensor.units`); NaN where the device said so.
    """

    sensor: str
    t_s: float
    received_s: float
    value: tuple[float, ...]


@dataclass(frozen=True)
class SensorParams:
    """What every sensor's entry in the arm file has (each type adds its placement)."""

    type: str
    #: readings per second, Hz
    rate_hz: float = 100.0
    #: standard deviation of the noise, in the sensor's units (one number for all its values)
    noise: float = 0.0
    #: a constant offset, in the sensor's units
    bias: float = 0.0
    #: from measurement to arrival, ms
    latency_ms: float = 0.0
    #: probability that a reading is lost
    dropout: float = 0.0
    #: the controller's input it is wired to on hardware (docs/hardware.md): ``I<n>`` an
    #: IMU, ``A<n>`` an analog pin, ``L<n>`` a length; empty: the next free one of its kind
    #: in file order (markers come from motion capture, not the controller)
    input: str = ""

    def __validate__(self, ctx):
        import re
        if self.input and not re.fullmatch(r"[IAL](0|[1-9][0-9]?)", self.input):
            ctx.error("input", f"expected I<n>, A<n> or L<n> (n 0..99), got {self.input!r}")
        if not (math.isfinite(self.rate_hz) and 0 < self.rate_hz <= 10000):
            ctx.error("rate_hz", f"must be in (0, 10000] Hz, got {self.rate_hz}")
        for name in ("noise", "latency_ms"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                ctx.error(name, f"must be a finite number >= 0, got {v}")
        if not math.isfinite(self.bias):
            ctx.error("bias", f"must be finite, got {self.bias}")
        if not 0 <= self.dropout < 1:
            ctx.error("dropout", f"must be in [0, 1), got {self.dropout}")


class Sensor:
    """Base class of a sensor type (subclass it and register it under ``modarm.sensors``).

    Class attributes
    ----------------
    type_name : str
    Params : dataclass
        Derived from :class:`SensorParams` (its placement fields added).
    units : tuple of str
        One per value.
    fitted : tuple of int
        The values the estimator fits (the others, such as a rate, it does not model).
    """

    type_name: ClassVar[str] = ""
    Params: ClassVar[type] = SensorParams
    units: ClassVar[tuple[str, ...]] = ()
    labels: ClassVar[tuple[str, ...]] = ()
    fitted: ClassVar[tuple[int, ...]] = ()
    #: the value depends on the arm's coordinates (False: on the valves only)
    depends_on_state: ClassVar[bool] = True
    #: the kind of controller input it is wired to on hardware (``I`` an IMU, ``A`` an
    #: analog pin, ``L`` a length; None: not through the controller, e.g. motion capture)
    input_kind: ClassVar[str | None] = None
    #: readings in a row with the very same values after which a noisy sensor is taken
    #: as frozen (a stuck bus); 0: never (a quantised sensor repeats itself honestly)
    frozen_readings: ClassVar[int] = 0

    def __init__(self, name: str, params) -> None:
        self.name, self.params = name, params
        self._zero: np.ndarray | None = None

    @property
    def period_s(self) -> float:
        return 1.0 / self.params.rate_hz

    def check(self, modules: Sequence[str], valves: Sequence[str]) -> None:
        """Refuse a placement the arm does not have (a ConfigError saying which field)."""

    def bind(self, arm) -> None:
        """Prepare :meth:`measure` for ``arm`` (indices, the resting pose's zero)."""

    def measure(self, arm, x: np.ndarray, pressures: Mapping[str, float]) -> np.ndarray:
        """What the sensor reads, noise-free, on ``arm`` at coordinates ``x`` with the
        valves' pressures (MPa by valve id)."""
        raise NotImplementedError

    def jacobian(self, arm, x: np.ndarray, pressures: Mapping[str, float],
                 rows: Sequence[int], scale: np.ndarray) -> np.ndarray:
        """d measure[rows] / dx, (len(rows), n): forward differences (a sensor with a
        closed form overrides it)."""
        h = self.measure(arm, x, pressures)[list(rows)]
        J = np.empty((len(rows), len(x)))
        for k in range(len(x)):
            e = 1e-6 * scale[k]
            xk = x.copy()
            xk[k] += e
            J[:, k] = (self.measure(arm, xk, pressures)[list(rows)] - h) / e
        return J

    def rate(self, value: np.ndarray, previous: np.ndarray | None, dt: float) -> np.ndarray:
        """Values that are rates of others (an IMU's angular rate), filled in from the last
        sample (simulation only).  Default: unchanged."""
        return value


def _module_index(name: str, modules: Sequence[str], field_name: str) -> int:
    if name not in modules:
        raise ConfigError(f"unknown module '{name}' (modules: {', '.join(modules)})",
                          field=field_name)
    return list(modules).index(name)


@dataclass(frozen=True)
class PressureParams(SensorParams):
    #: the valve whose muscles' pressure it reads
    valve: str = ""
    #: on hardware, an analog input's counts at 0 MPa gauge, and counts per MPa: MPa =
    #: (counts - zero_counts) / counts_per_mpa.  The defaults are an assumption (a 0.5-4.5 V,
    #: 0-1 MPa ratiometric transducer on a 10-bit 5 V ADC): calibrate yours (docs/hardware.md)
    zero_counts: float = 102.3
    counts_per_mpa: float = 818.4

    def __validate__(self, ctx):
        super().__validate__(ctx)
        if not math.isfinite(self.zero_counts):
            ctx.error("zero_counts", f"must be finite, got {self.zero_counts}")
        if not (math.isfinite(self.counts_per_mpa) and self.counts_per_mpa > 0):
            ctx.error("counts_per_mpa", f"must be > 0, got {self.counts_per_mpa}")


class PressureSensor(Sensor):
    """A valve's gauge pressure, MPa (the muscles behind it)."""

    type_name = "pressure"
    Params = PressureParams
    units = ("MPa",)
    labels = ("pressure_mpa",)
    fitted = ()
    depends_on_state = False
    input_kind = "A"

    def check(self, modules, valves) -> None:
        if self.params.valve not in valves:
            raise ConfigError(f"unknown valve '{self.params.valve}' (valves: {', '.join(valves)})",
                              field="valve")

    def measure(self, arm, x, pressures) -> np.ndarray:
        return np.array([float(pressures.get(self.params.valve, 0.0))])


@dataclass(frozen=True)
class PlacedParams(SensorParams):
    #: ``tip`` or a module's name: the top plate it sits on
    at: str = "tip"


class ImuSensor(Sensor):
    """Rotation about the arm axis of a module's top plate (or the tip) from the resting
    pose, deg, and its rate, deg/s."""

    type_name = "imu"
    Params = PlacedParams
    units = ("deg", "deg/s")
    labels = ("rotation_deg", "rate_deg_s")
    fitted = (0,)
    input_kind = "I"
    frozen_readings = 25

    def check(self, modules, valves) -> None:
        if self.params.at != "tip":
            _module_index(self.params.at, modules, "at")

    def bind(self, arm) -> None:
        from ..arm.statics import resting
        names = [m.name for m in arm.modules]
        self._k = len(names) - 1 if self.params.at == "tip" else names.index(self.params.at)
        self._zero = None
        self._zero = self._rotation(arm, resting(arm).x)

    def _rotation(self, arm, x) -> float:
        kin = arm.model.kinematics
        if self._k == len(arm.modules) - 1:
            rot = math.degrees(kin.tip_rotation(x))
        else:
            # the plate turns by the modules below it (the C3 model's ψ add up)
            rot = float(sum(kin.readout(x)[0][:self._k + 1]))
        return rot - (self._zero if self._zero is not None else 0.0)

    def measure(self, arm, x, pressures) -> np.ndarray:
        return np.array([self._rotation(arm, x), 0.0])

    def jacobian(self, arm, x, pressures, rows, scale) -> np.ndarray:
        psi = getattr(arm.model.kinematics, "psi_idx", None)
        if psi is None or list(rows) != [0]:
            return super().jacobian(arm, x, pressures, rows, scale)
        # the C3 plate turns by the ψ below it: linear in the coordinates
        J = np.zeros((1, len(x)))
        J[0, np.asarray(psi)[:self._k + 1]] = math.degrees(1.0)
        return J

    def rate(self, value, previous, dt) -> np.ndarray:
        if previous is not None and dt > 0:
            value[1] = (value[0] - previous[0]) / dt
        return value


@dataclass(frozen=True)
class ModuleParams(SensorParams):
    #: the module whose top triangle it sees (``tip``: the last one)
    module: str = "tip"


class _TopSensor(Sensor):
    Params = ModuleParams

    def check(self, modules, valves) -> None:
        if self.params.module != "tip":
            _module_index(self.params.module, modules, "module")

    def bind(self, arm) -> None:
        names = [m.name for m in arm.modules]
        self._k = len(names) - 1 if self.params.module == "tip" else names.index(self.params.module)

    def _top(self, arm, x) -> np.ndarray:
        return np.asarray(arm.model.kinematics.world_vertices(x)[self._k], float)[list(TOP)]


@dataclass(frozen=True)
class MarkerParams(ModuleParams):
    #: on hardware, which markers (or rigid body) of a live motion-capture stream are this
    #: module's top triangle and the base (``modarm run --mocap``, docs/live-mocap.md)
    mocap: Any = None


class MarkerSensor(_TopSensor):
    """The three vertices of a module's top triangle, mm, base frame (x, y, z each)."""

    type_name = "markers"
    Params = MarkerParams
    units = ("mm",) * 9
    labels = tuple(f"{c}{i}_mm" for i in range(3) for c in "xyz")
    fitted = tuple(range(9))

    def measure(self, arm, x, pressures) -> np.ndarray:
        return self._top(arm, x).ravel()


class LengthSensor(_TopSensor):
    """A draw-wire from the base centroid to a module's top centroid, mm."""

    type_name = "length"
    units = ("mm",)
    labels = ("length_mm",)
    fitted = (0,)
    input_kind = "L"

    def measure(self, arm, x, pressures) -> np.ndarray:
        return np.array([float(np.linalg.norm(self._top(arm, x).mean(axis=0)))])


def load_sensor_type(name: str) -> type[Sensor]:
    """The sensor class registered as ``name`` (``modarm.sensors``)."""
    return load(SENSORS, name, Sensor)


# ------------------------------------------------------------- simulated readings
@dataclass
class SensorFault:
    """A fault the plant gives a sensor (a ``plant:`` section's ``faults``): it stops
    from ``stops_at_s`` on, reads NaN from ``nan_at_s`` on, or freezes from
    ``freezes_at_s`` on (it goes on reporting, at its rate, the value it had then)."""

    sensor: str
    stops_at_s: float | None = None
    nan_at_s: float | None = None
    freezes_at_s: float | None = None


@dataclass
class _Channel:
    sensor: Sensor
    rng: np.random.Generator
    next_s: float = 0.0
    last_truth: np.ndarray | None = None
    last_t: float = 0.0
    queue: list = field(default_factory=list)    # (received_s, Reading) in the pipe
    frozen: np.ndarray | None = None


class SimulatedSensors:
    """Readings made from the simulated arm's true state: each sensor at its rate, with
    Gaussian noise (seeded: the same seed gives the same run), bias, latency, dropouts
    and the plant's faults.  The simulated backend calls :meth:`sample` once per tick;
    a control loop takes what has arrived with :meth:`take`.

    Parameters
    ----------
    sensors : sequence of Sensor
        Bound to the plant's arm (:meth:`Sensor.bind`).
    seed : int
    faults : sequence of SensorFault
    """

    def __init__(self, sensors: Sequence[Sensor], seed: int = 0,
                 faults: Sequence[SensorFault] = ()) -> None:
        root = np.random.SeedSequence(seed)
        self.channels = [_Channel(s, np.random.default_rng(child))
                         for s, child in zip(sensors, root.spawn(len(sensors)))]
        self.faults = {f.sensor: f for f in faults}
        self._arrived: list[Reading] = []
        #: the plant's last state (t_s, arm, x, pressures): for the run log's truth column
        self.truth: tuple | None = None

    def sample(self, t_s: float, arm, x: np.ndarray, pressures: Mapping[str, float]) -> None:
        """The plant at run time ``t_s``: every sensor due takes its reading."""
        self.truth = (t_s, arm, x, dict(pressures))
        for ch in self.channels:
            s = ch.sensor
            p = s.params
            if t_s + 1e-9 >= ch.next_s:
                ch.next_s += s.period_s      # on its own clock, not the ticks'
                if ch.next_s <= t_s + 1e-9:  # slower ticks than readings: one per tick
                    ch.next_s = t_s + s.period_s
                value = s.measure(arm, x, pressures)
                value = s.rate(value, ch.last_truth, t_s - ch.last_t)
                ch.last_truth, ch.last_t = value.copy(), t_s
                noisy = value + p.bias + (p.noise * ch.rng.standard_normal(len(value))
                                          if p.noise > 0 else 0.0)
                lost = p.dropout > 0 and ch.rng.random() < p.dropout
                fault = self.faults.get(s.name)
                if fault is not None and fault.stops_at_s is not None and t_s >= fault.stops_at_s - 1e-9:
                    lost = True
                if fault is not None and fault.nan_at_s is not None and t_s >= fault.nan_at_s - 1e-9:
                    noisy = np.full(len(value), math.nan)
                if (fault is not None and fault.freezes_at_s is not None
                        and t_s >= fault.freezes_at_s - 1e-9):
                    if ch.frozen is None:
                        ch.frozen = np.array(noisy, float)
                    noisy = ch.frozen
                if not lost:
                    r_s = t_s + 1e-3 * p.latency_ms
                    ch.queue.append(Reading(s.name, t_s, round(r_s, 9),
                                            tuple(float(v) for v in noisy)))
            while ch.queue and ch.queue[0].received_s <= t_s + 1e-9:
                self._arrived.append(ch.queue.pop(0))

    def take(self) -> list[Reading]:
        """The readings that arrived since the last call, in arrival order."""
        out, self._arrived = self._arrived, []
        return out


__all__ = ["SENSORS", "Reading", "SensorParams", "Sensor", "PressureSensor", "ImuSensor",
           "MarkerSensor", "LengthSensor", "load_sensor_type", "SensorFault", "SimulatedSensors"]
