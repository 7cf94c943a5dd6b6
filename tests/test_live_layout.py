"""The shipped layout (docs/foxglove-layout.json) is current, is in the format both
Foxglove's and Lichtblick's *Import from file…* read, uses only panels both have, and
names only topics and fields that the log and the live view carry, so it opens both
live and on a recorded file.

Neither app runs here (no display, and Foxglove's app is closed source): the import
checks restate Lichtblick's own (``validateLayoutData`` in
``packages/suite-base/src/util/layout.ts`` and the panel list in
``packages/suite-base/src/panels/index.ts``, Lichtblick 1.28.1, read with the search
tool); Foxglove's app reads the same exported format (the foxglove-sdk's example
layouts for its *Import from file…* are in it).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from onboard.daemon.live import foxglove_layout
from onboard.daemon.live_layout import binary_split
from onboard.recorder import schemas

pytest.importorskip("foxglove")

LAYOUT = Path(__file__).resolve().parent.parent / "docs" / "foxglove-layout.json"

#: Lichtblick 1.28.1's panel types (packages/suite-base/src/panels/index.ts).
LICHTBLICK_PANELS = {
    "3D", "DiagnosticStatusPanel", "DiagnosticSummary", "Image", "Indicator", "Gauge",
    "Teleop", "map", "Parameters", "Plot", "PieChart", "Publish", "CallService", "RawMessages",
    "RawMessagesVirtual", "RosOut", "StateTransitions", "Table", "TopicGraph", "SourceInfo",
    "GlobalVariableSliderPanel", "NodePlayground", "Tab", "PlaybackPerformance"}
#: The panel types of this layout in Foxglove's exported layouts (the type names of
#: Foxglove Studio 1.x, which Lichtblick kept: "map", and "RosOut" for the Log panel).
FOXGLOVE_PANELS = {"map", "Plot", "StateTransitions", "Indicator", "RawMessages", "RosOut"}


def _strings(node: Any) -> list[str]:
    if isinstance(node, dict):
        return [s for k, v in node.items() for s in _strings(k) + _strings(v)]
    if isinstance(node, list):
        return [s for v in node for s in _strings(v)]
    return [node] if isinstance(node, str) else []


def _leaves(tree: Any) -> list[str]:
    if isinstance(tree, str):
        return [tree]
    assert set(tree) <= {"direction", "first", "second", "splitPercentage"}, tree
    assert tree["direction"] in ("row", "column") and 0 < tree["splitPercentage"] < 100, tree
    return _leaves(tree["first"]) + _leaves(tree["second"])


@pytest.fixture(scope="module")
def doc() -> dict[str, Any]:
    return dict(json.loads(LAYOUT.read_text()))


def test_the_shipped_layout_is_the_generated_one(doc: dict[str, Any]) -> None:
    assert doc == json.loads(foxglove_layout()), (
        "docs/foxglove-layout.json is stale: python -m onboard.daemon.live > docs/foxglove-layout.json")


def test_lichtblick_would_import_it(doc: dict[str, Any]) -> None:
    # validateLayoutData: configById and globalVariables objects, playbackConfig.speed a
    # number; userNodes an object if present; layout a string or an object.
    assert isinstance(doc["configById"], dict) and isinstance(doc["globalVariables"], dict)
    assert isinstance(doc["playbackConfig"]["speed"], (int, float))
    assert isinstance(doc["userNodes"], dict)
    assert isinstance(doc["layout"], (str, dict))
    # Every panel is one Lichtblick has, every leaf of the tree has a config and
    # every config is on screen.
    types = {panel_id.split("!")[0] for panel_id in doc["configById"]}
    assert types <= LICHTBLICK_PANELS, types - LICHTBLICK_PANELS
    leaves = _leaves(doc["layout"])
    assert sorted(leaves) == sorted(doc["configById"]) and len(set(leaves)) == len(leaves)
    # Lichtblick draws only the series marked enabled.
    for panel_id, config in doc["configById"].items():
        for path in config.get("paths", []):
            assert path["enabled"] is True, (panel_id, path)
        assert config["lichtblickPanelTitle"] == config["foxglovePanelTitle"], panel_id


def test_foxglove_would_import_it(doc: dict[str, Any]) -> None:
    # The exported format of Foxglove's own layouts (the SDK's examples): the same keys.
    assert set(doc) == {"configById", "globalVariables", "userNodes", "playbackConfig", "layout"}
    types = {panel_id.split("!")[0] for panel_id in doc["configById"]}
    assert types == FOXGLOVE_PANELS


def test_every_topic_and_field_in_the_layout_exists(doc: dict[str, Any]) -> None:
    paths = [s for s in _strings(doc["configById"]) if s.startswith("/")]
    assert {"/gps/fix", "/track", "/mission/plan", "/depth.depth_m", "/mission/events.kind",
            "/vehicle/state", "/log"} <= set(paths)
    for p in paths:
        topic = next((t for t in schemas.TOPICS if p == t or p.startswith(t + ".")), None)
        assert topic is not None, f"{p}: no such topic in the log"
        field = p[len(topic) + 1:].split(".")[0]
        if field:
            assert field in schemas.TOPICS[topic]["properties"], f"{p}: no field {field!r}"
    # The map follows the boat; the plot shows depth.
    assert doc["configById"]["map!boat-track-and-plan"]["followTopic"] == "/gps/fix"


def test_an_n_way_split_keeps_its_proportions() -> None:
    tree = binary_split("column", [(3, "a"), (2, "b"), (3, "c"), (2, "d")])
    shares: dict[str, float] = {}

    def walk(node: Any, share: float) -> None:
        if isinstance(node, str):
            shares[node] = share
            return
        walk(node["first"], share * node["splitPercentage"] / 100)
        walk(node["second"], share * (1 - node["splitPercentage"] / 100))

    walk(tree, 100.0)
    assert shares == pytest.approx({"a": 30, "b": 20, "c": 30, "d": 20}, abs=0.01)
    assert binary_split("row", [(1, "only")]) == "only"
    with pytest.raises(ValueError, match="empty split"):
        binary_split("row", [])
