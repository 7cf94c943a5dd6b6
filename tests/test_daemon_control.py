"""The control socket: protocol, file mode, SO_PEERCRED policy, TCP off by default."""

from __future__ import annotations

import asyncio
import json
import logging
import os
import shutil
import socket
import stat
import tempfile
from collections.abc import AsyncIterator, Iterator
from pathlib import Path
from typing import Any

import pytest

from onboard.cli.control_client import ControlClient
from onboard.common.config import ControlConfig
from onboard.common.errors import CommandError, ControlError
from onboard.daemon.control import AccessPolicy, ControlServer, Peer
from onboard.daemon.instance import AlreadyRunning

NOBODY = 65534


@pytest.fixture
def sock_dir() -> Iterator[Path]:
    # Not under pytest's 0700 tmp_path: another uid must be able to reach the socket.
    d = Path(tempfile.mkdtemp(prefix="riverine-ctl-", dir="/tmp"))
    d.chmod(0o755)
    yield d
    shutil.rmtree(d, ignore_errors=True)


async def _handler(cmd: str, req: dict[str, Any], peer: Peer) -> dict[str, Any]:
    if cmd == "mission.load":
        if not isinstance(req.get("plan"), dict):
            raise CommandError("mission.load: plan is not a JSON object")
        return {"message": f"loaded {req['name']}"}
    return {"cmd": cmd, "uid": peer.uid, "transport": peer.transport}


@pytest.fixture
async def server(sock_dir: Path) -> AsyncIterator[ControlServer]:
    srv = ControlServer(ControlConfig(socket=str(sock_dir / "control.sock"), group=""), _handler)
    await srv.start()
    yield srv
    await srv.close()


async def _client(path: Path, cmd: str, **args: Any) -> dict[str, Any]:
    def call() -> dict[str, Any]:
        with ControlClient(path, timeout_s=5) as c:
            return c.request(cmd, **args)
    return await asyncio.get_running_loop().run_in_executor(None, call)


def _as_other_user(path: str, uid: int, gid: int) -> str:
    """Fork a child that drops to uid/gid, asks for status, and reports what happened."""
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:  # child: only syscalls, then _exit
        try:
            os.close(r)
            os.setgroups([])
            os.setgid(gid)
            os.setuid(uid)
            s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
            s.settimeout(5)
            try:
                s.connect(path)
                s.sendall(b'{"id":1,"cmd":"status"}\n')
                out = s.recv(4096).decode()
            except OSError as err:
                out = f"{type(err).__name__}"
            os.write(w, out.encode())
        finally:
            os._exit(0)
    os.close(w)
    chunks = []
    while chunk := os.read(r, 4096):
        chunks.append(chunk)
    os.close(r)
    os.waitpid(pid, 0)
    return b"".join(chunks).decode()


async def _other_user(path: Path, uid: int = NOBODY, gid: int = NOBODY) -> str:
    return await asyncio.get_running_loop().run_in_executor(
        None, _as_other_user, str(path), uid, gid)


async def test_requests_and_replies_over_the_real_socket(server: ControlServer) -> None:
    reply = await _client(server.path, "status")
    assert reply == {"cmd": "status", "uid": 0, "transport": "unix"}
    assert (await _client(server.path, "mission.load", plan={"x": 1}, name="a.plan")) == \
        {"message": "loaded a.plan"}
    with pytest.raises(CommandError, match="plan is not a JSON object"):
        await _client(server.path, "mission.load", plan=[1], name="a.plan")
    with pytest.raises(CommandError, match="unknown command 'launch'"):
        await _client(server.path, "launch")


async def test_garbage_lines_get_errors_and_the_connection_survives(
        server: ControlServer) -> None:
    reader, writer = await asyncio.open_unix_connection(str(server.path))
    writer.write(b"not json\n\n[1,2]\n" + b'{"id":7,"cmd":"ping"}\n')
    replies = [json.loads(await reader.readline()) for _ in range(3)]
    writer.close()
    assert [r["ok"] for r in replies] == [False, False, True]
    assert "not JSON" in replies[0]["error"] and replies[2]["id"] == 7


async def test_socket_mode_is_0660(server: ControlServer) -> None:
    st = server.path.stat()
    assert stat.S_ISSOCK(st.st_mode)
    assert stat.S_IMODE(st.st_mode) == 0o660


async def test_other_user_is_stopped_by_the_file_mode(server: ControlServer) -> None:
    assert await _other_user(server.path) == "PermissionError"


async def test_other_user_is_refused_by_peer_credentials_and_logged(
        server: ControlServer, caplog: pytest.LogCaptureFixture) -> None:
    # Even if someone loosens the file mode, SO_PEERCRED keeps the user out.
    server.path.chmod(0o666)
    caplog.set_level(logging.INFO, logger="onboard.daemon.control")
    out = await _other_user(server.path)
    reply = json.loads(out)
    assert reply["ok"] is False and f"permission denied for uid {NOBODY}" in reply["error"]
    assert server.refused == 1
    assert any("refused pid" in r.message and f"uid {NOBODY}" in r.message
               for r in caplog.records), caplog.text


async def test_allowed_uid_is_let_in(sock_dir: Path) -> None:
    srv = ControlServer(ControlConfig(socket=str(sock_dir / "c.sock"), group="",
                                      allowed_uids=(NOBODY,)), _handler)
    await srv.start()
    try:
        srv.path.chmod(0o666)
        reply = json.loads(await _other_user(srv.path))
        assert reply["ok"] and reply["result"]["uid"] == NOBODY
    finally:
        await srv.close()


def test_group_policy() -> None:
    policy = AccessPolicy(group_gid=4242)
    assert policy.allows(0, 0)[0], "root"
    assert policy.allows(os.geteuid(), 1)[0], "the daemon's own user"
    assert policy.allows(NOBODY, 4242) == (True, "primary group")
    assert not policy.allows(NOBODY, NOBODY)[0]
    assert not AccessPolicy(group_gid=None).allows(NOBODY, NOBODY)[0]


async def test_no_tcp_port_unless_configured(server: ControlServer) -> None:
    assert server.tcp_port is None
    families = {s.family for srv in server._servers for s in srv.sockets}
    assert families == {socket.AF_UNIX}


async def test_tcp_port_when_configured_is_read_only(sock_dir: Path) -> None:
    probe = socket.socket()
    probe.bind(("127.0.0.1", 0))
    port = probe.getsockname()[1]
    probe.close()
    srv = ControlServer(ControlConfig(socket=str(sock_dir / "c.sock"), group="",
                                      tcp_port=port), _handler)
    await srv.start()
    try:
        reader, writer = await asyncio.open_connection("127.0.0.1", srv.tcp_port)
        writer.write(b'{"id":1,"cmd":"status"}\n{"id":2,"cmd":"mission.abort"}\n')
        status = json.loads(await reader.readline())
        abort = json.loads(await reader.readline())
        writer.close()
        assert status["ok"] and status["result"]["transport"] == "tcp"
        assert not abort["ok"] and "not allowed over TCP" in abort["error"]
    finally:
        await srv.close()


async def test_stale_socket_is_replaced_and_a_live_one_is_not(sock_dir: Path) -> None:
    path = sock_dir / "c.sock"
    stale = socket.socket(socket.AF_UNIX)
    stale.bind(str(path))
    stale.close()  # a file with no listener: what a crash leaves behind
    srv = ControlServer(ControlConfig(socket=str(path), group=""), _handler)
    await srv.start()
    try:
        inode = path.stat().st_ino
        second = ControlServer(ControlConfig(socket=str(path), group=""), _handler)
        with pytest.raises(AlreadyRunning, match=f"pid {os.getpid()}"):
            await second.start()
        await second.close()  # what a refused daemon does on its way out
        assert path.stat().st_ino == inode, "a server that did not bind it leaves it alone"
        assert (await _client(path, "ping"))["cmd"] == "ping"
    finally:
        await srv.close()
    assert not path.exists()


async def test_a_live_listener_without_the_lock_is_left_alone(sock_dir: Path) -> None:
    # A process that serves the path without taking its lock (a riverine from before
    # the lock): the socket is never deleted under it.
    path = sock_dir / "c.sock"
    other = socket.socket(socket.AF_UNIX)
    other.bind(str(path))
    other.listen()
    try:
        srv = ControlServer(ControlConfig(socket=str(path), group=""), _handler)
        with pytest.raises(ControlError, match="does not hold its lock"):
            await srv.start()
        assert path.is_socket()
        srv2 = ControlServer(ControlConfig(socket=str(path), group=""), _handler)
        with pytest.raises(ControlError, match="does not hold its lock"):
            await srv2.start()  # the lock was given back with the refusal
    finally:
        other.close()


def test_client_errors_say_what_to_do(tmp_path: Path) -> None:
    with pytest.raises(ControlError, match="does not exist: is the daemon running"):
        ControlClient(tmp_path / "none.sock").request("status")
