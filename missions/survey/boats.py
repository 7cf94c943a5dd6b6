"""Several boats' logs as one survey (issue 24): each boat's logs corrected on their own,
then the soundings put together.

Two boats survey at the same time. Read as one log, their fixes, attitude and soundings
would interleave in time and every sounding would be placed with whichever boat's
position and attitude came nearest in time: the crossline check over a two-boat demo
was off by 0.74 m on average. So the logs are grouped by boat — by the plan attached to
each log, when the plans are parts of one fleet plan (``parameters.fleet``) — each group
is processed (:func:`missions.survey.process.process`: corrections, TPU, spike filter) on
its own, and the results are concatenated: every sounding keeps its own boat's placement
and water level; spike filter pieces and rejections stay per boat.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import fields, is_dataclass, replace
from typing import Any

import numpy as np

from missions.survey.errors import SurveyInputError
from missions.survey.logs import SurveyLog, read_logs
from missions.survey.plans import SurveyPlan
from missions.survey.process import DatumOptions, Processed, process


def attached_plan(path: str) -> str | None:
    """The plan text attached to a log (``plan.plan``), or None."""
    from mcap.reader import make_reader

    from missions.survey.logs import _plan_attachments

    with open(path, "rb") as fh:
        plans = _plan_attachments(make_reader(fh).iter_attachments())
    return plans[0] if plans else None


def _fleet_boat(text: str | None) -> int | None:
    if text is None:
        return None
    try:
        fl = json.loads(text).get("riverine", {}).get("parameters", {}).get("fleet")
    except (ValueError, AttributeError):
        return None
    return int(fl["boat"]) if isinstance(fl, dict) and isinstance(fl.get("boat"), int) else None


def boat_groups(paths: Sequence[str]) -> list[list[str]]:
    """The logs by boat (in the order given); one group unless they are several boats' of
    one fleet plan."""
    groups: dict[int, list[str]] = {}
    for p in paths:
        boat = _fleet_boat(attached_plan(str(p)))
        if boat is None:
            return [list(paths)]
        groups.setdefault(boat, []).append(str(p))
    return list(groups.values())


def process_boats(paths: Sequence[str], log: SurveyLog, plan: SurveyPlan | None, opts: DatumOptions) -> Processed:
    """:func:`process` of the logs, boat by boat when they are several boats' (see the module)."""
    from missions.survey.sensors import read_sensors

    groups = boat_groups(paths)
    if len(groups) == 1:
        return process(log, read_sensors(list(paths)), plan, opts)
    prs = [process(read_logs(g), read_sensors(g), plan, opts) for g in groups]
    return merge_processed(prs)


def merge_processed(prs: list[Processed]) -> Processed:
    """Boats' processed soundings one after the other (one frame: the same UTM zone)."""
    frames = {pr.frame for pr in prs}
    if len(frames) > 1:
        raise SurveyInputError(f"the boats' logs lie in different UTM zones ({sorted(f.epsg for f in frames)}): "
                               "process them apart")
    ns = [pr.corrected.n for pr in prs]
    piece_off = np.cumsum([0] + [int(pr.piece.max()) + 1 if len(pr.piece) else 0 for pr in prs[:-1]])
    index_off = np.cumsum([0, *ns[:-1]])
    merged = replace(
        prs[0],
        corrected=_cat([pr.corrected for pr in prs], ns),
        tpu=_cat([pr.tpu for pr in prs], ns),
        lon=np.concatenate([pr.lon for pr in prs]), lat=np.concatenate([pr.lat for pr in prs]),
        piece=np.concatenate([pr.piece + off for pr, off in zip(prs, piece_off, strict=True)]),
        rejected=np.concatenate([pr.rejected for pr in prs]),
        rejections=[replace(r, index=r.index + int(off)) for pr, off in zip(prs, index_off, strict=True)
                    for r in pr.rejections],
        warnings=list(dict.fromkeys(w for pr in prs for w in pr.warnings)),
        lineage=list(dict.fromkeys(x for pr in prs for x in pr.lineage)),
        files=tuple(f for pr in prs for f in pr.files),
    )
    return merged


def _cat(objs: list[Any], ns: list[int]) -> Any:
    """Per-sounding arrays (length n of their own boat) concatenated, in dataclasses and dicts
    alike; anything else (the setup, switches, options) is the first boat's."""
    first = objs[0]
    if isinstance(first, np.ndarray):
        if all(isinstance(o, np.ndarray) and o.ndim >= 1 and len(o) == n for o, n in zip(objs, ns, strict=True)):
            return np.concatenate(objs)
        return first
    if is_dataclass(first) and not isinstance(first, type):
        return replace(first, **{f.name: _cat([getattr(o, f.name) for o in objs], ns)
                                 for f in fields(first) if f.init})
    if isinstance(first, dict) and all(isinstance(o, dict) and o.keys() == first.keys() for o in objs):
        return {k: _cat([o[k] for o in objs], ns) for k in first}
    return first
