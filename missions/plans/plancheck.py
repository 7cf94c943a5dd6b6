"""Where a plan's waypoints and legs lie against its geofence and the water.

A plan read back from disk may have been edited by hand or by a script: items
moved ashore or far outside the fence still give "normal-looking" metrics. These
checks say so, item by item, for ``riverine metrics``. Geometry in, sentences out;
the metrics themselves are ``missions.plans.metrics``.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import numpy.typing as npt
import shapely
from shapely.geometry import Polygon
from shapely.geometry.base import BaseGeometry

#: How far (m) an item or leg may stray outside the polygon before it is named:
#: coordinates are rounded to 1e-8 degrees in the file, and the planner keeps a margin.
TOLERANCE_M = 1.0
#: At most this many offenders are named one by one; the rest are counted.
MAX_NAMED = 5


def _where_text(d_m: float) -> str:
    return f"{d_m / 1000:.1f} km" if d_m >= 1000 else f"{d_m:.0f} m"


def outside_warnings(
    pts: npt.NDArray[np.float64],
    area: BaseGeometry,
    what: str,
    *,
    tolerance_m: float = TOLERANCE_M,
    labels: Sequence[str] | None = None,
) -> list[str]:
    """Sentences naming the items (local x, y in m) and legs outside ``area`` by more than the tolerance.

    ``what`` names the area ("the geofence", "the water (ashore)").
    """
    if len(pts) == 0 or area.is_empty:
        return []
    shapely.prepare(area)
    points = shapely.points(pts)
    dist = shapely.distance(area, points)
    out: list[str] = []
    far = np.flatnonzero(dist > tolerance_m)
    for k in far[:MAX_NAMED]:
        name = labels[k] if labels is not None else f"item {k + 1}"
        out.append(f"{name} is {_where_text(float(dist[k]))} outside {what}")
    if len(far) > MAX_NAMED:
        out.append(f"... and {len(far) - MAX_NAMED} more items outside {what} "
                   f"(the farthest {_where_text(float(dist[far].max()))})")
    if len(pts) >= 2:
        legs = shapely.linestrings(np.stack([pts[:-1], pts[1:]], axis=1))
        off = shapely.length(shapely.difference(legs, area.buffer(tolerance_m)))
        bad = [k for k in np.flatnonzero(off > tolerance_m) if not (dist[k] > tolerance_m or dist[k + 1] > tolerance_m)]
        for k in bad[:MAX_NAMED]:
            out.append(f"leg {k + 1} -> {k + 2} runs {_where_text(float(off[k]))} outside {what} "
                       "between items inside it")
        if len(bad) > MAX_NAMED:
            out.append(f"... and {len(bad) - MAX_NAMED} more legs outside {what}")
    return out


def fence_polygon(inclusion: Sequence[Sequence[tuple[float, float]]],
                  exclusion: Sequence[Sequence[tuple[float, float]]]) -> Polygon | None:
    """The plan's geofence as one lon/lat polygon (rings are (lat, lon)), or None without one."""
    if not inclusion:
        return None
    outer = [(lon, lat) for lat, lon in inclusion[0]]
    holes = [[(lon, lat) for lat, lon in r] for r in exclusion]
    return Polygon(outer, holes)
