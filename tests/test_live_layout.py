"""The shipped Foxglove layout is current and names only topics and fields that the
log and the live view carry, so it opens both live and on a recorded file."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from onboard.daemon.live import foxglove_layout
from onboard.recorder import schemas

pytest.importorskip("foxglove")

LAYOUT = Path(__file__).resolve().parent.parent / "docs" / "foxglove-layout.json"


def _strings(node: Any) -> list[str]:
    if isinstance(node, dict):
        return [s for k, v in node.items() for s in _strings(k) + _strings(v)]
    if isinstance(node, list):
        return [s for v in node for s in _strings(v)]
    return [node] if isinstance(node, str) else []


def test_the_shipped_layout_is_the_generated_one() -> None:
    assert json.loads(LAYOUT.read_text()) == json.loads(foxglove_layout()), (
        "docs/foxglove-layout.json is stale: python -m onboard.daemon.live > docs/foxglove-layout.json")


def test_every_topic_and_field_in_the_layout_exists() -> None:
    doc = json.loads(LAYOUT.read_text())
    panels = [s for s in _strings(doc) if s in ("Map", "Plot", "StateTransitions", "Indicator",
                                                 "RawMessages", "Log")]
    assert {"Map", "Plot", "StateTransitions", "RawMessages", "Log"} <= set(panels)
    paths = [s for s in _strings(doc) if s.startswith("/")]
    assert {"/gps/fix", "/track", "/mission/plan", "/depth.depth_m", "/mission/events.kind",
            "/vehicle/state"} <= set(paths)
    for p in paths:
        topic = next((t for t in schemas.TOPICS if p == t or p.startswith(t + ".")), None)
        assert topic is not None, f"{p}: no such topic in the log"
        field = p[len(topic) + 1:].split(".")[0]
        if field:
            assert field in schemas.TOPICS[topic]["properties"], f"{p}: no field {field!r}"
