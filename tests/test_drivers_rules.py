"""Pure session logic with a controlled clock: depth rules, link states, side-scan."""

from __future__ import annotations

import tomllib

import pytest

from drivers.depth import DepthConfig, DepthReading, DepthRules
from drivers.errors import DriverConfigError, SentenceFormatError
from drivers.nmea import Sentence, parse_sentence
from drivers.session import LinkMonitor, PortConfig, SessionState
from drivers.sidescan import SidescanMapping, SidescanStatus, SidescanWatch
from drivers.sounder import Dbs, Dbt, Dpt, Mtw
from drivers.transport import Received

S = 1_000_000_000  # ns per second


def rx(msg: Dpt | Dbt | Dbs | Mtw | Sentence, t_s: float) -> Received:
    wire = msg.to_bytes()
    return Received(parse_sentence(wire[:-2]), int(t_s * S), int(t_s * S) + 10**18)


def feed(rules: DepthRules, msgs: list[tuple[Dpt | Dbt | Dbs, float]]) -> list[DepthReading]:
    out = []
    for m, t in msgs:
        r = rules.depth(m, rx(m, t))
        if r is not None:
            out.append(r)
    return out


@pytest.mark.parametrize("dbt_first", [False, True])
def test_ping_reported_as_dpt_and_dbt_counts_once(dbt_first: bool) -> None:
    rules = DepthRules(DepthConfig())
    msgs: list[tuple[Dpt | Dbt | Dbs, float]] = []
    for i in range(20):
        t, d = i * 0.1, 3.0 + i * 0.01
        pair: list[Dpt | Dbt | Dbs] = [Dpt("SD", d, 0.5), Dbt("SD", d / 0.3048, d, None)]
        if dbt_first:
            pair.reverse()
        msgs += [(pair[0], t), (pair[1], t + 0.02)]
    out = feed(rules, msgs)
    assert len(out) == 20
    assert rules.duplicates == 20
    assert [r.raw_depth_m for r in out] == pytest.approx([3.0 + i * 0.01 for i in range(20)])


def test_dbt_takes_over_when_dpt_stops() -> None:
    rules = DepthRules(DepthConfig(source_hold_s=1.0, transducer_draft_m=0.4))
    out = feed(rules, [(Dpt("SD", 2.0), 0.0), (Dbt("SD", None, 2.0, None), 0.01)])
    out += feed(rules, [(Dbt("SD", None, 2.1, None), 0.5), (Dbt("SD", None, 2.2, None), 1.2)])
    assert [(r.source, r.depth_m) for r in out] == [("DPT", 2.4), ("DBT", pytest.approx(2.6))]


def test_depth_below_surface_precedence() -> None:
    no_draft = DepthRules(DepthConfig())
    r = no_draft.depth(Dpt("SD", 3.0, 0.6), rx(Dpt("SD", 3.0, 0.6), 0))
    assert r is not None and r.depth_m == pytest.approx(3.6) and r.valid
    keel = DepthRules(DepthConfig())
    r = keel.depth(Dpt("SD", 3.0, -1.0), rx(Dpt("SD", 3.0, -1.0), 0))
    assert r is not None and r.depth_m is None and r.flags == ("unknown_draft",) and not r.valid
    draft = DepthRules(DepthConfig(transducer_draft_m=0.25))
    r = draft.depth(Dpt("SD", 3.0, 0.6), rx(Dpt("SD", 3.0, 0.6), 0))
    assert r is not None and (r.depth_m, r.offset_m) == (3.25, 0.25)
    dbs = DepthRules(DepthConfig(transducer_draft_m=0.25))
    r = dbs.depth(Dbs("SD", None, 5.0, None), rx(Dbs("SD", None, 5.0, None), 0))
    assert r is not None and (r.depth_m, r.raw_depth_m) == (5.0, 4.75)
    # DBS is already below the surface: no draft needed for a valid reading.
    dbs_only = DepthRules(DepthConfig())
    r = dbs_only.depth(Dbs("SD", None, 5.0, None), rx(Dbs("SD", None, 5.0, None), 0))
    assert r is not None and (r.depth_m, r.raw_depth_m, r.flags) == (5.0, None, ())
    dbt_only = DepthRules(DepthConfig())
    r = dbt_only.depth(Dbt("SD", None, 5.0, None), rx(Dbt("SD", None, 5.0, None), 0))
    assert r is not None and (r.depth_m, r.raw_depth_m, r.flags) == (None, 5.0, ("unknown_draft",))


def test_out_of_range_and_no_bottom_are_flagged_not_dropped() -> None:
    rules = DepthRules(DepthConfig(min_depth_m=0.5, max_depth_m=50, transducer_draft_m=0.2))
    out = feed(rules, [(Dpt("SD", 0.1), 0), (Dpt("SD", 80.0), 1), (Dpt("SD", None), 2),
                       (Dpt("SD", 4.0), 3)])
    assert [r.flags for r in out] == [("out_of_range",), ("out_of_range",), ("no_bottom",), ()]
    assert [r.valid for r in out] == [False, False, False, True]
    assert rules.out_of_range == 2


def test_latency_and_temperature_are_attached() -> None:
    rules = DepthRules(DepthConfig(sensor_latency_s=0.05, temperature_max_age_s=2))
    rules.temperature(Mtw("SD", 12.5), rx(Mtw("SD", 12.5), 0))
    a = rules.depth(Dpt("SD", 3.0, 0.5), rx(Dpt("SD", 3.0, 0.5), 1.0))
    b = rules.depth(Dpt("SD", 3.1, 0.5), rx(Dpt("SD", 3.1, 0.5), 3.5))
    assert a is not None and b is not None
    assert a.temperature_c == 12.5 and b.temperature_c is None
    assert a.t_mono_ns - a.t_sounding_mono_ns == 50_000_000
    assert a.t_utc_ns - a.t_sounding_utc_ns == 50_000_000


def test_link_monitor_states_and_gap() -> None:
    m = LinkMonitor("depth", silent_after_s=3.0)
    assert m.state is SessionState.DISCONNECTED
    kinds = [e.state for e in m.opened(0, 0, "/dev/x")]
    assert kinds == [SessionState.CONNECTED]
    m.sentence(1 * S, 0)
    assert m.tick(3 * S, 0, 0, 0) == []
    ev = m.tick(int(4.5 * S), 0, 4 * S, 1234)
    assert ev[0].state is SessionState.SILENT and "wrong baud rate" in ev[0].message
    ev = m.sentence(6 * S, 0)
    assert [(e.kind, e.gap_s) for e in ev] == [("state", None), ("resumed", 5.0)]
    m.lost(7 * S, 0, "unplugged")
    assert m.state is SessionState.DISCONNECTED
    m.opened(9 * S, 0, "/dev/x")
    ev = m.sentence(10 * S, 0)
    assert ev[-1].kind == "resumed" and ev[-1].gap_s == 4.0
    assert (m.counters.gaps, m.counters.longest_gap_s) == (2, 5.0)


def test_port_config_is_validated_with_field_and_value() -> None:
    with pytest.raises(DriverConfigError, match="baudrate.*12"):
        PortConfig("/dev/ttyUSB0", baudrate=12)
    with pytest.raises(DriverConfigError, match="backoff_max_s"):
        PortConfig("/dev/ttyUSB0", backoff_initial_s=2, backoff_max_s=1)
    with pytest.raises(DriverConfigError, match="min_depth_m"):
        DepthConfig(min_depth_m=5, max_depth_m=1)


def _status(wire: bytes, mapping: SidescanMapping | None = None, t_s: float = 0) -> SidescanStatus:
    return (mapping or SidescanMapping()).decode(
        parse_sentence(wire.rstrip(b"\r\n")), int(t_s * S), 0
    )


def test_default_mapping_decodes_the_contract_sentence() -> None:
    wire = Sentence("PRVNS", ("1", "15.0", "30", "SS_20261214T010203.xtf", "06")).to_bytes()
    st = _status(wire)
    assert (st.recording, st.ping_hz, st.range_m, st.file) == (True, 15.0, 30.0,
                                                              "SS_20261214T010203.xtf")
    assert st.error_mask == 6 and st.errors == ("disk_full", "over_temperature")
    off = _status(Sentence("PRVNS", ("0", "0", "30", "", "00")).to_bytes())
    assert (off.recording, off.file, off.errors) == (False, None, ())


def test_another_sonar_is_mapped_from_toml_without_code() -> None:
    text = """
    version = 1
    sentence = "--SSS"
    recording = { field = 3, type = "bool", true = ["A", "R"] }
    ping_hz = { field = 1, type = "float", scale = 1000.0 }
    range_m = { field = 2, type = "int" }
    file = false
    errors = { field = 4, type = "int" }
    [error_bits]
    "0x10" = "sd_card"
    """
    mapping = SidescanMapping.from_dict(tomllib.loads(text))
    st = _status(Sentence("YXSSS", ("0.012", "50", "R", "17")).to_bytes(), mapping)
    assert (st.recording, st.ping_hz, st.range_m, st.file) == (True, 12.0, 50, None)
    assert st.errors == ("sd_card", "unknown_0x01")
    assert SidescanMapping.from_dict(mapping.to_dict()) == mapping
    assert SidescanMapping.from_dict(SidescanMapping().to_dict()) == SidescanMapping()
    with pytest.raises(SentenceFormatError, match="field 3"):
        _status(Sentence("YXSSS", ("0.012", "50")).to_bytes(), mapping)


@pytest.mark.parametrize(
    ("table", "message"),
    [
        ({"recording": {"field": 0}}, "recording.*field"),
        ({"ping_hz": {"field": 2, "type": "complex"}}, "ping_hz.*type"),
        ({"colour": {"field": 2}}, "unknown keys"),
        ({"version": 9}, "version"),
        ({"error_bits": {"bit one": "x"}}, "error_bits"),
    ],
)
def test_bad_mapping_names_the_key(table: dict[str, object], message: str) -> None:
    with pytest.raises(DriverConfigError, match=message):
        SidescanMapping.from_dict(table)


def test_sidescan_events_not_recording_and_no_status() -> None:
    w = SidescanWatch(status_timeout_s=3.0, start_ns=0)
    rec = Sentence("PRVNS", ("1", "15", "30", "a.xtf", "00")).to_bytes()
    stop = Sentence("PRVNS", ("0", "15", "30", "", "02")).to_bytes()
    assert w.status(_status(rec, t_s=1)) == []
    assert w.tick(3 * S, 0, SessionState.CONNECTED) == []
    kinds = [e.kind for e in w.status(_status(stop, t_s=3.5))]
    assert kinds == ["not_recording", "errors"]
    ev = w.tick(int(6.6 * S), 0, SessionState.CONNECTED)
    assert [e.kind for e in ev] == ["no_status"]
    assert w.tick(8 * S, 0, SessionState.CONNECTED) == []  # reported once
    ev = w.status(_status(rec, t_s=9))
    assert [(e.kind, e.gap_s) for e in ev][:2] == [("status_resumed", 5.5), ("recording", None)]
    fresh = SidescanWatch(status_timeout_s=2.0, start_ns=0)
    assert [e.kind for e in fresh.tick(2 * S, 0, SessionState.DISCONNECTED)] == ["no_status"]


def test_configs_from_toml_tables() -> None:
    from drivers.session import config_from_dict
    from drivers.sidescan import SidescanConfig

    doc = tomllib.loads(
        """
        [depth.port]
        url = "/dev/serial/by-id/usb-CruzPro-if00"
        baudrate = 4800
        require_checksum = false
        [depth.rules]
        transducer_draft_m = 0.3
        sensor_latency_s = 0.05
        [sidescan]
        status_timeout_s = 5
        mapping = { sentence = "PRVNS", file = false }
        """
    )
    port = config_from_dict(PortConfig, doc["depth"]["port"], "depth.port")
    assert (port.baudrate, port.require_checksum) == (4800, False)
    rules = config_from_dict(DepthConfig, doc["depth"]["rules"], "depth.rules")
    assert rules.transducer_draft_m == 0.3
    side = SidescanConfig.from_dict(doc["sidescan"])
    assert side.status_timeout_s == 5 and side.mapping.file is None
    with pytest.raises(DriverConfigError, match="depth.port: unknown keys \\['baud'\\]"):
        config_from_dict(PortConfig, {"url": "x", "baud": 9600}, "depth.port")
    with pytest.raises(DriverConfigError, match="port baudrate: expected int, got '4800'"):
        config_from_dict(PortConfig, {"url": "x", "baudrate": "4800"}, "depth.port")
    with pytest.raises(DriverConfigError, match="depth.port"):
        config_from_dict(PortConfig, {}, "depth.port")


async def test_inbox_is_bounded_and_counts_what_it_drops() -> None:
    import asyncio
    import threading

    from drivers.transport import Inbox, PortLost

    inbox = Inbox(asyncio.get_running_loop(), maxlen=3)
    items = [rx(Dpt("SD", float(i)), i) for i in range(5)]
    t = threading.Thread(target=lambda: (inbox.put(items[:2]), inbox.put(items[2:])))
    t.start()
    t.join()
    got = await inbox.get(1.0)
    assert got == items[2:] and inbox.dropped == 2
    assert await inbox.get(0.01) == []
    inbox.close(OSError(5, "Input/output error"))
    with pytest.raises(PortLost, match="Input/output error"):
        await inbox.get(1.0)
