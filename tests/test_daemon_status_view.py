"""The phone view of `riverine status --watch`: 60 columns, every field the crew needs."""

from __future__ import annotations

from typing import Any

from onboard.cli.status_view import WIDTH, progress_bar, render

FULL: dict[str, Any] = {
    "boat_id": "riverine-with-a-rather-long-boat-name-01",
    "pid": 41234, "uptime_s": 7384.2,
    "mission": {"state": "running", "name": "neckar_heidelberg_reach_with_long_name.plan",
                "progress": 0.437, "items": 63, "current_item": 27,
                "line": {"id": 3, "index": 4, "count": 9, "role": "survey"}},
    "vehicle": {"connected": True, "mode": "AUTO", "armed": True,
                "fix": {"type": "3D", "satellites": 14, "hdop": 0.7},
                "battery": {"voltage_v": 14.83, "remaining_pct": 76}},
    "depth": {"depth_m": 3.421, "age_s": 0.3, "temperature_c": 12.1},
    "sonar": {"recording": True, "ping_hz": 15.0, "range_m": 30, "errors": []},
    "recorder": {"file": "20261214T010203Z_0123456789abcdef0123456789.mcap",
                 "bytes": 12_400_000},
    "tasks": {"sensor:sidescan": {"state": "backoff", "last_error":
                                  "OSError: [Errno 5] Input/output error on /dev/ttyUSB1"}},
}


def test_every_line_fits_a_phone_and_shows_what_the_crew_needs() -> None:
    lines = render(FULL)
    assert all(len(ln) <= WIDTH for ln in lines), [len(ln) for ln in lines]
    text = "\n".join(lines)
    assert "RUNNING" in text and "AUTO armed" in text
    assert " 44%" in text and "27/63" in text
    assert "line  4/9 (survey)" in text
    assert "depth 3.42 m" in text
    assert "fix   3D  sats 14  hdop 0.7" in text
    assert "sonar REC 15 Hz 30 m ok" in text
    assert "batt  14.8 V  76 %" in text
    assert "12.4 MB" in text and ".mcap" in text
    assert "! sensor:sidescan: backoff" in text
    assert "daemon pid 41234  up 2h03m" in text  # which process holds the boat


def test_progress_bar_is_proportional() -> None:
    assert progress_bar(0.5, 10) == "[#####-----]"
    assert progress_bar(2.0, 4) == "[####]"
    assert progress_bar(-1, 4) == "[----]"
    bar_line = next(ln for ln in render(FULL) if ln.startswith("["))
    inner = bar_line[1:bar_line.index("]")]
    assert abs(inner.count("#") / len(inner) - 0.437) < 0.03


def test_an_empty_status_still_renders() -> None:
    lines = render({})
    assert all(len(ln) <= WIDTH for ln in lines)
    assert any(ln.startswith("depth --") for ln in lines)
    assert any(ln.startswith("log   not recording") for ln in lines)


def test_a_disarmed_boat_says_whether_the_autopilot_is_ready_in_its_own_words() -> None:
    v = {"connected": True, "mode": "HOLD", "armed": False}
    ready = render({"vehicle": {**v, "readiness": {"ready": True, "reason": "ready to start"}}})
    assert "ready to start" in ready
    text = "\n".join(render({"vehicle": {**v, "readiness": {
        "ready": False, "reason": "PreArm: EKF3 waiting for GPS config data"}}}))
    assert "! not ready: PreArm: EKF3 waiting for GPS config data" in text
    # Once armed (under way) the line is noise: not shown.
    assert not any("ready" in ln for ln in render({"vehicle": {**v, "armed": True, "readiness": {
        "ready": True, "reason": "ready to start"}}}))
