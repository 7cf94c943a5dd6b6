"""Finding, reading and exporting the logs on disk (for ``riverine logs``)."""

from __future__ import annotations

import csv
import io
import json
import re
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

from onboard.recorder.errors import LogFileError, RunNotFoundError
from onboard.recorder.recover import DECODE_ERRORS, is_complete, verify

_NAME = re.compile(r"(?P<stamp>\d{8}T\d{6}Z)_(?P<run>[A-Za-z0-9-]+?)(?:_part(?P<part>\d+))?\.mcap")


@dataclass(slots=True)
class LogFile:
    path: Path
    stamp: str
    run_id: str
    part: int
    size: int
    complete: bool
    messages: dict[str, int] = field(default_factory=dict)
    start_ns: int | None = None
    end_ns: int | None = None

    @property
    def run_key(self) -> str:
        return f"{self.stamp}_{self.run_id}"

    def to_json(self) -> dict[str, Any]:
        return {
            "file": self.path.name, "path": str(self.path), "run": self.run_key,
            "run_id": self.run_id, "part": self.part, "bytes": self.size,
            "complete": self.complete, "messages": self.messages,
            "start_ns": self.start_ns, "end_ns": self.end_ns,
        }


def parse_name(path: Path) -> tuple[str, str, int] | None:
    m = _NAME.fullmatch(path.name)
    if m is None:
        return None
    return m["stamp"], m["run"], int(m["part"] or 1)


def describe(path: Path) -> LogFile:
    """One file's run, part, size and (for finished files) message counts and time span."""
    parsed = parse_name(path) or ("", path.stem, 1)
    size = path.stat().st_size
    lf = LogFile(path, parsed[0], parsed[1], parsed[2], size, is_complete(path))
    if lf.complete:
        from mcap.reader import make_reader

        try:
            with open(path, "rb") as f:
                summary = make_reader(f).get_summary()
        except Exception as err:  # a corrupt summary: list it, let `recover` say more
            raise LogFileError(f"{path}: unreadable summary: {err}") from err
        if summary is not None and summary.statistics is not None:
            st = summary.statistics
            counts = st.channel_message_counts
            lf.messages = {c.topic: counts.get(cid, 0) for cid, c in summary.channels.items()}
            if st.message_count:
                lf.start_ns, lf.end_ns = st.message_start_time, st.message_end_time
    return lf


def list_logs(logs_dir: Path) -> list[LogFile]:
    if not logs_dir.is_dir():
        raise LogFileError(f"{logs_dir}: no such logs directory")
    out = []
    for p in sorted(logs_dir.glob("*.mcap")):
        try:
            out.append(describe(p))
        except LogFileError:
            out.append(LogFile(p, *(parse_name(p) or ("", p.stem, 1)), p.stat().st_size, False))
    out.sort(key=lambda lf: (lf.stamp, lf.run_id, lf.part))
    return out


def run_files(logs_dir: Path, run: str) -> list[Path]:
    """The files of a run, in part order. ``run`` is a run id, ``<stamp>_<id>``, a file name or a path."""
    p = Path(run)
    if p.suffix == ".mcap" and p.is_file():
        return [p]
    files = list_logs(logs_dir)
    for attr in ("run_key", "run_id", "name"):
        hit = [f for f in files if (f.path.name if attr == "name" else getattr(f, attr)) == run]
        if hit:
            keys = {f.run_key for f in hit}
            if len(keys) > 1:
                latest = max(keys)
                hit = [f for f in hit if f.run_key == latest]
            return [f.path for f in sorted(hit, key=lambda f: f.part)]
    known = ", ".join(sorted({f.run_key for f in files})) or "none"
    raise RunNotFoundError(f"run {run!r}: not found in {logs_dir} (runs: {known})")


def iter_topic(path: Path, topic: str) -> Iterator[tuple[int, dict[str, Any]]]:
    """(log_time, decoded JSON) of every message on ``topic``, in log-time order."""
    from mcap.reader import make_reader

    _check_readable(path)
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        try:
            for _schema, _channel, msg in reader.iter_messages(topics=[topic], log_time_order=True):
                yield msg.log_time, json.loads(msg.data)
        except DECODE_ERRORS + (KeyError,) as err:
            raise LogFileError(f"{path}: damaged ({type(err).__name__}: {err}); {_RECOVER_HINT} {path}`") from err


_RECOVER_HINT = "run `riverine logs recover"


def _check_readable(path: Path) -> None:
    if not is_complete(path):
        raise LogFileError(f"{path}: unfinished file (no summary); {_RECOVER_HINT} {path}`")


def check_intact(path: Path) -> None:
    """Raise ``LogFileError`` unless ``path`` is finished and every CRC in it verifies."""
    _check_readable(path)
    problem = verify(path)
    if problem:
        raise LogFileError(f"{path}: damaged ({problem}); {_RECOVER_HINT} {path}` "
                           "(it keeps every chunk that verifies)")


DEPTH_COLUMNS = [
    "utc", "latitude", "longitude", "depth_m", "raw_depth_m", "offset_m", "temperature_c",
    "valid", "flags", "position_age_s", "bracket_s", "source", "talker", "t_mono_ns",
    "t_sounding_mono_ns", "log_time_ns", "sentence",
]


def _utc(ts: dict[str, int]) -> str:
    import datetime as dt

    t = dt.datetime.fromtimestamp(ts["sec"], tz=dt.UTC).replace(microsecond=ts["nsec"] // 1000)
    return t.strftime("%Y-%m-%dT%H:%M:%S.%fZ")


def export_depth(paths: list[Path], fmt: str, out: IO[str], valid_only: bool | None = None) -> int:
    """Write the run's soundings as csv (every field), xyz (lon lat depth) or geojson.

    XYZ and GeoJSON hold only valid soundings by default (what a depth map uses);
    CSV holds all, with the ``valid`` and ``flags`` columns. Returns the count written.
    """
    keep_valid = (fmt != "csv") if valid_only is None else valid_only
    for path in paths:  # before the first byte is written: no half export on stdout
        check_intact(path)
    n = 0
    if fmt == "csv":
        w = csv.writer(out, lineterminator="\n")
        w.writerow(DEPTH_COLUMNS)
    features: list[dict[str, Any]] = []
    for path in paths:
        for log_time, m in iter_topic(path, "/depth"):
            if keep_valid and not m["valid"]:
                continue
            if fmt == "csv":
                w.writerow([
                    _utc(m["timestamp"]), _num(m["latitude"], 9), _num(m["longitude"], 9),
                    _num(m["depth_m"], 3), _num(m["raw_depth_m"], 3), _num(m["offset_m"], 3),
                    _num(m["temperature_c"], 2), int(m["valid"]), ";".join(m["flags"]),
                    _num(m["position_age_s"], 4), _num(m["bracket_s"], 4), m["source"],
                    m["talker"], m["t_mono_ns"], m["t_sounding_mono_ns"], log_time, m["sentence"],
                ])
            elif m["latitude"] is None or m["depth_m"] is None:
                continue
            elif fmt == "xyz":
                out.write(f"{m['longitude']:.9f} {m['latitude']:.9f} {m['depth_m']:.3f}\n")
            elif fmt == "geojson":
                features.append({
                    "type": "Feature",
                    "geometry": {"type": "Point", "coordinates": [m["longitude"], m["latitude"]]},
                    "properties": {
                        "depth_m": m["depth_m"], "utc": _utc(m["timestamp"]),
                        "valid": m["valid"], "flags": m["flags"],
                        "temperature_c": m["temperature_c"],
                    },
                })
            else:
                raise LogFileError(f"--format {fmt!r}: expected csv, xyz or geojson")
            n += 1
    if fmt == "geojson":
        json.dump({"type": "FeatureCollection", "features": features}, out)
        out.write("\n")
    return n


def _num(x: float | None, digits: int) -> str:
    return "" if x is None else f"{x:.{digits}f}"


def export_to_string(paths: list[Path], fmt: str) -> str:
    buf = io.StringIO()
    export_depth(paths, fmt, buf)
    return buf.getvalue()
