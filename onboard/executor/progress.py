"""Mission progress and the resume point, computed from the plan's geometry.

Pure functions over a validated :class:`~onboard.executor.plan.Plan`; no I/O.

Indices here are plan item indices (``mission.items[k]``); the autopilot's
sequence number is ``k + 1``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from missions.plans.planfile import Plan


@dataclass(frozen=True, slots=True)
class Progress:
    """How far the mission has got: for ``riverine status`` and the recorder."""

    current_index: int | None
    role: str | None
    line: int | None
    items_reached: int
    total_items: int
    distance_done_m: float
    distance_left_m: float
    sog_mps: float | None
    eta_s: float | None


#: Before a plan is loaded: nothing done, nothing to do.
NO_PROGRESS = Progress(None, None, None, 0, 0, 0.0, 0.0, None, None)


@dataclass(frozen=True, slots=True)
class ResumePoint:
    """Where to re-seat the mission after an interruption.

    ``index`` is the item to make current (the boat drives to it first); ``rewind_m``
    is how far before the last recorded on-line position that item lies along
    the path (0 for turns and transits, which are simply re-flown).
    """

    index: int
    line: int | None
    along_m: float
    rewind_m: float
    reason: str

    @property
    def seq(self) -> int:
        return self.index + 1


def along_path_m(plan: Plan, current_index: int, x: float, y: float) -> float:
    """Distance along the plan's path of (x, y), projected onto the leg ending at ``current_index``."""
    if current_index <= 0:
        return 0.0
    k = min(current_index, len(plan.items) - 1)
    ax, ay = plan.xy[k - 1]
    bx, by = plan.xy[k]
    dx, dy = bx - ax, by - ay
    seg2 = dx * dx + dy * dy
    if seg2 <= 0.0:
        return float(plan.cum_m[k])
    t = ((x - ax) * dx + (y - ay) * dy) / seg2
    t = min(1.0, max(0.0, t))
    return float(plan.cum_m[k - 1] + t * math.sqrt(seg2))


def along_path_latlon(plan: Plan, current_index: int, lat: float, lon: float) -> float:
    x, y = plan.projection.to_local(lon, lat)
    return along_path_m(plan, current_index, float(x), float(y))


def compute_progress(
    plan: Plan,
    current_index: int | None,
    reached_index: int,
    along_m: float,
    sog_mps: float | None,
    *,
    complete: bool = False,
) -> Progress:
    """Progress from the current item, the highest item reached and the along-path distance.

    ETA is distance left over speed over ground, and only given when the boat is
    moving (``sog_mps`` above 0.2 m/s); otherwise from the plan's cruise speed.
    """
    total = plan.total_length_m
    n = len(plan.items)
    if complete:
        return Progress(None, None, None, n, n, total, 0.0, sog_mps, 0.0)
    done = min(max(along_m, 0.0), total)
    left = total - done
    speed = sog_mps if sog_mps is not None and sog_mps > 0.2 else plan.cruise_speed_mps
    role = line = None
    if current_index is not None and 0 <= current_index < n:
        role = plan.items[current_index].role
        line = plan.items[current_index].line
    return Progress(
        current_index,
        role,
        line,
        reached_index + 1,
        n,
        done,
        left,
        sog_mps,
        left / speed if speed > 0 else None,
    )


def resume_point(plan: Plan, current_index: int, along_m: float, rewind_m: float) -> ResumePoint:
    """Where to pick up after the autopilot lost its place (reboot, disarm, override).

    Rule (documented in docs/executor.md): if the leg being flown is part of a
    survey line, go back along that line by at least ``rewind_m`` from the last
    recorded on-line position, rounded back to a vertex of the line (never before
    the line's start), and make that vertex the current item: the boat drives to
    it and re-flies the line from there, so the data have no gap. Turns and
    transits are simply re-flown from their target item.
    """
    n = len(plan.items)
    k = min(max(current_index, 0), n - 1)
    line = plan.line_of_item(k)
    if line is None or k <= line.first_item:
        return ResumePoint(k, None, along_m, 0.0, "not on a survey line: re-fly the current leg")
    start_m = float(plan.cum_m[line.first_item])
    # The recorded position lies on the leg ending at k, so clamp it there.
    along = min(max(along_m, float(plan.cum_m[k - 1])), float(plan.cum_m[k]))
    target = max(along - rewind_m, start_m)
    best = line.first_item
    for i in range(line.first_item, k):
        if plan.cum_m[i] <= target + 1e-6:
            best = i
    reason = (
        f"survey line {line.id}: rewind {along - float(plan.cum_m[best]):.1f} m "
        f"(requested {rewind_m:.1f} m) to item {best}"
    )
    return ResumePoint(best, line.id, along, along - float(plan.cum_m[best]), reason)
