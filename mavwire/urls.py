"""MAVLink connection URLs, as every MAVLink tool takes them (one parser for both sides; pure).

* ``udpin:HOST:PORT`` (also ``udp:``): bind and listen, reply to whoever spoke;
* ``udpout:HOST:PORT``: send to a fixed peer from an ephemeral port, take replies there;
* ``udpbcast:HOST:PORT``: as ``udpout``, to a broadcast address;
* ``tcp:HOST:PORT``: connect as a client; ``tcpin:HOST:PORT``: serve clients;
* a serial device ``/dev/NAME[:BAUD]`` or ``COMn[:BAUD]`` (``,`` also separates the baud rate).

``scheme://host:port`` (MAVSDK's spelling) is a different dialect: :func:`url_problem` names it
unless ``mavsdk_style`` is allowed, and then takes an empty host as every interface. Port 0 is
"any free port" for a listener (a ground station's own free port); a peer's port is never 0.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from enum import Enum


class LinkScheme(Enum):
    UDP_IN = "udpin"
    UDP_OUT = "udpout"
    UDP_BCAST = "udpbcast"
    TCP_OUT = "tcp"
    TCP_IN = "tcpin"
    SERIAL = "serial"


_SCHEMES = {
    "udpin": LinkScheme.UDP_IN,
    "udp": LinkScheme.UDP_IN,
    "udpout": LinkScheme.UDP_OUT,
    "udpbcast": LinkScheme.UDP_BCAST,
    "tcp": LinkScheme.TCP_OUT,
    "tcpin": LinkScheme.TCP_IN,
}
_LISTENERS = (LinkScheme.UDP_IN, LinkScheme.TCP_IN)
_HOST_RE = re.compile(r"^(?:[A-Za-z0-9](?:[A-Za-z0-9.-]*[A-Za-z0-9])?|\[[0-9A-Fa-f:.]+\])$")
_SERIAL_RE = re.compile(r"^(?P<dev>/dev/[^\s:,]+|COM[0-9]+)(?:[:,](?P<baud>[^\s]*))?$")
DEFAULT_BAUD = 57600


@dataclass(frozen=True)
class LinkUrl:
    """A parsed connection URL."""

    scheme: LinkScheme
    host: str
    """Host name or address (brackets of an IPv6 literal removed), or the serial device's path."""
    port: int
    """UDP/TCP port, or the serial baud rate."""
    text: str
    """The URL as given."""

    @classmethod
    def parse(cls, url: str, *, mavsdk_style: bool = False) -> LinkUrl:
        """Parse ``url``; ``ValueError`` ``link URL '...': <problem>`` if it is malformed."""
        result = _parse(url, mavsdk_style)
        if isinstance(result, str):
            raise ValueError(f"link URL {result}")
        return result

    def __str__(self) -> str:
        return self.text


def url_problem(url: str, *, mavsdk_style: bool = False) -> str | None:
    """What is wrong with ``url``, as ``'<url>': <problem>``, or None if it is well formed."""
    result = _parse(url, mavsdk_style)
    return result if isinstance(result, str) else None


def _parse(url: str, mavsdk_style: bool) -> LinkUrl | str:
    if not url or url != url.strip():
        return f"{url!r} is empty or has surrounding spaces"
    serial = _SERIAL_RE.match(url)
    if serial:
        baud = serial.group("baud")
        if baud is not None and not (baud.isdigit() and int(baud) > 0):
            return f"{url!r}: baud rate {baud!r} is not a positive integer"
        return LinkUrl(LinkScheme.SERIAL, serial.group("dev"), int(baud) if baud else DEFAULT_BAUD, url)
    scheme_text, sep, rest = url.partition(":")
    scheme = _SCHEMES.get(scheme_text.lower()) if sep else None
    if scheme is None:
        return (
            f"{url!r}: unknown scheme {scheme_text!r} (expected one of {', '.join(_SCHEMES)}, or a serial "
            "device like /dev/ttyACM0:57600)"
        )
    if rest.startswith("//"):
        if not mavsdk_style:
            return f"{url!r} is a MAVSDK-style URL; pymavlink wants SCHEME:HOST:PORT, e.g. udpin:0.0.0.0:14540"
        rest = rest[2:]
        if rest.startswith(":"):  # udp://:14540: every interface
            rest = "0.0.0.0" + rest
    host, sep, port_text = rest.rpartition(":")
    if not sep or not host:
        return f"{url!r}: expected {scheme_text}:HOST:PORT"
    if not _HOST_RE.match(host):
        return f"{url!r}: {host!r} is not a host name or address"
    low = 0 if scheme in _LISTENERS else 1
    if not port_text.isdigit():
        return f"{url!r}: port {port_text!r} is not an integer"
    if not low <= int(port_text) <= 65535:
        return f"{url!r}: port {port_text!r} is out of range {low}..65535"
    return LinkUrl(scheme, host.strip("[]"), int(port_text), url)


__all__ = ["DEFAULT_BAUD", "LinkScheme", "LinkUrl", "url_problem"]
