"""The plugin base of a serial protocol: one :class:`Link` per wire protocol.

A link turns valve targets into bytes on an open pyserial port (and replies back
into pressures).  :class:`~modarm.hw.serial_backend.SerialBackend` owns what is the
same for every protocol, so that no link can get it wrong:

* opening the port and turning a failed port into one ``HardwareError``;
* stamping every byte a link logs with the run time;
* refusing, before any byte, an unmapped valve or a pressure above a valve's limit
  (a link's :meth:`Link.write` only ever sees checked targets);
* refusing proportional valves when the link cannot drive them;
* venting on every exit (:meth:`Link.vent_all` from ``close`` and every abort) and
  saying when the vent could not be delivered.

A link owns only its wire format and its own limits (channel range, the longest
silence its device tolerates).  Links are registered under the entry-point group
``modarm.links`` (:data:`modarm.plugins.LINKS`), modarm's own exactly like a lab's::

    [project.entry-points."modarm.links"]
    firmata = "modarm.hw.links.firmata:FirmataLink"

This module imports neither ``serial`` nor the OS's terminal modules: a link loads
on any platform.
"""
from __future__ import annotations

import inspect
import math
from abc import ABC, abstractmethod
from typing import TYPE_CHECKING, Callable, ClassVar, Mapping, NamedTuple, Protocol

from modarm.checks import shorten
from modarm.errors import ConfigError, HardwareError
from modarm.plan import ValveSpec

if TYPE_CHECKING:
    from modarm.hw.device import Device

#: ``io(direction, data, note)``: direction ``"tx"`` (written) or ``"rx"`` (read); the
#: backend stamps the run time, so a link never touches the clock of the log.
IoCallback = Callable[[str, bytes, str], None]


class LinkLostError(HardwareError):
    """The serial link failed (port vanished, I/O error).

    Raised by links (or by the ``OSError`` pyserial raises, which the backend treats
    the same way); the backend turns it into its one "serial link ... lost" message.
    """


class Port(Protocol):
    """What a link needs from an open pyserial port (its read timeout is a few ms:
    the polling slice of every wait)."""

    port: str | None          # the URL or device it was opened on (for messages)
    baudrate: int
    in_waiting: int

    def read(self, size: int = 1) -> bytes: ...

    def write(self, data: bytes) -> int | None: ...


class TickRequirement(NamedTuple):
    """How often the backend must be serviced for a link to keep its device alive.

    Attributes
    ----------
    max_period_s : float, s
        Ticks (``SerialBackend.advance`` calls) must come more often than this: a tick
        period equal to it or longer is refused.
    reason : str
        Why, as a clause for the run layer's message, e.g. "its heartbeat keeps the
        controller's watchdog from venting".
    """

    max_period_s: float
    reason: str


class Link(ABC):
    """One wire protocol over an open serial port (the ``modarm.links`` plugin base).

    A subclass sets the class attributes, takes its options as keyword-only
    arguments of ``__init__`` (with defaults: they are what ``SerialBackend(...,
    **options)`` accepts for this protocol; anything else is a ConfigError) and
    implements :meth:`open`, :meth:`write` and :meth:`vent_all`.

    Attributes
    ----------
    protocol_name : str
        The entry-point name (``"firmata"``), for messages.
    title : str
        What the device is, for messages and help ("a StandardFirmata board").
    default_baud : int, Bd
        Used when neither the arm file nor ``--baud`` gives one.
    supports_proportional : bool
        True when :meth:`write` can send pressure set-points; otherwise the backend
        refuses proportional valves before opening the port.
    device : type or None
        The emulated device (a :class:`modarm.hw.device.Device` subclass) that
        ``modarm emulate --protocol NAME`` serves; None: this protocol cannot be
        emulated.
    """

    protocol_name: ClassVar[str] = ""
    title: ClassVar[str] = ""
    default_baud: ClassVar[int] = 115200
    supports_proportional: ClassVar[bool] = False
    device: ClassVar[type[Device] | None] = None
    #: how the vent is reported when :meth:`vent_all` returns False (sent, but the device
    #: did not confirm it): ``vent sent (<vent_doubt>)``
    vent_doubt: ClassVar[str] = "the device did not confirm it"

    # -- pure checks and limits (no port)
    def check_valves(self, valves: tuple[ValveSpec, ...]) -> None:
        """Refuse a valve map this protocol cannot drive (before any port is opened).

        The backend has already checked what is common to every protocol (one channel
        per valve, none shared, supply finite).  Raise
        ``ConfigError(message, field=f"valves.{vid}.channel")`` (one line) for a
        channel out of the protocol's range.  The default accepts everything.
        """

    def tick_requirement(self) -> TickRequirement | None:
        """How often :meth:`poll` must run, or None when the device does not care."""
        return None

    @property
    def max_tick_period_s(self) -> float | None:
        """Longest tick period this link tolerates, s (exclusive), or None."""
        req = self.tick_requirement()
        return None if req is None else req.max_period_s

    # -- the link's life
    @abstractmethod
    def open(self, port: Port, valves: tuple[ValveSpec, ...], supply_mpa: float,
             io: IoCallback) -> None:
        """Handshake on ``port`` (already open, input buffer cleared) and vent every valve.

        Every byte written or read goes to ``io``.  Raise HardwareError when the device
        does not answer as it should, ConfigError when it answers but cannot drive
        this valve map (e.g. too few channels).
        """

    @abstractmethod
    def write(self, targets: Mapping[str, float]) -> None:
        """Set the valves in ``targets`` together.

        ``targets`` maps valve id to MPa: 0 vents, > 0 energises (on/off valves get
        the supply pressure; proportional valves their set-point).  Every value has
        been checked against its valve's limit and every id is in the valve map.
        """

    def poll(self, read_pressures: bool) -> Mapping[str, float] | None:
        """Service the link once per tick: read what arrived, keep the device alive.

        Parameters
        ----------
        read_pressures : bool
            The backend wants a fresh measurement now (its readback period is due).

        Returns
        -------
        mapping or None
            Measured pressure per valve id, MPa, when one was read; None otherwise
            (nothing due, or the device cannot measure).
        """
        return None

    @abstractmethod
    def vent_all(self) -> bool | None:
        """Every valve to vent now.  Raise (any exception) when it could not be
        delivered; the backend catches it, logs it and reports the vent as failed.

        Return False when the vent was sent but the device could not confirm it (a
        protocol without acknowledgements whose device stopped answering): the run then
        says ``vent sent (<vent_doubt>)`` instead of "all valves vented".  None or True:
        delivered (acknowledged where the protocol acknowledges)."""

    def close(self) -> None:
        """Forget the port (the backend vents before and closes the port after).

        Log what is left over (e.g. an unfinished reply line); must not raise."""

    # -- sensors (optional: a link whose device reports none keeps the defaults)
    def inputs(self) -> tuple[str, ...] | None:
        """After :meth:`open`: the sensor inputs the device reports (``I0``, ``A2`` ...,
        :mod:`modarm.hw.sensing`); None when the protocol (or the version the session
        runs) has no sensor frames."""
        return None

    def describe(self) -> dict:
        """After :meth:`open`: what the device said about itself, for the run log."""
        return {}

    def start_sensing(self, inputs: tuple[str, ...]) -> None:
        """Read these inputs from now on (each is in :meth:`inputs`)."""
        raise NotImplementedError(f"the {self.protocol_name} link reads no sensors")

    def readings(self) -> list:
        """The readings that arrived since the last call
        (:class:`~modarm.hw.sensing.DeviceReading`), called once per tick after
        :meth:`poll`."""
        return []


def options_of(cls: type) -> dict[str, inspect.Parameter]:
    """The keyword options ``cls(...)`` accepts: name -> parameter (empty when it takes
    ``**kwargs``, see :func:`check_options`)."""
    params = inspect.signature(cls).parameters
    return {n: p for n, p in params.items()
            if p.kind in (p.KEYWORD_ONLY, p.POSITIONAL_OR_KEYWORD)}


def check_options(cls: type, options: Mapping[str, object], what: str) -> None:
    """Refuse options ``cls`` does not take, in one line naming the ones it does.

    Raises
    ------
    ConfigError
        e.g. ``serial protocol 'firmata' takes no option 'watchdog_ms' (its options:
        handshake_timeout_s, write_mode)``.
    """
    params = inspect.signature(cls).parameters
    if any(p.kind is p.VAR_KEYWORD for p in params.values()):
        return
    known = options_of(cls)
    for name, value in options.items():
        if name not in known:
            listed = ", ".join(known) or "none"
            raise ConfigError(f"{what} takes no option '{shorten(name)}' (its options: {listed})")
        _check_type(name, value, known[name].default)


def _check_type(name: str, value: object, default: object) -> None:
    """An option's value must be of its default's kind (an option read from a file may
    be anything): a whole number for an int, a finite number for a float, text for a
    str; the link checks the range."""
    if default is None or default is inspect.Parameter.empty:
        if value is None or isinstance(value, (int, float)) and not isinstance(value, bool):
            return
        kind = "a number"
    elif isinstance(default, bool):
        if isinstance(value, bool):
            return
        kind = "true or false"
    elif isinstance(default, int):
        if isinstance(value, int) and not isinstance(value, bool):
            return
        kind = "a whole number"
    elif isinstance(default, float):
        if isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value):
            return
        kind = "a finite number"
    elif isinstance(default, str):
        if isinstance(value, str):
            return
        kind = "text"
    else:
        return
    raise ConfigError(f"expected {kind}, got {shorten(repr(value))}", field=name)


__all__ = ["Link", "TickRequirement", "LinkLostError", "IoCallback", "Port", "options_of",
           "check_options"]
