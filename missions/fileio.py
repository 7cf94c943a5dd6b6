"""Atomic file output: a command either writes all its files or none of them.

Every OS error becomes a message naming the path: a path the user can change
(a directory, a missing or unwritable directory, a read-only filesystem) is bad
input (exit code 2); the disk refusing the data (full, quota, I/O error) is a
failure at run time (exit code 1). Either way no target is touched and no temp
file is left behind.
"""

from __future__ import annotations

import contextlib
import errno
import os
import tempfile
from collections.abc import Iterable
from pathlib import Path

from missions.errors import MissionsError

# The disk, not the path, refused: the same command can work once there is room.
_RUNTIME_ERRNOS = frozenset({errno.ENOSPC, errno.EDQUOT, errno.EIO, errno.EFBIG})


class OutputError(MissionsError):
    """An output file cannot be written; the message names it, nothing was written.

    ``errno`` is the operating system's error number (``None`` for a path refused
    before anything was tried), so a caller can tell a full disk from a bad path.
    """

    exit_code = 1
    errno: int | None = None


class OutputPathError(OutputError):
    """The output path cannot be used (a directory, no such directory, no permission, read-only)."""

    exit_code = 2


def atomic_write(path: str | os.PathLike[str], data: bytes, *, make_dirs: bool = False) -> None:
    """Write ``data`` to ``path`` through a temp file, fsync, rename and fsync the directory.

    Readers see the old file or the new one, never half, even after a power cut.
    With ``make_dirs`` the missing parent directories are made first. Raises
    ``OutputError`` (its ``errno`` set when the operating system refused).
    """
    target = Path(path)
    if make_dirs:
        try:
            target.parent.mkdir(parents=True, exist_ok=True)
        except OSError as err:
            raise _error(target, err) from err
    write_all([(target, data)])


def is_disk_full(err: OSError | OutputError) -> bool:
    """The error says there is no room (a full disk, a quota, a file-size limit)."""
    return err.errno in (errno.ENOSPC, errno.EDQUOT, errno.EFBIG)


def check_target(target: Path) -> None:
    """Raise ``OutputPathError`` if ``target`` can obviously not be written as a file."""
    parent = target.parent
    if target.is_dir():
        raise OutputPathError(f"{target}: is a directory; give a file name")
    if not parent.is_dir():
        what = "is not a directory" if parent.exists() else "does not exist"
        raise OutputPathError(f"{target}: directory {parent} {what}")
    if not os.access(parent, os.W_OK):
        raise OutputPathError(f"{target}: directory {parent} is not writable")


def _error(target: Path, err: OSError) -> OutputError:
    reason = err.strerror or str(err)
    out: OutputError
    if err.errno in _RUNTIME_ERRNOS:
        out = OutputError(f"{target}: cannot write: {reason}; nothing was written")
    else:
        out = OutputPathError(f"{target}: cannot write in {target.parent}: {reason}; nothing was written")
    out.errno = err.errno
    return out


def fsync_dir(directory: Path) -> None:
    """Make a rename in ``directory`` durable (a power cut after it keeps the new file)."""
    fd = os.open(directory, os.O_RDONLY | os.O_DIRECTORY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def write_all(outputs: Iterable[tuple[Path, bytes]]) -> None:
    """Write several files so that a failure leaves none of them half-written.

    Every file goes to a temp file beside its target first; only when all are
    written and fsynced are they renamed into place, and then their directories are
    fsynced. A failure before the renames removes the temp files and leaves the
    targets untouched. Raises ``OutputError``.
    """
    items = [(Path(target), data) for target, data in outputs]
    for target, _ in items:  # before anything is written
        check_target(target)
    staged: list[tuple[str, Path]] = []
    umask = os.umask(0)
    os.umask(umask)
    target = items[0][0] if items else Path()
    try:
        for target, data in items:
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
        for directory in dict.fromkeys(t.parent for t, _ in items):
            fsync_dir(directory)
    except OSError as err:
        raise _error(target, err) from err
    finally:
        for tmp, _ in staged:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(tmp)
