"""Mission and geofence items for a plan, and the read-back comparison. Pure.

ArduPilot keeps home at seq 0 and replaces whatever is uploaded there, so seq 0
carries the plan's home and the plan's items go at seq 1..n. The comparison skips
seq 0 for the same reason.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from missions.planfile import MAV_CMD_NAV_WAYPOINT, MAV_FRAME_GLOBAL_RELATIVE_ALT, Plan
from onboard.vehicle.link import RawItem

MAV_FRAME_GLOBAL = 0
MAV_MISSION_TYPE_FENCE = 1
MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION = 5001
MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION = 5002


def _e7(deg: float) -> int:
    return int(round(deg * 1e7))


def mission_items(plan: Plan, leg: int = 0) -> list[RawItem]:
    """Home at seq 0, then one NAV_WAYPOINT per plan item of leg ``leg`` (seq 1 = its first item)."""
    hlat, hlon = plan.home
    out = [RawItem(0, MAV_FRAME_GLOBAL, MAV_CMD_NAV_WAYPOINT, 1, 1, 0, 0, 0, 0, _e7(hlat), _e7(hlon), 0.0)]
    lg = plan.legs[leg] if plan.legs else None
    first, last = (lg.first_item, lg.last_item) if lg else (0, len(plan.items) - 1)
    for seq, it in enumerate(plan.items[first:last + 1], start=1):
        out.append(
            RawItem(
                seq, MAV_FRAME_GLOBAL_RELATIVE_ALT, MAV_CMD_NAV_WAYPOINT, 0, 1,
                0.0, 0.0, 0.0, 0.0, _e7(it.lat), _e7(it.lon), 0.0,
            )
        )
    return out


def fence_items(plan: Plan) -> list[RawItem]:
    """The water as fence polygons: the inclusion ring, then one exclusion ring per island."""
    out: list[RawItem] = []
    rings = [(MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, r) for r in plan.fence_inclusion] + [
        (MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION, r) for r in plan.fence_exclusion
    ]
    for cmd, ring in rings:
        for lat, lon in ring:
            out.append(
                RawItem(
                    len(out), MAV_FRAME_GLOBAL, cmd, 0, 1, float(len(ring)), 0.0, 0.0, 0.0,
                    _e7(lat), _e7(lon), 0.0, MAV_MISSION_TYPE_FENCE,
                )
            )
    return out


def compare_missions(expected: Sequence[RawItem], got: Sequence[RawItem]) -> list[str]:
    """Differences between what was uploaded and what the autopilot holds (seq 0 ignored)."""
    problems: list[str] = []
    if len(got) != len(expected):
        problems.append(f"autopilot holds {len(got)} items, expected {len(expected)}")
        return problems
    for e, g in zip(expected[1:], got[1:], strict=True):
        diffs = []
        for name in ("seq", "command", "frame", "x", "y", "autocontinue"):
            if getattr(e, name) != getattr(g, name):
                diffs.append(f"{name} {getattr(g, name)!r} != {getattr(e, name)!r}")
        for name in ("param1", "param2", "z"):
            ev, gv = float(getattr(e, name)), float(getattr(g, name))
            if not (math.isnan(ev) and math.isnan(gv)) and abs(ev - gv) > 1e-3:
                diffs.append(f"{name} {gv!r} != {ev!r}")
        if diffs:
            problems.append(f"seq {e.seq}: " + ", ".join(diffs))
            if len(problems) >= 5:
                break
    return problems
