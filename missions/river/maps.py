"""River maps: load a water polygon or an occupancy grid into one ``RiverMap``.

Every consumer (planner, simulator, executor, survey tool) loads maps through
:func:`load_map`. A map exposes the water in WGS84 and in a local metric frame,
its :class:`~missions.river.geo.LocalProjection`, where it came from, and the reach's
default start and end points.

Default end points: a shared GeoJSON file's feature properties ``start_lonlat``
/ ``end_lonlat`` are used when present (they are the reach's cut ends, upstream
first). Otherwise the two ends of the medial axis's longest path are the reach's
ends, and v_s is the western one (the one with the smaller longitude; on a
north-south reach, within 1e-4 degree, the northern one). We cannot know which
end is upstream from a mask alone: give ``--start`` when it matters.
"""

from __future__ import annotations

import hashlib
import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import shapely
from shapely.geometry import MultiPolygon, Point, Polygon, shape
from shapely.geometry.base import BaseGeometry

from drivers.shared.jsontext import load_json
from missions.errors import MapError
from missions.river.geo import MIN_PART_M2, XY, LocalProjection, LonLat
from missions.river.medial import MedialGraph, medial_spacing_m, typical_width_m

log = logging.getLogger(__name__)

#: How far (m) a given start or end point may lie from the water and be snapped in.
SNAP_TOLERANCE_M = 30.0

RASTER_SUFFIXES = {".png", ".tif", ".tiff"}

#: A polygon map has no resolution of its own: banks are kept to this (m), well under
#: a survey boat's GNSS error and the accuracy of hydrography sources (OSM, NHD: metres).
#: (Grids are simplified at one cell by ``missions.river.raster``.) Applied on loading, before
#: anything costly: a boundary densified to 1e6 collinear points becomes its own shape.
POLYGON_RESOLUTION_M = 0.5
#: More vertices than this after simplification: refused (the medial axis and every
#: later step grow with the vertex count; the shared rivers have <= 4,200).
MAX_VERTICES = 100_000
#: Widest water (typical width, 2 x area / outline) a map may describe.
MAX_TYPICAL_WIDTH_M = 3_000.0
#: Most outline samples for the medial axis: its graph and two Dijkstra passes take
#: 4.5 s at 60,000 samples (a 750 km x 200 m wedge, 2 busy cores; GEOS's own Voronoi
#: diagram, used before, took 33 s there), and the planner's steps grow with them.
MAX_MEDIAL_SAMPLES = 60_000
#: A map file larger than this is refused before it is parsed (JSON needs ~10x in RAM).
MAX_MAP_BYTES = 256 * 2**20
_M_PER_DEG_LAT = 111_320.0


@dataclass(frozen=True)
class MapProvenance:
    """Where a map came from (recorded in the plan file's ``riverine.map``)."""

    source: str
    sha256: str
    kind: str  # "polygon" | "grid"
    crs: str
    attribution: str | None = None
    resolution_m: float | None = None

    def to_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "source": self.source, "sha256": self.sha256, "kind": self.kind,
            "crs": self.crs, "attribution": self.attribution,
        }
        if self.resolution_m is not None:
            out["resolution_m"] = self.resolution_m
        return out


@dataclass(frozen=True)
class RiverMap:
    """One body of water, in WGS84 and in a local metric frame."""

    water_wgs84: Polygon
    projection: LocalProjection
    water_local: Polygon
    provenance: MapProvenance
    start_lonlat: LonLat
    end_lonlat: LonLat
    endpoints_from: str  # "properties" | "medial-axis" | "given"
    warnings: tuple[str, ...] = field(default=())

    @property
    def islands_local(self) -> list[Polygon]:
        return [Polygon(r) for r in self.water_local.interiors]

    def to_local(self, lonlat: LonLat) -> XY:
        x, y = self.projection.to_local(lonlat[0], lonlat[1])
        return float(x), float(y)

    def to_lonlat(self, xy: XY) -> LonLat:
        lon, lat = self.projection.to_wgs84(xy[0], xy[1])
        return float(lon), float(lat)

    @property
    def start_local(self) -> XY:
        return self.to_local(self.start_lonlat)

    @property
    def end_local(self) -> XY:
        return self.to_local(self.end_lonlat)


def sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with path.open("rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def map_files(path: str | Path) -> list[Path]:
    """The files reading the map at ``path`` reads: itself, and a grid's world file and ``.prj``."""
    p = Path(path)
    out = [p]
    if p.suffix.lower() in RASTER_SUFFIXES:
        from missions.river.raster import WORLD_SUFFIXES

        for suf in (*WORLD_SUFFIXES.get(p.suffix.lower(), (".wld",)), ".prj"):
            side = p.with_suffix(suf)
            if side.exists():
                out.append(side)
    return out


def load_map(
    path: str | Path,
    *,
    crs: str | None = None,
    polarity: str = "white",
    start: LonLat | None = None,
    end: LonLat | None = None,
) -> RiverMap:
    """Load a GeoJSON water polygon, an occupancy grid with a world file, or a GeoTIFF.

    Parameters
    ----------
    crs : the grid's CRS (``EPSG:n``) when no ``.prj`` or GeoTIFF key gives it.
    polarity : ``"white"`` (default: bright pixels are water) or ``"black"``.
    start, end : (lon, lat) of v_s and the far end; defaults as the module says.
    """
    p = Path(path)
    src = str(path)
    if not p.exists():
        raise MapError(src, "file", "does not exist")
    if not p.is_file():
        raise MapError(src, "file", "is not a regular file")
    suffix = p.suffix.lower()
    notes: list[str] = []
    props: dict[str, Any] = {}
    if suffix in RASTER_SUFFIXES:
        from missions.river.raster import load_grid

        hint = start
        grid = load_grid(p, crs=crs, polarity=polarity, near_lonlat=hint)
        water = grid.water_wgs84
        notes.extend(grid.notes)
        n = int(shapely.get_num_coordinates(water))
        if n > MAX_VERTICES:  # already simplified at one cell by load_grid
            raise MapError(src, "pixels", f"the water's outline has {n:,} vertices at one cell's "
                           f"detail; at most {MAX_VERTICES:,}: crop the grid or coarsen it")
        provenance = MapProvenance(p.name, sha256_file(p), "grid", grid.crs, None, grid.resolution_m)
    elif suffix in {".geojson", ".json"}:
        try:
            water, props, gnotes = _read_geojson(p, start)
        except shapely.errors.GEOSException as err:  # geometry GEOS refuses that the checks let by
            raise MapError(src, "geometry", f"cannot be used: {err}") from err
        notes.extend(gnotes)
        provenance = MapProvenance(p.name, sha256_file(p), "polygon", "EPSG:4326", _attribution(props))
    else:
        raise MapError(src, "file", f"unknown map type {suffix!r}; expected .geojson, .json, .png, .tif or .tiff")
    return _finish(src, water, provenance, props, start, end, notes)


def from_polygon(
    water_wgs84: Polygon,
    provenance: MapProvenance,
    *,
    start: LonLat | None = None,
    end: LonLat | None = None,
) -> RiverMap:
    """A map from a WGS84 water polygon already in hand (a crop, a simulator's river)."""
    if not water_wgs84.is_valid or water_wgs84.is_empty:
        raise MapError(provenance.source, "geometry", "the polygon is empty or invalid")
    return _finish(provenance.source, water_wgs84, provenance, {}, start, end, [])


def _finish(
    src: str,
    water: Polygon,
    provenance: MapProvenance,
    props: dict[str, Any],
    start: LonLat | None,
    end: LonLat | None,
    notes: list[str],
) -> RiverMap:
    proj = LocalProjection.around(water)
    local = proj.geometry_to_local(water)
    check_local_valid(src, "geometry", local, proj)
    check_extent(src, "geometry", local)
    endpoints_from = "given"
    graph: MedialGraph | None = None
    defaults: tuple[LonLat, LonLat] | None = None
    if start is not None and end is not None:
        defaults = (start, end)
        from_what = "given"
    elif "start_lonlat" in props and "end_lonlat" in props:
        defaults = (_lonlat(src, "properties.start_lonlat", props["start_lonlat"]),
                    _lonlat(src, "properties.end_lonlat", props["end_lonlat"]))
        from_what = "properties"
    else:
        graph = MedialGraph.build(local)
        if len(graph.nodes) == 0:
            raise MapError(src, "geometry", "the water is too small or thin to find a reach in it")
        a, b = graph.diameter_ends()
        la, lb = _xy_to_lonlat(proj, a), _xy_to_lonlat(proj, b)
        west_first = lb[0] < la[0] if abs(lb[0] - la[0]) > 1e-4 else lb[1] > la[1]
        if west_first:
            la, lb = lb, la
        defaults = (la, lb)
        from_what = "medial-axis"
    if start is None and end is None:
        endpoints_from = from_what
    s = start if start is not None else defaults[0]
    e = end if end is not None else defaults[1]
    if start is not None and end is None and defaults is not None:
        # The far end is whichever default end is farther from the given start.
        d0 = _dist(proj, s, defaults[0])
        d1 = _dist(proj, s, defaults[1])
        e = defaults[1] if d1 >= d0 else defaults[0]
    s = _check_point(src, "start", s, proj, local)
    e = _check_point(src, "end", e, proj, local)
    for n in notes:
        log.warning("%s: %s", src, n)
    return RiverMap(water, proj, local, provenance, s, e, endpoints_from, tuple(notes))


def check_local_valid(src: str, field_name: str, local: BaseGeometry, proj: LocalProjection) -> None:
    """Refuse water whose outline crosses itself once in local metres (valid in degrees).

    Near a pole a ring spanning many degrees of longitude is valid in lon, lat but folds
    over itself in any metric frame; the planner's overlays then fail (GEOS "side
    location conflict") after minutes and gigabytes (fuzz: a 0.6° sliver at 89.9° N).
    """
    if local.is_valid:
        return
    from shapely.validation import explain_validity

    why = explain_validity(local)
    where = ""
    loc = why.partition("[")[2].rstrip("]").split()
    if len(loc) == 2:
        try:
            lon, lat = _xy_to_lonlat(proj, (float(loc[0]), float(loc[1])))
            where = f" near ({lon:.6f}, {lat:.6f})"
        except ValueError:
            pass
    raise MapError(src, field_name, f"its outline crosses itself{where} once projected to metres "
                   f"({why.partition('[')[0]}): a polygon valid in lon, lat degrees that spans too much "
                   "longitude near a pole folds over itself; cut it to the reach to survey")


def check_extent(src: str, field_name: str, local: BaseGeometry) -> None:
    """Refuse (``MapError``) water no reach is, before a medial axis is built on it (local metres)."""
    width = typical_width_m(local)
    if width > MAX_TYPICAL_WIDTH_M:
        # Not a reach: the medial axis of a lake-sized blob takes minutes (a 1° triangle
        # did not finish in 60 s), and no boat survey plans it in one piece.
        raise MapError(src, field_name, f"typically {width / 1000:.1f} km wide (2 x area / outline); a river "
                       f"reach is at most {MAX_TYPICAL_WIDTH_M / 1000:g} km wide: is this the right map, in lon, "
                       "lat degrees? Cut it to the reach to survey")
    step = medial_spacing_m(local)
    samples = float(local.length) / step
    if samples > MAX_MEDIAL_SAMPLES:
        # The centreline comes from a Voronoi diagram of the outline sampled every
        # ``step`` (the Delaunay dual, O(n log n): 4.5 s for 60,000 samples with its
        # Dijkstra passes); a 5,000 km sliver needs 400,000 at 25 m.
        raise MapError(src, field_name, f"its outline is {local.length / 1000:,.0f} km long: "
                       f"{samples:,.0f} samples at {step:g} m for its centreline, at most "
                       f"{MAX_MEDIAL_SAMPLES:,}; cut the reach shorter")


def _dist(proj: LocalProjection, a: LonLat, b: LonLat) -> float:
    ax, ay = proj.to_local(*a)
    bx, by = proj.to_local(*b)
    return float(np.hypot(ax - bx, ay - by))


def _xy_to_lonlat(proj: LocalProjection, xy: XY) -> LonLat:
    lon, lat = proj.to_wgs84(xy[0], xy[1])
    return float(lon), float(lat)


def _check_point(src: str, name: str, lonlat: LonLat, proj: LocalProjection, local: Polygon) -> LonLat:
    x, y = proj.to_local(*lonlat)
    d = float(local.distance(Point(float(x), float(y))))
    if d > SNAP_TOLERANCE_M:
        where = "on land" if Polygon(local.exterior).covers(Point(float(x), float(y))) else "outside the water"
        raise MapError(
            src, name,
            f"({lonlat[0]:.6f}, {lonlat[1]:.6f}) is {where}, {d:.0f} m from the water "
            f"(at most {SNAP_TOLERANCE_M:g} m allowed)",
        )
    return (float(lonlat[0]), float(lonlat[1]))


def _lonlat(src: str, field_name: str, value: Any) -> LonLat:
    try:
        lon, lat = float(value[0]), float(value[1])
    except (TypeError, ValueError, IndexError) as err:
        raise MapError(src, field_name, f"expected [lon, lat], got {value!r}") from err
    if not (-180 <= lon <= 180 and -90 <= lat <= 90):
        raise MapError(src, field_name, f"({lon}, {lat}) is not a WGS84 lon, lat")
    return lon, lat


def _attribution(props: dict[str, Any]) -> str | None:
    for key in ("attribution", "license", "licence"):
        if isinstance(props.get(key), str):
            return str(props[key])
    title = str(props.get("title", ""))
    if "OSM" in title or "OpenStreetMap" in title:
        return "© OpenStreetMap contributors, ODbL 1.0"
    if "USGS" in title or "NHD" in title:
        return "USGS National Hydrography Dataset (public domain)"
    return None


def _bounded(src: str, geoms: list[Polygon], notes: list[str]) -> list[BaseGeometry]:
    """``geoms`` simplified at ``POLYGON_RESOLUTION_M``; a map still too detailed is refused."""
    total = sum(int(shapely.get_num_coordinates(g)) for g in geoms)
    # In degrees of latitude: along a parallel a degree is shorter, so the tolerance is
    # at most POLYGON_RESOLUTION_M everywhere.
    # Douglas-Peucker at 1 cm first drops collinear points in C at ~4 M points/s (the
    # topology-preserving simplifier alone takes ~9 s for 1e6); it can only move a bank
    # by 1 cm, and anything it makes invalid is repaired (and noted) just after.
    fine = [shapely.simplify(g, 0.01 / _M_PER_DEG_LAT, preserve_topology=False) for g in geoms]
    out = [shapely.simplify(g, POLYGON_RESOLUTION_M / _M_PER_DEG_LAT, preserve_topology=True) for g in fine]
    kept = sum(int(shapely.get_num_coordinates(g)) for g in out)
    if kept > MAX_VERTICES:
        raise MapError(src, "geometry", f"{total:,} vertices ({kept:,} after simplifying at "
                       f"{POLYGON_RESOLUTION_M:g} m); at most {MAX_VERTICES:,}: cut the reach shorter "
                       "or simplify the map")
    if kept < total * 0.9:
        notes.append(f"simplified at {POLYGON_RESOLUTION_M:g} m: {total:,} -> {kept:,} vertices")
    return out


def _read_geojson(p: Path, start: LonLat | None) -> tuple[Polygon, dict[str, Any], list[str]]:
    src = str(p)
    try:
        size = p.stat().st_size
    except OSError as err:
        raise MapError(src, "file", f"cannot be read ({err.strerror})") from err
    if size > MAX_MAP_BYTES:
        raise MapError(src, "file", f"{size / 2**20:.0f} MiB; at most {MAX_MAP_BYTES / 2**20:.0f} MiB "
                       "for a GeoJSON map: cut the reach shorter or simplify the map")
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as err:
        raise MapError(src, "file", f"cannot be read ({err})") from err
    doc = load_json(text, src, MapError)
    if not isinstance(doc, dict) or "type" not in doc:
        raise MapError(src, "type", f"expected a GeoJSON object, got {type(doc).__name__}")
    props: dict[str, Any] = {}
    geoms: list[BaseGeometry] = []
    kind = doc.get("type")
    if kind == "FeatureCollection":
        feats = doc.get("features")
        if not isinstance(feats, list) or not feats:
            raise MapError(src, "features", "empty: no water polygon in the file")
        for i, f in enumerate(feats):
            if not isinstance(f, dict):
                raise MapError(src, f"features[{i}]", f"expected a GeoJSON Feature, got {f!r:.60}")
            geoms.append(_geometry(src, f"features[{i}].geometry", f.get("geometry")))
            if not props and isinstance(f.get("properties"), dict):
                props = dict(f["properties"])
    elif kind == "Feature":
        geoms.append(_geometry(src, "geometry", doc.get("geometry")))
        props = dict(doc["properties"]) if isinstance(doc.get("properties"), dict) else {}
    else:
        geoms.append(_geometry(src, "geometry", doc))
    _check_antimeridian(src, geoms)
    notes: list[str] = []
    parts: list[Polygon] = []
    for i, g in enumerate(geoms):
        if not g.is_valid:
            reason = shapely.is_valid_reason(g)
            before = g.area
            fixed = shapely.make_valid(g)
            polys = [q for q in shapely.get_parts(fixed) if isinstance(q, Polygon)]
            if not polys:
                raise MapError(src, "geometry", f"invalid ({reason}) and cannot be repaired into a polygon")
            hint = start if start is not None else props.get("start_lonlat") if props else None
            if "Self-intersection" in reason and len(polys) > len(shapely.get_parts(g)) and hint is None:
                # A bank crossing itself (a bow tie): repairing it cuts the water in
                # pieces that would read as "disconnected water bodies".
                where = reason.split("[", 1)[-1].rstrip("]") if "[" in reason else "?"
                raise MapError(src, f"features[{i}].geometry" if len(geoms) > 1 else "geometry",
                               f"self-intersecting: its outline crosses itself at lon, lat {where} "
                               f"(repairing it would cut the water into {len(polys)} pieces); fix the outline, or give "
                               "--start (lon,lat) inside the piece to plan")
            g = MultiPolygon(polys) if len(polys) > 1 else polys[0]
            notes.append(f"repaired invalid geometry ({reason}); area {before:.3g} -> {g.area:.3g} deg²")
        parts.extend(q for q in shapely.get_parts(g) if isinstance(q, Polygon) and not q.is_empty)
    if not parts:
        raise MapError(src, "geometry", "empty: no polygon area")
    # Simplified once valid (simplifying a bow tie would change what it means), before
    # the union, the projection and the medial axis.
    parts = [q for g in _bounded(src, parts, notes)
             for q in shapely.get_parts(g if g.is_valid else shapely.make_valid(g))
             if isinstance(q, Polygon) and not q.is_empty]
    merged = shapely.union_all(parts)
    pieces = [q for q in shapely.get_parts(merged) if isinstance(q, Polygon)]
    if len(pieces) == 1:
        return pieces[0], props, notes
    proj = LocalProjection.around(merged)
    areas = [proj.geometry_to_local(q).area for q in pieces]
    big = [q for q, a in zip(pieces, areas, strict=True) if a >= MIN_PART_M2]
    if len(big) < len(pieces):
        notes.append(f"removed {len(pieces) - len(big)} water speck(s) smaller than {MIN_PART_M2:g} m²")
    if len(big) == 1:
        return big[0], props, notes
    hint = start if start is not None else props.get("start_lonlat")
    if hint is not None:
        hint = _lonlat(src, "properties.start_lonlat", hint)
        pt = Point(float(hint[0]), float(hint[1]))
        chosen = min(big, key=lambda q: q.distance(pt))
        notes.append(f"{len(big)} disconnected water bodies; planning the one at the start point")
        return chosen, props, notes
    sizes = ", ".join(f"{a / 1e6:.3f} km²" for a in sorted(areas, reverse=True)[:5])
    raise MapError(
        src, "geometry",
        f"{len(big)} disconnected water bodies ({sizes}); give --start (lon,lat) inside the one to plan",
    )


def _check_antimeridian(src: str, geoms: list[BaseGeometry]) -> None:
    """Refuse a map that crosses 180° longitude: its halves would read as separate bodies of water."""
    lon0 = min(g.bounds[0] for g in geoms)
    lon1 = max(g.bounds[2] for g in geoms)
    if lon0 < -179.0 and lon1 > 179.0 and lon1 - lon0 > 180.0:
        raise MapError(src, "geometry", f"crosses the antimeridian (180° longitude; longitudes "
                       f"{lon0:g} to {lon1:g}): a reach across 180° is not supported; cut the map there "
                       "and plan each side")


def _fast_shape(g: dict[str, Any]) -> BaseGeometry:
    """A GeoJSON (Multi)Polygon through numpy arrays: ``shape`` converts a 1e6-vertex ring point
    by point in Python (5 s); arrays go to GEOS in one call. Odd input: ``shape`` words the error."""
    coords = g.get("coordinates")
    polys = [coords] if g.get("type") == "Polygon" else coords
    if not isinstance(polys, list):
        return shape(g)
    out: list[Polygon] = []
    for rings in polys:
        if not isinstance(rings, list) or not rings:
            return shape(g)
        arrays = []
        for ring in rings:
            a = np.asarray(ring, dtype=float)
            if a.ndim != 2 or a.shape[1] < 2:
                return shape(g)
            if not np.isfinite(a[:, :2]).all():  # GEOS would warn, then fail in the repair
                k = int(np.flatnonzero(~np.isfinite(a[:, :2]).all(axis=1))[0])
                raise ValueError(f"vertex {k} of a ring is ({a[k, 0]}, {a[k, 1]}): not a finite lon, lat")
            arrays.append(a[:, :2])
        out.append(Polygon(arrays[0], arrays[1:]))
    return out[0] if g.get("type") == "Polygon" else MultiPolygon(out)


def _geometry(src: str, field_name: str, g: Any) -> BaseGeometry:
    if not isinstance(g, dict):
        raise MapError(src, field_name, f"expected a GeoJSON geometry, got {g!r:.60}")
    t = g.get("type")
    if t not in ("Polygon", "MultiPolygon"):
        raise MapError(src, f"{field_name}.type", f"expected Polygon or MultiPolygon, got {t!r}")
    try:
        geom = _fast_shape(g)
    except (ValueError, TypeError, AttributeError, IndexError, KeyError, shapely.errors.GEOSException) as err:
        raise MapError(src, f"{field_name}.coordinates", f"malformed: {err}") from err
    xy = shapely.get_coordinates(geom)
    bad = np.flatnonzero(~np.isfinite(xy).all(axis=1))
    if len(bad):
        k = int(bad[0])
        raise MapError(src, f"{field_name}.coordinates",
                       f"vertex {k} is ({float(xy[k, 0])}, {float(xy[k, 1])}): not a finite lon, lat"
                       + (f" ({len(bad)} such vertices)" if len(bad) > 1 else ""))
    if geom.is_empty or (geom.is_valid and geom.area == 0):
        raise MapError(src, f"{field_name}.coordinates", "empty: the polygon has no area")
    lon0, lat0, lon1, lat1 = geom.bounds
    if lon0 < -180 or lon1 > 180 or lat0 < -90 or lat1 > 90:
        raise MapError(src, f"{field_name}.coordinates",
                       f"bounds {geom.bounds} are not WGS84 degrees (lon, lat)")
    return geom
