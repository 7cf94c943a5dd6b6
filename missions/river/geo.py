"""Local metric projections: plan in metres, speak WGS84 to the outside world.

Every planner, the simulator and the post-survey products work in a local
transverse-Mercator frame centred on the reach (scale error under 1e-5 within
30 km of the centre), and convert at the edges. pyproj does the datum maths.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt
from pyproj import CRS, Transformer
from shapely import transform
from shapely.geometry.base import BaseGeometry

FloatArray = npt.NDArray[np.float64]
LonLat = tuple[float, float]
XY = tuple[float, float]

#: Water parts and holes smaller than this (m²) are specks: a map (polygon or grid) drops
#: them with a note.
MIN_PART_M2 = 200.0
WGS84 = CRS.from_epsg(4326)


@dataclass(frozen=True, slots=True)
class LocalProjection:
    """A transverse-Mercator frame centred at (lon0, lat0); x east, y north, metres."""

    lon0: float
    lat0: float

    @classmethod
    def around(cls, geom: BaseGeometry) -> LocalProjection:
        """The frame centred on a WGS84 geometry's bounding box."""
        minx, miny, maxx, maxy = geom.bounds
        return cls((minx + maxx) / 2.0, (miny + maxy) / 2.0)

    @property
    def crs(self) -> CRS:
        return CRS.from_proj4(
            f"+proj=tmerc +lat_0={self.lat0!r} +lon_0={self.lon0!r} +k=1 "
            "+x_0=0 +y_0=0 +ellps=WGS84 +units=m +no_defs"
        )

    def _forward(self) -> Transformer:
        return _transformer(self.lon0, self.lat0, True)

    def _inverse(self) -> Transformer:
        return _transformer(self.lon0, self.lat0, False)

    def to_local(self, lon: Any, lat: Any) -> tuple[FloatArray, FloatArray]:
        """WGS84 degrees to local metres (arrays or scalars in, arrays out)."""
        x, y = self._forward().transform(np.asarray(lon, float), np.asarray(lat, float))
        return np.asarray(x, float), np.asarray(y, float)

    def to_wgs84(self, x: Any, y: Any) -> tuple[FloatArray, FloatArray]:
        """Local metres to WGS84 (lon, lat) degrees."""
        lon, lat = self._inverse().transform(np.asarray(x, float), np.asarray(y, float))
        return np.asarray(lon, float), np.asarray(lat, float)

    def geometry_to_local(self, geom: BaseGeometry) -> BaseGeometry:
        fwd = self._forward()
        return transform(geom, lambda xy: np.column_stack(fwd.transform(xy[:, 0], xy[:, 1])))

    def geometry_to_wgs84(self, geom: BaseGeometry) -> BaseGeometry:
        inv = self._inverse()
        return transform(geom, lambda xy: np.column_stack(inv.transform(xy[:, 0], xy[:, 1])))


_TRANSFORMERS: dict[tuple[float, float, bool], Transformer] = {}


def _transformer(lon0: float, lat0: float, forward: bool) -> Transformer:
    # Building a Transformer costs ~1 ms; planners convert many times per run.
    key = (lon0, lat0, forward)
    t = _TRANSFORMERS.get(key)
    if t is None:
        local = LocalProjection(lon0, lat0).crs
        src, dst = (WGS84, local) if forward else (local, WGS84)
        t = Transformer.from_crs(src, dst, always_xy=True)
        _TRANSFORMERS[key] = t
    return t
