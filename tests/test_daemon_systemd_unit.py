"""systemd/riverine.service: the directives the design requires, and systemd-analyze."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

UNIT = Path(__file__).resolve().parents[1] / "systemd" / "riverine.service"


def _directives() -> dict[str, list[str]]:
    out: dict[str, list[str]] = {}
    for raw in UNIT.read_text().splitlines():
        line = raw.strip()
        if line and not line.startswith(("#", "[")) and "=" in line:
            k, v = line.split("=", 1)
            out.setdefault(k, []).append(v)
    return out


def test_unit_has_notify_watchdog_restart_and_hardening() -> None:
    d = _directives()
    for key, value in {"Type": "notify", "Restart": "on-failure", "User": "riverine",
                       "RuntimeDirectory": "riverine", "StateDirectory": "riverine",
                       # a refused second daemon must not have systemd delete the socket
                       "RuntimeDirectoryPreserve": "yes",
                       "NoNewPrivileges": "yes", "ProtectSystem": "strict",
                       "ProtectHome": "yes", "PrivateTmp": "yes",
                       "DevicePolicy": "closed"}.items():
        assert d.get(key) == [value], f"{key}: {d.get(key)}"
    assert int(d["WatchdogSec"][0]) > 0
    assert "/var/lib/riverine" in d["ReadWritePaths"][0]
    assert "/run/riverine" in d["ReadWritePaths"][0]
    devices = [v.split()[0] for v in d["DeviceAllow"]]
    assert devices and all(dev.startswith(("/dev/ttyAMA", "/dev/ttyUSB", "/dev/ttyACM",
                                           "/dev/serial/")) for dev in devices), devices
    assert "riverine daemon" in d["ExecStart"][0]


def test_systemd_analyze_verify(tmp_path: Path) -> None:
    analyze = shutil.which("systemd-analyze")
    if analyze is None:
        pytest.skip("systemd-analyze is not installed")
    # ExecStart must name an existing executable for verify to pass: point it at ours.
    exe = Path(sys.executable).with_name("riverine")
    if not exe.exists():
        pytest.skip(f"{exe} not installed (pip install -e .)")
    text = UNIT.read_text().replace("/opt/riverine/.venv/bin/riverine", str(exe))
    unit = tmp_path / "riverine.service"
    unit.write_text(text)
    out = subprocess.run([analyze, "verify", str(unit)], capture_output=True, text=True,
                         timeout=60, check=False)
    problems = [ln for ln in (out.stdout + out.stderr).splitlines() if "riverine.service" in ln]
    assert out.returncode == 0 and not problems, out.stdout + out.stderr
