"""An emulated StandardFirmata 2.5 board (``modarm emulate --protocol firmata``).

It answers the version and firmware queries, tracks pin modes and pin levels (a HIGH
output pin is an energised valve) and, like StandardFirmata, has no watchdog.
"""
from __future__ import annotations

from typing import Iterator

from modarm.hw.device import Device, DeviceEvent
from modarm.hw.links.firmata import codec as fm

FIRMATA_VERSION = (2, 5)
FIRMATA_FIRMWARE = "StandardFirmata.ino"


class FirmataBoard(Device):
    """StandardFirmata's behaviour for the messages modarm uses.

    Parameters
    ----------
    channels : int
        Digital pins ``0 .. channels-1`` exist (default 20, an Uno).
    """

    default_channels = 20

    def __init__(self, channels: int = default_channels):
        super().__init__(channels)
        self.modes: dict[int, int] = {}
        self.levels: dict[int, int] = {}
        self._parser = fm.FirmataParser(from_host=True)

    def outputs(self) -> dict[int, int]:
        return {pin: self.levels.get(pin, 0) for pin in sorted(self.modes)
                if self.modes[pin] == fm.MODE_OUTPUT}

    def vent(self) -> None:
        for pin in self.levels:
            self.levels[pin] = 0

    def receive(self, data: bytes, now: float) -> Iterator[DeviceEvent]:
        for msg in self._parser.feed(data):
            replies: list[bytes] = []
            if isinstance(msg, fm.VersionQuery):
                name, args = "VERSION_QUERY", ()
                replies.append(fm.encode_version_report(*FIRMATA_VERSION))
            elif isinstance(msg, fm.FirmwareQuery):
                name, args = "FIRMWARE_QUERY", ()
                replies.append(fm.encode_firmware_report(*FIRMATA_VERSION, FIRMATA_FIRMWARE))
            elif isinstance(msg, fm.SetPinMode):
                name, args = "SET_PIN_MODE", (msg.pin, msg.mode)
                if msg.pin < self.channels:
                    self.modes[msg.pin] = msg.mode
                    if msg.mode == fm.MODE_OUTPUT:
                        self.levels[msg.pin] = 0  # StandardFirmata writes LOW first
            elif isinstance(msg, fm.DigitalPortMessage):
                name, args = "DIGITAL_PORT", (msg.port, msg.mask)
                for bit in range(8):  # only OUTPUT pins follow the port byte
                    pin = 8 * msg.port + bit
                    if self.modes.get(pin) == fm.MODE_OUTPUT:
                        self.levels[pin] = (msg.mask >> bit) & 1
            elif isinstance(msg, fm.SetDigitalPinValue):
                name, args = "SET_DIGITAL_PIN", (msg.pin, msg.value)
                if self.modes.get(msg.pin) == fm.MODE_OUTPUT:
                    self.levels[msg.pin] = msg.value & 1
            else:
                name, args = type(msg).__name__.upper(), ()
            yield DeviceEvent(name, args, fm.encode(msg), replies)

    # tick(): the base's None: StandardFirmata has no watchdog, a silent host leaves
    # the pins as they are.


__all__ = ["FirmataBoard", "FIRMATA_VERSION", "FIRMATA_FIRMWARE"]
