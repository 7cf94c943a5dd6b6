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
from drivers.session import PortConfig, SerialSession, SessionEvent, SessionState
from drivers.sidescan import SidescanSession
from drivers.sounder import Dbt, Dpt, Mtw
from onboard.cli.main import main

pytestmark = pytest.mark.timeout(30)


class FakeDevice:
    """A pty behind a stable symlink, as udev's by-id links behave (the link
    goes away on unplug and comes back, pointing at the new device, on re-plug)."""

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
        # udev removes the by-id link on unplug; a dangling link would be worse than
        # wrong here: pty numbers are reused, so it could point at someone else's pty.
        self.link.unlink(missing_ok=True)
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

    def event(self, kind: str, state: SessionState | None = None) -> Callable[[], bool]:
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
        await until(lambda: session.status.state is SessionState.CONNECTED, 3, "port open")
        stamps = []
        for i in range(5):
            before_mono, before_utc = time.monotonic_ns(), time.time_ns()
            device.write(ping(2.0 + i))
            await until(lambda i=i: len(got.readings(DepthReading)) > i, 5, f"reading {i}")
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
        await until(lambda: session.status.state is SessionState.CONNECTED, 3, "port open")
        device.write(ping(3.0))
        await until(lambda: len(got.readings(DepthReading)) == 1, 5, "first reading")
        device.unplug()
        await until(got.event("state", SessionState.DISCONNECTED), 5, "disconnected state")
        await asyncio.sleep(1.2)  # stay unplugged a while: the backoff reaches its cap
        assert session.status.state is SessionState.DISCONNECTED
        device.plug()
        plugged = time.monotonic()
        # Within 2 s by design (the backoff's 1 s cap, tested in test_structure.py, plus
        # the open): a figure, printed, not asserted — a busy machine stretches it.
        await until(lambda: session.status.state is SessionState.CONNECTED, 15.0, "re-open")
        reopen_s = time.monotonic() - plugged
        print(f"re-opened {reopen_s:.2f} s after the replug")
        device.write(ping(3.2))
        await until(got.event("resumed"), 5, "resumed event")
        stats = session.statistics()
    resumed = [e for e in got.events if e.kind == "resumed"]
    assert len(resumed) == 1 and resumed[0].gap_s is not None and resumed[0].gap_s >= 1.2
    assert [r.depth_m for r in got.readings(DepthReading)] == [3.5, 3.7]
    assert stats.reconnects == 1 and stats.gaps == 1 and stats.open_failures >= 1
    assert stats.longest_gap_s == pytest.approx(resumed[0].gap_s)


async def test_a_10kb_line_and_nul_bytes_give_statistics_not_exceptions(
    device: FakeDevice,
) -> None:
    session = DepthSession(port(device))
    got = Collector(session)  # type: ignore[arg-type]
    async with session:
        await until(lambda: session.status.state is SessionState.CONNECTED, 3, "port open")
        device.write(b"$SDDPT," + b"7" * 10_000 + b"\r\n")
        device.write(b"\x00" * 5000)
        device.write(b"$SDDPT,4\x00.0,0.5*00\r\n")
        device.write(ping(4.0))
        await until(lambda: len(got.readings(DepthReading)) == 1, 5, "reading after garbage")
        stats = session.statistics()
        status = session.status
    assert got.readings(DepthReading)[0].depth_m == 4.5
    assert stats.overlong_lines == 1
    assert stats.garbage_bytes >= 10_000 + 5000
    assert stats.checksum_errors + stats.format_errors == 1
    assert status.state is SessionState.CONNECTED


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
        await until(lambda: session.status.state is SessionState.CONNECTED, 3, "port open")
        for _ in range(8):
            device.write(wire[:200])
            wire = wire[200:] + wire[:200]
            await asyncio.sleep(0.1)
        await until(lambda: session.status.state is SessionState.SILENT, 5, "silent state")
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

    session = SidescanSession(port(device, silent_after_s=5.0), SidescanConfig(status_timeout_s=0.5))
    got = Collector(session)  # type: ignore[arg-type]
    async with session:
        await until(lambda: session.status.state is SessionState.CONNECTED, 3, "port open")
        device.write(Sentence("PRVNS", ("1", "15.0", "30", "SS_1.xtf", "00")).to_bytes())
        device.write(Dpt("SD", 1.0).to_bytes())  # not a status sentence: unknown
        device.write(Sentence("PRVNS", ("0", "15.0", "30", "", "02")).to_bytes())
        await until(got.event("not_recording"), 5, "not_recording")
        await until(got.event("no_status"), 5, "no_status")
        device.write(Sentence("PRVNS", ("1", "15.0", "30", "SS_2.xtf", "00")).to_bytes())
        await until(got.event("status_resumed"), 5, "status_resumed")
        stats = session.statistics()
    statuses = got.readings(SidescanStatus)
    assert [s.recording for s in statuses] == [True, False, True]
    assert statuses[1].errors == ("disk_full",)
    # The no-status timer runs from the session's start: on a loaded machine it may
    # also fire once before the first status; look at what follows that status.
    first_t = statuses[0].t_mono_ns
    kinds = [e.kind for e in got.events if e.kind != "state" and e.t_mono_ns >= first_t]
    assert kinds == ["not_recording", "errors", "no_status", "status_resumed", "recording", "errors"]
    assert stats.unknown == 1 and stats.parsed == 4


async def test_readings_iterator_and_missing_device(tmp_path: Path) -> None:
    # Never plugged in: no exception, state disconnected, open failures counted.
    session = DepthSession(PortConfig(str(tmp_path / "nothing"), backoff_max_s=0.2))
    got = Collector(session)  # type: ignore[arg-type]
    async with session:
        await until(lambda: session.statistics().open_failures >= 3, 3, "retries")
        assert session.status.state is SessionState.DISCONNECTED
        assert "nothing" in session.status.message
    # one event for the outage, not one per retry
    assert [e.kind for e in got.events] == ["open_failed"]
    # The iterators end when the session closes.
    assert [r async for r in session.readings()] == []


def test_cli_sensors_json(device: FakeDevice, capsys: pytest.CaptureFixture[str]) -> None:
    # 150 pings = 300 readings (depth + temperature): more than the session's
    # queue_size (256), so a queue nobody reads would count drops.
    def feed() -> None:
        for i in range(150):
            try:
                device.write(ping(2.0 + i / 1000))
            except OSError:
                return
            time.sleep(0.005)

    writer = threading.Thread(target=feed, name="fake-sounder", daemon=True)
    writer.start()
    # The pings take ~1 s to write. 4 s were not enough for a CI run at a load of 9
    # (190 of the 300 readings read by then): 8 s leave a busy machine room to read them all.
    code = main(["sensors", "--depth", str(device.link), "--duration", "8", "--json"])
    writer.join(5)
    assert code == 0
    lines = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    assert lines[-1]["type"] == "statistics"
    stats = lines[-1]["depth"]
    depth = [x for x in lines if x["type"] == "depth"]
    assert len(depth) >= 5 and stats["readings"] >= len(depth)
    assert all(x["source"] == "DPT" and x["valid"] for x in depth)
    assert stats["duplicates"] >= len(depth) - 1
    assert stats["readings"] > 256 and stats["dropped"] == 0


async def test_loop_url_opens_and_goes_silent() -> None:
    session = DepthSession(PortConfig("loop://", silent_after_s=0.3))
    got = Collector(session)  # type: ignore[arg-type]
    async with session:
        await until(lambda: session.status.state is SessionState.SILENT, 5, "silent")
    assert [e.state for e in got.events] == [SessionState.CONNECTED, SessionState.SILENT]
    assert "no data" in got.events[-1].message


async def test_a_failing_listener_does_not_stop_the_driver(device: FakeDevice) -> None:
    session = DepthSession(port(device))

    def broken(item: object) -> None:
        raise BrokenPipeError("consumer gone")

    session.add_listener(broken)
    got = Collector(session)  # type: ignore[arg-type]
    async with session:
        await until(lambda: session.status.state is SessionState.CONNECTED, 3, "port open")
        device.write(ping(3.0) + ping(3.1))
        await until(lambda: len(got.readings(DepthReading)) == 2, 5, "readings despite listener")
        assert session.statistics().readings == 4  # two depth, two temperature


async def test_a_bug_in_a_handler_is_reported_in_the_status(device: FakeDevice) -> None:
    class Buggy(DepthSession):
        def handle(self, rx: object) -> None:
            raise ZeroDivisionError("bug")

    session = Buggy(port(device))
    async with session:
        await until(lambda: session.status.state is SessionState.CONNECTED, 3, "port open")
        device.write(ping(3.0))
        await until(lambda: session.status.state is SessionState.DISCONNECTED, 5, "failure status")
        assert "driver failed: ZeroDivisionError: bug" in session.status.message
    assert [r async for r in session.readings()] == []


@pytest.mark.filterwarnings("ignore::DeprecationWarning")  # inside pyserial 3.5's rfc2217
async def test_rfc2217_url() -> None:
    """A minimal RFC 2217 server (pyserial's PortManager over a loop:// port)."""
    import serial
    import serial.rfc2217

    server = socket.create_server(("127.0.0.1", 0))
    server.settimeout(5)
    host, port_no = server.getsockname()
    done = threading.Event()

    class Conn:
        def __init__(self, sock: socket.socket) -> None:
            self.sock, self.lock = sock, threading.Lock()

        def write(self, data: bytes) -> None:
            with self.lock:
                self.sock.sendall(data)

    def serve() -> None:
        sock, _ = server.accept()
        conn = Conn(sock)
        manager = serial.rfc2217.PortManager(serial.serial_for_url("loop://"), conn)
        sock.settimeout(0.05)
        sent = 0
        deadline = time.monotonic() + 5
        next_send = time.monotonic() + 0.2
        while not done.is_set() and time.monotonic() < deadline:
            try:
                data = sock.recv(1024)
                if not data:
                    break
                for _ in manager.filter(data):
                    pass  # bytes for the serial line: nothing to do with them here
            except TimeoutError:
                pass
            if time.monotonic() > next_send:  # until the client has one
                conn.write(b"".join(manager.escape(Dpt("SD", 7.0 + sent % 3, 0.5).to_bytes())))
                sent += 1
                next_send += 0.2
        sock.close()

    thread = threading.Thread(target=serve, name="fake-rfc2217", daemon=True)
    thread.start()
    session = DepthSession(PortConfig(f"rfc2217://{host}:{port_no}", baudrate=9600))
    got = Collector(session)  # type: ignore[arg-type]
    async with session:
        await until(lambda: len(got.readings(DepthReading)) >= 1, 5, "a reading over RFC 2217")
        done.set()
    thread.join(5)
    server.close()
    assert got.readings(DepthReading)[0].depth_m in (7.5, 8.5, 9.5)


async def test_second_reader_of_a_port_is_refused_not_fed_half_the_bytes(
    device: FakeDevice,
) -> None:
    first = DepthSession(port(device, silent_after_s=10))
    second = DepthSession(port(device, backoff_max_s=0.2))
    async with first:
        await until(lambda: first.status.state is SessionState.CONNECTED, 3, "first open")
        await second.start()
        await until(lambda: second.statistics().open_failures >= 2, 3, "second refused")
        assert second.status.state is SessionState.DISCONNECTED
        assert "lock" in second.status.message
        await second.close()


async def test_a_port_that_fails_at_once_is_not_reopened_in_a_tight_loop() -> None:
    server = socket.create_server(("127.0.0.1", 0))
    server.settimeout(0.1)
    host, port_no = server.getsockname()
    accepted = 0
    stop = threading.Event()

    def hang_up() -> None:
        nonlocal accepted
        while not stop.is_set():
            try:
                conn, _ = server.accept()
            except TimeoutError:
                continue
            accepted += 1
            conn.close()

    thread = threading.Thread(target=hang_up, name="fake-hang-up", daemon=True)
    thread.start()
    session = DepthSession(PortConfig(f"socket://{host}:{port_no}", backoff_max_s=0.8))
    async with session:
        await asyncio.sleep(1.6)
        stats = session.statistics()
    stop.set()
    thread.join(2)
    server.close()
    # backoff 0.1, 0.2, 0.4, 0.8 s: about five connections in 1.6 s, not hundreds
    assert 2 <= accepted <= 8
    assert stats.reconnects == accepted - 1


@pytest.mark.skipif(
    not os.environ.get("RIVERINE_SOUNDER_URL"),
    reason="set RIVERINE_SOUNDER_URL (and RIVERINE_SOUNDER_BAUD) to test a real sounder",
)
async def test_real_sounder_gives_valid_readings() -> None:
    """The same checks against hardware: e.g. RIVERINE_SOUNDER_URL=/dev/serial/by-id/..."""
    url = os.environ["RIVERINE_SOUNDER_URL"]
    baud = int(os.environ.get("RIVERINE_SOUNDER_BAUD", "4800"))
    session = DepthSession(PortConfig(url, baudrate=baud))
    got = Collector(session)  # type: ignore[arg-type]
    async with session:
        await until(lambda: any(r.valid for r in got.readings(DepthReading)), 10, "a valid reading")
        stats = session.statistics()
    assert stats.parsed > 0 and session.status.state is not SessionState.DISCONNECTED


@pytest.mark.parametrize("seed", [1, 2])
async def test_lossy_line_split_dropped_and_paused(device: FakeDevice, seed: int) -> None:
    """A noisy line (seeded): random chunking, pauses and lost bytes. Exactly the
    sentences that arrive intact (body, checksum and a terminator byte) come out."""
    import random

    rng = random.Random(seed)
    session = DepthSession(port(device, silent_after_s=5), DepthConfig(max_depth_m=1000))
    got = Collector(session)  # type: ignore[arg-type]
    expected: list[str] = []
    wire = bytearray()
    for i in range(300):
        sentence = Dpt("SD", round(1 + i / 100, 2), 0.5).to_bytes()
        keep = [rng.random() > 0.004 for _ in sentence]
        if all(keep[:-2]) and any(keep[-2:]):  # body intact, CR or LF arrived
            expected.append(sentence[:-2].decode())
        wire += bytes(b for b, k in zip(sentence, keep, strict=True) if k)
    async with session:
        await until(lambda: session.status.state is SessionState.CONNECTED, 3, "port open")
        pos = 0
        while pos < len(wire):
            n = rng.randint(1, 64)
            device.write(bytes(wire[pos : pos + n]))
            pos += n
            if rng.random() < 0.05:
                await asyncio.sleep(rng.random() * 0.005)
        device.write(b"\r\n")
        await until(lambda: session.statistics().bytes_received == len(wire) + 2, 10, "all bytes")
        await asyncio.sleep(0.05)
        stats = session.statistics()
    assert 250 < len(expected) < 300  # the line did lose sentences
    assert [r.sentence for r in got.readings(DepthReading)] == expected
    assert stats.parsed == len(expected)


def test_cli_bad_baud_rates_exit_2_naming_the_value(capsys: pytest.CaptureFixture[str]) -> None:
    for argv in (["--baud", "0"], ["--sidescan", "loop://", "--sidescan-baud", "0"]):
        assert main(["sensors", "--depth", "loop://", "--duration", "0.1", *argv]) == 2
        assert "baudrate: expected 50..4000000, got 0" in capsys.readouterr().err


@pytest.mark.timeout(90)
async def test_close_while_the_sounder_streams_never_hangs(device: FakeDevice) -> None:
    """``systemctl stop`` while the sounder talks: every close of the session returns.

    Python 3.11's ``asyncio.wait_for`` swallows a cancellation that arrives as the
    awaited thing completes; the session's pump waited that way for the reader
    thread's next batch, so a close during a stream of sentences could leave it
    pumping for ever (a daemon that logged "stopped" and never exited, in 2 of 3
    demo runs on a loaded machine). Here the sounder streams as fast as the pty
    takes it and the session is opened and closed over and over."""
    stop = threading.Event()

    def stream() -> None:
        burst = ping(3.0) * 4
        while not stop.is_set():
            try:
                device.write(burst)
            except OSError:
                return
            time.sleep(0.0003)

    writer = threading.Thread(target=stream, daemon=True)
    writer.start()
    hung = 0
    try:
        for _ in range(40):
            session = DepthSession(port(device, silent_after_s=5.0))
            got = Collector(session)  # type: ignore[arg-type]
            await session.start()
            await until(lambda got=got: len(got.readings(DepthReading)) > 2, 10, "readings")
            closing = asyncio.ensure_future(session.close())
            done, _ = await asyncio.wait({closing}, timeout=10.0)  # a hang detector, not a budget
            if not done:
                hung += 1
                break
    finally:
        stop.set()
        writer.join(5)
    assert hung == 0, "a session kept pumping after close() (its cancellation was lost)"
