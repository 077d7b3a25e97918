"""Host side of the modarm line protocol (docs/protocol.md): ACK/retry, heartbeat
watchdog, optional pressure set-points and readback."""
from __future__ import annotations

import math
import time
from typing import Mapping

from modarm.errors import ConfigError, HardwareError
from modarm.hw.link import IoCallback, Link, Port, TickRequirement
from modarm.hw.links.modarm import lineproto as lp
from modarm.hw.links.modarm.device import ModarmController
from modarm.plan import ValveSpec


class ModarmLink(Link):
    """A controller speaking docs/protocol.md.

    Parameters
    ----------
    reply_timeout_s : float, s
        Wait for one ACK before retrying.
    retries : int
        Retry budget per command (attempts = 1 + retries).
    watchdog_ms : int, ms
        The controller vents by itself after this long without a valid frame.
    heartbeat_s : float, s, optional
        Send ``HB`` when nothing was sent for this long (default watchdog/5).
    protocol_version : int
        The version offered in ``HELLO`` (2; the session runs at the lower of it and
        the controller's).
    sense_wait_s : float, s
        How long a tick waits for the answer to its ``SENSE`` (a later answer is taken
        at the next tick, its readings then older).
    """

    protocol_name = "modarm"
    title = "a controller speaking the modarm line protocol (docs/protocol.md)"
    default_baud = 115200
    supports_proportional = True   # the controller's HELLO reply still has to say P
    device = ModarmController
    vent_doubt = "its every answer to it came back garbled"

    def __init__(self, *, reply_timeout_s: float = 0.05, retries: int = 3,
                 watchdog_ms: int = lp.DEFAULT_WATCHDOG_MS, heartbeat_s: float | None = None,
                 protocol_version: int = lp.PROTOCOL_VERSION, sense_wait_s: float = 0.004):
        if not lp.MIN_WATCHDOG_MS <= watchdog_ms <= lp.MAX_WATCHDOG_MS:
            raise ConfigError(f"watchdog {watchdog_ms} ms outside {lp.MIN_WATCHDOG_MS}.."
                              f"{lp.MAX_WATCHDOG_MS} ms")
        if not (math.isfinite(reply_timeout_s) and reply_timeout_s > 0) or retries < 0:
            raise ConfigError(f"reply_timeout_s must be > 0 and retries >= 0, got "
                              f"{reply_timeout_s} s and {retries}")
        if heartbeat_s is not None and not (math.isfinite(heartbeat_s)
                                            and 0 < heartbeat_s < watchdog_ms / 1000):
            raise ConfigError(f"must be > 0 and below the watchdog ({watchdog_ms / 1000:g} s), "
                              f"got {heartbeat_s}", field="heartbeat_s")
        if protocol_version not in lp.VERSIONS:
            raise ConfigError(f"versions {', '.join(map(str, lp.VERSIONS))} exist, got "
                              f"{protocol_version}", field="protocol_version")
        if not (math.isfinite(sense_wait_s) and 0 <= sense_wait_s < reply_timeout_s):
            raise ConfigError(f"must be >= 0 and below reply_timeout_s ({reply_timeout_s:g} s), "
                              f"got {sense_wait_s}", field="sense_wait_s")
        self.protocol_version, self.sense_wait_s = int(protocol_version), float(sense_wait_s)
        self._sense_groups: list[tuple[str, ...]] = []
        self._sense_seqs: list[int] = []
        self._wraps, self._last_us = 0, None
        self.reply_timeout_s, self.retries = reply_timeout_s, int(retries)
        self.watchdog_ms = int(watchdog_ms)
        self.heartbeat_s = heartbeat_s if heartbeat_s is not None else watchdog_ms / 5000
        self._session: lp.LineSession | None = None
        self._hello: lp.HelloReply | None = None
        self._channels: dict[str, int] = {}
        self._proportional: set[str] = set()
        self._read_seq: int | None = None   # the READ awaiting its answer

    def check_valves(self, valves: tuple[ValveSpec, ...]) -> None:
        for v in valves:
            if v.channel < 0:
                raise ConfigError(f"valve {v.valve}: channel {v.channel} < 0",
                                  field=f"valves.{v.valve}.channel")

    def tick_requirement(self) -> TickRequirement:
        # The heartbeat is sent from poll(), i.e. from the sequencer's loop and not a
        # thread, so that a stalled host stops it and the controller's watchdog vents.
        return TickRequirement(self.heartbeat_s,
                               "its heartbeat keeps the controller's watchdog from venting")

    def open(self, port: Port, valves: tuple[ValveSpec, ...], supply_mpa: float,
             io: IoCallback) -> None:
        self._channels = {v.valve: v.channel for v in valves}
        self._proportional = {v.valve for v in valves if v.proportional}
        self._read_seq = None
        self._session = lp.LineSession(port, reply_timeout_s=self.reply_timeout_s,
                                       retries=self.retries, on_io=io)
        self._hello = self._session.hello(self.watchdog_ms, self.protocol_version)
        self._sense_groups, self._sense_seqs = [], []
        self._wraps, self._last_us = 0, None
        top = max(self._channels.values(), default=-1)
        if top >= self._hello.channels:
            raise ConfigError(f"valve map uses channel {top} but the controller has "
                              f"{self._hello.channels} (0..{self._hello.channels - 1})")
        if self._proportional and not self._hello.proportional:
            first = next(v.valve for v in valves if v.proportional)
            raise ConfigError(f"valve {first} is proportional but the controller "
                              "has no pressure set-points")
        self._session.vent_all()

    def write(self, targets: Mapping[str, float]) -> None:
        onoff = {self._channels[n]: v > 0 for n, v in targets.items()
                 if n not in self._proportional}
        kpa = {self._channels[n]: lp.kpa_from_mpa(v) for n, v in targets.items()
               if n in self._proportional}
        if onoff:
            self._session.set_valves(onoff)
        if kpa:
            self._session.set_pressures(kpa)

    def poll(self, read_pressures: bool) -> dict[str, float] | None:
        """Neither the heartbeat nor a reading waits for its answer (nothing needs it
        before the next deadline): their ACKs are taken in at a later poll, retried on
        the same budget, and a controller that never answers still ends the run.  With
        sensing on, every poll asks for the inputs' latest readings (``SENSE``, which
        feeds the watchdog too) unless the last ask is still unanswered."""
        session = self._session
        session.service()
        measured = None
        if self._read_seq is not None and self._read_seq in session.answers:
            kpa = lp.pressures_of(session.answers.pop(self._read_seq))
            self._read_seq = None
            by_channel = {ch: n for n, ch in self._channels.items()}
            measured = {by_channel[ch]: p / 1000.0 for ch, p in kpa.items() if ch in by_channel}
        if self._sense_groups and not any(q in session.outstanding for q in self._sense_seqs):
            self._sense_seqs += [session.send(lp.SENSE, *g) for g in self._sense_groups]
        if read_pressures and self._hello.readback and self._read_seq is None and measured is None:
            self._read_seq = session.send(lp.READ, *sorted(self._channels.values()))  # feeds the watchdog too
        elif (time.monotonic() - session.last_tx_s >= self.heartbeat_s
              and not any(r.command == lp.HB for r in session.outstanding.values())):
            session.send(lp.HB)
        keep = {self._read_seq, *self._sense_seqs}
        for seq in [q for q in session.answers if q not in keep]:
            del session.answers[seq]          # heartbeats' ACKs: nothing to keep
            session.answer_times.pop(seq, None)
        return measured

    # -- sensors (protocol version 2)
    def inputs(self) -> tuple[str, ...] | None:
        """The sensor inputs the controller reports (None: a version-1 session, which
        has no sensor frames)."""
        if self._hello is None or self._hello.version < 2:
            return None
        return self._hello.inputs

    def describe(self) -> dict:
        h = self._hello
        return {} if h is None else {"protocol_version": h.version, "channels": h.channels,
                                     "inputs": list(h.inputs)}

    def start_sensing(self, inputs) -> None:
        self._sense_groups = lp.sense_groups(inputs)

    def readings(self) -> list:
        """The readings that arrived since the last call (:class:`~modarm.hw.sensing.
        DeviceReading`); waits up to ``sense_wait_s`` for this tick's ``SENSE``."""
        from modarm.hw.sensing import DeviceReading
        session = self._session
        if not self._sense_seqs:
            return []
        deadline = time.monotonic() + self.sense_wait_s
        while (any(q in session.outstanding for q in self._sense_seqs)
               and time.monotonic() < deadline):
            session.wait_a_little()
        out = []
        for seq in [q for q in self._sense_seqs if q in session.answers]:
            frame = session.answers.pop(seq)
            sent, received = session.answer_times.pop(seq, (None, time.monotonic()))
            self._sense_seqs.remove(seq)
            try:
                reply = lp.SenseReply.from_args(frame.args)
            except ValueError as exc:
                raise HardwareError(f"controller sent a malformed SENSE reply "
                                    f"{','.join(frame.args)}: {exc}") from exc
            reply_s = self._unwrap(reply.t_us)
            for name, age_us, values in reply.readings:
                out.append(DeviceReading(name, values, reply_s - age_us * 1e-6, received,
                                         sent, reply_s))
        self._sense_seqs = [q for q in self._sense_seqs if q in session.outstanding]
        return out

    def _unwrap(self, t_us: int) -> float:
        if self._last_us is not None and t_us < self._last_us - lp.CLOCK_MODULO_US // 2:
            self._wraps += 1
        self._last_us = t_us
        return (self._wraps * lp.CLOCK_MODULO_US + t_us) * 1e-6

    def vent_all(self) -> bool | None:
        """Vent; False when every answer came back garbled (the controller read the
        VENT, most likely, but nothing confirms it)."""
        if self._session is not None:  # None: nothing was ever sent, nothing energised
            try:
                self._session.vent_all()
            except lp.NoReplyError as exc:
                if exc.why == "corrupted reply":
                    return False
                raise
        return None

    def close(self) -> None:
        if self._session is not None:
            self._session.flush_pending()
        self._session = None


__all__ = ["ModarmLink"]
