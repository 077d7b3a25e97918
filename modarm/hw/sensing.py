"""Sensor inputs on the wire, and the controller's clock seen from the host.

A valve controller with sensors has **inputs**, each named by a kind letter and an index
(``docs/protocol.md``, *Sensor frames*):

=====  =========  =====================================================================
kind   values     what
=====  =========  =====================================================================
``I``  7          an IMU: orientation quaternion ``w x y z`` (relative to the pose it had
                  when the session started) and angular rate ``x y z``, deg/s
``A``  1          an analog input, ADC counts (a pressure transducer: the arm file's
                  calibration turns counts into MPa)
``L``  1          a length, mm (a draw-wire)
``T``  4          the plant's truth (an emulated plant only, never real hardware): tip
                  rotation deg, tip height mm, tip torque N·mm, tip force N
=====  =========  =====================================================================

A link returns what arrived as :class:`DeviceReading` (the values, the controller's
time of the measurement, and the host's monotonic times of the exchange);
:class:`ClockSync` turns the controller's clock into the host's from those exchanges
(offset and drift, by least squares over the exchanges with the shortest round trips).
No serial and no OS imports here.
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass
from typing import Sequence

#: kind letter -> (what, number of values)
INPUT_KINDS: dict[str, tuple[str, int]] = {"I": ("imu", 7), "A": ("analog", 1),
                                           "L": ("length", 1), "T": ("truth", 4)}
_INPUT = re.compile(r"([IALT])(0|[1-9][0-9]?)")


def parse_input(token: str) -> tuple[str, int]:
    """``"I0"`` -> ``("I", 0)``; ValueError for anything that is not an input name."""
    m = _INPUT.fullmatch(token)
    if m is None:
        raise ValueError(f"{token!r} is not an input (a kind I, A, L or T and an index 0..99)")
    return m.group(1), int(m.group(2))


def values_of(token: str) -> int:
    """How many values an input of this name carries."""
    return INPUT_KINDS[parse_input(token)[0]][1]


@dataclass(frozen=True)
class DeviceReading:
    """One input's reading as a link received it.

    Attributes
    ----------
    input : str
        ``I0``, ``A3`` ...
    values : tuple of float
        In the input's units (see the module docstring).
    device_s : float or None, s
        The controller's clock when it was measured (None: the protocol has no
        timestamps, e.g. Firmata's analog messages).
    received_s : float, s
        Host monotonic time when the reply carrying it was read.
    sent_s : float or None, s
        Host monotonic time when the request it answers was sent (None: pushed by the
        device, or a protocol without requests).
    reply_s : float or None, s
        The controller's clock when it sent the reply (for :class:`ClockSync`).
    host_s : float or None, s
        The measurement on the host's monotonic clock (filled in by the backend).
    """

    input: str
    values: tuple[float, ...]
    device_s: float | None
    received_s: float
    sent_s: float | None = None
    reply_s: float | None = None
    host_s: float | None = None


# --------------------------------------------------------------------------- clock
#: exchanges kept for the fit (the newest)
_KEEP = 4000
#: the fit uses the exchanges whose round trip is within this quantile of all
_QUANTILE = 0.3


class ClockSync:
    """The controller's clock ``c`` as a function of the host's monotonic ``h``:
    ``c ≈ a + (1 + drift)·(h − h_ref)``.

    Each exchange gives a request sent at ``h0``, the controller's time ``c`` when it
    replied, and the reply read at ``h1``: the controller replied somewhere in
    ``[h0, h1]``, best guessed at the midpoint.  The fit is least squares of ``c`` on the
    midpoints of the exchanges with the shortest round trips (those the operating system
    delayed least), refitted every few exchanges.  Pushed readings (``h0`` unknown) give
    only ``c`` and ``h1``: their line is the lower envelope (the fastest deliveries), and
    the offset then includes the link's shortest one-way delay.

    Attributes
    ----------
    h_ref : float, s
        Host time the offset refers to (the first exchange).
    """

    def __init__(self) -> None:
        self._two: list[tuple[float, float, float]] = []   # (mid h, c, rtt)
        self._one: list[tuple[float, float]] = []          # (h1, c)
        self.h_ref: float | None = None
        self._a, self._b = 0.0, 1.0   # c = a + b (h - h_ref)
        self._since_fit = 0

    def add(self, sent_s: float | None, device_s: float, received_s: float) -> None:
        """One exchange (``sent_s`` None: a reading the device pushed)."""
        if self.h_ref is None:
            self.h_ref = received_s if sent_s is None else sent_s
        if sent_s is None:
            self._one.append((received_s, device_s))
            del self._one[:-_KEEP]
        else:
            self._two.append((0.5 * (sent_s + received_s), device_s, received_s - sent_s))
            del self._two[:-_KEEP]
        self._since_fit += 1
        if self._since_fit >= 10 or self.samples <= 20:
            self.fit()

    @property
    def samples(self) -> int:
        return len(self._two) + len(self._one)

    def fit(self) -> None:
        import numpy as np
        self._since_fit = 0
        if self._two:
            data = np.array(self._two)
            keep = data[:, 2] <= np.quantile(data[:, 2], _QUANTILE) + 1e-12
            h, c = data[keep, 0] - self.h_ref, data[keep, 1]
        elif self._one:
            data = np.array(self._one)
            h, c = data[:, 0] - self.h_ref, data[:, 1]
            if len(h) >= 3 and np.ptp(h) > 0.2:
                # the fastest deliveries lie above the line through all (a late one was
                # read at a later h for the same c)
                b, a = np.polyfit(h, c, 1)
                resid = c - (a + b * h)
                keep = resid >= np.quantile(resid, 1.0 - _QUANTILE) - 1e-12
                h, c = h[keep], c[keep]
        else:
            return
        if len(h) >= 3 and np.ptp(h) > 0.2:
            b, a = np.polyfit(h, c, 1)
        else:
            b, a = 1.0, float(np.mean(c - h))
        self._a, self._b = float(a), float(b)

    def to_host(self, device_s: float) -> float:
        """Host monotonic time of the controller's ``device_s``."""
        return self.h_ref + (device_s - self._a) / self._b

    def offset_s(self, at_host_s: float | None = None) -> float:
        """Controller minus host clock at host time ``at_host_s`` (default ``h_ref``), s."""
        h = self.h_ref if at_host_s is None else at_host_s
        return self._a + self._b * (h - self.h_ref) - h

    @property
    def drift_ppm(self) -> float:
        """How much faster the controller's clock runs than the host's, ppm."""
        return (self._b - 1.0) * 1e6

    def round_trips_s(self) -> list[float]:
        return [r for _, _, r in self._two]


def quantiles_ms(values_s: Sequence[float]) -> dict:
    """``{"n", "p50_ms", "p95_ms", "max_ms"}`` of durations in seconds (NaN when none)."""
    v = sorted(values_s)
    n = len(v)
    if n == 0:
        return {"n": 0, "p50_ms": math.nan, "p95_ms": math.nan, "max_ms": math.nan}
    return {"n": n, "p50_ms": 1e3 * v[n // 2], "p95_ms": 1e3 * v[min(n - 1, int(0.95 * n))],
            "max_ms": 1e3 * v[-1]}


__all__ = ["INPUT_KINDS", "parse_input", "values_of", "DeviceReading", "ClockSync",
           "quantiles_ms"]
