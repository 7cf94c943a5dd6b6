"""Ready means the autopilot says ready; uploads during its boot wait for it.

Against the simulator calibrated on Rover SITL 4.7 (its boot: uploads refused with
"Only 0 items are supported" for the first moment, the EKF in constant-position
mode until it uses GPS), at 1x so the boot is seen through a real MAVSDK connection.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from onboard.sim.launcher import SimProcess
from onboard.vehicle import telemetry as tm
from onboard.vehicle.commands import RawItem
from onboard.vehicle.errors import MissionTransferError
from onboard.vehicle.link import LinkConfig, VehicleLink
from onboard.vehicle.readiness import READY, assess

MAP = Path(__file__).parent / "data" / "rhine_ketsch_mannheim_de.geojson"
NOW = 100 * 10**9


def _items(home: tuple[float, float]) -> list[RawItem]:
    lon, lat = home
    return [RawItem(k, 0 if k == 0 else 6, 16, int(k == 0), 1, 0, 0, 0, 0, int(lat * 1e7), int((lon + k * 1e-4) * 1e7), 0.0)
            for k in range(4)]


def test_a_fix_is_not_readiness_the_ekf_and_prearm_checks_are() -> None:
    ok_ekf, const_pos = tm.EkfStatus(NOW, 0x33F), tm.EkfStatus(NOW, 0xA7)
    healthy, failing = tm.Health(NOW, True), tm.Health(NOW, False)
    assert assess(connected=True, ekf=ok_ekf, health=healthy, prearm_text=None, now_mono_ns=NOW).reason == READY
    r = assess(connected=True, ekf=const_pos, health=healthy, prearm_text=None, now_mono_ns=NOW)
    assert not r.ready and "no position estimate" in r.reason and "0xa7" in r.reason
    said = tm.StatusText(NOW - 10**9, 2, "PreArm: Battery 1 below minimum arming voltage")
    r = assess(connected=True, ekf=ok_ekf, health=failing, prearm_text=said, now_mono_ns=NOW)
    assert not r.ready and r.reason == said.text  # the autopilot's own words
    stale = tm.StatusText(NOW - 120 * 10**9, 2, "PreArm: old news")
    r = assess(connected=True, ekf=ok_ekf, health=failing, prearm_text=stale, now_mono_ns=NOW)
    assert r.reason == "autopilot pre-arm checks failing"
    assert not assess(connected=False, ekf=ok_ekf, health=healthy, prearm_text=None, now_mono_ns=NOW).ready
    assert not assess(connected=True, ekf=None, health=healthy, prearm_text=None, now_mono_ns=NOW).ready


@pytest.mark.slow
@pytest.mark.timeout(90)
async def test_an_upload_during_the_autopilots_boot_waits_for_it_then_goes_through() -> None:
    async with SimProcess.astart(MAP, speedup=1.0) as sim:
        async with VehicleLink(LinkConfig(url=sim.mavsdk_url, heartbeat_timeout_s=15.0, rates_hz={})) as link:
            assert not link.readiness().ready  # booting: no EKF position yet
            await link.upload_mission(_items(sim.home))
            assert link.storage_not_ready_mono_ns is not None, "the first attempt was refused"
            got = await link.download_mission()
            assert len(got) == 4


@pytest.mark.slow
@pytest.mark.timeout(90)
async def test_an_upload_refused_past_the_boot_deadline_says_the_autopilot_is_still_starting() -> None:
    # Storage stays down for 120 s: the refusal must be seen however long a loaded machine
    # takes to start the simulator and connect (with the default 3 s it sometimes was not).
    async with SimProcess.astart(MAP, speedup=1.0, extra_args=["--storage-delay", "120"]) as sim:
        cfg = LinkConfig(url=sim.mavsdk_url, heartbeat_timeout_s=60.0, boot_upload_wait_s=0.5, rates_hz={})
        async with VehicleLink(cfg) as link:
            with pytest.raises(MissionTransferError, match="the autopilot is still starting") as info:
                await link.upload_mission(_items(sim.home))
            assert "Only 0 items are supported" in str(info.value)
