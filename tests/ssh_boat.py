"""A real SSH server standing in for the boat's sshd (not a test module).

asyncssh's server on 127.0.0.1 and a free port, with a throwaway host key and a
throwaway client key, driven by the real OpenSSH ``ssh``/``scp`` of this machine.
It runs each command with ``sh -c`` in the boat's home directory (with the
environment the boat's login would give: PATH to ``riverine``, the control socket
and logs directory), and serves SFTP (what OpenSSH 9's ``scp`` speaks) and the
legacy SCP protocol, chrooted to that home.

:meth:`BoatSSH.drop_after` cuts the connection (an abort: the TCP connection is
torn down, as when the boat's Wi-Fi goes) once a command matching a pattern has
sent that many bytes, to test a pull that loses its link mid-file.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import re
import shutil
import signal
import threading
import warnings
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

with warnings.catch_warnings():  # asyncssh still imports cryptography's DSA
    warnings.simplefilter("ignore")
    import asyncssh

SSH = shutil.which("ssh")
SCP = shutil.which("scp")


@dataclass
class _Drop:
    pattern: re.Pattern[str]
    after_bytes: int
    times: int  # how many matching commands to cut (then it disarms)


class _SFTPServer(asyncssh.SFTPServer):
    """asyncssh's SFTP server, ending its channel with exit status 0 as OpenSSH's does.

    OpenSSH 9's ``scp`` speaks SFTP and fails a transfer whose channel closes
    without an exit status (asyncssh sends none, ronf/asyncssh#308 for SCP).
    """

    def exit(self) -> None:
        super().exit()
        self.channel.exit(0)


class BoatSSH:
    """``with BoatSSH.running(home, env) as boat:`` ... ``boat.ssh("riverine status")``."""

    def __init__(self, home: Path, env: dict[str, str]) -> None:
        self.home = home
        self.env = env
        self.port = 0
        self.commands: list[str] = []
        self._drops: list[_Drop] = []
        self._loop = asyncio.new_event_loop()
        self._thread = threading.Thread(target=self._loop.run_forever, name="ssh-boat", daemon=True)
        self._server: Any = None
        keys = home.parent / f"{home.name}-keys"
        keys.mkdir(exist_ok=True)
        host_key = asyncssh.generate_private_key("ssh-ed25519")
        client_key = asyncssh.generate_private_key("ssh-ed25519")
        self.client_key_path = keys / "id_ed25519"
        client_key.write_private_key(str(self.client_key_path))
        self.client_key_path.chmod(0o600)  # ssh refuses a key others can read
        self._host_key = host_key
        self._authorized = asyncssh.import_authorized_keys(client_key.export_public_key().decode())
        self.known_hosts = keys / "known_hosts"

    @classmethod
    @contextmanager
    def running(cls, home: Path, env: dict[str, str]) -> Iterator[BoatSSH]:
        boat = cls(home, env)
        boat._thread.start()
        try:
            asyncio.run_coroutine_threadsafe(boat._start(), boat._loop).result(30)
            yield boat
        finally:
            asyncio.run_coroutine_threadsafe(boat._stop(), boat._loop).result(30)
            boat._loop.call_soon_threadsafe(boat._loop.stop)
            boat._thread.join(30)
            boat._loop.close()

    async def _start(self) -> None:
        self._server = await asyncssh.create_server(
            asyncssh.SSHServer, "127.0.0.1", 0,
            server_host_keys=[self._host_key], authorized_client_keys=self._authorized,
            process_factory=self._run, encoding=None, allow_scp=True,
            sftp_factory=lambda chan: _SFTPServer(chan, chroot=str(self.home).encode()),
        )
        self.port = self._server.sockets[0].getsockname()[1]
        pub = self._host_key.export_public_key().decode().split()[:2]
        self.known_hosts.write_text(f"[127.0.0.1]:{self.port} {' '.join(pub)}\n")

    async def _stop(self) -> None:
        self._server.close()
        await self._server.wait_closed()

    # --- the client side: the real OpenSSH programs --------------------------------

    def options(self) -> list[str]:
        """Options for ``ssh``/``scp``: only this key, only this host key, no prompts."""
        return [
            "-F", "/dev/null", "-i", str(self.client_key_path), "-o", "IdentitiesOnly=yes",
            "-o", "BatchMode=yes", "-o", f"UserKnownHostsFile={self.known_hosts}",
            "-o", "StrictHostKeyChecking=yes", "-o", "ConnectTimeout=30", "-o", "LogLevel=ERROR",
        ]

    def ssh_command(self) -> list[str]:
        """``ssh`` as the crew's laptop runs it; append ``pi@127.0.0.1 COMMAND``."""
        assert SSH is not None
        return [SSH, "-p", str(self.port), *self.options()]

    def scp_command(self) -> list[str]:
        assert SCP is not None
        return [SCP, "-P", str(self.port), *self.options()]

    def drop_after(self, pattern: str, after_bytes: int, times: int = 1) -> None:
        """Cut the next ``times`` connections whose command matches, after ``after_bytes`` of output."""
        self._drops.append(_Drop(re.compile(pattern), after_bytes, times))

    # --- the server side ------------------------------------------------------------

    def _take_drop(self, command: str) -> _Drop | None:
        for d in self._drops:
            if d.times > 0 and d.pattern.search(command):
                d.times -= 1
                return d
        return None

    async def _run(self, process: Any) -> None:
        command = process.command
        if command is None:
            process.stderr.write(b"this test boat has no interactive shell\n")
            process.exit(1)
            return
        self.commands.append(command)
        drop = self._take_drop(command)
        child = await asyncio.create_subprocess_shell(
            command, cwd=self.home, env=self.env, start_new_session=True,
            stdin=asyncio.subprocess.PIPE, stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE,
        )
        assert child.stdin is not None and child.stdout is not None and child.stderr is not None

        async def feed() -> None:
            try:
                while data := await process.stdin.read(65536):
                    child.stdin.write(data)
                    await child.stdin.drain()
            except (asyncssh.Error, BrokenPipeError, ConnectionError):
                pass
            finally:
                child.stdin.close()

        async def pump(src: asyncio.StreamReader, dst: Any, cut: _Drop | None) -> bool:
            sent = 0
            while data := await src.read(16384):
                if cut is not None and sent + len(data) >= cut.after_bytes:
                    dst.write(data[: cut.after_bytes - sent])
                    await dst.drain()
                    return True
                sent += len(data)
                dst.write(data)
                await dst.drain()
            return False

        feeder = asyncio.create_task(feed(), name="ssh-boat-stdin")
        errors = asyncio.create_task(pump(child.stderr, process.stderr, None), name="ssh-boat-stderr")
        try:
            cut = await pump(child.stdout, process.stdout, drop)
            if cut:
                process.channel.get_connection().abort()
                return
            await errors
            process.exit(await child.wait())
        finally:
            feeder.cancel()
            errors.cancel()
            # The feeder's own finally closes it, unless it was cancelled before it ever ran
            # (a short command): its pipe transport was then left open too.
            child.stdin.close()
            if child.returncode is None:
                # The whole group: ``sh -c`` may have forked the command, which would
                # keep the pipes open (and asyncio waiting) after the shell is gone.
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(child.pid, signal.SIGKILL)
                await child.wait()
            # Read the pipes to their end, so asyncio's transport closes with them (left
            # open, e.g. when the client went away mid-copy, it is collected after the loop
            # closed: an "Event loop is closed" warning in a later test).
            for pipe in (child.stdout, child.stderr):
                with contextlib.suppress(TimeoutError, OSError):
                    await asyncio.wait_for(pipe.read(), 5)
