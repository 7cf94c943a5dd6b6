"""The control socket cannot be starved, and every line gets a valid JSON reply.

Real Unix sockets throughout. Clients that must count as "others" (not the
daemon's own process, whose health-check connection is exempt from the limit)
run in a child process, so SO_PEERCRED really tells them apart.
"""

from __future__ import annotations

import asyncio
import json
import shutil
import subprocess
import sys
import tempfile
from collections.abc import AsyncIterator, Iterator
from pathlib import Path
from typing import Any

import pytest

from onboard.cli.control_client import ControlClient
from onboard.common import control_protocol
from onboard.common.config import ControlConfig
from onboard.common.errors import ControlError
from onboard.daemon import control
from onboard.daemon.control import ControlServer, Peer


@pytest.fixture
def sock_dir() -> Iterator[Path]:
    d = Path(tempfile.mkdtemp(prefix="riverine-lim-", dir="/tmp"))
    yield d
    shutil.rmtree(d, ignore_errors=True)


class Handler:
    """``mission.start`` blocks until released (a busy request); the rest answer at once."""

    def __init__(self) -> None:
        self.release = asyncio.Event()
        self.busy = 0

    async def __call__(self, cmd: str, req: dict[str, Any], peer: Peer) -> dict[str, Any]:
        if cmd == "mission.start":
            self.busy += 1
            await self.release.wait()
        if cmd == "status":
            return {"cmd": cmd, "lag": float("nan")}
        return {"cmd": cmd}


@pytest.fixture
async def served(sock_dir: Path) -> AsyncIterator[tuple[ControlServer, Handler]]:
    handler = Handler()
    srv = ControlServer(ControlConfig(socket=str(sock_dir / "c.sock"), group=""), handler)
    await srv.start()
    try:
        yield srv, handler
    finally:
        handler.release.set()
        await srv.close()


async def _open(srv: ControlServer) -> tuple[asyncio.StreamReader, asyncio.StreamWriter]:
    return await asyncio.open_unix_connection(str(srv.path), limit=1 << 20)


async def _reply(reader: asyncio.StreamReader, timeout_s: float = 10.0) -> dict[str, Any]:
    line = await asyncio.wait_for(reader.readline(), timeout_s)
    assert line.endswith(b"\n"), f"connection closed without a reply: {line!r}"
    # Strict JSON: NaN or Infinity in a reply is a protocol error.
    obj = json.loads(line, parse_constant=lambda c: pytest.fail(f"reply has {c}: {line!r}"))
    assert isinstance(obj, dict)
    return obj


async def _closed(reader: asyncio.StreamReader, timeout_s: float) -> bool:
    try:
        return await asyncio.wait_for(reader.read(), timeout_s) == b""
    except (TimeoutError, ConnectionError):
        return False


CHILD = r"""
import socket, sys
path, n, send = sys.argv[1], int(sys.argv[2]), sys.argv[3].encode().decode('unicode_escape')
socks = []
for _ in range(n):
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    s.connect(path)
    if send:
        s.sendall(send.encode())
    socks.append(s)
print("connected", flush=True)
sys.stdin.read()  # hold them until the test closes our stdin
"""


class Others:
    """``n`` connections from another process, each having sent ``send`` (may be '')."""

    def __init__(self, path: Path, n: int, send: str = "") -> None:
        self.proc = subprocess.Popen([sys.executable, "-c", CHILD, str(path), str(n), send],
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)

    async def connected(self) -> None:
        assert self.proc.stdout is not None
        line = await asyncio.get_running_loop().run_in_executor(None, self.proc.stdout.readline)
        assert line.strip() == "connected"

    def close(self) -> None:
        assert self.proc.stdin is not None
        self.proc.stdin.close()
        self.proc.wait(10)


async def _wait(pred: Any, timeout_s: float, what: str, debug: Any = str) -> None:
    loop = asyncio.get_running_loop()
    end = loop.time() + timeout_s
    while not pred():
        if loop.time() > end:
            raise AssertionError(f"timed out waiting for {what}: {debug()}")
        await asyncio.sleep(0.02)


@pytest.mark.timeout(30)
async def test_idle_and_slow_clients_are_closed(served: tuple[ControlServer, Handler],
                                                monkeypatch: pytest.MonkeyPatch) -> None:
    srv, _ = served
    monkeypatch.setattr(control_protocol, "IDLE_TIMEOUT_S", 0.3)
    monkeypatch.setattr(control_protocol, "REQUEST_TIMEOUT_S", 0.6)
    idle_r, _idle_w = await _open(srv)  # connects and never sends
    slow_r, slow_w = await _open(srv)
    slow_w.write(b'{"id":1,"cmd":"st')  # starts a request and never finishes it
    assert await _closed(idle_r, 10), "an idle client is closed"
    assert await _closed(slow_r, 10), "a client that never finishes its line is closed"
    assert srv.timed_out >= 2
    # A client that keeps talking is not cut off.
    r, w = await _open(srv)
    for i in range(5):
        await asyncio.sleep(0.15)
        w.write(json.dumps({"id": i, "cmd": "ping"}).encode() + b"\n")
        assert (await _reply(r))["id"] == i
    w.close()


@pytest.mark.timeout(30)
async def test_client_reconnects_rather_than_race_the_idle_timeout(
        served: tuple[ControlServer, Handler], monkeypatch: pytest.MonkeyPatch) -> None:
    # `status --watch --interval 10` keeps one client: it must not die of the idle timeout.
    srv, _ = served
    monkeypatch.setattr(control_protocol, "IDLE_TIMEOUT_S", 0.3)

    def watch() -> list[str]:
        import time
        out = []
        with ControlClient(srv.path, timeout_s=5) as c:
            for _ in range(3):
                out.append(c.request("ping")["cmd"])
                time.sleep(0.5)
        return out
    assert await asyncio.get_running_loop().run_in_executor(None, watch) == ["ping"] * 3


@pytest.mark.timeout(60)
async def test_idle_connections_beyond_the_limit_never_lock_out_a_client(
        served: tuple[ControlServer, Handler], monkeypatch: pytest.MonkeyPatch) -> None:
    srv, _ = served
    monkeypatch.setattr(control_protocol, "IDLE_TIMEOUT_S", 60.0)  # the limit is under test here
    n = control.MAX_CLIENTS * 3
    others = Others(srv.path, n)  # idle: connected, nothing sent
    try:
        await others.connected()
        await _wait(lambda: srv.evicted >= n - control.MAX_CLIENTS, 20, "evictions",
                    lambda: f"evicted {srv.evicted}, refused {srv.refused}")
        srv.own_pid = -1  # from here on the test's own connections count as others too
        for _ in range(3):
            r, w = await _open(srv)
            w.write(b'{"id":5,"cmd":"status"}\n')
            reply = await _reply(r)
            assert reply["ok"] and reply["result"]["cmd"] == "status"
            assert reply["result"]["lag"] is None, "NaN goes out as null"
            w.close()
    finally:
        others.close()


@pytest.mark.timeout(60)
async def test_busy_clients_beyond_the_limit_are_refused_and_the_health_ping_gets_in(
        served: tuple[ControlServer, Handler], monkeypatch: pytest.MonkeyPatch) -> None:
    srv, handler = served
    monkeypatch.setattr(control, "MAX_CLIENTS", 4)
    busy = Others(srv.path, 4, r'{"id":1,"cmd":"mission.start"}\n')
    try:
        await busy.connected()
        await _wait(lambda: handler.busy == 4, 20, "4 busy requests")
        # One more from another process: refused with a reason, the 4 are untouched.
        late = await asyncio.get_running_loop().run_in_executor(None, lambda: subprocess.run(
            [sys.executable, "-c", "import socket,sys; s=socket.socket(socket.AF_UNIX);"
             "s.connect(sys.argv[1]); s.sendall(b'{\"id\":2,\"cmd\":\"status\"}\\n');"
             "print(s.makefile().readline())", str(srv.path)],
            capture_output=True, text=True, timeout=20, check=False))
        assert late.returncode == 0, late.stderr
        refused = json.loads(late.stdout)
        assert refused["ok"] is False and "too many control clients" in refused["error"]
        assert srv.refused == 1
        # The daemon's own process (its health check) is never locked out.
        r, w = await _open(srv)
        w.write(b'{"id":0,"cmd":"ping"}\n')
        assert (await _reply(r))["ok"] is True
        w.close()
        assert handler.busy == 4 and srv.evicted == 0
    finally:
        handler.release.set()
        busy.close()


@pytest.mark.timeout(60)
async def test_a_client_whose_request_is_on_its_way_is_not_the_one_closed_for_a_newcomer(
        served: tuple[ControlServer, Handler], monkeypatch: pytest.MonkeyPatch) -> None:
    # The CI flake of the 200-idle-connections test: a crowd that reconnects in bursts
    # evicted the crew's `status` between its connect and the daemon reading its line
    # ("the daemon closed the connection"). The longest-waiting connection that has
    # sent nothing goes first; one that has started its request stays.
    srv, _ = served
    monkeypatch.setattr(control, "MAX_CLIENTS", 2)
    monkeypatch.setattr(control_protocol, "IDLE_TIMEOUT_S", 60.0)
    srv.own_pid = -1  # the test's own connections count as others
    sender_r, sender_w = await _open(srv)
    sender_w.write(b'{"id":7,"cmd":"sta')  # the first bytes of its request: on its way
    await _wait(lambda: len(srv._conns) == 1 and not next(iter(srv._conns)).silent(), 10,
                "the sender's bytes to arrive")
    silent_r, _silent_w = await _open(srv)
    await _wait(lambda: sum(c.checked for c in srv._conns) == 2, 10, "two admitted")
    newcomer_r, newcomer_w = await _open(srv)  # the third: someone must make room
    await _wait(lambda: srv.evicted == 1, 10, "an eviction")
    told = await _reply(silent_r)  # the one that had sent nothing, though it came later
    assert told["ok"] is False and told["retry"] is True and "not read" in told["error"]
    assert await _closed(silent_r, 10)
    sender_w.write(b'tus"}\n')
    assert (await _reply(sender_r))["id"] == 7, "the sender's request is answered"
    newcomer_w.write(b'{"id":8,"cmd":"ping"}\n')
    assert (await _reply(newcomer_r))["id"] == 8
    for w in (sender_w, newcomer_w):
        w.close()


@pytest.mark.timeout(60)
async def test_the_client_sends_again_what_the_daemon_had_no_room_to_read(
        served: tuple[ControlServer, Handler], monkeypatch: pytest.MonkeyPatch) -> None:
    # Every connection busy: a newcomer is refused "try again" (retry: true); the crew's
    # client does so by itself until its deadline instead of failing the command.
    srv, handler = served
    monkeypatch.setattr(control, "MAX_CLIENTS", 1)
    busy = Others(srv.path, 1, r'{"id":1,"cmd":"mission.start"}\n')
    try:
        await busy.connected()
        await _wait(lambda: handler.busy == 1, 20, "a busy request")
        srv.own_pid = -1
        loop = asyncio.get_running_loop()
        asked = loop.run_in_executor(None, lambda: ControlClient(srv.path, timeout_s=20)
                                     .request("status"))
        await _wait(lambda: srv.refused >= 2, 20, "the client refused and trying again")
        assert not asked.done()
        handler.release.set()  # the busy request finishes; its connection goes idle
        busy.close()
        assert (await asyncio.wait_for(asked, 20))["cmd"] == "status"
    finally:
        handler.release.set()
        if busy.proc.poll() is None:
            busy.close()


MALFORMED = [
    (b'{"cmd": ["status"]}', "unknown command ['status']"),
    (b'{"cmd": {"a": 1}}', "unknown command"),
    (b"[" * 100_000 + b"]" * 100_000, "nested too deeply"),
    (b'{"id": NaN, "cmd": "ping"}', "NaN is not a JSON value"),
    (b'{"id": Infinity, "cmd": "ping"}', "Infinity is not a JSON value"),
    (b'{"id": [1], "cmd": "ping"}', "request id must be a number or a string"),
    (b'{"id": 1, "cmd": "ping"', "not JSON"),
    (b"\xff\xfe garbage", "not JSON"),
    (b'"status"', "not a JSON object"),
]


@pytest.mark.timeout(30)
async def test_every_malformed_request_gets_a_valid_error_reply(
        served: tuple[ControlServer, Handler], caplog: pytest.LogCaptureFixture) -> None:
    srv, _ = served
    r, w = await _open(srv)
    for line, why in MALFORMED:
        w.write(line + b"\n")
        reply = await _reply(r)
        assert reply["ok"] is False and reply["code"] == 2, (line[:40], reply)
        assert why in reply["error"], (line[:40], reply)
        assert reply.get("id") is None
    # ... and the same connection still serves a good request afterwards.
    w.write(b'{"id":"x","cmd":"ping"}\n')
    assert (await _reply(r))["id"] == "x"
    w.close()
    assert "Traceback" not in caplog.text and "never retrieved" not in caplog.text


@pytest.mark.timeout(60)
async def test_an_over_long_request_is_told_why_and_the_connection_goes_on(
        served: tuple[ControlServer, Handler]) -> None:
    srv, _ = served
    r, w = await _open(srv)
    big = b'{"id":1,"cmd":"mission.load","plan":"' + b"x" * (control_protocol.MAX_LINE_BYTES + 5) + b'"}'
    w.write(big + b"\n" + b'{"id":2,"cmd":"ping"}\n')
    too_long = await _reply(r, 30)
    assert too_long["ok"] is False and \
        f"request longer than {control_protocol.MAX_LINE_BYTES} bytes" in too_long["error"]
    assert (await _reply(r, 30))["id"] == 2
    w.close()


@pytest.mark.timeout(60)
async def test_the_cli_client_gets_the_daemons_reason_for_a_20_mb_plan(
        served: tuple[ControlServer, Handler]) -> None:
    srv, _ = served

    def load() -> str:
        plan = {"riverine": {"padding": "x" * (20 * 1024 * 1024)}}
        try:
            with ControlClient(srv.path, timeout_s=30) as c:
                c.request("mission.load", plan=plan, name="huge.plan")
        except ControlError as err:
            return f"ControlError: {err}"
        except Exception as err:
            return f"{type(err).__name__}: {err}"
        return "accepted"
    out = await asyncio.get_running_loop().run_in_executor(None, load)
    assert f"request longer than {control_protocol.MAX_LINE_BYTES} bytes" in out, out
    assert "Broken pipe" not in out


def test_replies_are_always_strict_json() -> None:
    from onboard.common.control_protocol import encode_reply
    line = encode_reply({"id": 1, "ok": True, "result": {"x": float("inf"), "y": [float("nan")]}})
    assert json.loads(line, parse_constant=lambda c: pytest.fail(c)) == \
        {"id": 1, "ok": True, "result": {"x": None, "y": [None]}}


def test_mission_load_of_a_non_utf8_file_is_a_clear_error(tmp_path: Path) -> None:
    bad = tmp_path / "latin1.plan"
    bad.write_bytes('{"fileType": "Plan", "note": "Überfahrt"}'.encode("latin-1"))
    out = subprocess.run([sys.executable, "-m", "onboard.cli", "mission", "load", str(bad),
                          "--socket", str(tmp_path / "none.sock")],
                         capture_output=True, text=True, timeout=60, check=False)
    assert out.returncode == 2, out.stderr
    assert "Traceback" not in out.stderr
    assert str(bad) in out.stderr and "not UTF-8" in out.stderr and "offset 30" in out.stderr
