"""Copying the logs off the boat: ``riverine logs pull [user@]boat[:dir] [DEST]``.

Over SSH (the crew already has it): the boat lists its logs with
``riverine logs list --json``, and each file that is new or changed (by size)
is streamed with ``cat`` into ``DEST/<name>.part`` and renamed when complete, so
an interrupted pull never leaves a half file under the real name. ``RIVERINE_SSH``
overrides the ssh command (e.g. ``"ssh -p 2222 -i key"``). A local directory as
source copies the same way without SSH.
"""

from __future__ import annotations

import json
import os
import shlex
import shutil
import subprocess
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from onboard.recorder.errors import RecorderError

DEFAULT_REMOTE_DIR = "/var/lib/riverine/logs"


@dataclass(frozen=True, slots=True)
class Pulled:
    name: str
    bytes: int
    action: str  # "copied", "skipped" (same size, complete), "updated"
    complete: bool

    def to_json(self) -> dict[str, Any]:
        return {"file": self.name, "bytes": self.bytes, "action": self.action, "complete": self.complete}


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
        if host is None:
            shutil.copyfile(Path(remote_dir) / name, part)
        else:
            with open(part, "wb") as f:
                res = _ssh(host, f"cat -- {shlex.quote(remote_dir + '/' + name)}",
                           stdout=f, stderr=subprocess.PIPE, timeout=3600)
            if res.returncode != 0:
                part.unlink(missing_ok=True)
                raise RecorderError(
                    f"pull: {host}: copying {name} failed: "
                    f"{res.stderr.decode(errors='replace').strip()}"
                )
        got = part.stat().st_size
        if complete and got != size:
            part.unlink(missing_ok=True)
            raise RecorderError(f"pull: {name}: expected {size} bytes, got {got}")
        os.replace(part, local)
        out.append(Pulled(name, got, action, complete))
    return out
