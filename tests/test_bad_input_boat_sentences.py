"""Issue 28, item 3: every sentence the sounder (and the side-scan) sends is accounted
for — used, or rejected under a named reason — and an unusable number with a valid
checksum (NaN, inf, 1e308) is never a depth, never the current depth, never silently
gone: it is counted, reported, shown as rejected and recorded in the MCAP.

Over real ptys (the drivers' own reader thread), and the recorder's real MCAP read
back with the mcap reader. Fails on main: there a NaN depth vanished (no reading, no
``rejected`` statistics, the state stayed "receiving" with the previous depth).
"""

from __future__ import annotations

import asyncio
import json
import os
import tty
from collections.abc import Iterator
from pathlib import Path

import jsonschema
import pytest
from mcap.reader import make_reader
from recorder_helpers import FakeClock
from test_drivers_pty import until

from drivers.depth import DepthConfig, DepthReading, DepthSession, TemperatureReading
from drivers.nmea import Sentence
from drivers.session import PortConfig, SessionEvent, SessionState
from drivers.sidescan import SidescanSession, SidescanStatus
from drivers.sounder import Dpt, Mtw
from onboard.cli.status_view import render
from onboard.common.config import SensorConfig
from onboard.daemon.sensor_hub import SensorHub
from onboard.recorder import Recorder, RecorderSettings

pytestmark = pytest.mark.timeout(60)

# (fields of an SDDPT sentence, the reason it must be rejected for). Each is sent
# with a valid checksum: the framing and the checksum are fine, the number is not.
HOSTILE_DPT = [
    (("nan", "0.5"), "non_finite"),
    (("NaN", "0.5"), "non_finite"),
    (("inf", "0.5"), "non_finite"),
    (("-Infinity", "0.5"), "non_finite"),
    (("1e308", "0.5"), "not_decimal"),
    (("12.0", "nan"), "non_finite"),
    (("12.0", "0.5", "inf"), "non_finite"),
    (("1.2.3", "0.5"), "not_decimal"),
    ((), "missing_fields"),
]
HOSTILE_OTHER = [
    (Sentence("SDDBT", ("nan", "f", "", "M", "", "F")), "non_finite"),
    (Sentence("SDDBS", ("", "f", "3.0", "X", "", "F")), "bad_unit"),
    (Sentence("SDMTW", ("nan", "C")), "non_finite"),
]


class Pty:
    def __init__(self) -> None:
        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)
        self.path = os.ttyname(self.slave)

    def write(self, data: bytes) -> None:
        view = memoryview(data)
        while view:
            view = view[os.write(self.master, view):]

    def close(self) -> None:
        os.close(self.master)
        os.close(self.slave)


@pytest.fixture
def pty() -> Iterator[Pty]:
    p = Pty()
    yield p
    p.close()


def _depth_items(items: list[object]) -> list[DepthReading]:
    return [i for i in items if isinstance(i, DepthReading)]


async def test_every_sentence_is_used_or_rejected_with_a_reason(pty: Pty) -> None:
    session = DepthSession(PortConfig(pty.path, silent_after_s=0.6), DepthConfig(transducer_draft_m=0.5))
    items: list[object] = []
    session.add_listener(items.append)
    sent: list[bytes] = [Dpt("SD", 3.0, 0.5).to_bytes()]  # a good depth first
    sent += [Sentence("SDDPT", f).to_bytes() for f, _ in HOSTILE_DPT]
    sent += [s.to_bytes() for s, _ in HOSTILE_OTHER]
    sent.append(Sentence("GPGGA", ("1", "2")).to_bytes())  # valid, not a sounder's
    sent.append(b"$SDDPT,4.0,0.5*00\r\n")  # a wrong checksum
    async with session:
        await until(lambda: session.status.state is SessionState.CONNECTED, 5, "port open")
        pty.write(sent[0])
        await until(lambda: len(_depth_items(items)) == 1, 10, "the good depth")
        assert session.status.message == "receiving"
        pty.write(b"".join(sent[1:]))
        await until(lambda: sum(session.statistics().rejected.values()) >= len(sent) - 3, 10,
                    "every rejection counted")
        # Only rejected sentences since the good one: the link is not "receiving".
        await until(lambda: session.status.state is SessionState.SILENT, 10, "silent")
        message = session.status.message
        stats = session.statistics()
    # Accounted for: used + duplicates + unknown + rejected == every sentence sent.
    assert stats.readings + stats.duplicates + stats.unknown + stats.rejected_total == len(sent)
    want: dict[str, int] = {}
    for _, reason in HOSTILE_DPT + HOSTILE_OTHER:
        want[reason] = want.get(reason, 0) + 1
    want["bad_checksum"] = 1
    assert stats.rejected == want
    from drivers.errors import REJECT_REASONS  # here: on main it does not exist

    assert set(stats.rejected) <= set(REJECT_REASONS)
    assert stats.unknown == 1 and stats.readings == 1
    # Never a depth: each rejected depth sentence is one invalid record with its reason.
    depths = _depth_items(items)
    assert depths[0].valid and depths[0].depth_m == 3.5
    rejected = depths[1:]
    expected = [r for _, r in HOSTILE_DPT] + ["non_finite", "bad_unit"]
    assert [r.flags for r in rejected] == [("rejected", r) for r in expected]
    for r in rejected:
        assert r.depth_m is None and r.raw_depth_m is None and not r.valid
        assert r.sentence.startswith("$SDDPT") or r.sentence.startswith("$SDDB")
    # No temperature reading from the NaN MTW.
    assert not [i for i in items if isinstance(i, TemperatureReading)]
    # The state's message says why, and a "rejected" event was published.
    assert "rejected" in message and "non_finite" in message, message
    events = [i for i in items if isinstance(i, SessionEvent) and i.kind == "rejected"]
    assert events and "non_finite" in events[0].message


async def test_a_nan_mtw_clears_the_water_temperature(pty: Pty) -> None:
    session = DepthSession(PortConfig(pty.path), DepthConfig(transducer_draft_m=0.5))
    items: list[object] = []
    session.add_listener(items.append)
    async with session:
        await until(lambda: session.status.state is SessionState.CONNECTED, 5, "port open")
        pty.write(Mtw("SD", 14.0).to_bytes() + Dpt("SD", 3.0).to_bytes())
        await until(lambda: len(_depth_items(items)) == 1, 10, "first depth")
        pty.write(Sentence("SDMTW", ("inf", "C")).to_bytes() + Dpt("SD", 3.1).to_bytes())
        await until(lambda: len(_depth_items(items)) == 2, 10, "second depth")
    first, second = _depth_items(items)
    assert first.temperature_c == 14.0
    assert second.temperature_c is None, "a rejected MTW must not leave the old temperature"
    assert session.statistics().rejected == {"non_finite": 1}


async def test_sidescan_status_with_nan_or_bad_hex_is_rejected_with_a_reason(pty: Pty) -> None:
    session = SidescanSession(PortConfig(pty.path, silent_after_s=0.6))
    items: list[object] = []
    session.add_listener(items.append)
    async with session:
        await until(lambda: session.status.state is SessionState.CONNECTED, 5, "port open")
        pty.write(Sentence("PRVNS", ("1", "15.0", "30", "SS_1.xtf", "00")).to_bytes())
        await until(lambda: any(isinstance(i, SidescanStatus) for i in items), 10, "status")
        pty.write(Sentence("PRVNS", ("1", "nan", "30", "SS_1.xtf", "00")).to_bytes()
                  + Sentence("PRVNS", ("1", "15.0", "inf", "SS_1.xtf", "00")).to_bytes()
                  + Sentence("PRVNS", ("1", "15.0", "30", "SS_1.xtf", "1_0")).to_bytes())
        await until(lambda: session.statistics().rejected_total == 3, 10, "rejections")
        await until(lambda: session.status.state is SessionState.SILENT, 10, "silent")
        stats = session.statistics()
    assert stats.rejected == {"non_finite": 2, "bad_field": 1}
    statuses = [i for i in items if isinstance(i, SidescanStatus)]
    assert len(statuses) == 1 and statuses[0].ping_hz == 15.0
    assert "non_finite" in session.status.message


async def test_daemon_status_shows_the_rejection_not_the_stale_depth(pty: Pty) -> None:
    """The daemon's sensor hub: `riverine status` (and `--json`) count the rejections
    and never show the depth before a NaN as the current depth."""
    hub = SensorHub((SensorConfig(name="sounder", kind="depth", url=pty.path, required=True),))
    task = asyncio.get_running_loop().create_task(hub.task("sounder")(), name="test:sounder")
    try:
        st = hub.states["sounder"]
        await until(lambda: st.state == "connected", 10, "port open")
        pty.write(Dpt("SD", 4.2, 0.5).to_bytes())
        await until(lambda: hub.depth_status().get("depth_m") is not None, 10, "a depth")
        assert hub.depth_status()["depth_m"] == pytest.approx(4.2)  # draft offset_m = 0
        pty.write(Sentence("SDDPT", ("nan", "0.5")).to_bytes())
        await until(lambda: hub.as_dict()["sounder"]["rejected_total"] == 1, 10, "the NaN counted")
        depth = hub.depth_status()
        sensors = hub.as_dict()["sounder"]
    finally:
        task.cancel()
        await asyncio.gather(task, return_exceptions=True)
    assert depth["depth_m"] is None and depth["valid"] is False
    assert depth["flags"] == ["rejected", "non_finite"]
    assert sensors["rejected"] == {"non_finite": 1} and sensors["readings"] == 1
    line = next(ln for ln in render({"depth": depth}) if ln.startswith("depth"))
    assert "rejected non_finite" in line and "4.2" not in line


def test_a_rejected_sentence_is_recorded_in_the_mcap_as_an_invalid_sample(tmp_path: Path) -> None:
    from drivers.depth import DepthRules
    from drivers.nmea import NmeaDecoder
    from drivers.transport import Received

    clock = FakeClock()
    rec = Recorder(RecorderSettings(logs_dir=tmp_path, min_free_bytes=0, boat_id="b",
                                    config_json="{}"), clock=clock)
    rec.start()
    rec.start_run("r1", None)
    rules = DepthRules(DepthConfig())
    (sentence,) = NmeaDecoder().feed(Sentence("SDDPT", ("nan", "0.5")).to_bytes())
    rx = Received(sentence, clock.monotonic_ns(), clock.time_ns())
    rec.record_depth(rules.rejected("DPT", "non_finite", rx))
    clock.advance_to(clock.mono_ns + 2_000_000_000)
    rec.tick()
    rec.end_run()
    (path,) = rec.files
    with open(path, "rb") as f:
        reader = make_reader(f)
        msgs = [(s, json.loads(m.data)) for s, c, m in reader.iter_messages() if c.topic == "/depth"]
    assert len(msgs) == 1
    schema, sample = msgs[0]
    jsonschema.Draft202012Validator(json.loads(schema.data)).validate(sample)
    assert sample["valid"] is False and sample["depth_m"] is None
    assert sample["flags"][:2] == ["rejected", "non_finite"]
    assert sample["sentence"] == sentence.raw
