"""One way to put a finished file in place: ``drivers.shared.fileio`` (atomic_write for bytes,
replace_file for what a streaming writer made), not temp-file-plus-rename by hand."""

from __future__ import annotations

import ast
import os
from pathlib import Path

import pytest

from drivers.shared.fileio import replace_file

ROOT = Path(__file__).resolve().parents[1]
#: Renames that are not a file written in place: atomic symlink swaps (a pty's
#: published name) and the recovery's backup name for the original.
NOT_A_WRITE = {
    ("onboard/sim/serialport.py", "os.replace"),
    ("tests/support/proxy.py", "os.replace"),
    ("onboard/recorder/recover.py", "os.rename"),
}


def test_replace_file_syncs_the_file_and_its_directory(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    target, tmp = tmp_path / "out.csv", tmp_path / "out.csv.tmp"
    target.write_text("old")
    tmp.write_text("new")
    synced: list[str] = []
    real = os.fsync

    def watching(fd: int) -> None:
        synced.append(os.readlink(f"/proc/self/fd/{fd}"))
        real(fd)

    monkeypatch.setattr(os, "fsync", watching)
    replace_file(tmp, target)
    assert target.read_text() == "new" and not tmp.exists()
    assert synced == [str(tmp), str(tmp_path)], "the data before the rename, the directory after"


def test_a_file_that_cannot_be_synced_is_not_put_in_place(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    target, tmp = tmp_path / "out.csv", tmp_path / "out.csv.tmp"
    target.write_text("old")
    tmp.write_text("new")

    def failing(fd: int) -> None:
        raise OSError(5, "Input/output error")

    monkeypatch.setattr(os, "fsync", failing)
    with pytest.raises(OSError, match="Input/output error"):
        replace_file(tmp, target)
    assert target.read_text() == "old"


def test_no_hand_written_rename_in_the_product_code() -> None:
    found = []
    for pkg in ("onboard", "missions", "drivers"):
        for p in (ROOT / pkg).rglob("*.py"):
            rel = p.relative_to(ROOT).as_posix()
            if rel == "drivers/shared/fileio.py":
                continue
            for node in ast.walk(ast.parse(p.read_text(encoding="utf-8"))):
                if isinstance(node, ast.Call) and ast.unparse(node.func) in ("os.replace", "os.rename"):
                    if (rel, ast.unparse(node.func)) not in NOT_A_WRITE:
                        found.append(f"{rel}:{node.lineno}: {ast.unparse(node)}")
    assert found == [], "use drivers.shared.fileio.atomic_write or replace_file"
