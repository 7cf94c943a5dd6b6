"""Occupancy grids: a PNG/TIFF water mask with a world file and CRS, or a GeoTIFF.

The paper's planners take a binary grid (water white, 2–4 m/px). We turn the
grid into a water polygon once, tile by tile, so that a 137-megapixel mask costs
one byte per pixel plus one float tile at a time (a Raspberry Pi 4 has 4 GB).

Cleaning: water parts smaller than ``MIN_PART_M2`` (specks) and holes smaller than
that (tiny islands, noise) are removed. The region kept is the water component
that contains, or is nearest to, the start point; without one, the largest.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import shapely
from PIL import Image, TiffImagePlugin
from pyproj import CRS, Transformer
from pyproj.exceptions import CRSError
from shapely.geometry import Point, Polygon, box

from missions.errors import MapError
from missions.river.geo import MIN_PART_M2, LonLat

log = logging.getLogger(__name__)

TILE = 2048
WORLD_SUFFIXES = {".png": (".pgw", ".pngw", ".wld"), ".tif": (".tfw", ".tifw", ".wld"),
                  ".tiff": (".tfw", ".tiffw", ".wld")}
#: Masks up to this many pixels are read (PIL's default bomb guard stops at 89 Mpx).
MAX_PIXELS = 1_000_000_000

# GeoTIFF tags and keys (GeoTIFF 1.1, OGC 19-008r4).
TAG_PIXEL_SCALE, TAG_TIEPOINT, TAG_TRANSFORM, TAG_GEOKEYS = 33550, 33922, 34264, 34735
KEY_RASTER_TYPE, KEY_GEOGRAPHIC, KEY_PROJECTED = 1025, 2048, 3072


@dataclass(frozen=True)
class Grid:
    """A cleaned water polygon from a grid, in WGS84."""

    water_wgs84: Polygon
    crs: str
    resolution_m: float
    notes: tuple[str, ...]


Affine = tuple[float, float, float, float, float, float]  # X = a*col + b*row + c, Y = d*col + e*row + f


def load_grid(path: Path, *, crs: str | None, polarity: str, near_lonlat: LonLat | None) -> Grid:
    src = str(path)
    if polarity not in ("white", "black"):
        raise MapError(src, "polarity", f"expected 'white' or 'black', got {polarity!r}")
    Image.MAX_IMAGE_PIXELS = max(Image.MAX_IMAGE_PIXELS or 0, MAX_PIXELS)
    try:
        img = Image.open(path)
        img.load()
    except (OSError, Image.DecompressionBombError, SyntaxError) as err:
        raise MapError(src, "file", f"not a readable image ({err})") from err
    affine, key_crs = _geotiff_georef(img) if isinstance(img, TiffImagePlugin.TiffImageFile) else (None, None)
    if affine is None:
        affine = _world_file(path)
    the_crs = _crs(path, crs, key_crs)
    gray = img if img.mode in ("L", "1") else img.convert("L")
    del img
    mask = np.asarray(gray, dtype=np.uint8)
    del gray
    water: npt.NDArray[np.bool_] = mask >= 128 if polarity == "white" else mask < 128
    del mask
    if not water.any():
        raise MapError(src, "pixels", f"no water pixels (polarity {polarity!r}: water is "
                       f"{'bright' if polarity == 'white' else 'dark'})")
    res = float(np.hypot(affine[0], affine[3]))
    if the_crs.is_geographic:
        res *= 111_320.0  # degrees → metres, near enough for a speck threshold
    polys_px = _vectorise(water)
    del water
    to_crs = shapely.transform(
        polys_px,
        lambda xy: np.column_stack([
            affine[0] * xy[:, 0] + affine[1] * xy[:, 1] + affine[2],
            affine[3] * xy[:, 0] + affine[4] * xy[:, 1] + affine[5],
        ]),
    )
    parts = [p for p in shapely.get_parts(to_crs) if isinstance(p, Polygon)]
    notes: list[str] = []
    min_area = MIN_PART_M2 / (res * res) * (float(np.hypot(affine[0], affine[3])) ** 2)
    big = [p for p in parts if p.area >= min_area]
    if len(big) < len(parts):
        notes.append(f"removed {len(parts) - len(big)} water speck(s) under {MIN_PART_M2:g} m²")
    if not big:
        raise MapError(src, "pixels", f"only specks of water (each under {MIN_PART_M2:g} m²)")
    to_wgs = Transformer.from_crs(the_crs, CRS.from_epsg(4326), always_xy=True)
    if near_lonlat is not None:
        fwd = Transformer.from_crs(CRS.from_epsg(4326), the_crs, always_xy=True)
        hx, hy = fwd.transform(near_lonlat[0], near_lonlat[1])
        chosen = min(big, key=lambda p: p.distance(Point(hx, hy)))
    else:
        chosen = max(big, key=lambda p: p.area)
    if len(big) > 1:
        notes.append(f"{len(big)} separate water bodies; kept the one "
                     f"{'at the start point' if near_lonlat is not None else 'largest'} "
                     f"({chosen.area * res * res / max(affine[0] ** 2 + affine[3] ** 2, 1e-30) / 1e6:.3f} km²)")
    holes = [r for r in chosen.interiors if Polygon(r).area >= min_area]
    if len(holes) < len(chosen.interiors):
        notes.append(f"removed {len(chosen.interiors) - len(holes)} hole(s) under {MIN_PART_M2:g} m²")
    chosen = Polygon(chosen.exterior, holes)
    wgs = shapely.transform(chosen, lambda xy: np.column_stack(to_wgs.transform(xy[:, 0], xy[:, 1])))
    if not wgs.is_valid:
        wgs = shapely.make_valid(wgs)
        wgs = max((p for p in shapely.get_parts(wgs) if isinstance(p, Polygon)), key=lambda p: p.area)
    epsg = the_crs.to_epsg(min_confidence=70)
    name = f"EPSG:{epsg}" if epsg else the_crs.to_string()
    return Grid(wgs, name, res, tuple(notes))


def _vectorise(water: npt.NDArray[np.bool_]) -> shapely.Geometry:
    """Water polygons in pixel coordinates (col, row of pixel centres), tile by tile."""
    import contourpy

    rows, cols = water.shape
    # Pad by one dry pixel so border water closes; contours at 0.5 between centres.
    pieces: list[Polygon] = []
    for r0 in range(-1, rows + 1, TILE):
        for c0 in range(-1, cols + 1, TILE):
            r1, c1 = min(r0 + TILE, rows), min(c0 + TILE, cols)
            rr0, cc0 = max(r0, 0), max(c0, 0)
            block = water[rr0 : r1 + 1, cc0 : c1 + 1]
            if not block.any():
                continue
            tile = np.zeros((r1 + 1 - r0 + 1, c1 + 1 - c0 + 1), np.float32)
            tile[rr0 - r0 : rr0 - r0 + block.shape[0], cc0 - c0 : cc0 - c0 + block.shape[1]] = block
            tile = tile[: r1 - r0 + 1, : c1 - c0 + 1]
            gen = contourpy.contour_generator(
                z=tile.astype(np.float64), fill_type=contourpy.FillType.OuterOffset
            )
            filled = gen.filled(0.5, 2.0)
            pts_list: list[Any] = list(filled[0] or [])
            offs_list: list[Any] = list(filled[1] or [])
            for pts, offs in zip(pts_list, offs_list, strict=True):
                rings = [pts[offs[k] : offs[k + 1]] + (c0, r0) for k in range(len(offs) - 1)]
                if len(rings[0]) >= 4:
                    pieces.append(Polygon(rings[0], [r for r in rings[1:] if len(r) >= 4]))
    merged = shapely.union_all(pieces) if len(pieces) > 1 else (pieces[0] if pieces else box(0, 0, 0, 0))
    # One pixel: the mask cannot place a bank more precisely, and far fewer vertices
    # make every later geometric step faster.
    return shapely.simplify(merged, 1.0, preserve_topology=True)


def _world_file(path: Path) -> Affine:
    for suf in WORLD_SUFFIXES.get(path.suffix.lower(), (".wld",)):
        wf = path.with_suffix(suf)
        if wf.exists():
            break
    else:
        tried = ", ".join(path.with_suffix(s).name for s in WORLD_SUFFIXES.get(path.suffix.lower(), (".wld",)))
        raise MapError(str(path), "georeference", f"image has no georeference: none of {tried} beside it"
                       " (and no GeoTIFF tags)")
    try:
        vals = [float(v) for v in wf.read_text(encoding="ascii").split()]
    except (OSError, ValueError, UnicodeDecodeError) as err:
        raise MapError(str(wf), "world file", f"expected 6 numbers ({err})") from err
    if len(vals) != 6:
        raise MapError(str(wf), "world file", f"expected 6 numbers, got {len(vals)}")
    a, d, b, e, c, f = vals
    if a == 0 and b == 0 or d == 0 and e == 0:
        raise MapError(str(wf), "world file", f"degenerate pixel size {vals[:4]}")
    return (a, b, c, d, e, f)


def _crs(path: Path, given: str | None, key_crs: str | None) -> CRS:
    prj = path.with_suffix(".prj")
    try:
        if given:
            return CRS.from_user_input(given)
        if prj.exists():
            return CRS.from_wkt(prj.read_text(encoding="utf-8", errors="replace"))
        if key_crs:
            return CRS.from_user_input(key_crs)
    except CRSError as err:
        what = ("--crs", given) if given else ((prj.name, "WKT") if prj.exists() else ("GeoTIFF keys", key_crs))
        raise MapError(str(path), f"crs ({what[0]})", f"not a CRS: {str(what[1])[:60]!r} ({err})") from err
    raise MapError(str(path), "crs", f"missing: no {prj.name} beside it and no --crs EPSG:n given")


def _geotiff_georef(img: TiffImagePlugin.TiffImageFile) -> tuple[Affine | None, str | None]:
    tags = img.tag_v2
    key_crs: str | None = None
    pixel_is_point = False
    if TAG_GEOKEYS in tags:
        keys = [int(v) for v in tags[TAG_GEOKEYS]]
        for k in range(4, len(keys) - 3, 4):
            kid, loc, _count, val = keys[k : k + 4]
            if loc != 0:
                continue
            if kid == KEY_PROJECTED and val not in (0, 32767):
                key_crs = f"EPSG:{val}"
            elif kid == KEY_GEOGRAPHIC and val not in (0, 32767) and key_crs is None:
                key_crs = f"EPSG:{val}"
            elif kid == KEY_RASTER_TYPE:
                pixel_is_point = val == 2
    half = 0.0 if pixel_is_point else 0.5  # world files refer to pixel centres
    if TAG_TRANSFORM in tags:
        m = [float(v) for v in tags[TAG_TRANSFORM]]
        a, b, c, d, e, f = m[0], m[1], m[3], m[4], m[5], m[7]
        return (a, b, c + half * (a + b), d, e, f + half * (d + e)), key_crs
    if TAG_PIXEL_SCALE in tags and TAG_TIEPOINT in tags:
        sx, sy = (float(v) for v in list(tags[TAG_PIXEL_SCALE])[:2])
        i, j, _k, x, y = (float(v) for v in list(tags[TAG_TIEPOINT])[:5])
        c = x - i * sx + half * sx
        f = y + j * sy - half * sy
        return (sx, 0.0, c, 0.0, -sy, f), key_crs
    return None, key_crs
