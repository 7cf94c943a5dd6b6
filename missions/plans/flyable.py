"""May this boat fly the plan: the same :class:`~missions.plans.planfile.Plan`, against
this boat's autopilot (its item limit, the legs for it) and the water the fence describes.

The module imports the standard library only; shapely when a check runs.
"""

from __future__ import annotations

from dataclasses import replace
from typing import TYPE_CHECKING

from missions.errors import PlanFileError
from missions.plans.planfile import DEFAULT_CAPACITY, LatLon, Leg, Plan, split_legs

if TYPE_CHECKING:
    from shapely.geometry.base import BaseGeometry


def fence_water(plan: Plan, *, local: bool = True, repair: bool = False) -> BaseGeometry:
    """The water the fence describes: inside any inclusion ring, outside every exclusion.

    QGroundControl's meaning. In :attr:`Plan.projection`'s metres (``local``) or in
    lon/lat. A ring that is not a simple ring fails, naming it; ``repair`` mends it
    instead (``buffer(0)``), for reading logs of a plan already flown.
    """
    from shapely.geometry import Polygon

    def ring(r: tuple[LatLon, ...]) -> list[tuple[float, float]]:
        if not local:
            return [(lon, lat) for lat, lon in r]
        x, y = plan.projection.to_local([lon for _, lon in r], [lat for lat, _ in r])
        return list(zip(x.tolist(), y.tolist(), strict=True))

    def polygon(r: tuple[LatLon, ...], what: str) -> BaseGeometry:
        shape = Polygon(ring(r))
        if shape.is_valid:
            return shape
        if repair:
            return shape.buffer(0)
        raise PlanFileError(plan.source, f"geoFence.polygons ({what})", f"{what.split()[0]} polygon is not "
                            "a valid (simple) ring")

    if not plan.fence_inclusion:
        raise PlanFileError(plan.source, "geoFence.polygons", "no inclusion polygon (the water's outer ring)")
    out: BaseGeometry | None = None
    for k, r in enumerate(plan.fence_inclusion):
        shape = polygon(r, f"inclusion {k}")
        out = shape if out is None else out.union(shape)
    assert out is not None
    for k, r in enumerate(plan.fence_exclusion):
        out = out.difference(polygon(r, f"exclusion {k}"))
    return out


def legs_for(plan: Plan, capacity: int) -> tuple[Leg, ...]:
    """The legs to fly on an autopilot of ``capacity`` items: the file's own when each fits,
    else (a file without legs, or made for a bigger autopilot) the plan split for this one."""
    if plan.legs_in_file and all(lg.last_item - lg.first_item + 1 <= capacity - 1 for lg in plan.legs):
        return plan.legs
    return split_legs(plan.items, plan.lines, capacity)


def flyable_here(plan: Plan, *, max_items: int = DEFAULT_CAPACITY, water_tolerance_m: float = 0.5) -> Plan:
    """Check that this boat may fly ``plan``; the plan, with its legs for this autopilot.

    Parameters
    ----------
    max_items
        The most mission items the autopilot stores, home (seq 0) included. A plan
        made for a bigger autopilot is split into more legs (:func:`legs_for`).
    water_tolerance_m
        How far a leg may stray outside the water polygon (rounding of coordinates
        to 1e-7 degrees moves points by ~1 cm).
    """
    from shapely.geometry import LineString, Point

    if max_items < 2:  # home occupies seq 0 on ArduPilot: nothing to fly in a leg
        raise PlanFileError(plan.source, "mission.items", f"the autopilot's limit of {max_items} items "
                            "(config executor.max_mission_items) leaves no room beside home")
    legs = legs_for(plan, max_items)
    if legs != plan.legs:
        plan = replace(plan, legs=legs, capacity=max_items)
    inside_water = fence_water(plan)
    inside = inside_water.buffer(water_tolerance_m)
    xy = plan.xy
    for k, (it, (x, y)) in enumerate(zip(plan.items, xy, strict=True)):
        if not inside.covers(Point(x, y)):
            edge = inside_water.boundary.distance(Point(x, y))
            raise PlanFileError(plan.source, f"mission.items[{k}]", f"waypoint ({it.lat:.7f}, {it.lon:.7f}) "
                                f"is outside the geofence ({edge:.1f} m from the water's edge)")
    for k in range(1, len(plan.items)):
        leg = LineString([xy[k - 1], xy[k]])
        if not inside.covers(leg):
            raise PlanFileError(plan.source, f"mission.items[{k}]", f"leg from item {k - 1} to item {k} "
                                f"leaves the water for {leg.difference(inside).length:.1f} m")
    return plan
