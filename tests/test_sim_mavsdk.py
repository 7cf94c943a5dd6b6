"""Acceptance: mavsdk.asyncio flies a 200-waypoint mission on the simulated boat.

One suite, two backends (conftest.py): the simulator, and a real ArduPilot Rover SITL
(a fresh one from ../shared/sitl, or the one at RIVERINE_SITL_URL). The wall-time
budget follows the backend's real speed.
"""

from __future__ import annotations

import asyncio
import logging
import math
import os
import time
from pathlib import Path

import pytest

mavsdk_asyncio = pytest.importorskip("mavsdk.asyncio")

from mavsdk.asyncio import ComponentType, Configuration, Mavsdk  # noqa: E402
from mavsdk.asyncio.plugins.action.action import ActionAsync  # noqa: E402
from mavsdk.asyncio.plugins.mission_raw.mission_raw import MissionRawAsync, MissionRawError  # noqa: E402
from mavsdk.asyncio.plugins.param.param import ParamAsync  # noqa: E402
from mavsdk.asyncio.plugins.telemetry.telemetry import TelemetryAsync  # noqa: E402
from mavsdk.autopilot import Autopilot  # noqa: E402
from mavsdk.plugins.mission_raw import MissionItem  # noqa: E402
from mavsdk.plugins.telemetry import FlightMode  # noqa: E402
from support.backends import backend  # noqa: E402
from support.missiongen import open_water_survey, river_survey  # noqa: E402

from onboard.sim.river import River  # noqa: E402

MAP = Path(__file__).parent / "data" / "rhine_ketsch_mannheim_de.geojson"
N_WAYPOINTS = 200
SPEEDUP = 50
pytestmark = pytest.mark.sitl


async def _until(agen, pred, timeout_s: float, what: str):  # type: ignore[no-untyped-def]
    async def scan():  # type: ignore[no-untyped-def]
        async for v in agen:
            if pred(v):
                return v
        return None

    try:
        return await asyncio.wait_for(scan(), timeout_s)
    except TimeoutError as err:
        raise AssertionError(f"timed out after {timeout_s} s waiting for {what}") from err


def _waypoints(at_sim_home: bool, home_lat: float, home_lon: float) -> list[tuple[float, float]]:
    if at_sim_home:  # the simulator, or a SITL started here at the simulator's home
        return river_survey(River.load(MAP), N_WAYPOINTS)
    return open_water_survey(home_lat, home_lon, N_WAYPOINTS)


TEST_CAP_S = 240
#: Transfer results worth another try, as the executor's own transfers retry every failed
#: one (executor._transfer): a transfer that timed out on a loaded machine; a SITL whose
#: mission storage is not up yet (it refuses with TOO_MANY_MISSION_ITEMS while it boots);
#: and INVALID_SEQUENCE. ArduPilot re-sends its MISSION_REQUEST when no item came within
#: 1 s of its own clock (MissionItemProtocol::update), which in a SITL is the sped-up clock:
#: at 50x, 20 ms of wall time. On a loaded machine MAVSDK answers both requests, ArduPilot
#: ACKs the duplicate item as MAV_MISSION_INVALID_SEQUENCE and carries on, and MAVSDK 4.1
#: ends the upload with that result (here 1 run in 2-6 beside two CPU burners; once in CI
#: with nothing else running). A real autopilot at 1x waits a real second. The mission is
#: then uploaded, read back item by item and flown, as before.
RETRY_TRANSFER = ("TIMEOUT", "TOO_MANY_MISSION_ITEMS", "INVALID_SEQUENCE")
TRANSFER_ATTEMPTS = 3


async def _transfer(op, what: str):  # type: ignore[no-untyped-def]
    for attempt in range(1, TRANSFER_ATTEMPTS + 1):
        try:
            return await op()
        except MissionRawError as err:
            if err.result.name not in RETRY_TRANSFER or attempt == TRANSFER_ATTEMPTS:
                raise AssertionError(f"{what} failed (attempt {attempt} of {TRANSFER_ATTEMPTS}): "
                                     f"{err.result.name}") from err
            logging.getLogger(__name__).warning("%s: %s (attempt %d of %d), retrying", what,
                                                err.result.name, attempt, TRANSFER_ATTEMPTS)
            await asyncio.sleep(1.0 * attempt)
    raise AssertionError("unreachable")


@pytest.mark.timeout(TEST_CAP_S)
async def test_mavsdk_flies_200_item_mission_to_completion(riverine_backend: str) -> None:
    t_start = time.monotonic()
    async with backend(MAP, kind=riverine_backend, speedup=SPEEDUP) as be:
        # The flight takes up to ~1,500 s of the backend's time (30 s at 50x), but a SITL on a loaded machine
        # runs slower than the speed-up it measured at boot (59 s were not enough once in
        # CI): completion may take what is left of the test's cap.
        wall_budget_s = float(os.environ.get("RIVERINE_SITL_TIMEOUT", "0")) or TEST_CAP_S - 20
        cfg = Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER)
        async with Mavsdk(cfg) as mav:
            await mav.add_any_connection(be.mavsdk_url)
            system = await mav.first_autopilot(timeout_s=15.0)
            assert system is not None, f"no autopilot on {be.mavsdk_url}"
            assert await system.autopilot_type() == Autopilot.ARDUPILOT
            tel, act, mission, param = (TelemetryAsync(system), ActionAsync(system),
                                        MissionRawAsync(system), ParamAsync(system))

            await _until(tel.subscribe_health(), lambda h: h.is_global_position_ok and h.is_home_position_ok,
                         30.0, "global position and home")
            home = await tel.home()
            gps = await _until(tel.subscribe_gps_info(), lambda g: g.num_satellites >= 6, 10.0, "a GPS fix")
            assert gps.num_satellites >= 6
            battery = await tel.battery()
            assert 0.5 < battery.remaining_percent <= 100.0
            if be.is_sim:
                assert await tel.flight_mode() == FlightMode.MANUAL  # Rover boots in MANUAL
                lon0, lat0 = be.sim.home  # type: ignore[union-attr]
                assert abs(home.latitude_deg - lat0) < 1e-4 and abs(home.longitude_deg - lon0) < 1e-4

            await param.set_param_float("WP_SPEED", 4.0)
            assert await param.get_param_float("WP_SPEED") == pytest.approx(4.0)

            wps = _waypoints(be.is_sim or be.sitl is not None, home.latitude_deg, home.longitude_deg)
            items = [MissionItem(0, 0, 16, 1, 1, 0.0, 0.0, 0.0, 0.0,
                                 int(home.latitude_deg * 1e7), int(home.longitude_deg * 1e7), 0.0, 0)]
            for k, (lat, lon) in enumerate(wps, start=1):
                items.append(MissionItem(k, 6, 16, 0, 1, 0.0, 0.0, 0.0, 0.0,
                                         int(round(lat * 1e7)), int(round(lon * 1e7)), 0.0, 0))
            await _transfer(lambda: mission.upload_mission(items), "mission upload")
            back = await _transfer(mission.download_mission, "mission download")
            assert len(back) == N_WAYPOINTS + 1
            assert [(it.x, it.y) for it in back[1:]] == [(it.x, it.y) for it in items[1:]]

            texts: list[str] = []

            async def collect() -> None:
                async for st in tel.subscribe_status_text():
                    texts.append(st.text)

            collector = asyncio.create_task(collect(), name="statustext-collector")
            try:
                await act.hold()
                if await tel.armed():  # a SITL the user started, left armed by an earlier test
                    await act.disarm()
                await act.arm()
                await mission.start_mission()
                # A Rover SITL that opens its DataFlash log at arming can undo the arm at once on a
                # busy machine (see support.sitl.BOOT_PARAMS): say so rather than time out below.
                try:
                    await _until(tel.subscribe_armed(), bool, 30.0, "the boat armed")
                except AssertionError as err:
                    raise AssertionError(f"{err}: the autopilot undid the accepted arm; texts {texts}") from None
                seen: list[int] = []

                def done(p) -> bool:  # type: ignore[no-untyped-def]
                    seen.append(p.current)
                    return p.total > 0 and p.current == p.total

                left = wall_budget_s - (time.monotonic() - t_start)
                await _until(mission.subscribe_mission_progress(), done, left, "mission completion")
                # MAVSDK counts item 0: total = items + 1.
                assert max(seen) == N_WAYPOINTS + 1
                assert sorted(set(seen)) == sorted(seen[i] for i in range(len(seen))
                                                   if i == 0 or seen[i] != seen[i - 1])
                # Rover stays in AUTO, holding position, when the mission is complete.
                await asyncio.sleep(0.3)
                assert await tel.flight_mode() == FlightMode.MISSION
                pos = await tel.position()
                lat_end, lon_end = wps[-1]
                d = math.hypot((pos.latitude_deg - lat_end) * 111_320,
                               (pos.longitude_deg - lon_end) * 111_320 * math.cos(math.radians(lat_end)))
                assert d < 10.0, f"boat {d:.1f} m from the last waypoint after completion"
                await act.disarm()
            finally:
                collector.cancel()
            assert "Mission Complete" in texts
            assert "Throttle armed" in texts
