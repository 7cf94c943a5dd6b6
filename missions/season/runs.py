"""One log as the dataset stores it: today's readers and corrections, in the map CRS.

Without a datum option a run's soundings are what ``survey map`` grids today (the
logged depth at the logged position, valid soundings only); with one (``--gauge`` or
``--gnss-heights``) they are ``survey map``'s corrected soundings (``process``): the
transducer's position, depth below the surface, bed elevation and depth below the
datum, TVU/THU at 95 %, and the spike filter's rejections flagged (kept, not gridded).
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

import numpy as np

from missions.season.dataset import FLAG_CORRECTED, FLAG_REJECTED, Run, Soundings, run_id_of
from missions.survey.errors import SurveyInputError


def read_run(path: Path, *, boat: str | None, opts: Any, epsg: int | None) -> Run:
    """Read, correct (with ``opts``, a ``DatumOptions``) and project one log.

    ``epsg`` is the dataset's CRS, if it has one: the run's own UTM zone must match it.
    """
    from missions.survey.frame import UtmFrame
    from missions.survey.logs import read_logs

    rid = run_id_of(path)
    log = read_logs([path])
    for w in log.warnings:
        print(f"warning: {w}", file=sys.stderr)
    lon, lat, depth = log.valid_soundings()
    frame = UtmFrame.for_lonlat(float(np.median(lon)), float(np.median(lat)))
    if epsg is not None and frame.epsg != epsg:
        raise SurveyInputError(
            f"{path}: its soundings are in EPSG:{frame.epsg} ({frame.name}) but the dataset is in "
            f"EPSG:{epsg}; ingest it into a dataset of EPSG:{frame.epsg}; nothing was written")
    t = log.sounding_t_ns[log.sounding_ok]
    nan = np.full(len(lon), np.nan)
    if opts is None:
        x, y = frame.to_xy(lon, lat)
        s = Soundings(x, y, lon, lat, depth, nan, nan, nan, nan, t, np.zeros(len(lon), np.uint8),
                      frame.epsg, "")
    else:
        s = _corrected(path, log, opts)
    return Run(path, rid, boat or _boat_of(path), s)


def _corrected(path: Path, log: Any, opts: Any) -> Soundings:
    from missions.survey.process import process
    from missions.survey.sensors import read_sensors

    pr = process(log, read_sensors([path]), None, opts)
    for w in pr.warnings:
        print(f"warning: {path}: {w}", file=sys.stderr)
    c = pr.corrected
    flags = np.full(c.n, FLAG_CORRECTED, np.uint8)
    flags[pr.rejected] |= FLAG_REJECTED
    return Soundings(
        np.asarray(c.x, float), np.asarray(c.y, float), np.asarray(pr.lon, float), np.asarray(pr.lat, float),
        np.asarray(c.depth_below_surface_m, float), np.asarray(c.bed_elevation_m, float),
        np.asarray(c.depth_below_datum_m, float), np.asarray(pr.tpu.tvu95_m, float),
        np.asarray(pr.tpu.thu95_m, float), np.asarray(c.inputs.t_ns, np.int64), flags,
        pr.frame.epsg, opts.datum_label,
    )


def _boat_of(path: Path) -> str:
    """The boat named in the log's survey set-up metadata, else ``unnamed``."""
    from mcap.reader import make_reader

    try:
        with path.open("rb") as fh:
            for rec in make_reader(fh).iter_metadata():
                for key in ("boat", "boat_id", "vehicle"):
                    if rec.metadata.get(key):
                        return str(rec.metadata[key])
    except Exception:  # the log was read already: a summary without metadata names no boat
        return "unnamed"
    return "unnamed"
