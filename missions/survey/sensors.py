"""What the corrections read from the logs besides ``/depth``'s position and depth
(docs/contracts.md, issue 21): ``/attitude``, ``/gnss/raw``, ``/water/temperature``,
``/depth``'s raw range and temperature, and the ``riverine.survey_setup`` metadata.

All times are UTC ns (each message's ``timestamp``: the sample's own time), so
gauges (UTC with a zone) and soundings share one clock. Only the ``mcap`` package.
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from missions.survey.corrections import SurveySetup
from missions.survey.errors import SurveyInputError

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

ATTITUDE_TOPIC = "/attitude"
GNSS_RAW_TOPIC = "/gnss/raw"
TEMPERATURE_TOPIC = "/water/temperature"
DEPTH_TOPIC = "/depth"
SETUP_METADATA = "riverine.survey_setup"


@dataclass(frozen=True, slots=True)
class Series:
    t_ns: IntArray
    values: dict[str, FloatArray]

    @classmethod
    def empty(cls, *names: str) -> Series:
        return cls(np.zeros(0, np.int64), {n: np.zeros(0) for n in names})


@dataclass(frozen=True, slots=True)
class SensorLog:
    """Per sounding (aligned with ``SurveyLog``'s order): raw range, temperature; plus
    the attitude, GNSS and temperature series, and the setup of each file."""

    sounding_t_ns: IntArray
    raw_depth_m: FloatArray
    offset_m: FloatArray
    sounding_temperature_c: FloatArray
    attitude: Series  # roll_deg, pitch_deg, heading_deg
    gnss: Series  # alt_ellipsoid_m, h_acc_m, v_acc_m, fix_type, latitude, longitude
    temperature: Series  # temperature_c
    setups: tuple[SurveySetup | None, ...]  # one per file
    files: tuple[str, ...]
    setup_raw: tuple[dict[str, str], ...] = field(default_factory=tuple)


def _num(v: Any) -> float:
    return float(v) if isinstance(v, int | float) and not isinstance(v, bool) else float("nan")


def _stamp(body: dict[str, Any], default: int) -> int:
    st = body.get("timestamp")
    if isinstance(st, dict) and isinstance(st.get("sec"), int) and isinstance(st.get("nsec"), int):
        return int(st["sec"]) * 1_000_000_000 + int(st["nsec"])
    return default


def setup_from_metadata(meta: dict[str, str], source: str) -> SurveySetup:
    """The ``riverine.survey_setup`` record (JSON-encoded values) as a checked setup."""

    def get(key: str) -> Any:
        if key not in meta:
            return None
        try:
            return json.loads(meta[key])
        except ValueError as err:
            raise SurveyInputError(f"{source}: {SETUP_METADATA} {key}: {meta[key]!r} is not JSON") from err

    lever = get("antenna_to_transducer_m")
    if lever is None:
        lever = [0.0, 0.0, 0.0]
    if not (isinstance(lever, list) and len(lever) == 3 and all(isinstance(v, int | float) for v in lever)):
        raise SurveyInputError(f"{source}: {SETUP_METADATA} antenna_to_transducer_m: expected [f, s, d], got {lever!r}")

    def opt(key: str) -> float | None:
        v = get(key)
        if v is None:
            return None
        if not isinstance(v, int | float) or isinstance(v, bool):
            raise SurveyInputError(f"{source}: {SETUP_METADATA} {key}: expected a number or null, got {v!r}")
        return float(v)

    s = SurveySetup(
        lever_arm_m=(float(lever[0]), float(lever[1]), float(lever[2])),
        antenna_height_above_waterline_m=opt("antenna_height_above_waterline_m"),
        transducer_draft_m=opt("transducer_draft_m"),
        sounder_sound_speed_mps=opt("sounder_sound_speed_mps") or 1500.0,
        sound_speed_mps=opt("sound_speed_mps"),
        sounder_latency_s=opt("sounder_latency_s") or 0.0,
        source=f"{source}: {SETUP_METADATA}",
    )
    s.check()
    return s


def read_sensors(paths: Sequence[str | os.PathLike[str]]) -> SensorLog:
    from mcap.reader import make_reader

    s_t: list[int] = []
    s_run: list[int] = []
    s_raw: list[float] = []
    s_off: list[float] = []
    s_temp: list[float] = []
    att: dict[str, list[float]] = {"t": [], "roll_deg": [], "pitch_deg": [], "heading_deg": []}
    gn: dict[str, list[float]] = {k: [] for k in ("t", "alt_ellipsoid_m", "h_acc_m", "v_acc_m", "fix_type",
                                                    "latitude", "longitude")}
    tp: dict[str, list[float]] = {"t": [], "temperature_c": []}
    setups: list[SurveySetup | None] = []
    raws: list[dict[str, str]] = []
    topics = [DEPTH_TOPIC, ATTITUDE_TOPIC, GNSS_RAW_TOPIC, TEMPERATURE_TOPIC]
    for run, path in enumerate(paths):
        p = Path(path)
        with p.open("rb") as fh:
            reader = make_reader(fh, validate_crcs=True)
            for _schema, channel, msg in reader.iter_messages(topics=topics):
                body = json.loads(msg.data)
                t = _stamp(body, msg.log_time)
                topic = channel.topic
                if topic == DEPTH_TOPIC:
                    s_t.append(t)
                    s_run.append(run)
                    s_raw.append(_num(body.get("raw_depth_m")))
                    s_off.append(_num(body.get("offset_m")))
                    s_temp.append(_num(body.get("temperature_c")))
                elif topic == ATTITUDE_TOPIC:
                    att["t"].append(t)
                    for k in ("roll_deg", "pitch_deg", "heading_deg"):
                        att[k].append(_num(body.get(k)))
                elif topic == GNSS_RAW_TOPIC:
                    gn["t"].append(t)
                    for k in ("alt_ellipsoid_m", "h_acc_m", "v_acc_m", "fix_type", "latitude", "longitude"):
                        gn[k].append(_num(body.get(k)))
                else:
                    tp["t"].append(t)
                    tp["temperature_c"].append(_num(body.get("temperature_c")))
            fh.seek(0)
            meta: dict[str, str] | None = None
            for rec in make_reader(fh).iter_metadata():
                if rec.name == SETUP_METADATA:
                    meta = dict(rec.metadata)
            setups.append(setup_from_metadata(meta, str(p)) if meta is not None else None)
            raws.append(meta or {})
    st = np.asarray(s_t, np.int64)
    order = np.lexsort((st, np.asarray(s_run, np.int64)))

    def series(d: dict[str, list[float]]) -> Series:
        t = np.asarray(d["t"], np.int64)
        o = np.argsort(t, kind="stable")
        vals = {k: np.asarray(v, float)[o] for k, v in d.items() if k != "t"}
        ok = np.all([np.isfinite(v) for k, v in vals.items() if k in ("roll_deg", "temperature_c")], axis=0) \
            if any(k in vals for k in ("roll_deg", "temperature_c")) else np.ones(len(t), bool)
        return Series(t[o][ok], {k: v[ok] for k, v in vals.items()})

    return SensorLog(
        sounding_t_ns=st[order],
        raw_depth_m=np.asarray(s_raw, float)[order],
        offset_m=np.asarray(s_off, float)[order],
        sounding_temperature_c=np.asarray(s_temp, float)[order],
        attitude=series(att),
        gnss=series(gn),
        temperature=series(tp),
        setups=tuple(setups),
        files=tuple(str(p) for p in paths),
        setup_raw=tuple(raws),
    )
