"""One reading of MAVLink URLs (onboard/vehicle/urls.py) for the simulator and the launchers."""

from __future__ import annotations

import pytest
from support.backends import mavsdk_to_pymavlink

from onboard.sim.errors import SimConfigError
from onboard.sim.mavlink_io import parse_url
from onboard.vehicle.urls import MavlinkUrl, parse_endpoint


@pytest.mark.parametrize(("url", "kind", "host", "port", "pymavlink"), [
    ("tcpout://127.0.0.1:5760", "tcpout", "127.0.0.1", 5760, "tcp:127.0.0.1:5760"),
    ("tcp://10.0.0.2:5760", "tcpout", "10.0.0.2", 5760, "tcp:10.0.0.2:5760"),
    ("tcpin://:0", "tcpin", "0.0.0.0", 0, "tcpin:0.0.0.0:0"),
    ("udpin://:14550", "udpin", "0.0.0.0", 14550, "udpin:0.0.0.0:14550"),
    ("udp://:14550", "udpin", "0.0.0.0", 14550, "udpin:0.0.0.0:14550"),
    ("udpout://192.168.2.1:14550", "udpout", "192.168.2.1", 14550, "udpout:192.168.2.1:14550"),
    ("serial:///dev/ttyAMA0:921600", "serial", "/dev/ttyAMA0", 921600, "/dev/ttyAMA0,921600"),
])
def test_every_scheme_is_read_one_way(url: str, kind: str, host: str, port: int, pymavlink: str) -> None:
    assert parse_endpoint(url) == MavlinkUrl(kind, host, port)
    assert parse_endpoint(url).pymavlink == mavsdk_to_pymavlink(url) == pymavlink
    assert parse_url(url) == (kind, host, port), "the simulator opens what the launcher talks to"


@pytest.mark.parametrize(("url", "why"), [
    ("ftp://h:1", "scheme must be tcpin, tcpout, udpin, udpout or serial"),
    ("tcpin://:x", "bad port"),
    ("udpin://h", "a port is required"),
    ("serial://dev/ttyAMA0:921600", "expected serial:///ABSOLUTE/PATH:BAUD"),
    ("serial:///dev/ttyAMA0:fast", "expected serial:///ABSOLUTE/PATH:BAUD"),
])
def test_a_bad_url_says_what_is_wrong(url: str, why: str) -> None:
    with pytest.raises(ValueError, match=why):
        parse_endpoint(url)
    with pytest.raises(SimConfigError, match=f"--listen '{url}': {why}"):
        parse_url(url)


def test_the_simulator_wants_a_standard_baud_rate() -> None:
    with pytest.raises(SimConfigError, match="with a standard baud rate"):
        parse_url("serial:///tmp/ap:123")
