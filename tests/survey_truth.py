"""A synthetic truth for the corrections (issue 21), until the simulator's (h21rec) lands.

The boat flies ``tests/survey_flight.py``'s meander plan plus crosslines; the
*transducer* follows the path; the antenna sits at the lever arm from it, rotated by
the boat's heading (along the track), roll and pitch (small oscillations). The
water surface rises linearly during the run and slopes along the centreline; two
gauges write CSVs; the sounder ranges with its assumed 1500 m/s in 8 °C water; the
GNSS antenna height is on the ellipsoid (datum + a constant separation). The boat
rotates about its antenna, so the transducer heaves by the lever arm's change.

Error sources are drawn at the magnitudes ``TpuParams()`` states (sounder noise,
one draft error per run, wave heave, a temperature bias, attitude noise, GNSS noise
with ``h_acc``/``v_acc``), so the calibration checks the propagation, not the model
against the world: that is the simulator's end-to-end test (h21rec's truths).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta, timezone
from pathlib import Path

import numpy as np
import shapely
from mcap.writer import Writer
from survey_flight import T0_NS, Plan, Reach, fly, lines_plan, sim_reach

from missions.survey.corrections import rotate_body_to_ned
from missions.survey.soundspeed import fresh_water_sound_speed

LEVER = (1.0, 0.4, 0.3)
DRAFT = 0.2
H_WATERLINE = LEVER[2] - DRAFT
SEPARATION = 30.0
STAGE0 = 100.0
RISE_M = 0.4
SLOPE = 0.2e-3  # m per m of chainage, falling downstream
TEMP_C = 8.0
ASSUMED = 1500.0


@dataclass
class Truth:
    reach: Reach
    plan: Plan
    duration_s: float
    t0_ns: int

    def chainage(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        out: np.ndarray = shapely.line_locate_point(self.reach.centreline_local, shapely.points(x, y))
        return out

    def stage(self, t_ns: np.ndarray, ch: np.ndarray) -> np.ndarray:
        f = (np.asarray(t_ns) - self.t0_ns) / 1e9 / self.duration_s
        out: np.ndarray = STAGE0 + RISE_M * f - SLOPE * ch
        return out

    def bed(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Bed elevation on the datum at local (x, y)."""
        out: np.ndarray = STAGE0 - SLOPE * self.chainage(x, y) - self.reach.truth(x, y)
        return out

    def bed_lonlat(self, lon: np.ndarray, lat: np.ndarray) -> np.ndarray:
        x, y = self.reach.proj.to_local(lon, lat)
        return self.bed(x, y)


def with_crosslines(reach: Reach, plan: Plan, xs: tuple[float, ...] = (100.0, 300.0, 500.0)) -> Plan:
    """Append passes across the river at ``xs`` to the plan's path (check lines)."""
    path = [tuple(p) for p in plan.path_local]
    items = list(plan.line_of_item)
    half = reach.water_local.buffer(-5.0)
    for k, x0 in enumerate(xs):
        cut = shapely.LineString([(x0, -200), (x0, 200)]).intersection(half)
        if cut.is_empty:
            continue
        c = np.asarray(cut.coords)
        if k % 2:
            c = c[::-1]
        for j, p in enumerate(np.linspace(c[0], c[-1], 6)):
            path.append((float(p[0]), float(p[1])))
            items.append(None if j == 0 else 1000 + k)
    return Plan(plan.doc, np.asarray(path), items, plan.lines_local)


def make_run(tmp: Path, *, seed: int = 3, with_temperature: bool = True,
             gauge_zone: bool = True) -> tuple[Truth, Path, list[Path]]:
    """Write ``run.mcap`` and two gauge CSVs into ``tmp``."""
    rng = np.random.default_rng(seed)
    sep_err = rng.normal(0.0, 0.02)  # the separation model's error, one per run
    lever_err = rng.normal(0.0, 0.01, 3)  # the lever arm as taped on the boat
    reach = sim_reach(tmp, seed=seed % 4)
    plan = with_crosslines(reach, lines_plan(reach))
    fl = fly(reach, plan, position_noise_m=0.0, depth_noise_m=0.0, seed=seed)
    t = fl.t_ns
    duration = (t[-1] - t[0]) / 1e9
    truth = Truth(reach, plan, float(duration), int(T0_NS))
    ts = (t - t[0]) / 1e9
    xt, yt = fl.x, fl.y  # the transducer's true path
    dx, dy = np.gradient(xt), np.gradient(yt)
    heading = np.mod(np.degrees(np.arctan2(dx, dy)), 360.0)
    roll = 2.0 * np.sin(2 * np.pi * ts / 4.0)
    pitch = 1.0 * np.sin(2 * np.pi * ts / 6.0 + 1.0)
    ln, le, ld = rotate_body_to_ned(tuple(np.asarray(LEVER) + lever_err), roll, pitch, heading)
    xa, ya = xt - le, yt - ln  # local frame: x east, y north
    ch = truth.chainage(xt, yt)
    stage = truth.stage(t, ch)
    bed = truth.bed(xt, yt)
    draft_err = rng.normal(0.0, 0.02)
    heave = rng.normal(0.0, 0.02, len(t))
    tdepth = DRAFT + draft_err + (ld - LEVER[2]) - heave  # rotation about the antenna; waves lift the boat
    r_true = stage - bed - tdepth
    c_true = fresh_water_sound_speed(TEMP_C)
    sounder = rng.normal(0.0, 1.0, len(t)) * np.sqrt(0.05 ** 2 + (0.002 * r_true) ** 2)
    raw = (r_true + sounder) * ASSUMED / c_true
    temp_logged = TEMP_C + rng.normal(0.0, 0.3)  # one sensor bias
    # The antenna: a constant height above the (heaving) water surface.
    h_ant = stage + heave + (H_WATERLINE + lever_err[2] - draft_err) + SEPARATION + sep_err
    g_h = 0.02
    g_v = 0.03
    xa_n = xa + rng.normal(0.0, g_h, len(t))
    ya_n = ya + rng.normal(0.0, g_h, len(t))
    lon, lat = reach.proj.to_wgs84(xa_n, ya_n)
    lon_t, lat_t = reach.proj.to_wgs84(xt, yt)
    path = tmp / "run.mcap"
    with path.open("wb") as fh:
        w = Writer(fh)
        w.start(profile="", library="riverine test truth")
        obj = json.dumps({"type": "object"}).encode()
        chans = {}
        for topic, schema in (("/gps/fix", "foxglove.LocationFix"), ("/depth", "riverine.DepthSample"),
                              ("/attitude", "riverine.Attitude"), ("/gnss/raw", "riverine.GnssRaw"),
                              ("/water/temperature", "riverine.WaterTemperature")):
            sid = w.register_schema(schema, "jsonschema", obj)
            chans[topic] = w.register_channel(topic, "json", sid)
        ev: list[tuple[int, int, bytes]] = []

        def stamp(tt: int) -> dict[str, int]:
            return {"sec": tt // 10**9, "nsec": tt % 10**9}

        for i in range(len(t)):
            tt = int(t[i])
            ev.append((tt, chans["/depth"], json.dumps({
                "timestamp": stamp(tt), "t_mono_ns": tt - T0_NS, "t_sounding_mono_ns": tt - T0_NS,
                "depth_m": float(raw[i] + DRAFT), "raw_depth_m": float(raw[i]), "offset_m": DRAFT,
                "temperature_c": None, "sentence": "$SDDPT", "talker": "SD", "source": "DPT",
                "latitude": float(lat[i]), "longitude": float(lon[i]), "position_age_s": 0.0,
                "bracket_s": 0.2, "flags": [], "valid": True}).encode()))
            ev.append((tt + 1, chans["/attitude"], json.dumps({
                "timestamp": stamp(tt), "t_mono_ns": tt - T0_NS, "time_boot_ms": None, "t_att_mono_ns": tt - T0_NS,
                "roll_deg": float(roll[i] + rng.normal(0, 0.1)), "pitch_deg": float(pitch[i] + rng.normal(0, 0.1)),
                "heading_deg": float(np.mod(heading[i] + rng.normal(0, 0.3), 360))}).encode()))
            if i % 2 == 0:
                ev.append((tt + 2, chans["/gps/fix"], json.dumps({
                    "timestamp": stamp(tt), "latitude": float(lat[i]), "longitude": float(lon[i])}).encode()))
                ev.append((tt + 3, chans["/gnss/raw"], json.dumps({
                    "timestamp": stamp(tt), "t_mono_ns": tt - T0_NS, "time_boot_ms": None, "t_raw_mono_ns": None,
                    "fix_type": 6, "fix_name": "rtk_fixed", "satellites": 20, "hdop": 0.6, "vdop": 0.9,
                    "latitude": float(lat[i]), "longitude": float(lon[i]), "alt_msl_m": None,
                    "alt_ellipsoid_m": float(h_ant[i] + rng.normal(0, g_v)), "h_acc_m": g_h,
                    "v_acc_m": g_v}).encode()))
            if with_temperature and i % 10 == 0:
                ev.append((tt + 4, chans["/water/temperature"], json.dumps({
                    "timestamp": stamp(tt), "t_mono_ns": tt - T0_NS, "temperature_c": round(temp_logged, 2),
                    "talker": "YX", "sentence": "$YXMTW"}).encode()))
        ev.sort(key=lambda e: e[0])
        for seq, (tt, chn, data) in enumerate(ev):
            w.add_message(chn, log_time=tt, data=data, publish_time=tt, sequence=seq)
        w.add_attachment(int(t[-1]), int(t[-1]), "plan.plan", "application/json", json.dumps(plan.doc).encode())
        w.add_metadata("riverine.survey_setup", {
            "antenna_to_transducer_m": json.dumps(list(LEVER)),
            "antenna_height_above_waterline_m": json.dumps(H_WATERLINE),
            "transducer_draft_m": json.dumps(DRAFT), "sounder_sound_speed_mps": json.dumps(ASSUMED),
            "sound_speed_mps": "null", "sounder_latency_s": "0.0", "config_version": '"test"',
            "source": '"tests/survey_truth.py"'})
        w.finish()
    gauges = []
    tz = timezone(timedelta(hours=2))
    for name, gx in (("upstream", -20.0), ("downstream", 620.0)):
        gy = float(reach.centreline_local.interpolate(reach.centreline_local.project(shapely.Point(gx, 0))).y)
        glon, glat = reach.proj.to_wgs84(np.asarray([gx]), np.asarray([gy]))
        gch = truth.chainage(np.asarray([gx]), np.asarray([gy]))
        tg = np.arange(int(t[0]) - 600 * 10**9, int(t[-1]) + 900 * 10**9, 300 * 10**9)
        lv = truth.stage(np.clip(tg, t[0], t[-1]), np.full(len(tg), gch[0]))
        lv = np.where(tg < t[0], truth.stage(np.asarray([t[0]]), gch)[0] - RISE_M * (t[0] - tg) / 1e9 / duration, lv)
        lv = np.where(tg > t[-1], truth.stage(np.asarray([t[-1]]), gch)[0] + RISE_M * (tg - t[-1]) / 1e9 / duration, lv)
        rows = [f"# gauge: {name}, {glat[0]:.8f}, {glon[0]:.8f}", "time,level_m"]
        for tt, v in zip(tg, lv, strict=True):
            d = datetime.fromtimestamp(int(tt) / 1e9, UTC).astimezone(tz)
            stamp_s = d.isoformat(timespec="seconds") if gauge_zone else d.replace(tzinfo=None).isoformat(timespec="seconds")
            rows.append(f"{stamp_s},{v:.4f}")
        gp = tmp / f"gauge_{name}.csv"
        gp.write_text("\n".join(rows) + "\n")
        gauges.append(gp)
    np.savez(tmp / "truth.npz", t_ns=t, lon_t=lon_t, lat_t=lat_t, bed=bed)
    return truth, path, gauges
