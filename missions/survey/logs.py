"""Read the recorder's MCAP logs (docs/contracts.md) into arrays.

Only the ``mcap`` package and the contract: ``missions`` never imports ``onboard``.
Several files (a split run, or a day of runs) are read as one survey, in time order.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from missions.survey.errors import NoSoundingsError, SurveyInputError

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]

DEPTH_TOPIC = "/depth"
FIX_TOPIC = "/gps/fix"
PLAN_ATTACHMENT = "plan.plan"


@dataclass(frozen=True, slots=True)
class SurveyLog:
    """Soundings and fixes of one or more runs, each in time order.

    ``sounding_ok`` marks soundings usable for the map: the recorder's ``valid``
    flag, a depth and a position. Times are UTC ns: the sounding's ``timestamp``
    (falling back to the log time), the fixes' log time.
    """

    sounding_t_ns: IntArray
    latitude: FloatArray
    longitude: FloatArray
    depth_m: FloatArray
    sounding_ok: BoolArray
    sounding_run: IntArray  # index into ``files``: tracks never join across files
    fix_t_ns: IntArray
    fix_latitude: FloatArray
    fix_longitude: FloatArray
    fix_run: IntArray
    plans: tuple[str, ...]
    files: tuple[str, ...]
    #: Said while reading: a log given twice under two names (counted once), and the like.
    warnings: tuple[str, ...] = ()

    @property
    def n_valid(self) -> int:
        return int(self.sounding_ok.sum())

    def valid_soundings(self) -> tuple[FloatArray, FloatArray, FloatArray]:
        """``(lon, lat, depth_m)`` of the usable soundings, in time order."""
        ok = self.sounding_ok
        if not ok.any():
            raise NoSoundingsError(
                f"no valid positioned sounding on {DEPTH_TOPIC} in {', '.join(self.files)} "
                f"({len(ok)} depth messages)"
            )
        return self.longitude[ok], self.latitude[ok], self.depth_m[ok]


def _num(v: Any) -> float:
    return float(v) if isinstance(v, int | float) and not isinstance(v, bool) else float("nan")


def read_logs(paths: Sequence[str | os.PathLike[str]]) -> SurveyLog:
    """Read ``/depth`` and ``/gps/fix`` (and the attached plan) from MCAP files."""
    from mcap.reader import make_reader

    if not paths:
        raise SurveyInputError("no MCAP log given")
    seen: set[Path] = set()
    for path in paths:
        real = Path(path).resolve()
        if real in seen:
            # Read twice, every sounding would count twice (coverage, the variogram).
            raise SurveyInputError(f"{path}: given more than once")
        seen.add(real)
    s_t: list[int] = []
    s_lat: list[float] = []
    s_lon: list[float] = []
    s_d: list[float] = []
    s_ok: list[bool] = []
    s_run: list[int] = []
    f_run: list[int] = []
    f_t: list[int] = []
    f_lat: list[float] = []
    f_lon: list[float] = []
    plans: list[str] = []
    warnings: list[str] = []
    # A log is recognised by its content, not its name: a copy, a hard link or a pulled
    # duplicate of a file already read adds nothing (its soundings would count twice in
    # the grid, the variogram and the coverage). The same sounding (same time, place and
    # depth) from a second file -- a recovered copy, overlapping parts -- is dropped too.
    by_hash: dict[str, Path] = {}
    sounding_keys: dict[tuple[float, ...], int] = {}
    for run, path in enumerate(paths):
        p = Path(path)
        try:
            digest: str | None = content_hash(p)
        except OSError:
            digest = None  # the reader says why
        if digest is not None and digest in by_hash:
            warnings.append(f"{p}: same content as {by_hash[digest]} (already read); counted once")
            continue
        if digest is not None:
            by_hash[digest] = p
        repeats: dict[int, int] = {}
        try:
            with p.open("rb") as fh:
                # CRCs checked: a damaged chunk is an error here, never soundings made of noise.
                reader = make_reader(fh, validate_crcs=True)
                for _schema, channel, msg in reader.iter_messages(topics=[DEPTH_TOPIC, FIX_TOPIC]):
                    try:
                        body = json.loads(msg.data)
                    except (ValueError, UnicodeDecodeError) as err:
                        raise SurveyInputError(
                            f"{p}: message on {channel.topic} at log_time {msg.log_time} is not JSON: {err}"
                        ) from err
                    if channel.topic == DEPTH_TOPIC:
                        lat, lon = _num(body.get("latitude")), _num(body.get("longitude"))
                        depth = _num(body.get("depth_m"))
                        t_ns = _stamp_ns(body.get("timestamp"), msg.log_time)
                        key = (t_ns, *(v if v == v else math.inf for v in (lat, lon, depth)))
                        first = sounding_keys.setdefault(key, run)
                        if first != run:
                            repeats[first] = repeats.get(first, 0) + 1
                            continue
                        # Order by the sounding's own time where given: the recorder
                        # logs a sounding once its bracketing fix has arrived.
                        s_t.append(t_ns)
                        s_run.append(run)
                        s_lat.append(lat)
                        s_lon.append(lon)
                        s_d.append(depth)
                        s_ok.append(
                            body.get("valid") is True
                            and np.isfinite(lat)
                            and np.isfinite(lon)
                            and np.isfinite(depth)
                        )
                    else:
                        lat, lon = _num(body.get("latitude")), _num(body.get("longitude"))
                        if np.isfinite(lat) and np.isfinite(lon):
                            f_t.append(msg.log_time)
                            f_run.append(run)
                            f_lat.append(lat)
                            f_lon.append(lon)
                fh.seek(0)
                plans.extend(_plan_attachments(make_reader(fh).iter_attachments()))
            for first, n in repeats.items():
                warnings.append(f"{p}: {n:,} sounding(s) already read from {paths[first]} "
                                "(same time, position and depth); counted once")
        except FileNotFoundError as err:
            raise SurveyInputError(f"{p}: no such log file") from err
        except SurveyInputError:
            raise
        except _damage_errors() as err:
            raise SurveyInputError(
                f"{p}: damaged or unfinished MCAP log ({type(err).__name__}: {err}); "
                f"run `riverine logs recover {p}` (it keeps every chunk that verifies)"
            ) from err
    # Time order within each file; files in the order given.
    st = np.asarray(s_t, np.int64)
    srun = np.asarray(s_run, np.int64)
    order = np.lexsort((st, srun))
    ft = np.asarray(f_t, np.int64)
    frun = np.asarray(f_run, np.int64)
    forder = np.lexsort((ft, frun))
    return SurveyLog(
        sounding_t_ns=st[order],
        latitude=np.asarray(s_lat, float)[order],
        longitude=np.asarray(s_lon, float)[order],
        depth_m=np.asarray(s_d, float)[order],
        sounding_ok=np.asarray(s_ok, bool)[order],
        sounding_run=srun[order],
        fix_t_ns=ft[forder],
        fix_latitude=np.asarray(f_lat, float)[forder],
        fix_longitude=np.asarray(f_lon, float)[forder],
        fix_run=frun[forder],
        plans=tuple(plans),
        files=tuple(str(p) for p in paths),
        warnings=tuple(warnings),
    )


def content_hash(path: Path) -> str:
    """SHA-256 (hex) of the file's bytes, read in 1 MiB blocks: how a log is known by its
    content, here and in a season's dataset (raises OSError)."""
    h = hashlib.sha256()
    with path.open("rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _damage_errors() -> tuple[type[BaseException], ...]:
    """What the ``mcap`` reader raises on a cut or damaged file.

    A bad CRC is a ``ValueError``; a damaged chunk a ``ZstdError`` (lz4: ``RuntimeError``);
    a damaged summary a ``KeyError`` (a message on a channel the summary lacks) or
    ``struct.error``.
    """
    import struct

    import zstandard
    from mcap.exceptions import McapError

    return (McapError, ValueError, KeyError, struct.error, zstandard.ZstdError, RuntimeError,
            EOFError, IndexError, UnicodeDecodeError)


def _stamp_ns(stamp: Any, default: int) -> int:
    if isinstance(stamp, dict):
        sec, nsec = stamp.get("sec"), stamp.get("nsec")
        if isinstance(sec, int) and isinstance(nsec, int):
            return sec * 1_000_000_000 + nsec
    return default


def _plan_attachments(attachments: Iterable[Any]) -> list[str]:
    out = []
    for att in attachments:
        if att.name == PLAN_ATTACHMENT:
            out.append(bytes(att.data).decode("utf-8"))
    return out
