"""Issue 28, class 2: a log given twice under two names is read once, and says so."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import pytest
import survey_flight as sf

from missions.survey.logs import read_logs
from onboard.cli.main import main


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("dup")
    reach = sf.meander_reach(length_m=300.0)
    plan = sf.lines_plan(reach)
    return sf.write_mcap(d / "a.mcap", reach, plan, sf.fly(reach, plan))


def _map(args: list[str], out: Path, capsys: pytest.CaptureFixture[str]) -> tuple[dict[str, object], str]:
    assert main(["survey", "map", *args, "-o", str(out), "--resolution", "4", "--json"]) == 0
    cap = capsys.readouterr()
    return json.loads(cap.out), cap.err


@pytest.mark.timeout(120)
def test_a_copy_of_a_log_counts_once(run: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    copy = tmp_path / "copy_of_a.mcap"
    shutil.copy(run, copy)
    alone, _ = _map([str(run)], tmp_path / "alone.tif", capsys)
    both, err = _map([str(run), str(copy)], tmp_path / "both.tif", capsys)
    assert both["soundings"] == alone["soundings"] and both["valid_soundings"] == alone["valid_soundings"]
    assert both["depth_min_m"] == alone["depth_min_m"] and both["depth_max_m"] == alone["depth_max_m"]
    assert f"{copy}: same content as {run}" in err and "counted once" in err, err


def test_a_hard_link_and_a_recovered_copy_count_once(run: Path, tmp_path: Path) -> None:
    link = tmp_path / "link.mcap"
    os.link(run, link)
    one = read_logs([run])
    two = read_logs([run, link])
    assert len(two.depth_m) == len(one.depth_m) and any("same content" in w for w in two.warnings)
    # A file rewritten with the same soundings (a recovered or re-exported copy): other
    # bytes, same messages; each sounding is recognised by its time, position and depth.
    from mcap.reader import make_reader
    from mcap.writer import Writer

    rebuilt = tmp_path / "rebuilt.mcap"
    with run.open("rb") as src, rebuilt.open("wb") as dst:
        reader = make_reader(src)
        w = Writer(dst, chunk_size=4096)
        w.start(profile="", library="test rebuild")
        schemas: dict[int, int] = {}
        channels: dict[int, int] = {}
        for schema, channel, msg in reader.iter_messages():
            if schema is not None and schema.id not in schemas:
                schemas[schema.id] = w.register_schema(schema.name, schema.encoding, schema.data)
            if channel.id not in channels:
                channels[channel.id] = w.register_channel(channel.topic, channel.message_encoding,
                                                          schemas.get(channel.schema_id, 0))
            w.add_message(channels[channel.id], msg.log_time, msg.data, msg.publish_time)
        w.finish()
    assert rebuilt.read_bytes() != run.read_bytes()
    three = read_logs([run, rebuilt])
    assert len(three.depth_m) == len(one.depth_m)
    assert any(f"{rebuilt}: {len(one.depth_m):,} sounding(s) already read from {run}" in w for w in three.warnings), \
        three.warnings
