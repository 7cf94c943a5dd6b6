"""The autopilot over a UART: the link's own relay, and the states a serial line has.

Real parts: the simulator serving MAVLink on a real pty (``--listen serial://``), real
MAVSDK through the link's UART relay, the daemon's own ``riverine status``. A serial
line has no connection to close, so what is tested is what the crew sees: a pulled
cable (the pty closed), a line gone quiet, and a wrong baud rate each named in the link
state within 3 s, and the link back by itself when the cable is.
"""

from __future__ import annotations

import asyncio
import json
import random
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from onboard.cli.demo import DEMO_MAP, write_config
from onboard.sim.launcher import SimProcess
from onboard.vehicle.errors import LinkTimeout
from onboard.vehicle.link import LinkConfig, LinkState, VehicleLink
from onboard.vehicle.uart import FrameCounter, parse_serial_url

MAP = Path(__file__).parent / "data" / "rhine_ketsch_mannheim_de.geojson"
BAUD = 921600
#: The acceptance: a named state within this long of the fault (the daemon's own clock).
NAMED_WITHIN_S = 3.0


def test_serial_urls_name_the_device_and_the_speed() -> None:
    assert parse_serial_url("serial:///dev/ttyAMA0:921600") == ("/dev/ttyAMA0", 921600)
    assert parse_serial_url("serial:///dev/ttyUSB0") == ("/dev/ttyUSB0", 57600)


def test_frame_counter_tells_mavlink_from_line_noise() -> None:
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    frames = b"".join(
        m.pack(mav) for _ in range(50) for m in (
            mavlink.MAVLink_heartbeat_message(11, 3, 0, 0, 4, 3),
            mavlink.MAVLink_global_position_int_message(1000, 490_000_000, 85_000_000, 0, 0, 1, 2, 3, 0),
            mavlink.MAVLink_statustext_message(6, b"hello", 0, 0)))
    fc = FrameCounter()
    for i in range(0, len(frames), 37):  # arriving in pieces, as a UART delivers them
        fc.feed(frames[i:i + 37])
    assert fc.junk == 0 and fc.framed > 0.95 * len(frames)
    noise = random.Random(1).randbytes(20_000)
    fc = FrameCounter()
    fc.feed(noise)
    assert fc.framed < 0.05 * len(noise), (fc.framed, fc.junk)


@pytest.fixture
def uart_sim(tmp_path: Path) -> Iterator[tuple[SimProcess, str]]:
    url = f"serial://{tmp_path}/autopilot:{BAUD}"
    with SimProcess.start(MAP, speedup=5.0, workdir=tmp_path / "sim", listen=[url]) as sim:
        yield sim, url


async def _named(link: VehicleLink, state: str, after_ns: int, timeout_s: float = 30.0) -> LinkState:
    """The first link state named ``state`` published after ``after_ns`` (generous deadline
    for a busy machine; the 3 s acceptance is checked on the published stamp)."""
    return await link.link_state.next(
        lambda ls: ls.state == state and ls.t_mono_ns >= after_ns, timeout_s, f"link state {state}")


@pytest.mark.slow
@pytest.mark.timeout(150)
async def test_pulled_uart_quiet_line_and_wrong_baud_are_named_and_heal(
        uart_sim: tuple[SimProcess, str]) -> None:
    sim, url = uart_sim
    cfg = LinkConfig(url=url, connect_timeout_s=30.0, heartbeat_timeout_s=3.0)
    async with VehicleLink(cfg) as link:
        assert link.mavsdk_url.startswith("tcpout://127.0.0.1:"), "MAVSDK must not own the UART"
        assert link.link_status()["state"] == "up"

        # The cable pulled for 4 s (wall): the pty is closed and its path goes.
        t0 = time.monotonic_ns()
        assert (await sim.acontrol("uart_hangup", wall_seconds=4.0))["ok"]
        gone = await _named(link, "uart-gone", t0)
        assert (gone.t_mono_ns - t0) / 1e9 <= NAMED_WITHIN_S
        assert not link.connected
        assert link.link_status()["state"] == "uart-gone"
        up = await _named(link, "up", gone.t_mono_ns, timeout_s=60.0)  # back by itself
        assert link.connected and link.link_status()["state"] == "up"
        n = link.position.count
        await link.position.next(lambda _: link.position.count > n + 2, 30.0, "positions again")

        # The line goes quiet with the device still there (a cable off a fixed UART).
        t0 = time.monotonic_ns()
        assert (await sim.acontrol("link_drop", wall_seconds=5.0))["ok"]
        quiet = await _named(link, "uart-silent", t0)
        assert (quiet.t_mono_ns - t0) / 1e9 <= NAMED_WITHIN_S
        assert "no bytes" in quiet.reason
        up = await _named(link, "up", quiet.t_mono_ns, timeout_s=60.0)

        # The autopilot's port set to another speed: bytes, but not MAVLink.
        t0 = time.monotonic_ns()
        assert (await sim.acontrol("uart_baud", baud=57600))["ok"]
        noise = await _named(link, "uart-not-mavlink", t0)
        assert (noise.t_mono_ns - t0) / 1e9 <= NAMED_WITHIN_S
        assert "wrong baud rate" in noise.reason
        assert (await sim.acontrol("uart_baud", baud=BAUD))["ok"]
        up = await _named(link, "up", noise.t_mono_ns, timeout_s=60.0)
        assert up.connected
        # A command still goes through the relay both ways after all that.
        await link.request_rates()


@pytest.mark.slow
@pytest.mark.timeout(90)
async def test_a_wrong_baud_rate_in_the_url_is_named_at_connect(uart_sim: tuple[SimProcess, str]) -> None:
    _, url = uart_sim
    wrong = url.replace(f":{BAUD}", ":57600")
    link = VehicleLink(LinkConfig(url=wrong, connect_timeout_s=8.0))
    seen: list[LinkState] = []

    async def watch() -> None:
        async for ls in link.link_state.stream():
            seen.append(ls)

    task = asyncio.create_task(watch())
    try:
        with pytest.raises(LinkTimeout, match="uart-not-mavlink.*wrong baud rate"):
            await link.connect()
    finally:
        task.cancel()
    assert [ls.state for ls in seen] == ["uart-not-mavlink"]
    assert link.link_status()["state"] != "up"


# -- the daemon's own status ---------------------------------------------------------

RIVERINE = [sys.executable, "-m", "onboard.cli"]


def _status(sock: Path) -> dict[str, Any]:
    out = subprocess.run([*RIVERINE, "status", "--json", "--socket", str(sock)],
                         capture_output=True, text=True, timeout=60, check=False)
    assert out.returncode == 0, out.stderr
    return dict(json.loads(out.stdout))


def _wait_link(sock: Path, state: str, timeout_s: float = 60.0) -> dict[str, Any]:
    deadline = time.monotonic() + timeout_s
    while True:
        st = _status(sock)
        link = (st.get("vehicle") or {}).get("link") or {}
        if link.get("state") == state:
            return dict(link)
        assert time.monotonic() < deadline, f"no link state {state} in status: {link}"
        time.sleep(0.2)


@pytest.mark.slow
@pytest.mark.timeout(180)
def test_riverine_status_names_a_pulled_uart_and_a_wrong_baud_and_recovers(tmp_path: Path) -> None:
    props = json.loads(DEMO_MAP.read_text())["features"][0]["properties"]
    url = f"serial://{tmp_path}/ttyAMA0:{BAUD}"
    with SimProcess.start(DEMO_MAP, speedup=5.0, workdir=tmp_path / "sim", listen=[url],
                          home=tuple(props["start_lonlat"])) as sim:
        cfg = tmp_path / "riverine.toml"
        sock = tmp_path / "control.sock"
        write_config(cfg, vehicle_url=url, depth=sim.depth_path, sidescan=sim.sidescan_path,
                     data_dir=tmp_path / "data", socket_path=sock)
        log = (tmp_path / "daemon.log").open("ab")
        proc = subprocess.Popen([*RIVERINE, "daemon", "--config", str(cfg)], stdout=log,
                                stderr=subprocess.STDOUT)
        try:
            deadline = time.monotonic() + 60
            while not sock.exists():
                assert proc.poll() is None, (tmp_path / "daemon.log").read_text()[-3000:]
                assert time.monotonic() < deadline, "the daemon did not open its socket"
                time.sleep(0.2)
            up = _wait_link(sock, "up")
            assert up["uart"]["device"] == f"{tmp_path}/ttyAMA0" and up["uart"]["baud"] == BAUD

            t0 = time.monotonic_ns()
            assert sim.control("uart_hangup", wall_seconds=4.0)["ok"]
            gone = _wait_link(sock, "uart-gone")
            assert (gone["since_mono_ns"] - t0) / 1e9 <= NAMED_WITHIN_S, gone
            text = subprocess.run([*RIVERINE, "status", "--socket", str(sock)], capture_output=True,
                                  text=True, timeout=60, check=False).stdout
            assert "uart-gone" in text, text  # the crew's view names it too
            _wait_link(sock, "up")

            t0 = time.monotonic_ns()
            assert sim.control("uart_baud", baud=115200)["ok"]
            noise = _wait_link(sock, "uart-not-mavlink")
            assert (noise["since_mono_ns"] - t0) / 1e9 <= NAMED_WITHIN_S, noise
            assert sim.control("uart_baud", baud=BAUD)["ok"]
            _wait_link(sock, "up")
            assert _status(sock)["vehicle"]["connected"]
        finally:
            proc.terminate()
            try:
                proc.wait(30)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
            log.close()


@pytest.mark.slow
@pytest.mark.timeout(90)
async def test_a_second_link_on_the_same_uart_is_told_it_is_busy_and_the_first_flies_on(
        uart_sim: tuple[SimProcess, str]) -> None:
    _, url = uart_sim
    async with VehicleLink(LinkConfig(url=url, connect_timeout_s=30.0)) as first:
        second = VehicleLink(LinkConfig(url=url, connect_timeout_s=5.0))
        with pytest.raises(LinkTimeout, match="uart-busy.*held by another process"):
            await second.connect()
        n = first.position.count
        await first.position.next(lambda _: first.position.count > n + 3, 30.0, "positions")
        assert first.connected and first.link_status()["state"] == "up"
