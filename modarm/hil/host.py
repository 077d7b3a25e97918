"""The host's side of a controller with sensors: its readings as the control loop's.

:class:`DeviceSensors` is what :class:`~modarm.control.loop.ControlLoop` takes readings
from (``take()``) when the arm is behind a serial port (an emulated plant or real
hardware): each tick it takes what the backend read
(:meth:`~modarm.hw.serial_backend.SerialBackend.take_readings`, every reading already on
the host's clock) and turns it into the sensor's :class:`~modarm.control.sensors.Reading`:

* an IMU's quaternion into its rotation about the arm axis (the twist part of a
  swing-twist split, ``2·atan2(q_z, q_w)``, unwrapped from the last reading) and its rate
  about the axis;
* an analog input's counts into MPa through the sensor's calibration;
* a length as it is, mm.

A reading's ``t_s`` is its measurement in run time (the controller's time, through the
clock estimate), ``received_s`` its arrival; a sample already taken (the same controller
time) is not taken twice.  The truth input (``T0``, an emulated plant's) becomes the run
log's truth column.
"""
from __future__ import annotations

import math
from collections import defaultdict

from ..control.sensors import Reading
from .wiring import TRUTH_INPUT, inputs_of


def _nan() -> float:
    return math.nan


class DeviceSensors:
    """Readings from a controller's inputs (module docstring).

    Parameters
    ----------
    backend : SerialBackend
        Told which inputs to read (:meth:`~modarm.hw.serial_backend.SerialBackend.sense`).
    sensors : list of (name, class, params)
        The arm file's ``sensors:``.
    """

    def __init__(self, backend, sensors) -> None:
        self.backend = backend
        self.wiring = inputs_of(sensors)
        self._sensor = {self.wiring[name]: cls(name, params) for name, cls, params in sensors
                        if name in self.wiring}
        backend.sense({i: s.name for i, s in self._sensor.items()}, optional=(TRUTH_INPUT,))
        self._last_device: dict[str, float] = {}
        self._last_rot: dict[str, float] = {}
        self._truth = None

    def take(self) -> list[Reading]:
        out = []
        run = self.backend.run_time
        for r in self.backend.take_readings():
            if r.device_s is not None:
                last = self._last_device.get(r.input)
                if last is not None and abs(r.device_s - last) < 5e-7:
                    continue            # the same sample (to the microsecond), answered again
                self._last_device[r.input] = r.device_s
            if r.input == TRUTH_INPUT:
                self._truth = r
                continue
            s = self._sensor.get(r.input)
            if s is None:
                continue
            received = run(r.received_s)
            measured = min(run(r.host_s if r.host_s is not None else r.received_s), received)
            out.append(Reading(s.name, round(measured, 9), round(received, 9),
                               self._value(s, r.values)))
        return out

    def _value(self, s, values) -> tuple[float, ...]:
        kind = s.input_kind
        if kind == "I":
            qw, qx, qy, qz, wx, wy, wz = values
            rot = math.degrees(2.0 * math.atan2(qz, qw))
            last = self._last_rot.get(s.name)
            if last is not None and math.isfinite(rot):
                rot += 360.0 * round((last - rot) / 360.0)
            if math.isfinite(rot):
                self._last_rot[s.name] = rot
            return (rot, float(wz))
        if kind == "A":
            p = s.params
            return ((values[0] - p.zero_counts) / p.counts_per_mpa,)
        return tuple(float(v) for v in values)

    # -------------------------------------------------------------- the truth
    def truth_time(self) -> float:
        """Run time the last truth was measured at (NaN: none yet)."""
        r = self._truth
        if r is None:
            return math.nan
        return round(self.backend.run_time(r.host_s if r.host_s is not None else r.received_s), 9)

    @property
    def has_truth(self) -> bool:
        return TRUTH_INPUT in getattr(self.backend, "_reading_inputs", ())

    def truth(self):
        """``(quantities, torque_nmm, force_n)`` as the plant last reported them (the
        rotation and height; every other quantity NaN); ``quantities`` is None when the
        controller reports no truth (real hardware)."""
        r = self._truth
        if r is None:
            # None: real hardware (no truth); NaN until the plant's first report
            return (defaultdict(_nan) if self.has_truth else None), math.nan, math.nan
        q = defaultdict(_nan)
        rot, height, tq, f = r.values
        q["rotation_deg"], q["height_mm"] = rot, height
        return q, tq, f


class MergedReadings:
    """Readings from several sources (a controller's inputs and live motion capture), in
    one ``take()``; :meth:`close` closes those that close."""

    def __init__(self, *sources) -> None:
        self.sources = sources
        first = sources[0]
        if hasattr(first, "truth_time"):
            self.truth_time = first.truth_time

    def take(self) -> list[Reading]:
        out = []
        for s in self.sources:
            out += s.take()
        out.sort(key=lambda r: r.received_s)
        return out

    def close(self) -> None:
        for s in self.sources:
            close = getattr(s, "close", None)
            if close is not None:
                close()


__all__ = ["DeviceSensors", "MergedReadings"]
