"""Ground-station MAVLink link layer: transport -> codec -> link.

Domain code uses :class:`Link`, :class:`MessageSpec`, :class:`Message` and the
enums in :mod:`mavwire.enums`; it never imports pymavlink.
"""

from gcs.link.link import Link, MavlinkRecorder, NullRecorder
from gcs.link.messages import Direction, Message, MessageSpec
from mavwire.urls import LinkScheme, LinkUrl

__all__ = ["Direction", "Link", "LinkScheme", "LinkUrl", "MavlinkRecorder", "Message", "MessageSpec", "NullRecorder"]
