"""One connection-URL parser for both sides (mavwire.urls)."""

from __future__ import annotations

import pytest

from mavwire.urls import DEFAULT_BAUD, LinkScheme, LinkUrl, url_problem


@pytest.mark.parametrize(
    "url, scheme, host, port",
    [
        ("udpin:0.0.0.0:14540", LinkScheme.UDP_IN, "0.0.0.0", 14540),
        ("udp:localhost:0", LinkScheme.UDP_IN, "localhost", 0),  # a listener may ask for any free port
        ("udpout:127.0.0.1:14550", LinkScheme.UDP_OUT, "127.0.0.1", 14550),
        ("udpbcast:192.168.1.255:14550", LinkScheme.UDP_BCAST, "192.168.1.255", 14550),
        ("tcp:[::1]:5760", LinkScheme.TCP_OUT, "::1", 5760),
        ("tcpin:0.0.0.0:5760", LinkScheme.TCP_IN, "0.0.0.0", 5760),
        ("/dev/ttyACM0", LinkScheme.SERIAL, "/dev/ttyACM0", DEFAULT_BAUD),
        ("/dev/ttyUSB0,921600", LinkScheme.SERIAL, "/dev/ttyUSB0", 921600),
        ("COM3:115200", LinkScheme.SERIAL, "COM3", 115200),
    ],
)
def test_every_dialect_of_mavlink_tools_parses(url, scheme, host, port):
    parsed = LinkUrl.parse(url)
    assert (parsed.scheme, parsed.host, parsed.port, str(parsed)) == (scheme, host, port, url)
    assert url_problem(url) is None


def test_mavsdk_style_is_named_unless_allowed():
    assert "MAVSDK-style" in url_problem("udp://:14540")
    parsed = LinkUrl.parse("udp://:14540", mavsdk_style=True)
    assert (parsed.scheme, parsed.host, parsed.port) == (LinkScheme.UDP_IN, "0.0.0.0", 14540)


@pytest.mark.parametrize(
    "url, problem",
    [
        ("carrier:1:2", "unknown scheme 'carrier'"),
        ("udpin:14540", "expected udpin:HOST:PORT"),
        ("udpout:127.0.0.1:0", "port '0' is out of range 1..65535"),
        ("udpin:h:70000", "out of range 0..65535"),
        ("udpin:h:port", "port 'port' is not an integer"),
        ("tcp:bad host:5760", "not a host name"),
        ("/dev/ttyACM0:fast", "baud rate 'fast'"),
        (" udpin:h:1", "surrounding spaces"),
        ("", "empty"),
    ],
)
def test_a_bad_url_says_what_is_wrong(url, problem):
    assert problem in url_problem(url)
    with pytest.raises(ValueError, match=f"^link URL {url!r}"):
        LinkUrl.parse(url)
