"""Wiring the recorder into the daemon: adapters from what the drivers, the link
and the executor publish to what :mod:`onboard.recorder` accepts, and the run
life cycle (the executor's events mark a run's boundaries: ``open`` on a start or a
re-attach to a run in progress, ``close`` on completion or abort; SIGTERM finishes
the file). Events carry the executor's own kinds (:mod:`onboard.common.event_kinds`).

The adapters are plain functions, so the mapping is tested without a vehicle.
"""

from __future__ import annotations

import asyncio
import json
import logging
import math
import time
from pathlib import Path
from typing import Any

from drivers.session import SessionEvent
from onboard import recorder as rec
from onboard.common.config import Config
from onboard.executor import EventKind
from onboard.executor import MissionEvent as ExecEvent
from onboard.sensors import registry as sensor_kinds
from onboard.vehicle import telemetry as tm
from onboard.vehicle.link import VehicleLink

log = logging.getLogger(__name__)

MiB = 1024 * 1024

def settings(cfg: Config, source: str = "") -> rec.RecorderSettings:
    return rec.RecorderSettings(
        logs_dir=cfg.logs_dir, boat_id=cfg.boat_id,
        config_json=json.dumps(cfg.to_dict(), sort_keys=True),
        survey_setup=survey_setup(cfg, source),
        flush_interval_s=cfg.recorder.flush_interval_s,
        split_bytes=cfg.recorder.split_mb * MiB, split_s=cfg.recorder.split_minutes * 60,
        min_free_bytes=cfg.data.min_free_mb * MiB)


def survey_setup(cfg: Config, source: str = "") -> dict[str, str]:
    """The ``riverine.survey_setup`` metadata (docs/contracts.md): the boat's geometry
    from ``[geometry]`` and the depth sounder's settings (the first sensor of a kind that
    is the survey's ``sounder``)."""
    depth = next((s for s in cfg.sensors if sensor_kinds.get(s.kind).sounder), None)
    g = cfg.geometry
    values: dict[str, Any] = {
        "antenna_to_transducer_m": list(g.antenna_to_transducer_m),
        "antenna_height_above_waterline_m": g.antenna_height_above_waterline_m,
        "transducer_draft_m": depth.offset_m if depth is not None else None,
        "sounder_sound_speed_mps": depth.sound_speed_mps if depth is not None else 1500.0,
        "sound_speed_mps": g.measured_sound_speed_mps,
        "sounder_latency_s": depth.latency_s if depth is not None else None,
        "depth_sensor": depth.name if depth is not None else None,
        "config_version": cfg.version,
        "source": source or "the daemon's configuration (in full: metadata riverine, key config)",
    }
    return {k: json.dumps(v) for k, v in values.items()}


def attitude_input(a: tm.Attitude) -> rec.AttitudeSample:
    return rec.AttitudeSample(
        t_mono_ns=a.t_mono_ns, t_utc_ns=_utc_of(a.t_mono_ns), roll_deg=math.degrees(a.roll_rad),
        pitch_deg=math.degrees(a.pitch_rad), heading_deg=math.degrees(a.yaw_rad) % 360.0,
        time_boot_ms=a.time_boot_ms)


def gnss_raw_input(g: tm.GpsFix) -> rec.GnssRaw:
    return rec.GnssRaw(
        t_mono_ns=g.t_mono_ns, t_utc_ns=_utc_of(g.t_mono_ns), fix_type=g.fix_type,
        fix_name=g.fix_name, latitude_deg=g.lat_deg, longitude_deg=g.lon_deg,
        time_boot_ms=g.time_boot_ms, satellites=g.satellites, hdop=g.hdop, vdop=g.vdop,
        alt_msl_m=g.alt_msl_m, alt_ellipsoid_m=g.alt_ellipsoid_m, h_acc_m=g.h_acc_m,
        v_acc_m=g.v_acc_m)


def _utc_of(t_mono_ns: int) -> int:
    """The system clock's reading at an earlier monotonic time."""
    return time.time_ns() - (time.monotonic_ns() - t_mono_ns)


_MEANING = {"lost": EventKind.SENSOR_LOST, "regained": EventKind.SENSOR_REGAINED,
            "other": EventKind.OTHER}


def sensor_event_input(name: str, ev: SessionEvent,
                       kind: sensor_kinds.SensorKind | None = None) -> rec.MissionEvent | None:
    """A session's event as the log's: lost or regained as the sensor's ``kind`` says."""
    meaning = _MEANING[sensor_kinds.event_meaning(ev, kind)]
    return rec.MissionEvent(ev.t_mono_ns, ev.t_utc_ns, meaning, f"{name}: {ev.kind}: {ev.message}")


def exec_event_input(ev: ExecEvent) -> rec.MissionEvent:
    """An executor event as the recorder logs it: same kind (one vocabulary), same run."""
    item = ev.data.get("index")
    return rec.MissionEvent(ev.t_mono_ns, ev.t_utc_ns, ev.kind, ev.message,
                            item if isinstance(item, int) else None, ev.run_id)


def fix_input(p: tm.Position, ekf_position_ok: bool | None = None) -> rec.PositionFix:
    return rec.PositionFix(
        ekf_position_ok=ekf_position_ok,
        t_mono_ns=p.t_mono_ns, t_utc_ns=_utc_of(p.t_mono_ns), latitude_deg=p.lat_deg,
        longitude_deg=p.lon_deg, altitude_m=p.alt_m, time_boot_ms=p.time_boot_ms,
        relative_altitude_m=p.relative_alt_m, velocity_north_mps=p.vn_mps,
        velocity_east_mps=p.ve_mps, heading_deg=p.heading_deg)


def gps_time_input(st: tm.SystemTime) -> rec.GpsTime:
    return rec.GpsTime(t_mono_ns=st.t_mono_ns, t_utc_ns=_utc_of(st.t_mono_ns),
                       time_unix_usec=st.time_unix_usec, time_boot_ms=st.time_boot_ms)


def state_input(link: VehicleLink, hb: tm.Heartbeat) -> rec.VehicleState:
    bat, gps = link.battery.latest, link.gps.latest
    return rec.VehicleState(
        t_mono_ns=hb.t_mono_ns, t_utc_ns=_utc_of(hb.t_mono_ns), mode=hb.mode, armed=hb.armed,
        battery_voltage_v=bat.voltage_v if bat else None,
        battery_remaining_pct=bat.remaining_pct if bat else None,
        fix_type=gps.fix_type if gps else None, satellites=gps.satellites if gps else None,
        hdop=gps.hdop if gps else None, link_ok=link.connected)


class Recording:
    """The recorder and what feeds it."""

    def __init__(self, cfg: Config) -> None:
        self.cfg = cfg
        self._kinds = {s.name: sensor_kinds.get(s.kind) for s in cfg.sensors}
        self.recorder = rec.Recorder(settings(cfg))
        self._handler = rec.RecorderLogHandler(self.recorder)
        self.plan_text: str | None = None

    async def start(self) -> None:
        reports = await asyncio.to_thread(self.recorder.start)
        for r in reports:
            log.warning("recovered %s", getattr(r, "path", r))
        logging.getLogger().addHandler(self._handler)

    async def run(self) -> None:
        """The ``recorder`` task: ticks, flushes and fsyncs."""
        await self.recorder.run()

    def close(self, compact_wait_s: float | None = None) -> None:
        """Finish the current file (summary, footer); called on SIGTERM.

        ``compact_wait_s``: how long finished files may still be compacted (default the
        recorder's setting); what is not compacted by then is at the next start.
        """
        logging.getLogger().removeHandler(self._handler)
        self.recorder.close(compact_wait_s)
        log.info("recorder closed: %s", ", ".join(p.name for p in self.recorder.files) or
                 "no files")

    # ------------------------------------------------------------ inputs

    def on_sensor(self, name: str, item: Any) -> None:
        """A sensor's reading (stored as its kind says) or its session's event."""
        if isinstance(item, SessionEvent):
            ev = sensor_event_input(name, item, self._kinds.get(name))
            if ev is not None:
                self.recorder.record_event(ev)
        else:
            self.recorder.record_reading(item)  # the drivers' records, as the recorder takes them

    def on_exec_event(self, ev: ExecEvent, plan_text: str | None) -> None:
        """Follow the run's explicit boundaries; every event is recorded (or waits for a file)."""
        r = self.recorder
        if ev.boundary == "open":
            run_id = ev.run_id or "run"
            path = r.start_run(run_id, plan_text.encode() if plan_text else None)
            log.info("recording run %s to %s", run_id, path)
        r.record_event(exec_event_input(ev))
        if ev.boundary == "close":
            r.end_run()

    async def follow_link(self, link: VehicleLink) -> None:
        """Positions and vehicle state from the link into the recorder (the ``telemetry`` task)."""
        async def positions() -> None:
            async for p in link.position.stream():
                self.recorder.record_fix(fix_input(p, link.position_vouched()))

        async def states() -> None:
            async for hb in link.heartbeat.stream():
                self.recorder.record_vehicle_state(state_input(link, hb))

        async def attitudes() -> None:
            async for a in link.attitude.stream():
                self.recorder.record_attitude(attitude_input(a))

        async def gnss_raw() -> None:
            async for g in link.gps.stream():
                self.recorder.record_gnss_raw(gnss_raw_input(g))

        async def gps_times() -> None:
            # The autopilot's GPS time: the log's clock when the Pi's is not synchronised.
            async for st in link.system_time.stream():
                self.recorder.record_gps_time(gps_time_input(st))

        loop = asyncio.get_running_loop()
        tasks = [loop.create_task(positions(), name="telemetry:positions"),
                 loop.create_task(states(), name="telemetry:states"),
                 loop.create_task(gps_times(), name="telemetry:gps-time"),
                 loop.create_task(attitudes(), name="telemetry:attitude"),
                 loop.create_task(gnss_raw(), name="telemetry:gnss-raw")]
        try:
            done, _ = await asyncio.wait(tasks, return_when=asyncio.FIRST_EXCEPTION)
            for t in done:
                exc = None if t.cancelled() else t.exception()
                if exc is not None:
                    raise exc
        finally:
            for t in tasks:
                t.cancel()
            await asyncio.wait(tasks)

    def status(self) -> dict[str, Any]:
        st = self.recorder.status()
        if st.get("file"):
            st["path"] = st["file"]
            st["file"] = Path(st["file"]).name
        return st
