"""Grid outputs: a two-band GeoTIFF (depth, sigma), an XYZ grid and a CSV table.

The GeoTIFF is written with tifffile and the GeoTIFF 1.1 tags by hand: model
type projected, the UTM EPSG code, pixel scale and tie point, and GDAL's
no-data and band-description tags, which QGIS/GDAL read. GDAL itself (or
rasterio) would be a 20–60 MB native dependency on the Pi for four tags.
"""

from __future__ import annotations

import io
import os
from pathlib import Path
from typing import Any
from xml.sax.saxutils import escape

import numpy as np
import numpy.typing as npt

from missions.survey.depthmap import DepthMap

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]

# GeoTIFF tag and key numbers (OGC GeoTIFF 1.1).
TAG_MODEL_PIXEL_SCALE = 33550
TAG_MODEL_TIEPOINT = 33922
TAG_GEO_KEY_DIRECTORY = 34735
TAG_GEO_ASCII_PARAMS = 34737
TAG_GDAL_METADATA = 42112
TAG_GDAL_NODATA = 42113
KEY_MODEL_TYPE = 1024
KEY_RASTER_TYPE = 1025
KEY_CITATION = 1026
KEY_PROJECTED_CRS = 3072
KEY_PROJ_LINEAR_UNITS = 3076
MODEL_TYPE_PROJECTED = 1
RASTER_PIXEL_IS_AREA = 1
UNIT_METRE = 9001
BANDS = ("depth_m", "sigma_m")


def geotiff_bytes(dm: DepthMap) -> bytes:
    g = dm.grid
    return geotiff_bands_bytes(g.spec, dm.frame.epsg, dm.frame.name, [(BANDS[0], g.depth_m), (BANDS[1], g.sigma_m)])


def geotiff_bands_bytes(spec: Any, epsg: int, crs_name: str, bands: list[tuple[str, FloatArray]]) -> bytes:
    """A float32 GeoTIFF of ``bands`` (name, north-row-first array) on ``spec``, in ``EPSG:epsg``."""
    import tifffile

    citation = f"{crs_name}|"
    keys = [
        (KEY_MODEL_TYPE, 0, 1, MODEL_TYPE_PROJECTED),
        (KEY_RASTER_TYPE, 0, 1, RASTER_PIXEL_IS_AREA),
        (KEY_CITATION, TAG_GEO_ASCII_PARAMS, len(citation), 0),
        (KEY_PROJECTED_CRS, 0, 1, epsg),
        (KEY_PROJ_LINEAR_UNITS, 0, 1, UNIT_METRE),
    ]
    directory = [1, 1, 0, len(keys)] + [v for key in keys for v in key]
    half = spec.resolution_m / 2.0
    gdal_meta = "<GDALMetadata>" + "".join(
        f'<Item name="DESCRIPTION" sample="{i}" role="description">{name}</Item>'
        for i, (name, _) in enumerate(bands)
    ) + "".join(
        f'<Item name="UNITTYPE" sample="{i}" role="unittype">m</Item>' for i in range(len(bands))
    ) + "</GDALMetadata>"
    extratags: list[tuple[int, int, int, Any, bool]] = [
        (TAG_MODEL_PIXEL_SCALE, 12, 3, (spec.resolution_m, spec.resolution_m, 0.0), True),
        (TAG_MODEL_TIEPOINT, 12, 6, (0.0, 0.0, 0.0, spec.x0_m - half, spec.y0_m + half, 0.0), True),
        (TAG_GEO_KEY_DIRECTORY, 3, len(directory), tuple(directory), True),
        (TAG_GEO_ASCII_PARAMS, 2, 0, citation, True),
        (TAG_GDAL_METADATA, 2, 0, gdal_meta, True),
        (TAG_GDAL_NODATA, 2, 0, "nan", True),
    ]
    data = np.stack([b for _, b in bands]).astype(np.float32)
    buf = io.BytesIO()
    tifffile.imwrite(
        buf,
        data,
        photometric="minisblack",
        planarconfig="separate",
        compression="zlib",
        extratags=extratags,
        software="riverine survey",
    )
    return buf.getvalue()


CSV_COLUMNS = ("easting_m", "northing_m", "longitude", "latitude", "depth_m", "sigma_m")


def _estimated_nodes(dm: DepthMap) -> tuple[FloatArray, FloatArray, BoolArray]:
    """Node centres and the estimated mask, in row order: north to south, west to east.

    That is the order GDAL's XYZ driver reads a grid in (rows of one Y together,
    X increasing within a row); nodes left empty are simply absent, which GDAL
    reads as no-data.
    """
    gx, gy = dm.grid.spec.centres()
    return gx.ravel(), gy.ravel(), np.isfinite(dm.grid.depth_m).ravel()


def xyz_bytes(dm: DepthMap) -> bytes:
    """A gridded XYZ file: ``easting northing depth_m`` per estimated node, space-separated.

    No header and no comment line, so GDAL's XYZ driver, GMT's ``xyz2grd`` and
    QGIS open it as a raster. The CRS (UTM) is in the sidecars of
    :func:`xyz_aux_xml_bytes` and :func:`prj_bytes`; depth is positive down.
    """
    gx, gy, ok = _estimated_nodes(dm)
    table = np.column_stack([gx[ok], gy[ok], dm.grid.depth_m.ravel()[ok]])
    out = io.StringIO()
    np.savetxt(out, table, delimiter=" ", fmt=["%.3f", "%.3f", "%.3f"])
    return out.getvalue().encode()


def csv_bytes(dm: DepthMap) -> bytes:
    """A plain CSV, header first: UTM easting/northing, WGS84 lon/lat, depth and sigma.

    The easting/northing CRS is in the ``.prj`` beside it (:func:`prj_bytes`),
    which GDAL's CSV driver and QGIS read; longitude/latitude are WGS84.
    """
    gx, gy, ok = _estimated_nodes(dm)
    x, y = gx[ok], gy[ok]
    lon, lat = dm.frame.to_lonlat(x, y)
    table = np.column_stack([x, y, lon, lat, dm.grid.depth_m.ravel()[ok], dm.grid.sigma_m.ravel()[ok]])
    out = io.StringIO()
    out.write(",".join(CSV_COLUMNS) + "\n")
    np.savetxt(out, table, delimiter=",", fmt=["%.3f", "%.3f", "%.8f", "%.8f", "%.3f", "%.3f"])
    return out.getvalue().encode()


def prj_bytes(dm: DepthMap) -> bytes:
    """The grid's CRS as an ESRI ``.prj`` (the sidecar shapefile and CSV readers look for)."""
    return str(dm.frame.crs.to_wkt("WKT1_ESRI")).encode()


def xyz_aux_xml_bytes(dm: DepthMap) -> bytes:
    """GDAL's ``FILE.xyz.aux.xml`` sidecar: the CRS, which an XYZ file cannot hold."""
    wkt = escape(str(dm.frame.crs.to_wkt()))
    return f"<PAMDataset>\n  <SRS>{wkt}</SRS>\n</PAMDataset>\n".encode()


def read_geotiff(path: str | os.PathLike[str]) -> tuple[np.ndarray, dict[str, Any]]:
    """Read back a GeoTIFF written here: ``(bands, geotiff metadata)`` (for tests and tools)."""
    import tifffile

    with tifffile.TiffFile(Path(path)) as tif:
        data = tif.asarray()
        meta = tif.geotiff_metadata or {}
    return data, meta
