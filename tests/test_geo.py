"""Local projection round trips to the millimetre over a reach-sized area."""

import numpy as np
from shapely.geometry import Polygon

from missions.river.geo import LocalProjection


def test_round_trip_and_scale() -> None:
    proj = LocalProjection(-80.0, 37.27)
    lon = np.array([-80.2, -80.0, -79.8])
    lat = np.array([37.2, 37.27, 37.35])
    x, y = proj.to_local(lon, lat)
    lon2, lat2 = proj.to_wgs84(x, y)
    assert np.max(np.abs(lon2 - lon)) < 1e-9 and np.max(np.abs(lat2 - lat)) < 1e-9
    # 0.01 degree of latitude is about 1110 m at this latitude.
    _, y1 = proj.to_local(-80.0, 37.28)
    assert abs(float(y1) - 1110.0) < 5.0


def test_geometry_round_trip() -> None:
    poly = Polygon([(-80.0, 37.0), (-79.99, 37.0), (-79.99, 37.01), (-80.0, 37.01)])
    proj = LocalProjection.around(poly)
    local = proj.geometry_to_local(poly)
    assert 0.8e6 < local.area < 1.0e6  # about 890 m x 1110 m
    back = proj.geometry_to_wgs84(local)
    assert back.symmetric_difference(poly).area < 1e-14
