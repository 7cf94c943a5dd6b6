"""Fixture builder for the survey tests: a reach, a plan, and an MCAP log of flying it.

The boat flies the plan's path kinematically at a constant speed, the sounder
pings at a fixed rate with Gaussian noise on depth and position, and chosen survey
lines can be flown with the sounder silent (no ``/depth`` messages) or reporting
invalid data. The log is written with the ``mcap`` writer exactly by
docs/contracts.md, so the reader under test sees what the recorder writes.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import shapely
import shapely.geometry
from mcap.writer import Writer
from shapely.geometry import LineString, Polygon

from missions.river.geo import LocalProjection

Truth = Callable[[np.ndarray, np.ndarray], np.ndarray]
T0_NS = 1_797_000_000_000_000_000  # 2026-12-11, any fixed UTC time will do


@dataclass
class Reach:
    proj: LocalProjection
    water_local: Polygon
    centreline_local: LineString
    truth: Truth

    @property
    def water_wgs84(self) -> Polygon:
        g = self.proj.geometry_to_wgs84(self.water_local)
        assert isinstance(g, Polygon)
        return g


def meander_reach(length_m: float = 600.0, width_m: float = 60.0, amp_m: float = 40.0) -> Reach:
    """A meandering reach with a parabolic channel, deeper on the outside of bends, and dunes."""
    wave = 400.0
    s = np.linspace(-30.0, length_m + 30.0, max(400, int(length_m)))
    cl = LineString(np.column_stack([s, amp_m * np.sin(2 * np.pi * s / wave)]))
    water = cl.buffer(width_m / 2, cap_style="flat").intersection(
        shapely.box(0.0, -amp_m - width_m, length_m, amp_m + width_m)
    )

    def truth(x: np.ndarray, y: np.ndarray) -> np.ndarray:
        yc = amp_m * np.sin(2 * np.pi * x / wave)
        n = np.clip((y - yc) / (width_m / 2), -1.0, 1.0)
        bend = -np.sin(2 * np.pi * x / wave)
        channel = (3.0 + np.sin(2 * np.pi * x / 300.0)) * (1 - n**2) * (1 + 0.4 * bend * n)
        dunes = 0.15 * np.sin(2 * np.pi * x / 23.0) * np.cos(2 * np.pi * y / 31.0)
        out: np.ndarray = 0.5 + channel + dunes
        return out

    return Reach(LocalProjection(-80.95, 33.80), water, cl, truth)


def sim_reach(
    directory: Path, *, seed: int = 0, length_m: float = 600.0, width_m: float = 60.0, amp_m: float = 40.0
) -> Reach:
    """The meander's water, with the simulator's seeded bathymetry as the truth.

    The water polygon is written as a GeoJSON map and loaded by
    ``onboard.sim.bathymetry.Bathymetry.from_map``, exactly as ``riverine sim``
    does, so the depth the tests compare with is the simulator's river bed.
    """
    from onboard.sim.bathymetry import Bathymetry

    base = meander_reach(length_m=length_m, width_m=width_m, amp_m=amp_m)
    water = base.water_wgs84
    x0, y0 = base.centreline_local.interpolate(30.0).coords[0]
    x1, y1 = base.centreline_local.interpolate(base.centreline_local.length - 30.0).coords[0]
    (slon, elon), (slat, elat) = base.proj.to_wgs84(np.array([x0, x1]), np.array([y0, y1]))
    doc = {
        "type": "Feature",
        "properties": {"name": "meander fixture", "start_lonlat": [float(slon), float(slat)],
                       "end_lonlat": [float(elon), float(elat)]},
        "geometry": shapely.geometry.mapping(water),
    }
    path = directory / f"meander_{seed}.geojson"
    path.write_text(json.dumps(doc))
    bathy = Bathymetry.from_map(path, seed=seed)

    def truth(x: np.ndarray, y: np.ndarray) -> np.ndarray:
        lon, lat = base.proj.to_wgs84(x, y)
        out: np.ndarray = bathy.depth_lonlat(lon, lat)
        return out

    return Reach(base.proj, base.water_local, base.centreline_local, truth)


@dataclass
class Plan:
    doc: dict[str, Any]
    path_local: np.ndarray  # (n, 2) mission items in local metres
    line_of_item: list[int | None]  # survey line of the leg ending at item k
    lines_local: list[LineString] = field(default_factory=list)


def lines_plan(reach: Reach, spacing_m: float = 10.0, margin_m: float = 5.0, item_step_m: float = 20.0) -> Plan:
    """Passes parallel to the banks every ``spacing_m``, flown back and forth, as a plan file."""
    half = reach.water_local.buffer(-margin_m)
    n_pass = 0
    offsets = []
    width = 2 * reach.water_local.area / reach.centreline_local.length
    off = -width / 2 + margin_m
    while off <= width / 2 - margin_m + 1e-6:
        offsets.append(off)
        off += spacing_m
    path: list[tuple[float, float]] = []
    line_of_item: list[int | None] = []
    lines: list[LineString] = []
    lines_meta = []
    for off in offsets:
        ln = reach.centreline_local.offset_curve(off).intersection(half)
        if ln.geom_type != "LineString" or ln.length < 2 * item_step_m:
            continue
        d = np.linspace(0.0, ln.length, max(int(ln.length // item_step_m), 2) + 1)
        pts = shapely.get_coordinates(shapely.line_interpolate_point(ln, d))
        if n_pass % 2:
            pts = pts[::-1]
        first = len(path)
        for j, (x, y) in enumerate(pts):
            path.append((float(x), float(y)))
            line_of_item.append(None if j == 0 else n_pass)
        lines.append(LineString(pts))
        lines_meta.append(
            {"id": n_pass, "first_item": first, "last_item": len(path) - 1, "length_m": float(ln.length)}
        )
        n_pass += 1
    xy = np.asarray(path)
    lon, lat = reach.proj.to_wgs84(xy[:, 0], xy[:, 1])
    ring = np.asarray(reach.water_wgs84.exterior.coords)[:-1]
    items = [
        {
            "type": "SimpleItem", "autoContinue": True, "command": 16, "doJumpId": k + 1,
            "frame": 3, "params": [0, 0, 0, None, float(la), float(lo), 0],
            "Altitude": 0, "AltitudeMode": 1, "AMSLAltAboveTerrain": None,
        }
        for k, (lo, la) in enumerate(zip(lon, lat, strict=True))
    ]
    roles = [
        {"role": ("transit" if k == 0 else "turn") if ln is None else "survey", "line": ln}
        for k, ln in enumerate(line_of_item)
    ]
    doc = {
        "fileType": "Plan", "version": 1, "groundStation": "Riverine",
        "mission": {
            "version": 2, "firmwareType": 3, "vehicleType": 11, "cruiseSpeed": 2.0,
            "hoverSpeed": 2.0, "plannedHomePosition": [float(lat[0]), float(lon[0]), 0], "items": items,
        },
        "geoFence": {"version": 2, "circles": [], "polygons": [
            {"version": 1, "inclusion": True, "polygon": [[float(p[1]), float(p[0])] for p in ring]}
        ]},
        "rallyPoints": {"version": 2, "points": []},
        "riverine": {
            "format_version": 1, "software": "riverine test fixture",
            "created_utc": "2026-12-14T01:00:00Z", "pattern": "lcover",
            "parameters": {"spacing_m": spacing_m, "footprint_m": spacing_m, "margin_m": margin_m,
                           "start_lonlat": [float(lon[0]), float(lat[0])], "end_lonlat": None,
                           "end_behaviour": "far_end"},
            "map": {"source": "meander fixture", "sha256": "0" * 64, "kind": "polygon",
                    "crs": "local", "attribution": "synthetic"},
            "items": roles, "lines": lines_meta, "metrics": {},
        },
    }
    return Plan(doc, xy, line_of_item, lines)


@dataclass
class Flight:
    t_ns: np.ndarray
    x: np.ndarray
    y: np.ndarray
    depth_m: np.ndarray
    valid: np.ndarray
    line: np.ndarray  # survey line the boat is on, -1 elsewhere
    fix_t_ns: np.ndarray
    fix_x: np.ndarray
    fix_y: np.ndarray


def fly(
    reach: Reach,
    plan: Plan,
    *,
    speed_mps: float = 2.0,
    rate_hz: float = 10.0,
    fix_rate_hz: float = 5.0,
    depth_noise_m: float = 0.05,
    position_noise_m: float = 0.1,
    seed: int = 1,
    t0_ns: int = T0_NS,
) -> Flight:
    """Soundings and fixes along the plan's path at constant speed."""
    rng = np.random.default_rng(seed)
    seg = np.diff(plan.path_local, axis=0)
    seg_len = np.hypot(seg[:, 0], seg[:, 1])
    cum = np.concatenate([[0.0], np.cumsum(seg_len)])

    def at(dist: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        i = np.clip(np.searchsorted(cum, dist, side="right") - 1, 0, len(seg_len) - 1)
        f = ((dist - cum[i]) / np.maximum(seg_len[i], 1e-9))[:, None]
        p = plan.path_local[i] + f * seg[i]
        return p[:, 0], p[:, 1], i + 1  # leg i ends at item i + 1

    duration_s = cum[-1] / speed_mps
    ts = np.arange(0.0, duration_s, 1.0 / rate_hz)
    x, y, item = at(ts * speed_mps)
    line = np.array([-1 if plan.line_of_item[k] is None else plan.line_of_item[k] for k in item])
    depth = reach.truth(x, y) + rng.normal(0.0, depth_noise_m, len(ts))
    tf = np.arange(0.0, duration_s, 1.0 / fix_rate_hz)
    fx, fy, _ = at(tf * speed_mps)
    return Flight(
        t_ns=t0_ns + (ts * 1e9).astype(np.int64),
        x=x + rng.normal(0.0, position_noise_m, len(ts)),
        y=y + rng.normal(0.0, position_noise_m, len(ts)),
        depth_m=depth,
        valid=np.ones(len(ts), bool),
        line=line,
        fix_t_ns=t0_ns + (tf * 1e9).astype(np.int64),
        fix_x=fx,
        fix_y=fy,
    )


def write_mcap(
    path: Path,
    reach: Reach,
    plan: Plan,
    flight: Flight,
    *,
    silent_lines: Iterable[int] = (),
    invalid_lines: Iterable[int] = (),
) -> Path:
    """Write the flight as a recorder log; ``silent_lines`` get no ``/depth`` at all."""
    silent = set(silent_lines)
    invalid = set(invalid_lines)
    lon, lat = reach.proj.to_wgs84(flight.x, flight.y)
    flon, flat = reach.proj.to_wgs84(flight.fix_x, flight.fix_y)
    with path.open("wb") as fh:
        w = Writer(fh)
        w.start(profile="", library="riverine test fixture")
        obj = json.dumps({"type": "object"}).encode()
        fix_schema = w.register_schema("foxglove.LocationFix", "jsonschema", obj)
        depth_schema = w.register_schema("riverine.DepthSample", "jsonschema", obj)
        fix_ch = w.register_channel("/gps/fix", "json", fix_schema)
        depth_ch = w.register_channel("/depth", "json", depth_schema)
        events: list[tuple[int, int, bytes]] = []
        for t, la, lo in zip(flight.fix_t_ns, flat, flon, strict=True):
            t = int(t)
            body = {
                "timestamp": {"sec": t // 10**9, "nsec": t % 10**9}, "frame_id": "gps",
                "latitude": float(la), "longitude": float(lo), "altitude": 0.0,
                "position_covariance": [0.01, 0, 0, 0, 0.01, 0, 0, 0, 0.04],
                "position_covariance_type": 2, "t_mono_ns": t - T0_NS,
            }
            events.append((t, fix_ch, json.dumps(body).encode()))
        for t, la, lo, d, ok, ln in zip(
            flight.t_ns, lat, lon, flight.depth_m, flight.valid, flight.line, strict=True
        ):
            if ln in silent:
                continue
            t = int(t)
            bad = ln in invalid or not ok
            body = {
                "timestamp": {"sec": t // 10**9, "nsec": t % 10**9}, "t_mono_ns": t - T0_NS,
                "t_sounding_mono_ns": t - T0_NS - 20_000_000,
                "depth_m": None if bad else round(float(d), 3),
                "raw_depth_m": None if bad else round(float(d) - 0.2, 3), "offset_m": 0.2,
                "temperature_c": 14.0, "sentence": "$SDDPT,...", "talker": "SD", "source": "DPT",
                "latitude": float(la), "longitude": float(lo), "position_age_s": 0.05,
                "bracket_s": 0.2, "flags": ["out_of_range"] if bad else [], "valid": not bad,
            }
            events.append((t, depth_ch, json.dumps(body).encode()))
        events.sort(key=lambda e: e[0])
        for seq, (t, ch, data) in enumerate(events):
            w.add_message(ch, log_time=t, data=data, publish_time=t, sequence=seq)
        t_end = int(flight.t_ns[-1])
        w.add_attachment(t_end, t_end, "plan.plan", "application/json", json.dumps(plan.doc).encode())
        w.add_metadata("riverine", {"software": "riverine test fixture", "clock_source": "fixture"})
        w.finish()
    return path


def plan_from_doc(doc: dict[str, Any], reach: Reach) -> Plan:
    """A plan file (any writer's) as the fixture flies it: items in the reach's frame, line ids."""
    lat = np.array([it["params"][4] for it in doc["mission"]["items"]], float)
    lon = np.array([it["params"][5] for it in doc["mission"]["items"]], float)
    x, y = reach.proj.to_local(lon, lat)
    lines = [it.get("line") for it in doc["riverine"]["items"]]
    xy = np.column_stack([x, y])
    lines_local = [
        LineString(xy[ln["first_item"] : ln["last_item"] + 1]) for ln in doc["riverine"]["lines"]
    ]
    return Plan(doc, xy, lines, lines_local)
