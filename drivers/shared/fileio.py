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

from drivers.shared.errors import RiverineError

# The disk, not the path, refused: the same command can work once there is room.
_RUNTIME_ERRNOS = frozenset({errno.ENOSPC, errno.EDQUOT, errno.EIO, errno.EFBIG})


class OutputError(RiverineError):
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


def replace_file(tmp: str | os.PathLike[str], target: str | os.PathLike[str]) -> None:
    """Put a finished temp file (written by a streaming writer, too big for
    :func:`atomic_write`) in place of ``target`` as ``atomic_write`` does: fsync it,
    rename it over the target, fsync the directory. Readers and a power cut see the old
    file or the new one, never half. Raises ``OSError`` if the file cannot be synced or
    renamed; the directory's fsync, after the rename, is best effort.
    """
    fd = os.open(tmp, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
    os.replace(tmp, target)
    with contextlib.suppress(OSError):
        fsync_dir(Path(target).parent)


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


def _identity(path: Path) -> tuple[str, tuple[int, int] | None]:
    """How to tell ``path`` from another: its resolved path, and (st_dev, st_ino) if it exists.

    The inode catches hard links and bind mounts; the resolved path (symlinks, ``..``
    and relative parts undone) catches two names of a file that does not exist yet.
    """
    try:
        resolved = str(path.resolve(strict=False))
    except (OSError, RuntimeError):  # a symlink loop: compare the name as given
        resolved = os.path.abspath(path)
    try:
        st = os.stat(path)
    except (OSError, ValueError):
        return resolved, None
    return resolved, (st.st_dev, st.st_ino)


def check_distinct(inputs: Iterable[tuple[str, str | os.PathLike[str]]],
                   outputs: Iterable[tuple[str, str | os.PathLike[str]]]) -> None:
    """Refuse (``OutputPathError``, exit 2) an output that is an input or another output.

    Each entry is ``(what, path)``, ``what`` naming the option ("-o", "--preview", "MAP").
    The same file however it is named is caught: relative paths, ``..``, symlinks
    (followed), hard links. Call it before reading or writing anything heavy, so a
    command never overwrites the map it was given, nor one output with another.
    """
    seen: list[tuple[str, Path, str, tuple[int, int] | None, bool]] = []
    for is_output, entries in ((False, inputs), (True, outputs)):
        for what, raw in entries:
            p = Path(raw)
            resolved, inode = _identity(p)
            for w0, p0, r0, i0, out0 in seen:
                same = r0 == resolved or (inode is not None and i0 == inode)
                if not same or not (is_output or out0):
                    continue
                kind = "another output" if out0 else "an input"
                raise OutputPathError(
                    f"{what} {p} is the same file as {w0} {p0} ({kind}); writing it would "
                    f"{'overwrite the input' if not out0 else 'leave one output in place of the other'}: "
                    "give a different file name; nothing was written"
                )
            seen.append((what, p, resolved, inode, is_output))
