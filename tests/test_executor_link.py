"""Vehicle link pieces that need no vehicle: decoding, streams, the event bus, the proxy."""

from __future__ import annotations

import asyncio
import contextlib
import json
import socket
import struct
import time
from pathlib import Path

import pytest
from support.proxy import LinkProxy

from onboard.executor.events import EventBus, EventKind, make_event
from onboard.vehicle import telemetry as tm
from onboard.vehicle.broadcast import Broadcast
from onboard.vehicle.errors import LinkConfigError, LinkTimeout
from onboard.vehicle.link import LinkConfig
from onboard.vehicle.modes import RoverMode, mode_name, parse_mode


def test_decode_messages_as_mavlink_direct_delivers_them() -> None:
    # fields_json as mavsdk 4.1's mavlink_direct hands it over (seen on the wire).
    hb = tm.decode_heartbeat(
        {"message_id": 0, "autopilot": 3, "base_mode": 129, "custom_mode": 5, "system_status": 4, "type": 11}, 7
    )
    assert hb.armed and hb.custom_mode == 5 and hb.mode == "LOITER" and hb.t_mono_ns == 7
    pos = tm.decode_position(
        {"alt": 100000, "hdg": 9000, "lat": 494000000, "lon": 87000000, "relative_alt": -30,
         "time_boot_ms": 401, "vx": 300, "vy": -400, "vz": 0}, 1
    )
    assert pos.lat_deg == pytest.approx(49.4) and pos.lon_deg == pytest.approx(8.7)
    assert pos.sog_mps == pytest.approx(5.0) and pos.heading_deg == pytest.approx(90.0)
    assert pos.relative_alt_m == pytest.approx(-0.03) and pos.time_boot_ms == 401
    assert tm.decode_position({"hdg": 65535}, 0).heading_deg is None
    gps = tm.decode_gps({"fix_type": 3, "satellites_visible": 12, "eph": 121}, 0)
    assert gps.has_3d_fix and gps.satellites == 12 and gps.hdop == pytest.approx(1.21)
    assert not tm.decode_gps({"fix_type": 2, "satellites_visible": 255, "eph": 65535}, 0).has_3d_fix
    bat = tm.decode_battery({"voltage_battery": 12600, "current_battery": -1, "battery_remaining": 87}, 0)
    assert bat.voltage_v == pytest.approx(12.6) and bat.current_a is None and bat.remaining_pct == 87
    mc = tm.decode_mission_current({"seq": 4, "total": 14, "mission_state": 3}, 0)
    assert (mc.seq, mc.total, mc.mission_state) == (4, 14, 3)
    assert tm.decode_statustext({"severity": 6, "text": "Mission: 1 WP\x00\x00"}, 0).text == "Mission: 1 WP"
    st = tm.decode_system_time({"time_unix_usec": 1765674000000000, "time_boot_ms": 90210}, 3)
    assert (st.time_unix_usec, st.time_boot_ms, st.t_mono_ns) == (1765674000000000, 90210, 3)


def test_modes() -> None:
    assert parse_mode("loiter") is RoverMode.LOITER and int(RoverMode.AUTO) == 10
    assert mode_name(12) == "SMART_RTL" and mode_name(99) == "MODE_99" and mode_name(None) == "UNKNOWN"
    with pytest.raises(ValueError, match="unknown Rover mode 'drift'"):
        parse_mode("drift")


def test_link_config_rejects_urls_mavsdk_cannot_open() -> None:
    with pytest.raises(LinkConfigError, match="'/dev/ttyAMA0'"):
        LinkConfig(url="/dev/ttyAMA0")
    assert LinkConfig(url="serial:///dev/ttyAMA0:921600").url.startswith("serial://")


async def test_broadcast_fans_out_and_drops_oldest_for_slow_subscribers() -> None:
    b: Broadcast[int] = Broadcast("n", maxlen=4)
    got_fast: list[int] = []

    async def fast() -> None:
        async for v in b.stream():
            got_fast.append(v)
            if v == 9:
                return

    slow = b.stream()
    first = asyncio.ensure_future(slow.__anext__())
    task = asyncio.create_task(fast())
    await asyncio.sleep(0)
    for i in range(10):
        b.publish(i)
        await asyncio.sleep(0)
    await task
    assert got_fast == list(range(10))
    assert await first == 0
    # The slow subscriber kept only the newest 4 after its first value; the rest were counted.
    rest = [await slow.__anext__() for _ in range(4)]
    assert rest == [6, 7, 8, 9]
    assert b.dropped >= 5
    await slow.aclose()
    assert b.latest == 9


async def test_broadcast_next_has_a_deadline_naming_what_it_awaited() -> None:
    b: Broadcast[int] = Broadcast("n")
    with pytest.raises(LinkTimeout, match="timeout waiting for an even number after 0.05 s"):
        await b.next(lambda v: v % 2 == 0, 0.05, "an even number")
    b.publish(3)
    asyncio.get_running_loop().call_later(0.01, b.publish, 4)
    assert await b.next(lambda v: v % 2 == 0, 1.0, "an even number") == 4


async def test_event_bus_never_blocks_and_counts_drops() -> None:
    bus = EventBus()
    q = bus.subscribe(maxsize=3)
    seen: list[str] = []
    bus.add_callback(lambda e: seen.append(e.kind.value))

    def broken(_: object) -> None:
        raise RuntimeError("consumer bug")

    bus.add_callback(broken)
    for i in range(5):
        bus.publish(make_event(EventKind.ITEM_REACHED, f"reached item {i}", index=i))
    assert bus.dropped == 2
    assert [q.get_nowait().data["index"] for _ in range(3)] == [2, 3, 4]
    assert seen == ["item_reached"] * 5
    d = bus.history[-1].to_dict()
    assert d["kind"] == "item_reached" and d["data"] == {"index": 4} and d["t_utc_ns"] > 0


async def _echo_server() -> tuple[asyncio.Server, int]:
    async def echo(r: asyncio.StreamReader, w: asyncio.StreamWriter) -> None:
        while data := await r.read(4096):
            w.write(data)
            await w.drain()
        w.close()

    srv = await asyncio.start_server(echo, "127.0.0.1", 0)
    return srv, srv.sockets[0].getsockname()[1]


async def test_proxy_throttles_to_the_baud_rate_and_cuts_the_link() -> None:
    srv, port = await _echo_server()
    async with LinkProxy("127.0.0.1", port, baud=57600) as proxy:
        r, w = await asyncio.open_connection("127.0.0.1", proxy.port)
        payload = bytes(range(256)) * 12  # 3,072 bytes each way
        t0 = time.monotonic()
        w.write(payload)
        got = await asyncio.wait_for(r.readexactly(len(payload)), 10)
        dt = time.monotonic() - t0
        assert got == payload
        # 3,072 bytes at 5,760 B/s = 0.53 s one way: it can only be slower than that
        # (a busy machine delays it more; the wait_for above bounds it).
        one_way = len(payload) / 5760
        assert dt > 0.95 * one_way, f"{dt:.2f} s: not throttled to 57600 baud"
        proxy.cut(0.3)
        w.write(b"lost in the cut")
        await w.drain()
        await asyncio.sleep(0.4)
        w.write(b"after")
        assert await asyncio.wait_for(r.readexactly(5), 5) == b"after"
        assert proxy.dropped_bytes >= len(b"lost in the cut")
        w.close()
    await asyncio.sleep(0.05)  # let the echo handler see EOF before the server goes
    srv.close()
    await srv.wait_closed()


async def test_proxy_a_killed_client_frees_the_autopilot_for_the_next() -> None:
    # Like ArduPilot SITL's SERIAL0: one client at a time; the next is served only
    # once the previous connection is closed.
    served: list[int] = []
    free = asyncio.Lock()

    async def one_at_a_time(r: asyncio.StreamReader, w: asyncio.StreamWriter) -> None:
        async with free:
            served.append(len(served) + 1)
            w.write(b"t" * 65536)  # telemetry the client never reads
            with contextlib.suppress(ConnectionError):
                await w.drain()
                while await r.read(4096):
                    pass
            w.close()

    srv = await asyncio.start_server(one_at_a_time, "127.0.0.1", 0)
    async with LinkProxy("127.0.0.1", srv.sockets[0].getsockname()[1]) as proxy:
        first = socket.create_connection(("127.0.0.1", proxy.port))
        first.sendall(b"hello")
        await asyncio.sleep(0.3)  # telemetry arrives, unread
        # A SIGKILLed process with unread data: the kernel resets the connection (RST).
        first.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
        first.close()
        r, w = await asyncio.open_connection("127.0.0.1", proxy.port)
        assert (await asyncio.wait_for(r.readexactly(4), 10)) == b"tttt", "the next client is served"
        assert served == [1, 2]
        w.close()
    srv.close()
    await srv.wait_closed()


@pytest.mark.timeout(120)
async def test_a_link_timeout_during_a_transfer_is_retried_and_reported_as_itself(tmp_path: Path) -> None:
    """``LinkTimeout`` is a ``TimeoutError``: the executor's transfer, which turns its own
    deadline into "no answer within", must still report the link's own words. The in-process
    rig's upload is replaced by one that times out (a fault injection: the real links wrap
    their timeouts before they get here)."""
    from executor_config import executor_config
    from executor_plans import demo_reach_plan
    from inproc_link import InProcLink, make_sim

    from onboard.cli.demo import DEMO_MAP
    from onboard.executor import MissionExecutor, UploadFailed
    from onboard.executor.executor import TRANSFER_ATTEMPTS

    props = json.loads(DEMO_MAP.read_text())["features"][0]["properties"]
    rig = InProcLink(make_sim(DEMO_MAP, tuple(props["start_lonlat"])))
    calls = 0

    async def times_out(*_: object, **__: object) -> None:
        nonlocal calls
        calls += 1
        raise LinkTimeout("timeout waiting for MISSION_ACK after 5 s")

    rig.upload_mission = times_out  # type: ignore[method-assign]
    plan = tmp_path / "reach.plan"
    plan.write_text(json.dumps(demo_reach_plan()))
    async with rig.running():
        ex = MissionExecutor(rig, executor_config(tmp_path / "data"), clock=rig.now)
        with pytest.raises(UploadFailed, match="timeout waiting for MISSION_ACK after 5 s"):
            await ex.load(plan)
    assert calls == TRANSFER_ATTEMPTS and issubclass(LinkTimeout, TimeoutError)
