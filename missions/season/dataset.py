"""The season's Parquet dataset: corrected soundings of many runs, partitioned, catalogued.

Layout (docs/survey.md, "A season of surveys")::

    DATASET/
      catalogue.json                     runs, their partitions, the dataset's CRS
      soundings/reach=R/tile=E_N/date=YYYY-MM-DD/RUNID.parquet

A run is named by the SHA-256 of its log's bytes (``run_id``), so a log ingested twice,
under any name, is stored once. Each partition file is written whole through a temp
file and a rename (``drivers.shared.fileio.atomic_write``); the catalogue is rewritten the
same way after the run's last partition, and readers read only the files the
catalogue lists: a kill mid-ingest leaves files no reader sees, and the next ingest
of that log writes them again under the same names.

pyarrow is imported inside the functions (the ``season`` extra).
"""

from __future__ import annotations

import contextlib
import datetime as dt
import json
import re
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from missions.survey.errors import SurveyInputError

FloatArray = npt.NDArray[np.float64]

CATALOGUE = "catalogue.json"
SOUNDINGS = "soundings"
FORMAT = "riverine-season-dataset"
VERSION = 1
#: Partition tiles: a square of this side in the map CRS (1 km holds a reach's width).
PARTITION_M = 1000.0
#: ``flags`` bits.
FLAG_REJECTED = 1  # the spike filter rejected it (datum ingest only); not gridded
FLAG_CORRECTED = 2  # depth and position carry the hydrographic corrections
REACH_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")

COLUMNS = ("x_m", "y_m", "lon", "lat", "depth_m", "bed_elevation_m", "depth_below_datum_m",
           "tvu95_m", "thu95_m", "t_ns", "seq", "flags", "run_id", "boat")


@dataclass(frozen=True, slots=True)
class Soundings:
    """One run's soundings, ready to store (every array the same length)."""

    x: FloatArray
    y: FloatArray
    lon: FloatArray
    lat: FloatArray
    depth_m: FloatArray
    bed_elevation_m: FloatArray
    depth_below_datum_m: FloatArray
    tvu95_m: FloatArray
    thu95_m: FloatArray
    t_ns: npt.NDArray[np.int64]
    flags: npt.NDArray[np.uint8]
    epsg: int
    datum: str  # the vertical datum's label, "" without one

    @property
    def n(self) -> int:
        return len(self.x)


def run_id_of(path: Path) -> str:
    """The run's id: the first 16 hex digits of the SHA-256 of the log's bytes."""
    from missions.survey.logs import content_hash

    try:
        digest = content_hash(path)
    except FileNotFoundError as err:
        raise SurveyInputError(f"{path}: no such log file") from err
    except OSError as err:
        raise SurveyInputError(f"{path}: cannot read: {err.strerror or err}") from err
    return digest[:16]


def check_dataset_path(root: Path, *, must_exist: bool) -> None:
    """A dataset is a directory holding ``catalogue.json`` (or, to ingest into, a new or empty one)."""
    if root.exists() and not root.is_dir():
        raise SurveyInputError(f"{root}: is a file, not a dataset directory")
    if must_exist and not (root / CATALOGUE).is_file():
        what = "does not exist" if not root.exists() else f"has no {CATALOGUE}"
        raise SurveyInputError(f"{root}: not a soundings dataset ({what}); make one with `riverine survey ingest`")
    if root.is_dir() and not (root / CATALOGUE).exists() and any(
            p.name not in (".lock", SOUNDINGS) for p in root.iterdir()):
        raise SurveyInputError(f"{root}: a directory with other files and no {CATALOGUE}; "
                               "give a new or empty directory for a new dataset")


def load_catalogue(root: Path) -> dict[str, Any]:
    """The catalogue (an empty one for a new dataset). Bad content is an error naming the file."""
    path = root / CATALOGUE
    if not path.exists():
        return {"format": FORMAT, "version": VERSION, "crs": None, "partition_m": PARTITION_M, "runs": []}
    try:
        cat = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as err:
        raise SurveyInputError(f"{path}: cannot read the catalogue: {err}") from err
    if not isinstance(cat, dict) or cat.get("format") != FORMAT:
        raise SurveyInputError(f"{path}: field format: expected {FORMAT!r}, got {cat.get('format') if isinstance(cat, dict) else cat!r}")
    if cat.get("version") != VERSION:
        raise SurveyInputError(f"{path}: field version: expected {VERSION}, got {cat.get('version')!r}")
    return cat


def _save_catalogue(root: Path, cat: dict[str, Any]) -> None:
    from drivers.shared.fileio import atomic_write

    atomic_write(root / CATALOGUE, (json.dumps(cat, indent=1, allow_nan=False) + "\n").encode())


@contextlib.contextmanager
def _locked(root: Path) -> Iterator[None]:
    """One ingest at a time per dataset (a second waits)."""
    import fcntl

    root.mkdir(parents=True, exist_ok=True)
    with (root / ".lock").open("a") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


def _table(s: Soundings, run_id: str, boat: str) -> Any:
    import pyarrow as pa

    n = s.n
    return pa.table({
        "x_m": s.x, "y_m": s.y, "lon": s.lon, "lat": s.lat, "depth_m": s.depth_m,
        "bed_elevation_m": s.bed_elevation_m, "depth_below_datum_m": s.depth_below_datum_m,
        "tvu95_m": s.tvu95_m, "thu95_m": s.thu95_m, "t_ns": s.t_ns,
        "seq": np.arange(n, dtype=np.int64), "flags": s.flags,
        "run_id": pa.DictionaryArray.from_arrays(np.zeros(n, np.int32), [run_id]),
        "boat": pa.DictionaryArray.from_arrays(np.zeros(n, np.int32), [boat]),
    })


def _parquet_bytes(table: Any) -> bytes:
    import pyarrow as pa
    import pyarrow.parquet as pq

    sink = pa.BufferOutputStream()
    pq.write_table(table, sink, compression="zstd", row_group_size=1 << 17)
    return bytes(sink.getvalue().to_pybytes())


def _extent(x: FloatArray, y: FloatArray) -> list[float]:
    return [round(float(x.min()), 3), round(float(y.min()), 3), round(float(x.max()), 3), round(float(y.max()), 3)]


def _utc(t_ns: int) -> str:
    return dt.datetime.fromtimestamp(t_ns / 1e9, dt.UTC).isoformat(timespec="seconds")


@dataclass(frozen=True, slots=True)
class Run:
    """A log to ingest, read and checked."""

    path: Path
    run_id: str
    boat: str
    soundings: Soundings


def write_run(root: Path, cat: dict[str, Any], run: Run, reach: str) -> dict[str, Any]:
    """Write one run's partitions, then the catalogue naming them (the commit point)."""
    s = run.soundings
    part_m = float(cat["partition_m"])
    table = _table(s, run.run_id, run.boat)
    te = np.floor(s.x / part_m).astype(np.int64)
    tn = np.floor(s.y / part_m).astype(np.int64)
    day = (s.t_ns // 86_400_000_000_000).astype(np.int64)
    key = np.stack([te, tn, day], axis=1)
    uniq, inv = np.unique(key, axis=0, return_inverse=True)
    inv = inv.ravel()
    parts = []
    from drivers.shared.fileio import atomic_write

    for j, (e, nn, d) in enumerate(uniq):
        idx = np.flatnonzero(inv == j)
        date = (dt.date(1970, 1, 1) + dt.timedelta(days=int(d))).isoformat()
        rel = f"{SOUNDINGS}/reach={reach}/tile={int(e)}_{int(nn)}/date={date}/{run.run_id}.parquet"
        atomic_write(root / rel, _parquet_bytes(table.take(idx)), make_dirs=True)
        parts.append({"path": rel, "rows": len(idx), "date": date, "tile": [int(e), int(nn)],
                      "extent_m": _extent(s.x[idx], s.y[idx])})
    rejected = int(np.count_nonzero(s.flags & FLAG_REJECTED))
    entry = {
        "run_id": run.run_id, "log": run.path.name, "boat": run.boat, "reach": reach,
        "t_start_utc": _utc(int(s.t_ns.min())), "t_end_utc": _utc(int(s.t_ns.max())),
        "t_start_ns": int(s.t_ns.min()), "t_end_ns": int(s.t_ns.max()),
        "extent_m": _extent(s.x, s.y),
        "extent_lonlat": [round(float(s.lon.min()), 7), round(float(s.lat.min()), 7),
                          round(float(s.lon.max()), 7), round(float(s.lat.max()), 7)],
        "soundings": s.n, "rejected": rejected, "corrected": bool(s.flags.size and s.flags[0] & FLAG_CORRECTED),
        "vertical_datum": s.datum, "partitions": parts,
        "ingested_utc": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
    }
    cat = dict(cat)
    if cat["crs"] is None:
        cat["crs"] = f"EPSG:{s.epsg}"
    cat["runs"] = [*cat["runs"], entry]
    _save_catalogue(root, cat)
    return cat


def _clean_temps(root: Path) -> None:
    """Temp files a killed ingest left beside its partitions (never listed, never read)."""
    base = root / SOUNDINGS
    if base.is_dir():
        for tmp in base.rglob(".*.tmp"):
            with contextlib.suppress(OSError):
                tmp.unlink()


def ingest(root: Path, runs: Sequence[Run], reach: str) -> tuple[list[dict[str, Any]], list[Run]]:
    """Add the runs not yet in the dataset; returns ``(entries written, runs already stored)``."""
    if not REACH_RE.match(reach):
        raise SurveyInputError(f"--reach: {reach!r}: expected letters, digits, '_', '-' or '.' (up to 64)")
    check_dataset_path(root, must_exist=False)
    with _locked(root):
        cat = load_catalogue(root)
        _clean_temps(root)
        crs = cat["crs"]
        for run in runs:
            mine = f"EPSG:{run.soundings.epsg}"
            if crs is not None and mine != crs:
                raise SurveyInputError(
                    f"{run.path}: its soundings are in {mine} (the UTM zone of the run) but the dataset "
                    f"{root} is in {crs}; ingest it into a dataset of {mine}; nothing was written")
            crs = crs or mine
        have = {r["run_id"] for r in cat["runs"]}
        written: list[dict[str, Any]] = []
        skipped: list[Run] = []
        for run in runs:
            if run.run_id in have:
                skipped.append(run)
                continue
            cat = write_run(root, cat, run, reach)
            have.add(run.run_id)
            written.append(cat["runs"][-1])
        return written, skipped


# ---------------------------------------------------------------- reading


@dataclass(frozen=True, slots=True)
class Selection:
    """The partitions a product reads: the reach and date range asked for, catalogued runs only."""

    root: str
    epsg: int
    parts: tuple[tuple[str, tuple[float, float, float, float], int], ...]  # path, extent, rows
    since_ns: int | None
    until_ns: int | None
    run_order: tuple[str, ...]  # acquisition order of the runs (start time, then id)

    @property
    def rows(self) -> int:
        return sum(p[2] for p in self.parts)

    def extent(self) -> tuple[float, float, float, float]:
        e = np.array([p[1] for p in self.parts], float)
        return float(e[:, 0].min()), float(e[:, 1].min()), float(e[:, 2].max()), float(e[:, 3].max())


def parse_day(text: str, option: str) -> int:
    """``YYYY-MM-DD`` (UTC midnight) or an ISO time, as UTC ns."""
    try:
        t = dt.datetime.fromisoformat(text)
    except ValueError as err:
        raise SurveyInputError(f"{option}: expected a date YYYY-MM-DD or an ISO time, got {text!r}") from err
    if t.tzinfo is None:
        t = t.replace(tzinfo=dt.UTC)
    return int(round(t.timestamp() * 1e9))


def select(root: Path, *, reach: Sequence[str] = (), since: str | None = None,
           until: str | None = None) -> Selection:
    """The catalogued partitions of the reaches (all if none) with soundings in [since, until)."""
    check_dataset_path(root, must_exist=True)
    cat = load_catalogue(root)
    since_ns = parse_day(since, "--since") if since else None
    until_ns = parse_day(until, "--until") if until else None
    known = {r["reach"] for r in cat["runs"]}
    for r in reach:
        if r not in known:
            raise SurveyInputError(f"--reach: {r!r} is not in {root / CATALOGUE} (reaches: {', '.join(sorted(known)) or 'none'})")
    runs = [r for r in cat["runs"] if (not reach or r["reach"] in reach)
            and (since_ns is None or r["t_end_ns"] >= since_ns)
            and (until_ns is None or r["t_start_ns"] < until_ns)]
    runs.sort(key=lambda r: (r["t_start_ns"], r["run_id"]))
    parts = []
    for r in runs:
        for p in r["partitions"]:
            day0 = parse_day(p["date"], "date")
            if since_ns is not None and day0 + 86_400_000_000_000 <= since_ns:
                continue
            if until_ns is not None and day0 >= until_ns:
                continue
            parts.append((p["path"], tuple(p["extent_m"]), int(p["rows"])))
    if not parts:
        raise SurveyInputError(f"{root}: no soundings for reach {', '.join(reach) or 'any'}"
                               f"{' since ' + since if since else ''}{' until ' + until if until else ''}")
    epsg = int(str(cat["crs"]).removeprefix("EPSG:"))
    return Selection(str(root), epsg, tuple(parts), since_ns, until_ns, tuple(r["run_id"] for r in runs))


def read_box(sel: Selection, box: tuple[float, float, float, float] | None,
             columns: Sequence[str] = ("x_m", "y_m", "depth_m")) -> dict[str, Any]:
    """The selection's gridded soundings (not rejected) inside ``box`` (None: all), in acquisition
    order (runs by start time, each by ``seq``); ``run`` is the run's rank in that order. Only the partitions whose extent meets the box
    are opened; a worker reads its own tile this way."""
    import pyarrow as pa
    import pyarrow.compute as pc
    import pyarrow.parquet as pq

    cols = list(dict.fromkeys([*columns, "t_ns", "seq", "flags", "run_id"]))
    tables = []
    for rel, ext, _rows in sel.parts:
        if box is not None and (ext[0] >= box[2] or ext[2] < box[0] or ext[1] >= box[3] or ext[3] < box[1]):
            continue
        filt = pc.bit_wise_and(pc.field("flags"), FLAG_REJECTED) == 0
        if box is not None:
            filt = filt & (pc.field("x_m") >= box[0]) & (pc.field("x_m") < box[2]) \
                & (pc.field("y_m") >= box[1]) & (pc.field("y_m") < box[3])
        if sel.since_ns is not None:
            filt = filt & (pc.field("t_ns") >= sel.since_ns)
        if sel.until_ns is not None:
            filt = filt & (pc.field("t_ns") < sel.until_ns)
        path = Path(sel.root) / rel
        try:
            t = pq.read_table(path, columns=cols, filters=filt)
        except (OSError, pa.ArrowException) as err:
            raise SurveyInputError(f"{path}: cannot read this partition: {err}") from err
        if t.num_rows:
            tables.append(t.cast(t.schema.set(t.schema.get_field_index("run_id"), pa.field("run_id", pa.string()))))
    order = {r: i for i, r in enumerate(sel.run_order)}
    if not tables:
        return {c: np.zeros(0) for c in [*columns, "run"]}
    t = pa.concat_tables(tables)
    rid = t.column("run_id").combine_chunks().dictionary_encode()
    ranks = np.array([order[str(v)] for v in rid.dictionary.to_pylist()], np.int64)
    run_rank = ranks[np.asarray(rid.indices)]
    idx = np.lexsort((t.column("seq").to_numpy(), run_rank))
    out = {c: t.column(c).to_numpy()[idx] for c in columns}
    out["run"] = run_rank[idx]
    return out
