"""The crew's two SSH paths over a real SSH session.

The real OpenSSH ``ssh``/``scp`` of this machine talk to a real SSH server
(asyncssh's, a test dependency: ``tests/ssh_boat.py``) on 127.0.0.1 with a
throwaway key. Through it: ``scp`` a plan, ``riverine mission load/start``,
``riverine status`` against the daemon on the simulator; and ``riverine logs
pull`` of a finished and an in-progress log, with the connection cut mid-file.
"""

from __future__ import annotations

import json
import os
import shlex
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
from recorder_helpers import T0_MONO_NS, FakeClock, depth_reading
from test_daemon_mission_e2e import Daemon, sim_and_config  # noqa: F401 (a fixture)

from onboard.cli.main import main
from onboard.recorder import PositionFix, Recorder, RecorderSettings
from onboard.recorder import pull as pull_mod
from onboard.recorder.catalog import list_logs

ssh_boat = pytest.importorskip("ssh_boat", reason="asyncssh (a test dependency) is not installed")
if ssh_boat.SSH is None or ssh_boat.SCP is None:
    pytest.skip("no OpenSSH `ssh`/`scp` client on this machine: the real-SSH tests need one",
                allow_module_level=True)

HOST = "pi@127.0.0.1"


def boat_env(**extra: str) -> dict[str, str]:
    """What a login on the boat gives a command: ``riverine`` on PATH, and the settings."""
    path = f"{Path(sys.executable).parent}{os.pathsep}{os.environ.get('PATH', '/usr/bin:/bin')}"
    return {"PATH": path, "HOME": extra.pop("HOME", "/"), "LANG": "C.UTF-8", **extra}


def ssh(boat: Any, command: str, timeout_s: float = 90) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*boat.ssh_command(), HOST, command], capture_output=True, text=True,
                          timeout=timeout_s, check=False)


@pytest.mark.timeout(170)
def test_mission_load_start_and_status_over_ssh(
    sim_and_config: tuple[Any, Path, Path], tmp_path: Path,  # noqa: F811 (the fixture imported above)
) -> None:
    _sim, cfg, plan_path = sim_and_config
    home = tmp_path / "pi"
    home.mkdir()
    d = Daemon(tmp_path, cfg)
    try:
        env = boat_env(HOME=str(home), RIVERINE_CONTROL_SOCKET=str(d.sock))
        with ssh_boat.BoatSSH.running(home, env) as boat:
            # The evening's plan onto the boat with scp (OpenSSH 9 speaks SFTP to it).
            up = subprocess.run([*boat.scp_command(), str(plan_path), f"{HOST}:reach.plan"],
                                capture_output=True, text=True, timeout=60, check=False)
            assert up.returncode == 0, up.stderr
            assert (home / "reach.plan").read_bytes() == plan_path.read_bytes()
            # Bad input comes back through ssh as exit code 2 with its message.
            bad = ssh(boat, "riverine mission load nope.plan")
            assert bad.returncode == 2 and "nope.plan" in bad.stderr
            load = ssh(boat, "riverine mission load reach.plan")
            assert load.returncode == 0, load.stderr
            assert "loaded reach.plan" in load.stdout

            def status() -> dict[str, Any]:
                out = ssh(boat, "riverine status --json")
                assert out.returncode == 0, out.stderr
                return dict(json.loads(out.stdout))

            def wait(pred: Any, timeout_s: float, what: str) -> dict[str, Any]:
                deadline = time.monotonic() + timeout_s
                while not pred(st := status()):
                    assert time.monotonic() < deadline, f"timed out waiting for {what}: {st['mission']}"
                    time.sleep(0.5)
                return st

            wait(lambda s: s["mission"]["state"] == "ready", 40, "the upload")
            start = ssh(boat, "riverine mission start")
            assert start.returncode == 0, start.stderr
            st = wait(lambda s: s["mission"]["state"] == "running" and s["mission"]["progress"] > 0.05,
                      60, "5 % progress")
            assert st["vehicle"]["mode"] == "AUTO" and st["vehicle"]["armed"] is True
            assert st["mission"]["name"] == "reach.plan"
            view = ssh(boat, "riverine status")
            assert view.returncode == 0 and "AUTO" in view.stdout
            assert ssh(boat, "riverine mission abort").returncode == 0
            wait(lambda s: s["mission"]["state"] != "running", 30, "the abort")
            ran = [c.split()[:3] for c in boat.commands]
            assert ["riverine", "mission", "start"] in ran
    finally:
        assert d.stop() == 0


def _record(rec: Recorder, clock: FakeClock, k0: int, n: int) -> None:
    for k in range(k0, k0 + n):
        mono = T0_MONO_NS + k * 100_000_000
        clock.advance_to(mono)
        if k % 2 == 0:
            rec.record_fix(PositionFix(mono, clock.time_ns(), 33.8 + k * 1e-6, -80.85 + k * 1e-6, 0.0))
        rec.record_depth(depth_reading(mono, clock.time_ns(), 2.0 + (k % 300) / 100, 0.5, "DPT",
                                       sentence=f"$SDDPT,{k}"))
        rec.tick()


def _pull(capsys: pytest.CaptureFixture[str], source: str, dest: Path) -> tuple[int, Any, str]:
    code = main(["logs", "pull", source, str(dest), "--json"])
    out = capsys.readouterr()
    return code, json.loads(out.out) if code == 0 else None, out.err


@pytest.mark.timeout(150)
def test_logs_pull_over_ssh_survives_a_cut_mid_file(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch,
) -> None:
    home = tmp_path / "pi"
    logs = home / "logs"
    clock = FakeClock()
    # Not compacted (compact.py): a rewrite landing between the cut and the resume is
    # caught by the hash check but would make this test's outcome depend on timing.
    rec = Recorder(RecorderSettings(logs_dir=logs, min_free_bytes=0, compact_finished=False), clock=clock)
    rec.start()
    rec.start_run("r1", b'{"fileType": "Plan"}')
    _record(rec, clock, 0, 3000)
    rec.end_run()
    rec.start_run("r2", b'{"fileType": "Plan"}')
    _record(rec, clock, 3000, 1500)  # still recording: flushed, no footer yet
    finished = next(logs.glob("*_r1.mcap"))
    live = next(logs.glob("*_r2.mcap"))
    assert finished.stat().st_size > 200_000
    monkeypatch.setattr(pull_mod, "RETRY_DELAY_S", 0.05, raising=False)
    with ssh_boat.BoatSSH.running(home, boat_env(HOME=str(home))) as boat:
        monkeypatch.setenv("RIVERINE_SSH", shlex.join(boat.ssh_command()))
        source = f"{HOST}:{logs}"

        # A finished and an in-progress log.
        laptop = tmp_path / "laptop"
        code, got, err = _pull(capsys, source, laptop)
        assert code == 0, err
        by_name = {g["file"]: g for g in got}
        assert by_name[finished.name]["complete"] and not by_name[live.name]["complete"]
        assert (laptop / finished.name).read_bytes() == finished.read_bytes()
        copied = (laptop / live.name).read_bytes()
        assert len(copied) == by_name[live.name]["bytes"] and live.read_bytes().startswith(copied)
        assert {f.path.name: f.complete for f in list_logs(laptop)} == {finished.name: True, live.name: False}

        # The run ends; the next pull is cut half-way through the file, and resumes.
        _record(rec, clock, 4500, 1500)
        rec.end_run()
        rec.close()
        boat.drop_after(rf"^(cat|tail) .*{live.name}", live.stat().st_size // 2)
        boat.commands.clear()
        code, got, err = _pull(capsys, source, laptop)
        assert code == 0, err
        by_name = {g["file"]: g for g in got}
        assert by_name[finished.name]["action"] == "skipped"
        assert by_name[live.name] == {"file": live.name, "bytes": live.stat().st_size, "action": "updated",
                                      "complete": True, "resumed": True}
        assert (laptop / live.name).read_bytes() == live.read_bytes()
        tails = [c for c in boat.commands if c.startswith("tail")]
        assert len(tails) == 2 and tails[0].startswith("tail -c +1 ") and not tails[1].startswith("tail -c +1 ")
        assert not list(laptop.glob("*.part"))

        # A link that keeps dropping: reported, no file under the real name, the part kept.
        fresh = tmp_path / "fresh"
        boat.drop_after(rf"^(cat|tail) .*{finished.name}", 60_000, times=pull_mod.ATTEMPTS)
        code, _, err = _pull(capsys, source, fresh)
        assert code == 1 and f"copying {finished.name}: the connection dropped" in err
        assert "resumes" in err and "Traceback" not in err
        assert not (fresh / finished.name).exists()
        part = fresh / (finished.name + ".part")
        assert 0 < part.stat().st_size < finished.stat().st_size
        assert finished.read_bytes().startswith(part.read_bytes())
        # ... and the next pull resumes it.
        code, got, err = _pull(capsys, source, fresh)
        assert code == 0, err
        assert {g["file"]: g["resumed"] for g in got} == {finished.name: True, live.name: False}
        assert (fresh / finished.name).read_bytes() == finished.read_bytes()
        assert not list(fresh.glob("*.part"))

        # A part that is not the boat's file (replaced there meanwhile) is never spliced.
        odd = tmp_path / "odd"
        odd.mkdir()
        (odd / (finished.name + ".part")).write_bytes(b"\x89MCAP0\r\n" + b"x" * 5000)
        code, _, err = _pull(capsys, source, odd)
        assert code == 1 and "does not match the boat's file" in err
        assert not list(odd.iterdir())
        code, _, err = _pull(capsys, source, odd)
        assert code == 0 and (odd / finished.name).read_bytes() == finished.read_bytes()
