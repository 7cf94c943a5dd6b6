"""Atomic file output: a command either writes all its files or none of them."""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Iterable
from pathlib import Path


def atomic_write(path: str | os.PathLike[str], data: bytes) -> None:
    """Write ``data`` to ``path`` through a temp file, fsync and rename."""
    write_all([(Path(path), data)])


def write_all(outputs: Iterable[tuple[Path, bytes]]) -> None:
    """Write several files so that a failure leaves none of them half-written.

    Every file goes to a temp file beside its target first; only when all are
    written and fsynced are they renamed into place. A failure before the renames
    removes the temp files and leaves the targets untouched.
    """
    staged: list[tuple[str, Path]] = []
    umask = os.umask(0)
    os.umask(umask)
    try:
        for target, data in outputs:
            target = Path(target)
            fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent or ".")
            staged.append((tmp, target))
            os.fchmod(fd, 0o666 & ~umask)  # mkstemp makes 0600; outputs get normal modes
            with os.fdopen(fd, "wb") as fh:
                fh.write(data)
                fh.flush()
                os.fsync(fh.fileno())
        for tmp, target in staged:
            os.replace(tmp, target)
        staged = []
    finally:
        for tmp, _ in staged:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(tmp)
