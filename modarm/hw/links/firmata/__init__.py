"""StandardFirmata: ``codec`` (pure bytes), ``link`` (:class:`FirmataLink`, host side),
``device`` (the emulated board)."""
from modarm.hw.links.firmata.link import FirmataLink

__all__ = ["FirmataLink"]
