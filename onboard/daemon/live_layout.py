"""The layout shipped as ``docs/foxglove-layout.json``: one file that both Foxglove
and Lichtblick import (*Import from file…*), live and on a recorded log.

Each panel's settings come from the foxglove-sdk's layout model (``foxglove.layouts``),
so what Foxglove's panels mean by a setting is the SDK's business. The SDK writes its
own document format (``{"version": 1, "content": ...}``, for its notebook viewer),
which neither app's *Import from file…* reads: both read the format the apps export,
``configById`` + a binary ``layout`` tree + ``globalVariables``, ``userNodes`` and
``playbackConfig`` (Lichtblick checks exactly these: ``validateLayoutData`` in its
``packages/suite-base/src/util/layout.ts``; the SDK's own example layouts for
Foxglove's *Import from file…* are in it too). So the tree is converted here:

- panel ids are ``Type!title-in-words``, with the apps' type names where the SDK's differ
  (its ``Map`` and ``Log`` are the apps' ``map`` and ``RosOut``);
- an n-way split becomes nested two-way splits with the same proportions;
- a panel's title goes under both apps' keys (``foxglovePanelTitle``,
  ``lichtblickPanelTitle``); each ignores the other's.

Regenerate with ``python -m onboard.daemon.live > docs/foxglove-layout.json``;
tests/test_live_layout.py checks that it is current and importable.
"""

from __future__ import annotations

import json
import re
from typing import Any

#: The SDK's panel type names -> the type names in an exported layout (both apps).
APP_PANEL_TYPES = {"Map": "map", "Log": "RosOut"}
TITLE_KEYS = ("foxglovePanelTitle", "lichtblickPanelTitle")


def foxglove_layout() -> str:
    """``docs/foxglove-layout.json``, as JSON text."""
    import foxglove.layouts as fl

    ts: Any = "receiveTime"  # log_time: the same clock live and on a log

    def events(path: str, label: str) -> Any:
        return fl.StateTransitionsSeries(value=path, label=label, timestamp_method=ts,
                                         enabled=True)

    map_panel = fl.MapPanel(title="Boat, track and plan", config=fl.MapConfig(
        follow_topic="/gps/fix", layer="map", zoom_level=18,
        topic_colors={"/gps/fix": "#e6194b", "/track": "#4363d8", "/mission/plan": "#f58231"},
        topic_config={"/gps/fix": fl.MapTopicSettings(history_mode="none",
                                                      point_display_mode="pin")}))
    depth = fl.PlotPanel(title="Depth (m below the surface)", config=fl.PlotConfig(
        # enabled: Lichtblick draws only series marked so (Foxglove's default is on).
        paths=[fl.PlotSeries(value="/depth.depth_m", timestamp_method=ts, enabled=True)],
        min_y_value=0, show_legend=False, is_synced=True, x_axis_val="timestamp",
        y_axis_label="depth m", following_view_width=300))
    mission = fl.StateTransitionsPanel(
        title="Mission events and mode", config=fl.StateTransitionsConfig(
            paths=[events("/mission/events.kind", "event"), events("/vehicle/state.mode", "mode"),
                   events("/vehicle/state.link_ok", "vehicle link")],
            is_synced=True, show_points=True))
    link = fl.IndicatorPanel(title="Link", config=fl.IndicatorConfig(
        path="/vehicle/state.link_ok", style="background", fallback_color="#a0a0a0",
        fallback_label="no state yet", rules=[
            fl.IndicatorRule(raw_value="true", operator="=", color="#3cb44b", label="link ok"),
            fl.IndicatorRule(raw_value="false", operator="=", color="#e6194b", label="LINK LOST"),
        ]))
    state = fl.RawMessagesPanel(title="Vehicle state", config=fl.RawMessagesConfig(
        topic_path="/vehicle/state", expansion="all"))
    last_event = fl.RawMessagesPanel(title="Last mission event",
                                     config=fl.RawMessagesConfig(topic_path="/mission/events",
                                                                 expansion="all"))
    logs = fl.LogPanel(title="Daemon log", config=fl.LogConfig(topic_to_render="/log"))

    def split(direction: Any, *items: tuple[float, Any]) -> Any:
        return fl.SplitContainer(direction=direction, items=[
            fl.SplitItem(proportion=p, content=c) for p, c in items])

    status = split("row", (1, split("column", (1, link), (3, state))), (1, last_event))
    right = split("column", (3, depth), (2, mission), (3, status), (2, logs))
    sdk_doc = json.loads(fl.Layout(content=split("row", (3, map_panel), (2, right))).to_json())
    return json.dumps(exported_layout(sdk_doc))


def exported_layout(sdk_doc: dict[str, Any]) -> dict[str, Any]:
    """The SDK's layout document in the apps' exported format (see the module's note)."""
    config_by_id: dict[str, dict[str, Any]] = {}

    def convert(node: dict[str, Any]) -> Any:
        if node["type"] == "panel":
            kind = APP_PANEL_TYPES.get(node["panelType"], node["panelType"])
            name = "-".join(re.findall(r"[a-z0-9]+", str(node.get("title") or "").lower()))
            panel_id = f"{kind}!{name or len(config_by_id)}"
            if panel_id in config_by_id:
                raise ValueError(f"layout: two panels with the id {panel_id!r}")
            config = dict(node.get("config") or {})
            if node.get("title"):
                config.update(dict.fromkeys(TITLE_KEYS, node["title"]))
            config_by_id[panel_id] = config
            return panel_id
        if node["type"] == "split":
            return binary_split(node["direction"], [(float(it["proportion"]), convert(it["content"]))
                                                    for it in node["items"]])
        raise ValueError(f"layout: no exported form for a {node['type']!r} container")

    tree = convert(sdk_doc["content"])
    return {"configById": config_by_id, "globalVariables": sdk_doc.get("variables") or {},
            "userNodes": {}, "playbackConfig": {"speed": 1}, "layout": tree}


def binary_split(direction: str, items: list[tuple[float, Any]]) -> Any:
    """``items`` (proportion, subtree) as nested two-way splits with the same shares."""
    if not items:
        raise ValueError("layout: an empty split")
    if len(items) == 1:
        return items[0][1]
    total = sum(p for p, _ in items)
    first_share = items[0][0]
    return {"direction": direction, "first": items[0][1],
            "second": binary_split(direction, items[1:]),
            "splitPercentage": round(100 * first_share / total, 3)}
