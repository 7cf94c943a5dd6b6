"""The separation between the ellipsoid and the vertical datum (GNSS heights mode).

``datum height = ellipsoid height - N``. ``N`` is a constant (``--separation M``) or
a grid the user gives (``--separation-grid FILE``; never downloaded):

- GTX (NOAA VDatum / PROJ's vertical grid): a 40-byte big-endian header — lower-left
  latitude, lower-left longitude, latitude step, longitude step (float64, degrees),
  rows, columns (int32) — then rows × columns float32 values, south row first;
  -88.8888 is no-data. Longitudes may be 0..360.
- GeoTIFF in geographic WGS84 (EPSG:4326) degrees, one band (read with tifffile:
  pixel scale and tie point; north row first).

Interpolated bilinearly. A sounding outside the grid, or next to a no-data cell,
is refused with the file, the point and the grid's extent.
"""

from __future__ import annotations

import os
import struct
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from missions.survey.errors import SurveyInputError

FloatArray = npt.NDArray[np.float64]
GTX_NODATA = -88.8888


@dataclass(frozen=True, slots=True)
class SeparationGrid:
    """Values on a regular lat/lon grid, row 0 at ``lat0`` (south), column 0 at ``lon0``."""

    source: str
    lat0: float
    lon0: float
    dlat: float
    dlon: float
    values: FloatArray  # (rows, cols), NaN = no data

    @property
    def extent(self) -> tuple[float, float, float, float]:
        rows, cols = self.values.shape
        return (self.lon0, self.lat0, self.lon0 + (cols - 1) * self.dlon, self.lat0 + (rows - 1) * self.dlat)

    def at(self, lon: FloatArray, lat: FloatArray) -> FloatArray:
        lon = np.asarray(lon, float)
        lat = np.asarray(lat, float)
        if self.lon0 >= 0 and np.any(lon < 0) and self.lon0 + self.values.shape[1] * self.dlon > 180:
            lon = np.where(lon < 0, lon + 360.0, lon)  # a 0..360 grid
        rows, cols = self.values.shape
        fr = (lat - self.lat0) / self.dlat
        fc = (lon - self.lon0) / self.dlon
        outside = (fr < 0) | (fr > rows - 1) | (fc < 0) | (fc > cols - 1) | ~np.isfinite(fr) | ~np.isfinite(fc)
        if np.any(outside):
            k = int(np.flatnonzero(outside)[0])
            w, s, e, n = self.extent
            raise SurveyInputError(
                f"{self.source}: separation grid covers lon {w:.5f}..{e:.5f}, lat {s:.5f}..{n:.5f}; "
                f"{int(outside.sum())} sounding(s) lie outside it (first at lat {lat[k]:.6f}, lon {lon[k]:.6f})"
            )
        r0 = np.clip(np.floor(fr).astype(int), 0, max(rows - 2, 0))
        c0 = np.clip(np.floor(fc).astype(int), 0, max(cols - 2, 0))
        r1 = np.minimum(r0 + 1, rows - 1)
        c1 = np.minimum(c0 + 1, cols - 1)
        wr = fr - r0
        wc = fc - c0
        v = self.values
        out = (v[r0, c0] * (1 - wr) * (1 - wc) + v[r0, c1] * (1 - wr) * wc
               + v[r1, c0] * wr * (1 - wc) + v[r1, c1] * wr * wc)
        if np.any(~np.isfinite(out)):
            k = int(np.flatnonzero(~np.isfinite(out))[0])
            raise SurveyInputError(
                f"{self.source}: separation grid has no data at lat {lat[k]:.6f}, lon {lon[k]:.6f} "
                f"({int((~np.isfinite(out)).sum())} sounding(s))"
            )
        return np.asarray(out, float)


def read_gtx(path: str | os.PathLike[str]) -> SeparationGrid:
    p = Path(path)
    try:
        raw = p.read_bytes()
    except FileNotFoundError as err:
        raise SurveyInputError(f"{p}: no such separation grid") from err
    if len(raw) < 40:
        raise SurveyInputError(f"{p}: {len(raw)} bytes: too short for a GTX header (40)")
    lat0, lon0, dlat, dlon = struct.unpack(">4d", raw[:32])
    rows, cols = struct.unpack(">2i", raw[32:40])
    if rows < 2 or cols < 2 or not (dlat > 0 and dlon > 0):
        raise SurveyInputError(f"{p}: GTX header: {rows} rows, {cols} columns, steps {dlat}, {dlon}: not a grid")
    need = 40 + 4 * rows * cols
    if len(raw) != need:
        raise SurveyInputError(f"{p}: GTX of {rows} x {cols} needs {need} bytes, the file has {len(raw)}")
    v = np.frombuffer(raw, ">f4", rows * cols, 40).astype(float).reshape(rows, cols)
    v[np.abs(v - GTX_NODATA) < 1e-3] = np.nan
    return SeparationGrid(str(p), lat0, lon0, dlat, dlon, v)


def gtx_bytes(lat0: float, lon0: float, dlat: float, dlon: float, values: FloatArray) -> bytes:
    """A GTX file (south row first); NaN written as the no-data value."""
    v = np.where(np.isfinite(values), values, GTX_NODATA).astype(">f4")
    rows, cols = v.shape
    return struct.pack(">4d2i", lat0, lon0, dlat, dlon, rows, cols) + v.tobytes()


def read_geotiff_grid(path: str | os.PathLike[str]) -> SeparationGrid:
    import tifffile

    p = Path(path)
    try:
        with tifffile.TiffFile(p) as tif:
            page: Any = tif.pages[0]
            data = np.asarray(page.asarray(), float)
            tags = page.tags
            scale = tags.get(33550)
            tie = tags.get(33922)
            meta = tif.geotiff_metadata or {}
    except FileNotFoundError as err:
        raise SurveyInputError(f"{p}: no such separation grid") from err
    except (tifffile.TiffFileError, ValueError) as err:
        raise SurveyInputError(f"{p}: not a readable GeoTIFF ({err})") from err
    if data.ndim != 2:
        raise SurveyInputError(f"{p}: separation GeoTIFF must have one band, has shape {data.shape}")
    if scale is None or tie is None:
        raise SurveyInputError(f"{p}: GeoTIFF without pixel scale and tie point")
    epsg = meta.get("GeographicTypeGeoKey")
    code = getattr(epsg, "value", epsg)
    if code not in (4326, None) or meta.get("ProjectedCSTypeGeoKey") is not None:
        raise SurveyInputError(f"{p}: separation GeoTIFF must be in WGS84 degrees (EPSG:4326), has {meta}")
    sx, sy = float(scale.value[0]), float(scale.value[1])
    _, _, _, x0, y0, _ = (float(v) for v in tie.value)
    rows, cols = data.shape
    area = meta.get("GTRasterTypeGeoKey")
    half = 0.5 if getattr(area, "value", area) in (1, None) else 0.0  # pixel-is-area: centres
    lon0 = x0 + half * sx
    lat_top = y0 - half * sy
    lat0 = lat_top - (rows - 1) * sy
    nodata = tags.get(42113)
    if nodata is not None:
        try:
            nd = float(str(nodata.value).strip("\x00 "))
            data[data == nd] = np.nan
        except ValueError:
            pass
    return SeparationGrid(str(p), lat0, lon0, sy, sx, data[::-1].copy())


def read_separation_grid(path: str | os.PathLike[str]) -> SeparationGrid:
    p = Path(path)
    if p.suffix.lower() == ".gtx":
        return read_gtx(p)
    if p.suffix.lower() in (".tif", ".tiff"):
        return read_geotiff_grid(p)
    raise SurveyInputError(f"{p}: separation grid must be .gtx or .tif (GeoTIFF), got {p.suffix!r}")
