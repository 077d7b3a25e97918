"""The modarm line protocol: ``lineproto`` (pure frames and CRC, plus ``LineSession``,
the host's numbering, ACK wait and retries), ``link`` (:class:`ModarmLink`), ``device``
(the emulated controller).  Spec: docs/protocol.md."""
from modarm.hw.links.modarm.link import ModarmLink

__all__ = ["ModarmLink"]
