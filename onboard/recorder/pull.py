"""Copying the logs off the boat: ``riverine logs pull [user@]boat[:dir] [DEST]``.

Over SSH (the crew already has it): the boat lists its logs with
``riverine logs list --json``, and each file that is new or changed (by size)
is streamed with ``tail -c +N`` into ``DEST/<name>.part`` and renamed when
complete, so an interrupted pull never leaves a half file under the real name.
A dropped connection (ssh's exit status 255) is retried from where the ``.part``
ends, up to :data:`ATTEMPTS` times; if it still fails the ``.part`` stays and the
next pull resumes it. A resumed copy is checked against the boat's SHA-256 of the
same bytes, so a file replaced on the boat meanwhile is fetched again, not
spliced. ``RIVERINE_SSH`` overrides the ssh command (e.g. ``"ssh -p 2222 -i key"``).
A local directory as source copies the same way without SSH.
"""

from __future__ import annotations

import hashlib
import json
import os
import shlex
import shutil
import subprocess
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from drivers.shared.backoff import Backoff
from drivers.shared.fileio import replace_file
from onboard.recorder.errors import RecorderError

DEFAULT_REMOTE_DIR = "/var/lib/riverine/logs"
#: Tries per file when the connection drops mid-transfer (ssh exits 255).
ATTEMPTS = 3
#: Seconds before the second try; doubled for each further one.
RETRY_DELAY_S = 1.0
SSH_CONNECTION_ERROR = 255


@dataclass(frozen=True, slots=True)
class Pulled:
    name: str
    bytes: int
    action: str  # "copied", "skipped" (same size, complete), "updated"
    complete: bool
    resumed: bool = False  # continued after a dropped connection (this pull or an earlier one)

    def to_json(self) -> dict[str, Any]:
        return {"file": self.name, "bytes": self.bytes, "action": self.action,
                "complete": self.complete, "resumed": self.resumed}


def split_source(source: str) -> tuple[str | None, str]:
    """``host:dir`` -> (host, dir); ``host`` -> (host, default dir); a local dir -> (None, dir)."""
    if Path(source).is_dir():
        return None, source
    host, sep, path = source.partition(":")
    if not host or "/" in host:
        raise RecorderError(f"pull source {source!r}: not a directory and not [user@]host[:dir]")
    return host, (path if sep and path else DEFAULT_REMOTE_DIR)


def _ssh(host: str, command: str, **kw: Any) -> subprocess.CompletedProcess[bytes]:
    argv = [*shlex.split(os.environ.get("RIVERINE_SSH", "ssh")), host, command]
    try:
        return subprocess.run(argv, check=False, **kw)
    except FileNotFoundError as err:
        raise RecorderError(f"pull: {argv[0]!r} not found (set RIVERINE_SSH)") from err
    except subprocess.TimeoutExpired as err:
        raise RecorderError(f"pull: {host}: `{command}` did not finish within {err.timeout:g} s") from err


def pull(source: str, dest: Path) -> list[Pulled]:
    host, remote_dir = split_source(source)
    try:
        dest.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise RecorderError(f"pull destination {dest}: cannot create the directory: {err.strerror or err}") from err
    if host is None:
        from onboard.recorder.catalog import list_logs

        entries = [lf.to_json() for lf in list_logs(Path(remote_dir))]
    else:
        cmd = f"riverine logs list --json --logs-dir {shlex.quote(remote_dir)}"
        res = _ssh(host, cmd, capture_output=True, timeout=60)
        if res.returncode != 0:
            raise RecorderError(
                f"pull: {host}: `{cmd}` failed ({res.returncode}): "
                f"{res.stderr.decode(errors='replace').strip()}"
            )
        try:
            entries = json.loads(res.stdout)
        except ValueError as err:
            raise RecorderError(f"pull: {host}: `{cmd}` did not print a JSON list: {err}") from err
    out: list[Pulled] = []
    for e in entries:
        name, size, complete = e["file"], int(e["bytes"]), bool(e["complete"])
        if "/" in name or name.startswith("."):
            raise RecorderError(f"pull: refusing odd file name {name!r} from {source}")
        local = dest / name
        if local.exists() and local.stat().st_size == size and complete:
            out.append(Pulled(name, size, "skipped", complete))
            continue
        action = "updated" if local.exists() else "copied"
        part = dest / (name + ".part")
        resumed = False
        if host is None:
            shutil.copyfile(Path(remote_dir) / name, part)
        else:
            resumed = _fetch(host, f"{remote_dir}/{name}", part)
        got = part.stat().st_size
        if complete and got != size:
            part.unlink(missing_ok=True)
            raise RecorderError(f"pull: {name}: expected {size} bytes, got {got}")
        replace_file(part, local)  # the local copy (shutil) was not fsynced
        out.append(Pulled(name, got, action, complete, resumed))
    return out


def _fetch(host: str, remote: str, part: Path) -> bool:
    """Copy ``remote`` into ``part``, continuing from what ``part`` already holds.

    Returns whether the copy was resumed (then checked against the boat's hash of
    the same bytes). Raises :class:`RecorderError`, keeping ``part`` for the next
    pull, when the connection keeps dropping; removes it when the boat refuses.
    """
    name = Path(remote).name
    resumed = part.exists() and part.stat().st_size > 0
    backoff = Backoff(RETRY_DELAY_S, RETRY_DELAY_S * 2 ** ATTEMPTS)
    for attempt in range(1, ATTEMPTS + 1):
        have = part.stat().st_size if part.exists() else 0
        resumed = resumed or have > 0
        with open(part, "ab") as f:
            res = _ssh(host, f"tail -c +{have + 1} -- {shlex.quote(remote)}",
                       stdout=f, stderr=subprocess.PIPE, timeout=3600)
            f.flush()
            os.fsync(f.fileno())
        if res.returncode == 0:
            break
        why = res.stderr.decode(errors="replace").strip() or f"exit status {res.returncode}"
        if res.returncode != SSH_CONNECTION_ERROR:  # the boat refused: not worth resuming
            part.unlink(missing_ok=True)
            raise RecorderError(f"pull: {host}: copying {name} failed: {why}")
        if attempt == ATTEMPTS:
            raise RecorderError(
                f"pull: {host}: copying {name}: the connection dropped {ATTEMPTS} times ({why}); "
                f"{part} keeps the {part.stat().st_size} bytes copied and the next pull resumes it"
            )
        time.sleep(backoff.take())
    if resumed:
        _check_prefix(host, remote, part)
    return resumed


def _check_prefix(host: str, remote: str, part: Path) -> None:
    """The copy's bytes are the boat's first bytes of ``remote`` (it was not replaced meanwhile)."""
    size = part.stat().st_size
    res = _ssh(host, f"head -c {size} -- {shlex.quote(remote)} | sha256sum",
               capture_output=True, timeout=3600)
    digest = hashlib.sha256()
    with open(part, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    theirs = res.stdout.decode(errors="replace").split()[:1]
    if res.returncode != 0 or theirs != [digest.hexdigest()]:
        part.unlink(missing_ok=True)
        raise RecorderError(
            f"pull: {host}: {Path(remote).name}: the resumed copy does not match the boat's "
            f"file ({res.stderr.decode(errors='replace').strip() or 'SHA-256 differs'}); "
            "it was removed, pull again to copy it afresh"
        )
