"""Sessions over real ptys and sockets: readings and stamps, unplug/re-plug,
hostile input (a 10 kB line, NULs, a wrong baud rate), the side-scan, the CLI.

A USB serial adapter that is unplugged and plugged back shows up as a new device
behind the same ``/dev/serial/by-id/...`` symlink; :class:`FakeDevice` does the
same with a pty and a symlink it re-points (a pty's ``/dev/pts/N`` disappears
when its master closes).
"""

from __future__ import annotations

import asyncio
import json
import os
import socket
import threading
import time
import tty
from collections.abc import Callable
from pathlib import Path

import pytest

from drivers.depth import DepthConfig, DepthReading, DepthSession
from drivers.nmea import Sentence
from drivers.session import LinkState, PortConfig, SerialSession, SessionEvent
from drivers.sidescan import SidescanSession
from drivers.sounder import Dbt, Dpt, Mtw
from onboard.cli import main

pytestmark = pytest.mark.timeout(30)


class FakeDevice:
    """A pty behind a stable symlink, as udev's by-id links behave."""

    def __init__(self, link: Path) -> None:
        self.link = link
        self.master = -1
        self.slave = -1
        self.plug()

    def plug(self) -> None:
        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)
        tmp = self.link.with_suffix(".new")
        tmp.unlink(missing_ok=True)
        os.symlink(os.ttyname(self.slave), tmp)
        os.replace(tmp, self.link)

    def unplug(self) -> None:
        os.close(self.master)
        os.close(self.slave)
        self.master = self.slave = -1

    def write(self, data: bytes) -> None:
        view = memoryview(data)
        while view:
            n = os.write(self.master, view)
            view = view[n:]

    def close(self) -> None:
        if self.master >= 0:
            self.unplug()


@pytest.fixture
def device(tmp_path: Path) -> FakeDevice:
    dev = FakeDevice(tmp_path / "usb-CruzPro-if00")
    yield dev
    dev.close()


def port(dev: FakeDevice, **kw: object) -> PortConfig:
    return PortConfig(str(dev.link), silent_after_s=kw.pop("silent_after_s", 0.5), **kw)  # type: ignore[arg-type]


async def until(cond: Callable[[], bool], timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > deadline:
            raise AssertionError(f"timeout after {timeout_s}s waiting for {what}")
        await asyncio.sleep(0.01)


class Collector:
    """Records every reading and event through the listener API."""

    def __init__(self, session: SerialSession[object]) -> None:
        self.items: list[object] = []
        session.add_listener(self.items.append)

    @property
    def events(self) -> list[SessionEvent]:
        return [i for i in self.items if isinstance(i, SessionEvent)]

    def readings(self, kind: type) -> list:  # type: ignore[type-arg]
        return [i for i in self.items if isinstance(i, kind)]

    def event(self, kind: str, state: LinkState | None = None) -> Callable[[], bool]:
        return lambda: any(
            e.kind == kind and (state is None or e.state is state) for e in self.events
        )


def ping(depth_m: float) -> bytes:
    return (
        Dpt("SD", depth_m, 0.5).to_bytes()
        + Dbt("SD", round(depth_m / 0.3048, 1), depth_m, None).to_bytes()
        + Mtw("SD", 15.5).to_bytes()
    )


async def test_readings_are_stamped_and_pings_counted_once(device: FakeDevice) -> None:
    session = DepthSession(port(device), DepthConfig(sensor_latency_s=0.04))
    got = Collector(session)  # type: ignore[arg-type]
    async with session:
        await until(lambda: session.status.state is LinkState.CONNECTED, 3, "port open")
        stamps = []
        for i in range(5):
            before_mono, before_utc = time.monotonic_ns(), time.time_ns()
            device.write(ping(2.0 + i))
            await until(lambda i=i: len(got.readings(DepthReading)) > i, 2, f"reading {i}")
            stamps.append((before_mono, time.monotonic_ns(), before_utc, time.time_ns()))
        depths = got.readings(DepthReading)
        stats = session.statistics()
    assert [r.depth_m for r in depths] == [2.5, 3.5, 4.5, 5.5, 6.5]
    for r, (b_mono, a_mono, b_utc, a_utc) in zip(depths, stamps, strict=True):
        assert b_mono <= r.t_mono_ns <= a_mono
        assert b_utc <= r.t_utc_ns <= a_utc
        assert r.t_mono_ns - r.t_sounding_mono_ns == 40_000_000
        assert r.valid
    # MTW follows DPT in each burst: the first ping has no temperature yet.
    assert [r.temperature_c for r in depths] == [None, 15.5, 15.5, 15.5, 15.5]
    assert (stats.parsed, stats.readings, stats.duplicates) == (15, 10, 5)
    assert stats.garbage_bytes == 0 and stats.checksum_errors == 0


async def test_unplug_and_replug_reconnects_and_reports_the_gap(device: FakeDevice) -> None:
    session = DepthSession(port(device, silent_after_s=5.0))
    got = Collector(session)  # type: ignore[arg-type]
    async with session:
        await until(lambda: session.status.state is LinkState.CONNECTED, 3, "port open")
        device.write(ping(3.0))
        await until(lambda: len(got.readings(DepthReading)) == 1, 2, "first reading")
        device.unplug()
        await until(got.event("state", LinkState.DISCONNECTED), 2, "disconnected state")
        await asyncio.sleep(1.2)  # stay unplugged a while: the backoff reaches its cap
        assert session.status.state is LinkState.DISCONNECTED
        device.plug()
        plugged = time.monotonic()
        await until(lambda: session.status.state is LinkState.CONNECTED, 2.0, "re-open within 2 s")
        reopen_s = time.monotonic() - plugged
        device.write(ping(3.2))
        await until(got.event("resumed"), 2, "resumed event")
        stats = session.statistics()
    resumed = [e for e in got.events if e.kind == "resumed"]
    assert len(resumed) == 1 and resumed[0].gap_s is not None and resumed[0].gap_s >= 1.2
    assert reopen_s < 2.0
    assert [r.depth_m for r in got.readings(DepthReading)] == [3.5, 3.7]
    assert stats.reconnects == 1 and stats.gaps == 1 and stats.open_failures >= 1
    assert stats.longest_gap_s == pytest.approx(resumed[0].gap_s)


async def test_a_10kb_line_and_nul_bytes_give_statistics_not_exceptions(
    device: FakeDevice,
) -> None:
    session = DepthSession(port(device))
    got = Collector(session)  # type: ignore[arg-type]
    async with session:
        await until(lambda: session.status.state is LinkState.CONNECTED, 3, "port open")
        device.write(b"$SDDPT," + b"7" * 10_000 + b"\r\n")
        device.write(b"\x00" * 5000)
        device.write(b"$SDDPT,4\x00.0,0.5*00\r\n")
        device.write(ping(4.0))
        await until(lambda: len(got.readings(DepthReading)) == 1, 2, "reading after garbage")
        stats = session.statistics()
        status = session.status
    assert got.readings(DepthReading)[0].depth_m == 4.5
    assert stats.overlong_lines == 1
    assert stats.garbage_bytes >= 10_000 + 5000
    assert stats.checksum_errors + stats.format_errors == 1
    assert status.state is LinkState.CONNECTED


def uart_resample(data: bytes, tx_baud: int, rx_baud: int) -> bytes:
    """What a UART at ``rx_baud`` receives when the line is driven at ``tx_baud``
    (8N1, idle high, mid-bit sampling; framing errors deliver the byte anyway)."""
    bits = [1] * 10
    for b in data:
        bits += [0, *((b >> i) & 1 for i in range(8)), 1]
    bits += [1] * 20
    t_tx, t_rx = 1 / tx_baud, 1 / rx_baud

    def level(t: float) -> int:
        i = int(t / t_tx)
        return bits[i] if i < len(bits) else 1

    out = bytearray()
    t, end, step = 0.0, len(bits) * t_tx, t_rx / 8
    while t < end:
        if level(t):
            t += step
            continue
        byte = sum(level(t + (1.5 + k) * t_rx) << k for k in range(8))
        out.append(byte)
        t += 9.5 * t_rx
        while t < end and not level(t):  # framing error: wait for the line to idle
            t += step
    return bytes(out)


async def test_wrong_baud_rate_gives_silent_status_and_garbage_counts(
    device: FakeDevice,
) -> None:
    # The sounder talks at 4800 baud; the port is configured for 38400.
    session = DepthSession(port(device, baudrate=38400, silent_after_s=0.6))
    got = Collector(session)  # type: ignore[arg-type]
    wire = uart_resample(b"".join(ping(3.0 + i / 10) for i in range(4)), 4800, 38400)
    assert b"$SDDPT" not in wire
    async with session:
        await until(lambda: session.status.state is LinkState.CONNECTED, 3, "port open")
        for _ in range(8):
            device.write(wire[:200])
            wire = wire[200:] + wire[:200]
            await asyncio.sleep(0.1)
        await until(lambda: session.status.state is LinkState.SILENT, 2, "silent state")
        stats = session.statistics()
        status = session.status
    assert got.readings(DepthReading) == []
    assert stats.parsed == 0 and stats.garbage_bytes > 0
    assert stats.bytes_received == 1600
    assert "wrong baud rate" in status.message


async def test_socket_url_and_peer_close_reconnects() -> None:
    server = socket.create_server(("127.0.0.1", 0))
    host, port_no = server.getsockname()
    server.settimeout(5)

    def serve() -> None:
        for depth in (5.0, 6.0):
            conn, _ = server.accept()
            with conn:
                time.sleep(0.2)  # pyserial's open() discards what arrived before it returned
                conn.sendall(Dpt("II", depth, 0.3).to_bytes())
                time.sleep(0.3)

    thread = threading.Thread(target=serve, name="fake-sounder-tcp", daemon=True)
    thread.start()
    session = DepthSession(PortConfig(f"socket://{host}:{port_no}", silent_after_s=5))
    got = Collector(session)  # type: ignore[arg-type]
    async with session:
        await until(lambda: len(got.readings(DepthReading)) == 2, 5, "two readings over TCP")
        stats = session.statistics()
    thread.join(5)
    server.close()
    assert [r.depth_m for r in got.readings(DepthReading)] == [5.3, 6.3]
    assert [r.talker for r in got.readings(DepthReading)] == ["II", "II"]
    assert stats.reconnects == 1


async def test_sidescan_status_and_events(device: FakeDevice) -> None:
    from drivers.sidescan import SidescanConfig, SidescanStatus

    session = SidescanSession(port(device, silent_after_s=2.0), SidescanConfig(status_timeout_s=0.5))
    got = Collector(session)  # type: ignore[arg-type]
    async with session:
        await until(lambda: session.status.state is LinkState.CONNECTED, 3, "port open")
        device.write(Sentence("PRVNS", ("1", "15.0", "30", "SS_1.xtf", "00")).to_bytes())
        device.write(Dpt("SD", 1.0).to_bytes())  # not a status sentence: unknown
        device.write(Sentence("PRVNS", ("0", "15.0", "30", "", "02")).to_bytes())
        await until(got.event("not_recording"), 2, "not_recording")
        await until(got.event("no_status"), 2, "no_status")
        device.write(Sentence("PRVNS", ("1", "15.0", "30", "SS_2.xtf", "00")).to_bytes())
        await until(got.event("status_resumed"), 2, "status_resumed")
        stats = session.statistics()
    statuses = got.readings(SidescanStatus)
    assert [s.recording for s in statuses] == [True, False, True]
    assert statuses[1].errors == ("disk_full",)
    kinds = [e.kind for e in got.events if e.kind != "state"]
    assert kinds[:3] == ["not_recording", "errors", "no_status"]
    assert stats.unknown == 1 and stats.parsed == 4


async def test_readings_iterator_and_missing_device(tmp_path: Path) -> None:
    # Never plugged in: no exception, state disconnected, open failures counted.
    session = DepthSession(PortConfig(str(tmp_path / "nothing"), backoff_max_s=0.2))
    async with session:
        await until(lambda: session.statistics().open_failures >= 2, 3, "retries")
        assert session.status.state is LinkState.DISCONNECTED
        assert "nothing" in session.status.message
    # The iterators end when the session closes.
    assert [r async for r in session.readings()] == []


def test_cli_sensors_json(device: FakeDevice, capsys: pytest.CaptureFixture[str]) -> None:
    def feed() -> None:
        for i in range(40):
            try:
                device.write(ping(2.0 + i / 100))
            except OSError:
                return
            time.sleep(0.05)

    writer = threading.Thread(target=feed, name="fake-sounder", daemon=True)
    writer.start()
    code = main(["sensors", "--depth", str(device.link), "--duration", "1.5", "--json"])
    writer.join(5)
    assert code == 0
    lines = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    assert lines[-1]["type"] == "statistics"
    stats = lines[-1]["depth"]
    depth = [x for x in lines if x["type"] == "depth"]
    assert len(depth) >= 5 and stats["readings"] >= len(depth)
    assert all(x["source"] == "DPT" and x["valid"] for x in depth)
    assert stats["duplicates"] >= len(depth) - 1


async def test_loop_url_opens_and_goes_silent() -> None:
    session = DepthSession(PortConfig("loop://", silent_after_s=0.3))
    got = Collector(session)  # type: ignore[arg-type]
    async with session:
        await until(lambda: session.status.state is LinkState.SILENT, 2, "silent")
    assert [e.state for e in got.events] == [LinkState.CONNECTED, LinkState.SILENT]
    assert "no data" in got.events[-1].message
