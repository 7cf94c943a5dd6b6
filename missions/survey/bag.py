"""BAG 1.6 (Bathymetric Attributed Grid, ONS-FNC): elevation and uncertainty in HDF5.

Layout (BAG Format Specification Document 1.6): group ``BAG_root`` with attribute
``Bag Version``; datasets ``metadata`` (the ISO 19115/19115-2 XML as a 1-D array of
single characters), ``elevation`` and ``uncertainty`` (float32, rows south to north,
no-data 1,000,000), ``tracking_list`` (empty, compound). The XML carries the grid
(rows, columns, resolution, the corner cells' centres), the horizontal CRS (WKT), the
vertical datum (WKT), and the processing lineage (one ``processStep`` per
correction with its values). Written with h5py; GDAL's BAG driver reads it back in
the tests.
"""

from __future__ import annotations

import datetime as _dt
import io
from collections.abc import Sequence
from dataclasses import dataclass
from xml.sax.saxutils import escape

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]
BAG_NODATA = 1.0e6
BAG_VERSION = "1.6.2"


@dataclass(frozen=True, slots=True)
class BagGrid:
    """A north-up grid: row 0 is the NORTH row (as in the GeoTIFF); node centres."""

    elevation_m: FloatArray
    uncertainty_m: FloatArray
    x0_m: float  # centre of the north-west node
    y0_m: float
    resolution_m: float
    horizontal_wkt: str
    vertical_datum: str  # name of the vertical datum
    lineage: Sequence[str]  # processing steps, in order
    title: str


def vertical_wkt(name: str) -> str:
    return f'VERT_CS["{name}",VERT_DATUM["{name}",2005],UNIT["metre",1],AXIS["Up",UP]]'


def metadata_xml(g: BagGrid) -> str:
    ny, nx = g.elevation_m.shape
    res = g.resolution_m
    llx, lly = g.x0_m, g.y0_m - (ny - 1) * res
    urx, ury = g.x0_m + (nx - 1) * res, g.y0_m
    today = _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%d")
    steps = "".join(
        "<gmd:processStep><gmi:LE_ProcessStep><gmd:description><gco:CharacterString>"
        f"{escape(s)}</gco:CharacterString></gmd:description><gmd:dateTime><gco:DateTime>"
        f"{today}T00:00:00</gco:DateTime></gmd:dateTime></gmi:LE_ProcessStep></gmd:processStep>"
        for s in g.lineage
    )

    def dim(kind: str, size: int) -> str:
        return (
            "<gmd:axisDimensionProperties><gmd:MD_Dimension><gmd:dimensionName>"
            f'<gmd:MD_DimensionNameTypeCode codeList="http://www.isotc211.org/2005/resources/Codelist/gmxCodelists.xml#MD_DimensionNameTypeCode" codeListValue="{kind}">{kind}</gmd:MD_DimensionNameTypeCode>'
            f"</gmd:dimensionName><gmd:dimensionSize><gco:Integer>{size}</gco:Integer></gmd:dimensionSize>"
            f'<gmd:resolution><gco:Measure uom="Metres">{res:.6f}</gco:Measure></gmd:resolution>'
            "</gmd:MD_Dimension></gmd:axisDimensionProperties>"
        )

    def refsys(code: str, space: str) -> str:
        return (
            "<gmd:referenceSystemInfo><gmd:MD_ReferenceSystem><gmd:referenceSystemIdentifier><gmd:RS_Identifier>"
            f"<gmd:code><gco:CharacterString>{escape(code)}</gco:CharacterString></gmd:code>"
            f"<gmd:codeSpace><gco:CharacterString>{space}</gco:CharacterString></gmd:codeSpace>"
            "</gmd:RS_Identifier></gmd:referenceSystemIdentifier></gmd:MD_ReferenceSystem></gmd:referenceSystemInfo>"
        )

    return (
        '<?xml version="1.0" encoding="UTF-8"?>\n'
        '<gmi:MI_Metadata xmlns:gmi="http://www.isotc211.org/2005/gmi" xmlns:gmd="http://www.isotc211.org/2005/gmd" '
        'xmlns:gco="http://www.isotc211.org/2005/gco" xmlns:gml="http://www.opengis.net/gml/3.2" '
        'xmlns:bag="http://www.opennavsurf.org/schema/bag" xmlns:xlink="http://www.w3.org/1999/xlink">'
        "<gmd:language><gmd:LanguageCode codeList=\"http://www.loc.gov/standards/iso639-2/\" codeListValue=\"eng\">eng</gmd:LanguageCode></gmd:language>"
        "<gmd:contact><gmd:CI_ResponsibleParty><gmd:organisationName><gco:CharacterString>riverine survey</gco:CharacterString>"
        "</gmd:organisationName><gmd:role><gmd:CI_RoleCode codeList=\"http://www.isotc211.org/2005/resources/Codelist/gmxCodelists.xml#CI_RoleCode\" codeListValue=\"processor\">processor</gmd:CI_RoleCode></gmd:role>"
        "</gmd:CI_ResponsibleParty></gmd:contact>"
        f"<gmd:dateStamp><gco:Date>{today}</gco:Date></gmd:dateStamp>"
        "<gmd:metadataStandardName><gco:CharacterString>ISO 19115</gco:CharacterString></gmd:metadataStandardName>"
        "<gmd:metadataStandardVersion><gco:CharacterString>2003/Cor.1:2006</gco:CharacterString></gmd:metadataStandardVersion>"
        "<gmd:spatialRepresentationInfo><gmd:MD_Georectified>"
        "<gmd:numberOfDimensions><gco:Integer>2</gco:Integer></gmd:numberOfDimensions>"
        + dim("row", ny) + dim("column", nx)
        + "<gmd:cellGeometry><gmd:MD_CellGeometryCode codeList=\"http://www.isotc211.org/2005/resources/Codelist/gmxCodelists.xml#MD_CellGeometryCode\" codeListValue=\"point\">point</gmd:MD_CellGeometryCode></gmd:cellGeometry>"
        "<gmd:transformationParameterAvailability><gco:Boolean>1</gco:Boolean></gmd:transformationParameterAvailability>"
        "<gmd:checkPointAvailability><gco:Boolean>0</gco:Boolean></gmd:checkPointAvailability>"
        f'<gmd:cornerPoints><gml:Point gml:id="id1"><gml:coordinates decimal="." cs="," ts=" ">'
        f"{llx:.6f},{lly:.6f} {urx:.6f},{ury:.6f}</gml:coordinates></gml:Point></gmd:cornerPoints>"
        '<gmd:pointInPixel><gmd:MD_PixelOrientationCode>center</gmd:MD_PixelOrientationCode></gmd:pointInPixel>'
        "</gmd:MD_Georectified></gmd:spatialRepresentationInfo>"
        + refsys(g.horizontal_wkt, "WKT") + refsys(vertical_wkt(g.vertical_datum), "WKT")
        + "<gmd:identificationInfo><bag:BAG_DataIdentification><gmd:citation><gmd:CI_Citation><gmd:title>"
        f"<gco:CharacterString>{escape(g.title)}</gco:CharacterString></gmd:title><gmd:date><gmd:CI_Date><gmd:date>"
        f"<gco:Date>{today}</gco:Date></gmd:date><gmd:dateType><gmd:CI_DateTypeCode codeList=\"http://www.isotc211.org/2005/resources/Codelist/gmxCodelists.xml#CI_DateTypeCode\" codeListValue=\"creation\">creation</gmd:CI_DateTypeCode></gmd:dateType>"
        "</gmd:CI_Date></gmd:date></gmd:CI_Citation></gmd:citation>"
        "<gmd:abstract><gco:CharacterString>Single-beam river survey: bed elevation on the vertical datum and its "
        "total propagated uncertainty (95 %).</gco:CharacterString></gmd:abstract>"
        "<gmd:language><gmd:LanguageCode codeList=\"http://www.loc.gov/standards/iso639-2/\" codeListValue=\"eng\">eng</gmd:LanguageCode></gmd:language>"
        "<gmd:topicCategory><gmd:MD_TopicCategoryCode>elevation</gmd:MD_TopicCategoryCode></gmd:topicCategory>"
        "<bag:verticalUncertaintyType><bag:BAG_VertUncertCode codeList=\"http://www.opennavsurf.org/schema/bag/bagCodelists.xml#BAG_VertUncertCode\" codeListValue=\"productUncert\">productUncert</bag:BAG_VertUncertCode></bag:verticalUncertaintyType>"
        "</bag:BAG_DataIdentification></gmd:identificationInfo>"
        "<gmd:dataQualityInfo><gmd:DQ_DataQuality><gmd:scope><gmd:DQ_Scope><gmd:level>"
        "<gmd:MD_ScopeCode codeList=\"http://www.isotc211.org/2005/resources/Codelist/gmxCodelists.xml#MD_ScopeCode\" codeListValue=\"dataset\">dataset</gmd:MD_ScopeCode>"
        "</gmd:level></gmd:DQ_Scope></gmd:scope><gmd:lineage><gmd:LI_Lineage>"
        + steps
        + "</gmd:LI_Lineage></gmd:lineage></gmd:DQ_DataQuality></gmd:dataQualityInfo>"
        "</gmi:MI_Metadata>\n"
    )


def bag_bytes(g: BagGrid) -> bytes:
    """The BAG file's bytes (an in-memory HDF5 file: written whole or not at all)."""
    import h5py

    xml = metadata_xml(g).encode("utf-8")
    # BAG rows go south to north; the grid here is north row first.
    elev = np.where(np.isfinite(g.elevation_m), g.elevation_m, BAG_NODATA)[::-1].astype(np.float32)
    unc = np.where(np.isfinite(g.uncertainty_m), g.uncertainty_m, BAG_NODATA)[::-1].astype(np.float32)
    buf = io.BytesIO()
    with h5py.File(buf, "w") as f:
        root = f.create_group("BAG_root")
        root.attrs.create("Bag Version", np.bytes_(BAG_VERSION))
        root.create_dataset("metadata", data=np.frombuffer(xml, dtype="S1"), maxshape=(None,))
        e = root.create_dataset("elevation", data=elev, chunks=True, compression="gzip", fillvalue=BAG_NODATA)
        u = root.create_dataset("uncertainty", data=unc, chunks=True, compression="gzip", fillvalue=BAG_NODATA)
        fe = g.elevation_m[np.isfinite(g.elevation_m)]
        fu = g.uncertainty_m[np.isfinite(g.uncertainty_m)]
        e.attrs["Maximum Elevation Value"] = np.float32(fe.max() if fe.size else BAG_NODATA)
        e.attrs["Minimum Elevation Value"] = np.float32(fe.min() if fe.size else BAG_NODATA)
        u.attrs["Maximum Uncertainty Value"] = np.float32(fu.max() if fu.size else BAG_NODATA)
        u.attrs["Minimum Uncertainty Value"] = np.float32(fu.min() if fu.size else BAG_NODATA)
        track = np.dtype([("row", "<u4"), ("col", "<u4"), ("depth", "<f4"), ("uncertainty", "<f4"),
                          ("track_code", "u1"), ("list_series", "<u2")])
        t = root.create_dataset("tracking_list", shape=(0,), maxshape=(None,), dtype=track, chunks=(10,))
        t.attrs["Tracking List Length"] = np.uint32(0)
    return buf.getvalue()
