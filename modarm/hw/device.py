"""What an emulated device implements: the protocol half of ``modarm emulate``.

:class:`~modarm.hw.emulator.DeviceEmulator` owns the pseudo-terminal, the timing,
fault injection and the timeline; a :class:`Device` only turns received bytes into
state changes and replies.  A link offers its device as ``Link.device`` (the
built-ins keep theirs beside their codec: ``modarm/hw/links/<protocol>/device.py``).

No OS imports here, so a link module may import its device on any platform.
"""
from __future__ import annotations

import time
from typing import ClassVar, Iterator, Mapping, NamedTuple, Protocol


class DeviceEvent(NamedTuple):
    """One message the device completed.

    Attributes
    ----------
    command : str
        Decoded name for the timeline (``SET_PIN_MODE``, ``SET``, ``BAD_FRAME`` ...).
    args : tuple
        Its decoded arguments.
    raw : bytes
        The message's bytes.
    replies : list of bytes
        What the device answers, in order (fault injection applies to each).
    is_command : bool
        False for line noise that is not a command (it does not count towards
        ``Faults.disconnect_after``).
    """

    command: str
    args: tuple
    raw: bytes
    replies: list[bytes]
    is_command: bool = True


class Device:
    """A valve bank's behaviour for one protocol (subclass per protocol).

    Parameters
    ----------
    channels : int
        Outputs ``0 .. channels-1`` exist.  Subclasses add keyword-only options of
        their own (``DeviceEmulator(protocol, **options)`` passes them on).
    """

    #: outputs when the emulator is not told (an Uno's 20 pins, a 16-valve controller)
    default_channels: ClassVar[int] = 16

    def __init__(self, channels: int):
        self.channels = channels
        #: what is behind the valves (``modarm emulate --plant``), or None: a bare valve bank
        self.plant: DevicePlant | None = None
        #: host monotonic time the device was made (its own clock counts from here)
        self.created = time.monotonic()
        #: host monotonic time the current session started (None: none yet)
        self.epoch: float | None = None

    def start_session(self, now: float) -> None:
        """A host opened a session (modarm: an accepted HELLO; firmata: its handshake):
        the plant, if any, starts afresh at rest with its clock at 0."""
        self.epoch = now
        if self.plant is not None:
            self.plant.start(now)

    def outputs(self) -> dict[int, int]:
        """Level (0/1) of every output pin or channel now."""
        raise NotImplementedError

    def vent(self) -> None:
        """Every output LOW (the cable was pulled: gate pull-downs vent)."""
        raise NotImplementedError

    def receive(self, data: bytes, now: float) -> Iterator[DeviceEvent]:
        """One event per message completed by ``data`` (received at ``now``, monotonic s).

        A generator: the emulator records each message's effect before the next runs.
        """
        raise NotImplementedError

    def tick(self, now: float) -> str | None:
        """Advance the device's own time to ``now`` (s); return an event name to record
        (``WATCHDOG_VENT``) or None."""
        return None

    def pressures_kpa(self) -> dict[int, float]:
        """Modelled pressure per channel, kPa; empty when the device does not model it."""
        return {}

    def pushed(self) -> list[bytes]:
        """What the device sends unasked since the last call (after :meth:`tick`), in
        order: a Firmata board's analog reports.  Fault injection applies to each, as to
        a reply.  Default: nothing."""
        return []


class DevicePlant(Protocol):
    """What a device drives and senses when a simulated arm is behind it
    (:class:`modarm.hil.plant.Plant` is modarm's; any object with these methods will do).

    Times are host monotonic seconds; set-points kPa by channel (0: vented; an on/off
    channel's set-point is its supply pressure)."""

    def start(self, now: float) -> None: ...

    def step(self, now: float, setpoints_kpa: Mapping[int, float], asked: bool = False) -> None: ...

    def command(self, now: float, setpoints_kpa: Mapping[int, float]) -> None: ...

    def inputs(self) -> tuple[str, ...]: ...

    def latest(self, now: float) -> Mapping[str, tuple[float, tuple[float, ...]]]:
        """Per input (``I0``, ``A2`` ...): (when it was measured, host monotonic s; its
        values in the input's wire units, :mod:`modarm.hw.sensing`)."""
        ...

    def pressures_kpa(self) -> dict[int, float]: ...


__all__ = ["Device", "DeviceEvent", "DevicePlant"]
