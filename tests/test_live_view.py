"""The live view: Foxglove WebSocket clients offering either name of the protocol
(``foxglove.websocket.v1``, ``foxglove.sdk.v1``) get the survey from the real daemon
during a simulated mission, each message valid against the same JSON schema as in
the MCAP log; the official npm client (``@foxglove/ws-protocol``) does too, in
``riverine demo --live PORT``; a client offering neither name is refused clearly and
logged once.

Real parts: the simulator, the daemon process, the foxglove-sdk server behind the
daemon's gate (onboard/daemon/live_gate.py), the ``websockets`` client and the
official Node client over real localhost TCP sockets. The daemon picks a free port
(``live.port = 0``) and says which in ``riverine status --json``. The Node client is
installed by the test itself from tests/node/package-lock.json (``npm ci``, into a
cache directory); without node/npm that test skips, saying so.
"""

from __future__ import annotations

import asyncio
import contextlib
import fcntl
import hashlib
import json
import logging
import os
import shutil
import signal
import socket
import struct
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import jsonschema
import pytest
from recorder_helpers import mcap_doctor
from test_daemon_demo import _have_planner, _passes_in_the_reach
from test_daemon_mission_e2e import Daemon, sim_and_config  # noqa: F401  (a fixture)

from onboard.common.config import LiveConfig
from onboard.daemon import live_gate
from onboard.recorder import schemas

websockets = pytest.importorskip("websockets")
pytest.importorskip("foxglove")

#: The spec's name (the npm client, Lichtblick, Foxglove Studio) and the SDK's.
SPEC = "foxglove.websocket.v1"
SDK = "foxglove.sdk.v1"
WANTED = ("/gps/fix", "/depth", "/mission/events", "/mission/plan", "/vehicle/state")
#: How many of each a client must see: the plan comes once (when the run begins), the
#: vehicle state once a second of wall time (the recorder's state_interval_s), fixes
#: and soundings at the simulator's rate, mission events as the run goes.
ENOUGH = {"/gps/fix": 20, "/depth": 20, "/mission/events": 2, "/mission/plan": 1,
          "/vehicle/state": 3}
NODE_DIR = Path(__file__).resolve().parent / "node"

Got = dict[str, list[tuple[int, Any]]]


async def _listen(url: str, offer: list[str] | None, enough: dict[str, int], seconds: float,
                  subscribed: threading.Event | None = None,
                  until: Callable[[Got], bool] | None = None,
                  ) -> tuple[str | None, dict[str, dict[str, Any]], Got]:
    """Subscribe to ``enough``'s topics; collect (log_time, message) until each has enough
    (and ``until`` holds).

    Returns the subprotocol the server answered in, the channels it advertised, and
    what came per topic. ``subscribed`` is set once the subscription is sent.
    """
    got: Got = {t: [] for t in enough}
    async with websockets.connect(url, subprotocols=offer, open_timeout=30) as ws:
        channels: dict[str, dict[str, Any]] = {}
        by_sub: dict[int, str] = {}
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            try:
                frame = await asyncio.wait_for(ws.recv(), max(0.1, deadline - time.monotonic()))
            except TimeoutError:
                break
            if isinstance(frame, str):
                op = json.loads(frame)
                if op["op"] == "advertise":
                    subs = []
                    for ch in op["channels"]:
                        channels[ch["topic"]] = ch
                        if ch["topic"] in enough:
                            sub_id = len(by_sub) + 1
                            by_sub[sub_id] = ch["topic"]
                            subs.append({"id": sub_id, "channelId": ch["id"]})
                    await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
                    if subscribed is not None:
                        subscribed.set()
                continue
            assert frame[0] == 0x01, f"binary opcode {frame[0]}: expected message data"
            sub_id, log_time = struct.unpack_from("<IQ", frame, 1)
            got[by_sub[sub_id]].append((log_time, json.loads(frame[13:])))
            if all(len(v) >= enough[t] for t, v in got.items()) and (until is None or until(got)):
                break
        return ws.subprotocol, channels, got


def _check_channels(channels: dict[str, dict[str, Any]]) -> None:
    """The same topics and schemas as the MCAP log."""
    assert set(channels) == set(schemas.TOPICS)
    for topic, ch in channels.items():
        assert ch["encoding"] == "json" and ch["schemaEncoding"] == "jsonschema"
        assert ch["schemaName"] == schemas.schema_name(topic)
        assert json.loads(ch["schema"]) == schemas.TOPICS[topic]


def _check_messages(got: Got, enough: dict[str, int], who: str) -> None:
    for topic, n in enough.items():
        assert len(got[topic]) >= n, (who, topic, len(got[topic]), {t: len(v) for t, v in got.items()})
        validator = jsonschema.Draft202012Validator(schemas.TOPICS[topic])
        for _log_time, msg in got[topic]:
            validator.validate(msg)


def _surveying(got: Got) -> bool:
    """Soundings placed on the track have come (the boat is under way)."""
    return sum(1 for _t, m in got["/depth"] if m["valid"] and m["latitude"] is not None) >= 5


@pytest.mark.timeout(240)
def test_clients_offering_either_name_see_the_survey_live(
        sim_and_config: tuple[Any, Path, Path], tmp_path: Path) -> None:  # noqa: F811
    _sim, cfg, plan_path = sim_and_config
    with cfg.open("a") as f:
        f.write("\n[live]\nenabled = true\nport = 0\n")
    d = Daemon(tmp_path, cfg)
    try:
        live = d.status()["live"]
        assert live["enabled"] and live["url"].startswith("ws://127.0.0.1:"), live
        # Both clients subscribe before the mission, so they see its events from the start.
        ready = {SPEC: threading.Event(), SDK: threading.Event()}
        with ThreadPoolExecutor(2) as pool:
            futures = {name: pool.submit(asyncio.run, _listen(
                live["url"], [name], ENOUGH, 150, ready[name], until=_surveying))
                for name in (SPEC, SDK)}
            for name, ev in ready.items():
                if not ev.wait(60):
                    futures[name].result(0)  # its error, if it failed
                    raise AssertionError(f"the {name} client did not subscribe within 60 s")
            # A viewer that speaks neither name, retrying: refused each time, logged once.
            port = int(live["port"])
            for _ in range(3):
                status, body = _raw_request(port, UPGRADE.format("Sec-WebSocket-Protocol: mqtt\r\n"))
                assert status == 400 and SPEC in body and SDK in body, (status, body)
            assert d.cli("mission", "load", str(plan_path)).returncode == 0
            d.wait(lambda s: s["mission"]["state"] == "ready", 30, "upload")
            assert d.cli("mission", "start").returncode == 0
            d.wait(lambda s: s["mission"]["state"] == "running", 60, "start")
            results = {name: fut.result(200) for name, fut in futures.items()}
        live = d.wait(lambda s: s["live"]["clients"] == 0, 30, "the viewers to be gone")["live"]
        assert live["refused"] == 3, live
    finally:
        assert d.stop() == 0
    daemon_log = (tmp_path / "daemon.log").read_text()
    assert daemon_log.count("offering WebSocket subprotocol(s) mqtt") == 1, daemon_log[-3000:]
    assert "handshake failed" not in daemon_log  # nothing reached the SDK

    for name, (protocol, channels, got) in results.items():
        assert protocol == name, f"offered only {name}, the server answered in {protocol}"
        _check_channels(channels)
        _check_messages(got, ENOUGH, name)
        depth = [m for _t, m in got["/depth"]]
        assert any(m["valid"] and m["latitude"] is not None for m in depth), depth[:3]
        plan = json.loads(got["/mission/plan"][0][1]["geojson"])
        assert plan["geometry"]["type"] == "LineString" and len(plan["geometry"]["coordinates"]) > 3
        kinds = [m["kind"] for _t, m in got["/mission/events"]]
        assert len(set(kinds)) >= 2 and {m["run_id"] for _t, m in got["/mission/events"]} - {None}, kinds
        # log_time is UTC ns (the MCAP's), close to the fix's own timestamp.
        t, fix = got["/gps/fix"][-1]
        assert abs(t - (fix["timestamp"]["sec"] * 10**9 + fix["timestamp"]["nsec"])) < 5 * 10**9
    # The file recorded meanwhile is as clean as without the live view. Stopped
    # mid-mission, its compaction may be left to the next start (the recorder's
    # close(compact_wait_s=0)): the doctor's advisory SMALL_CHUNKS is then expected
    # (seen under load), nothing else.
    files = sorted((tmp_path / "data" / "logs").glob("*.mcap"))
    assert files
    for mcap_file in files:
        _summary, findings = mcap_doctor(mcap_file)
        findings = [f for f in findings if f["code"] != "SMALL_CHUNKS"]
        assert findings == [], (mcap_file, findings[:3])


def test_the_recorder_tap_streams_between_missions_too(tmp_path: Path) -> None:
    """With no file open (before a mission), fixes and soundings still reach the live view."""
    from recorder_helpers import T0_MONO_NS, FakeClock, depth_reading

    from onboard.recorder import PositionFix, Recorder, RecorderSettings

    clock = FakeClock()
    rec = Recorder(RecorderSettings(logs_dir=tmp_path, min_free_bytes=0), clock=clock)
    seen: list[tuple[str, int, dict[str, Any]]] = []
    rec.tap = lambda topic, log_time, msg: seen.append((topic, log_time, msg))
    rec.start()
    for k in range(20):
        t = T0_MONO_NS + k * 100_000_000
        clock.advance_to(t)
        if k % 2 == 0:
            rec.record_fix(PositionFix(t, clock.time_ns(), 33.8 + k * 1e-6, -80.85, 0.0))
        rec.record_depth(depth_reading(t, clock.time_ns(), 3.0, 0.2, "DPT", sentence=str(k)))
        rec.tick()
    assert rec.path is None and rec.files == [], "nothing recorded: no mission"
    topics = [t for t, _lt, _m in seen]
    assert topics.count("/gps/fix") == 10 and topics.count("/depth") >= 18
    for topic, _lt, msg in seen:
        jsonschema.Draft202012Validator(schemas.TOPICS[topic]).validate(msg)


# -- the gate on its own (no daemon) --------------------------------------------------------

@pytest.fixture
def view() -> Iterator[Any]:
    from onboard.daemon.live import LiveView

    v = LiveView(LiveConfig(enabled=True, port=0), name="test")
    v.start()
    try:
        yield v
    finally:
        v.stop()


def _publish_until(view: Any, stop: threading.Event) -> None:
    k = 0
    while not stop.is_set():
        view.publish("/mission/events", time.time_ns(), {"kind": "test", "k": k})
        k += 1
        time.sleep(0.02)


@pytest.mark.parametrize(("offer", "answer"), [
    ([SPEC], SPEC), ([SDK], SDK), ([SPEC, SDK], SPEC), ([SDK, SPEC], SDK),
    (["x-other", SPEC], SPEC),
    # The pinned SDK's newer protocol (schemas advertised apart from channels): the gate
    # passes it on to the SDK as offered (live_gate.SDK_NAMES).
    (["foxglove.sdk.v1.1"], "foxglove.sdk.v1.1"),
])
def test_the_gate_answers_in_the_first_name_the_client_offered(
        view: Any, offer: list[str], answer: str) -> None:
    stop = threading.Event()
    publisher = threading.Thread(target=_publish_until, args=(view, stop))
    publisher.start()
    try:
        protocol, channels, got = asyncio.run(_listen(
            f"ws://127.0.0.1:{view.port}", offer, {"/mission/events": 3}, 60))
    finally:
        stop.set()
        publisher.join()
    assert protocol == answer
    if answer in (SPEC, SDK):  # v1.1 advertises schemas apart (its schemaId)
        _check_channels(channels)
    else:
        assert set(channels) == set(schemas.TOPICS)
    assert [m["k"] for _t, m in got["/mission/events"]] == sorted(m["k"] for _t, m in got["/mission/events"])
    assert len(got["/mission/events"]) >= 3


def _raw_request(port: int, head: str) -> tuple[int, str]:
    """Send an HTTP request head; return the status code and the body of the answer."""
    with socket.create_connection(("127.0.0.1", port), timeout=30) as s:
        s.sendall(head.encode())
        data = b""
        while chunk := s.recv(65536):
            data += chunk
    head_b, _sep, body = data.partition(b"\r\n\r\n")
    return int(head_b.split(b" ")[1]), body.decode()


UPGRADE = ("GET / HTTP/1.1\r\nHost: localhost\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
           "Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n{}\r\n")


def test_a_client_offering_neither_name_is_refused_clearly_and_logged_once(
        view: Any, caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level(logging.DEBUG)
    url = f"ws://127.0.0.1:{view.port}"

    async def offer(names: list[str] | None) -> Any:
        with pytest.raises(websockets.exceptions.InvalidStatus) as err:
            async with websockets.connect(url, subprotocols=names, open_timeout=30):
                pass
        return err.value.response

    # A viewer retrying, as Foxglove and Lichtblick do every few seconds.
    for _ in range(5):
        resp = asyncio.run(offer(["foxglove.websocket.v2"]))
        assert resp.status_code == 400
        body = bytes(resp.body).decode()
        assert SPEC in body and SDK in body and "offered: foxglove.websocket.v2" in body, body
    resp = asyncio.run(offer(None))
    assert resp.status_code == 400 and "offered: none" in bytes(resp.body).decode()
    # A browser tab on the port.
    status, body = _raw_request(view.port, "GET / HTTP/1.1\r\nHost: localhost\r\n\r\n")
    assert status == 426 and "Foxglove" in body
    status, body = _raw_request(view.port, UPGRADE.format("Sec-WebSocket-Protocol: mqtt\r\n"))
    assert status == 400 and "offered: mqtt" in body

    warnings = [r.getMessage() for r in caplog.records
                if r.name == live_gate.__name__ and r.levelno >= logging.WARNING]
    assert len([w for w in warnings if "foxglove.websocket.v2" in w]) == 1, warnings
    assert len(warnings) == 4, warnings  # v2, none, plain HTTP, mqtt: each once
    assert view.refused == 8
    # None of them reached the SDK (which would log each one).
    sdk = [r.getMessage() for r in caplog.records if r.name.startswith("foxglove")
           and ("handshake" in r.getMessage().lower() or "Registered" in r.getMessage())]
    assert sdk == [], sdk
    # And a good viewer still gets in.
    protocol, _channels, _got = asyncio.run(_listen(url, [SPEC], {}, 5))
    assert protocol == SPEC and view.refused == 8


def test_a_viewer_that_stops_reading_does_not_stall_another(view: Any) -> None:
    """A stalled viewer is not buffered for (the SDK drops its oldest messages)."""
    port = view.port
    stalled = socket.create_connection(("127.0.0.1", port), timeout=30)
    stalled.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    try:
        stalled.sendall(UPGRADE.format(f"Sec-WebSocket-Protocol: {SPEC}\r\n").encode())
        head = b""
        while b"\r\n\r\n" not in head:
            head += stalled.recv(1)
        assert head.startswith(b"HTTP/1.1 101") and SPEC.encode() in head
        # Subscribe (a masked text frame) to the big channel, then never read again.
        sub = json.dumps({"op": "subscribe", "subscriptions": [
            {"id": 1, "channelId": _channel_id(port, "/log")}]}).encode()
        mask = b"\x01\x02\x03\x04"
        stalled.sendall(bytes([0x81, 0x80 | 126]) + len(sub).to_bytes(2, "big") + mask
                        + bytes(b ^ mask[i % 4] for i, b in enumerate(sub)))
        big = {"level": 2, "message": "x" * 20_000}
        stop = threading.Event()

        def flood() -> None:
            while not stop.is_set():
                view.publish("/log", time.time_ns(), big)
                time.sleep(0.002)

        flooder = threading.Thread(target=flood)
        flooder.start()
        try:
            _protocol, _ch, got = asyncio.run(_listen(
                f"ws://127.0.0.1:{port}", [SDK], {"/log": 200}, 90))
        finally:
            stop.set()
            flooder.join()
        assert len(got["/log"]) >= 200, "a stalled viewer stalled the other"
    finally:
        stalled.close()


def _channel_id(port: int, topic: str) -> int:
    async def advertised() -> int:
        async with websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=[SDK],
                                      open_timeout=30) as ws:
            while True:
                op = json.loads(await asyncio.wait_for(ws.recv(), 30))
                if op["op"] == "advertise":
                    return int(next(c["id"] for c in op["channels"] if c["topic"] == topic))
    return asyncio.run(advertised())


def test_the_gate_reads_and_rewrites_only_the_subprotocol_header() -> None:
    raw = UPGRADE.format(f"Sec-WebSocket-Protocol: x, {SPEC}\r\nSec-WebSocket-Protocol: {SDK}\r\n")
    head = live_gate.Head.parse(raw.encode()[:-4])
    assert head.tokens("sec-websocket-protocol") == ["x", SPEC, SDK]
    assert live_gate.choose(head.tokens("Sec-WebSocket-Protocol")) == (SPEC, SDK)
    assert live_gate.choose(["mqtt", "foxglove.websocket.v2"]) is None
    out = head.replace("Sec-WebSocket-Protocol", SDK)
    assert out.tokens("Sec-WebSocket-Protocol") == [SDK]
    assert [h for h in out.headers if h[0] != "Sec-WebSocket-Protocol"] == [
        h for h in head.headers if h[0] != "Sec-WebSocket-Protocol"]
    assert live_gate.Head.parse(out.to_bytes()[:-4]) == out
    with pytest.raises(ValueError, match="without a colon"):
        live_gate.Head.parse(b"GET / HTTP/1.1\r\nnonsense")


def test_a_busy_port_is_a_clear_error() -> None:
    from onboard.daemon.live import LiveView, LiveViewError

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        v = LiveView(LiveConfig(enabled=True, port=port))
        with pytest.raises(LiveViewError, match=f"cannot serve on 127.0.0.1:{port}"):
            v.start()
        assert v.port == 0


# -- the official Node client, in `riverine demo --live PORT` --------------------------------

def _cache_dir() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "riverine-tests"


@pytest.fixture(scope="session")
def official_client() -> Path:
    """tests/node installed with `npm ci` (once per lock file) into a cache directory."""
    node, npm = shutil.which("node"), shutil.which("npm")
    if node is None or npm is None:
        pytest.skip("node and npm are not on this machine: the official @foxglove/ws-protocol "
                    "client (tests/node) is not tried")
    files = ("package.json", "package-lock.json", "live_client.mjs")
    digest = hashlib.sha256(b"".join((NODE_DIR / f).read_bytes() for f in files)).hexdigest()[:16]
    where = _cache_dir() / f"node-{digest}"
    where.parent.mkdir(parents=True, exist_ok=True)
    with open(where.parent / f"node-{digest}.lock", "wb") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # xdist workers install it once between them
        if not (where / ".installed").exists():
            shutil.rmtree(where, ignore_errors=True)
            where.mkdir()
            for f in files:
                shutil.copyfile(NODE_DIR / f, where / f)
            out = subprocess.run([npm, "ci", "--no-audit", "--no-fund", "--ignore-scripts"],
                                 cwd=where, capture_output=True, text=True, timeout=300,
                                 check=False)
            assert out.returncode == 0, f"npm ci in {where} failed:\n{out.stdout}\n{out.stderr}"
            (where / ".installed").write_text(digest)
    return where


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _node_listen(where: Path, url: str, seconds: float, enough: dict[str, int],
                 ) -> tuple[list[dict[str, Any]], Got]:
    out = subprocess.run(["node", str(where / "live_client.mjs"), url, str(seconds),
                          *(f"{t}={n}" for t, n in enough.items())],
                         capture_output=True, text=True, timeout=seconds + 60, check=False)
    assert out.returncode == 0, out.stderr[-2000:]
    events = [json.loads(line) for line in out.stdout.splitlines() if line.strip()]
    got: Got = {t: [] for t in enough}
    for e in events:
        if e["event"] == "message":
            got[e["topic"]].append((int(e["log_time"]), e["data"]))
    return events, got


@pytest.mark.timeout(480)
def test_the_official_client_sees_the_demo_live(official_client: Path, tmp_path: Path) -> None:
    port = _free_port()
    args = [sys.executable, "-m", "onboard.cli", "demo", "--json", "--out", str(tmp_path / "d"),
            "--spacing", "40", "--live", str(port)]
    if not _have_planner():
        args += ["--plan", str(_passes_in_the_reach(tmp_path / "passes.plan"))]
    demo = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 240
        while True:  # planning, the simulator and the daemon start first
            assert demo.poll() is None, demo.communicate()[1][-3000:]
            with contextlib.suppress(OSError), socket.create_connection(("127.0.0.1", port), 1):
                break
            assert time.monotonic() < deadline, "the demo's live view never opened"
            time.sleep(0.2)
        # Acceptance: >= 5 fixes and >= 5 soundings (in 8 s when idle; waits are generous
        # here, the machine is busy), and the mission's events, as each client sees them.
        enough = {"/gps/fix": 5, "/depth": 5, "/mission/events": 1}
        url = f"ws://127.0.0.1:{port}"
        with ThreadPoolExecutor(2) as pool:
            sdk = pool.submit(asyncio.run, _listen(url, [SDK], enough, 150))
            t0 = time.monotonic()
            events, got = _node_listen(official_client, url, 150, enough)
            node_s = time.monotonic() - t0
            sdk_protocol, sdk_channels, sdk_got = sdk.result(200)
        stdout, stderr = demo.communicate(timeout=400)
    finally:
        if demo.poll() is None:
            demo.send_signal(signal.SIGINT)  # the demo stops its daemon and simulator
            demo.communicate(timeout=60)
    assert demo.returncode == 0, stderr[-3000:]
    assert json.loads(stdout)["daemon_exit"] == 0

    opened = [e for e in events if e["event"] == "open"]
    assert opened and opened[0]["protocol"] == SPEC, events[:5]
    done = [e for e in events if e["event"] == "done"]
    assert done == [events[-1]] and done[0]["reason"] == "enough", (done, events[-5:])
    advertised = {c["topic"]: c for e in events if e["event"] == "advertise" for c in e["channels"]}
    _check_channels(advertised)
    _check_messages(got, enough, f"@foxglove/ws-protocol (took {node_s:.1f} s)")
    assert sdk_protocol == SDK
    _check_channels(sdk_channels)
    _check_messages(sdk_got, enough, SDK)


@pytest.mark.parametrize(("sdk_answer", "status"), [
    (b"HTTP/1.1 101 Switching Protocols\r\nUpgrade: websocket\r\n\r\n", 502),  # no name
    (b"HTTP/1.1 400 Bad Request\r\nContent-Length: 0\r\n\r\n", 400),
])
def test_an_sdk_answer_the_gate_did_not_ask_for_is_not_passed_on_as_a_switch(
        sdk_answer: bytes, status: int) -> None:
    """A stand-in for the SDK (the real one cannot be made to misbehave) answers oddly."""
    with socket.socket() as upstream:
        upstream.bind(("127.0.0.1", 0))
        upstream.listen()

        def answer() -> None:
            conn, _ = upstream.accept()
            with conn:
                while b"\r\n\r\n" not in conn.recv(65536):
                    pass
                conn.sendall(sdk_answer)

        server = threading.Thread(target=answer)
        server.start()
        gate = live_gate.LiveGate("127.0.0.1", 0, upstream.getsockname()[1])
        gate.start()
        try:
            got, _body = _raw_request(gate.port, UPGRADE.format(f"Sec-WebSocket-Protocol: {SPEC}\r\n"))
        finally:
            gate.stop()
            server.join(10)
    assert got == status and gate.refused == 1 and gate.accepted == 0
