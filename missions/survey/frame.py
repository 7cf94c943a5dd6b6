"""The metric frame of the post-survey products: the reach's UTM zone.

Products are gridded in UTM rather than in ``missions.river.geo``'s local transverse
Mercator so that the GeoTIFF names a plain EPSG code every GIS knows; within a
zone UTM's scale error (< 0.04 %) is far below anything a depth map can show.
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


@dataclass(frozen=True, slots=True)
class UtmFrame:
    epsg: int

    @classmethod
    def for_lonlat(cls, lon: float, lat: float) -> UtmFrame:
        zone = int(np.floor((lon + 180.0) / 6.0)) % 60 + 1
        return cls((32600 if lat >= 0 else 32700) + zone)

    @property
    def crs(self) -> CRS:
        return CRS.from_epsg(self.epsg)

    @property
    def name(self) -> str:
        return str(self.crs.name)

    def _t(self, forward: bool) -> Transformer:
        src, dst = (4326, self.epsg) if forward else (self.epsg, 4326)
        return Transformer.from_crs(src, dst, always_xy=True)

    def to_xy(self, lon: Any, lat: Any) -> tuple[FloatArray, FloatArray]:
        x, y = self._t(True).transform(np.asarray(lon, float), np.asarray(lat, float))
        return np.asarray(x, float), np.asarray(y, float)

    def to_lonlat(self, x: Any, y: Any) -> tuple[FloatArray, FloatArray]:
        lon, lat = self._t(False).transform(np.asarray(x, float), np.asarray(y, float))
        return np.asarray(lon, float), np.asarray(lat, float)

    def geometry_to_xy(self, geom: BaseGeometry) -> BaseGeometry:
        t = self._t(True)
        return transform(geom, lambda c: np.column_stack(t.transform(c[:, 0], c[:, 1])))

    def geometry_to_lonlat(self, geom: BaseGeometry) -> BaseGeometry:
        t = self._t(False)
        return transform(geom, lambda c: np.column_stack(t.transform(c[:, 0], c[:, 1])))
