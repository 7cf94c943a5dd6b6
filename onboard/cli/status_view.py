"""The text views of ``riverine status``: one-shot and ``--watch``.

``--watch`` is read on a phone over SSH, so every line fits in 60 columns and
nothing depends on colour. Pure functions of the status dict: tested directly.
"""

from __future__ import annotations

from typing import Any

from onboard.sensors import registry as sensor_kinds
from onboard.sensors.registry import fmt_num as _num

WIDTH = 60


def _get(d: Any, *path: str) -> Any:
    for p in path:
        if not isinstance(d, dict):
            return None
        d = d.get(p)
    return d


def _bytes(n: Any) -> str:
    if not isinstance(n, int | float):
        return "--"
    for unit in ("B", "kB", "MB", "GB"):
        if n < 1000 or unit == "GB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1000
    return "--"


def _uptime(s: Any) -> str:
    if not isinstance(s, int | float):
        return "--"
    m = int(s) // 60
    return f"{m // 60}h{m % 60:02d}m" if m >= 60 else f"{m}m{int(s) % 60:02d}s"


def progress_bar(fraction: float, width: int) -> str:
    fraction = min(1.0, max(0.0, fraction))
    filled = round(fraction * width)
    return "[" + "#" * filled + "-" * (width - filled) + "]"


def render(status: dict[str, Any], width: int = WIDTH) -> list[str]:
    """The status as lines of at most ``width`` columns."""
    lines = [*_mission_lines(status, width), *_sensor_lines(status), *_vehicle_lines(status),
             _log_line(status.get("recorder") or {}, width)]
    if isinstance(status.get("pid"), int):  # the daemon that holds the boat (its lock)
        lines.append(f"daemon pid {status['pid']}  up {_uptime(status.get('uptime_s'))}")
    for name, t in (status.get("tasks") or {}).items():
        if isinstance(t, dict) and t.get("state") not in ("running", None):
            lines.append(f"! {name}: {t.get('state')} {t.get('last_error') or ''}".rstrip())
    health = status.get("health") or {}
    if health and not health.get("ok") and health.get("detail") != "starting":
        lines.append(f"! {health.get('detail')}")
    return [ln[:width] for ln in lines]


def _mission_lines(status: dict[str, Any], width: int) -> list[str]:
    """The boat, its mode, the plan, the progress bar and the survey line."""
    m = status.get("mission") or {}
    v = status.get("vehicle") or {}
    lines: list[str] = []
    state = str(m.get("state", "?")).upper()
    lk_raw = v.get("link")
    lk: dict[str, Any] = lk_raw if isinstance(lk_raw, dict) else {}
    mode = v.get("mode") or (lk.get("state") if lk.get("state") not in (None, "up") else "no link")
    armed = "armed" if v.get("armed") else "disarmed" if v.get("connected") else ""
    head = f"  {state}  {mode} {armed}".rstrip()
    boat = str(status.get("boat_id", "?"))
    room = width - len(head)
    if len(boat) > room:
        boat = boat[:max(1, room - 1)] + "~"
    lines.append(boat + head)
    name = m.get("name")
    if name:
        lines.append(f"plan {name}")
    frac = float(m.get("progress") or 0.0)
    pct = f"{frac * 100:3.0f}%"
    item = ""
    if m.get("items"):
        item = f" {m.get('current_item', 0)}/{m['items']}"
    bar_w = width - len(pct) - len(item) - 3
    lines.append(f"{progress_bar(frac, bar_w)} {pct}{item}")
    line = m.get("line")
    if isinstance(line, dict) and line.get("count"):
        role = f" ({line['role']})" if line.get("role") else ""
        lines.append(f"line  {line.get('index', 0)}/{line['count']}{role}")
    else:
        lines.append("line  --")
    return lines


def _sensor_lines(status: dict[str, Any]) -> list[str]:
    """One line a sensor kind (``onboard/sensors``), as the kind writes it."""
    lines = []
    for kind in sensor_kinds.kinds().values():
        d = status.get(kind.status_key)
        lines.append(kind.status_line(d if isinstance(d, dict) else {}))
    return lines


def _vehicle_lines(status: dict[str, Any]) -> list[str]:
    v = status.get("vehicle") or {}
    fix = v.get("fix") or {}
    lines = [f"fix   {fix.get('type') or '--'}  sats {fix.get('satellites', '--')}  "
             f"hdop {_num(fix.get('hdop'), '.1f')}"]
    ready = v.get("readiness") or {}
    if ready and not v.get("armed"):
        # The executor's own decision (MissionExecutor.readiness): never "ready" when
        # `mission start` would refuse.
        lines.append("ready to start" if ready.get("ready") else f"! not ready: {ready.get('reason')}")
    b = v.get("battery") or {}
    lines.append(f"batt  {_num(b.get('voltage_v'), '.1f', ' V')}  "
                 f"{_num(b.get('remaining_pct'), '.0f', ' %')}")
    return lines


def _log_line(r: dict[str, Any], width: int) -> str:
    fname = r.get("file") or "not recording"
    size = _bytes(r.get("bytes")) if r.get("file") else ""
    room = width - 6 - len(size) - 2
    if len(fname) > room:
        fname = "~" + fname[-(room - 1):]
    return f"log   {fname}  {size}".rstrip()
