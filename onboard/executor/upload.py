"""Mission and geofence items for a plan, and the read-back comparison. Pure.

ArduPilot keeps home at seq 0 and replaces whatever is uploaded there, so seq 0
carries the plan's home and the plan's items go at seq 1..n. The comparison skips
seq 0 for the same reason.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

from missions.plans.planfile import MAV_CMD_NAV_WAYPOINT, MAV_FRAME_GLOBAL_RELATIVE_ALT, Plan
from onboard.vehicle.commands import RawItem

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


#: MAVSDK ``MissionRawResult`` names an autopilot gives again, every time, for the same
#: upload: too many items (MAV_MISSION_NO_SPACE), an item, frame or parameter it does
#: not support, a mission it finds inconsistent. Retrying them only delays the answer
#: (five tries took 12 s). Timeouts, out-of-sequence answers (INVALID_SEQUENCE), BUSY,
#: DENIED (another ground station is uploading), cancelled transfers and protocol
#: errors are transient: they are retried. The one NO_SPACE that is transient — a
#: freshly booted ArduPilot's "Only 0 items are supported" — is told apart by its
#: STATUSTEXT (see :func:`refusal`'s ``autopilot_starting``).
REFUSED_RESULTS = frozenset({
    "TOO_MANY_MISSION_ITEMS", "UNSUPPORTED", "INVALID_ARGUMENT",
    "MISSION_TYPE_NOT_CONSISTENT", "CURRENT_INVALID", "INT_MESSAGES_NOT_SUPPORTED",
})


def refusal(err: BaseException, *, autopilot_starting: bool = False) -> str | None:
    """The autopilot's deterministic refusal behind ``err`` (the MAVSDK result's name,
    found along the ``__cause__`` chain), or ``None`` when a retry may succeed.

    ``autopilot_starting``: the autopilot said its mission storage is not up yet
    ("Only 0 items are supported", just after boot): then NO_SPACE is transient.
    """
    cause: BaseException | None = err
    while cause is not None:
        result: Any = getattr(cause, "result", None)
        name = getattr(result, "name", None)
        if isinstance(name, str):
            if name not in REFUSED_RESULTS:
                return None
            if autopilot_starting and name == "TOO_MANY_MISSION_ITEMS":
                return None
            return name
        cause = cause.__cause__
    return None


def refusal_hint(result: str, n_items: int) -> str:
    """What the crew can do about a refusal."""
    if result == "TOO_MANY_MISSION_ITEMS":
        return (f"the autopilot holds fewer than {n_items} items (home included): set"
                " executor.max_mission_items to its capacity and the plan is flown in legs")
    return "the autopilot does not accept this mission as it is"
