"""``riverine fleet``: two simulated boats, each with its own simulator and its own real
daemon (its own control socket and data directory), driven at once from one fleet file
with plans from ``riverine plan --boats 2`` (issue 24). A boat that refuses the start
(no plan loaded) does not stop the other's; both missions complete; the fleet view shows
both; a third boat that is unreachable is reported beside them and hides neither; bad
fleet files exit 2 with nothing sent to any boat."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from recorder_helpers import mcap_doctor
from test_daemon_mission_e2e import Daemon

from onboard.cli.demo import DEMO_MAP, write_config

harness = pytest.importorskip("onboard.sim.launcher")

RIVERINE = [sys.executable, "-m", "onboard.cli"]
SPEEDUP = 30.0


def riverine(*args: str, timeout_s: float = 400) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*RIVERINE, *args], capture_output=True, text=True, timeout=timeout_s, check=False)


def fleet_file(path: Path, boats: list[tuple[str, Path, Path]]) -> Path:
    path.write_text("".join(f'[[boat]]\nname = "{n}"\nsocket = "{s}"\nplan = "{p}"\n\n' for n, s, p in boats))
    return path


def plans(tmp_path: Path) -> list[Path]:
    out = tmp_path / "reach.plan"
    r = riverine("plan", str(DEMO_MAP), "--pattern", "lcover", "--spacing", "25", "--boats", "2", "-o", str(out))
    assert r.returncode == 0, r.stderr
    return [tmp_path / "reach.boat1.plan", tmp_path / "reach.boat2.plan"]


def boat(tmp_path: Path, name: str, start: list[float]) -> tuple[Any, Daemon]:
    work = tmp_path / name
    work.mkdir()
    sim = harness.SimProcess.start(DEMO_MAP, speedup=SPEEDUP, workdir=work / "sim", home=(start[0], start[1]))
    cfg = work / "riverine.toml"
    write_config(cfg, vehicle_url=sim.mavsdk_url, depth=sim.depth_path, sidescan=sim.sidescan_path,
                 data_dir=work / "data", socket_path=work / "control.sock")
    return sim, Daemon(work, cfg)


def stop_all(running: list[tuple[Any, Daemon]]) -> None:
    """Every daemon (each must exit 0 on SIGTERM) and simulator, whatever fails."""
    codes = []
    for sim, d in running:
        try:
            codes.append(d.stop())
        finally:
            sim.stop()
    assert codes == [0] * len(running), codes


def fleet_status(fleet: Path) -> list[dict[str, Any]]:
    r = riverine("fleet", "status", "--fleet", str(fleet), "--json", timeout_s=120)
    return list(json.loads(r.stdout))


@pytest.mark.timeout(420)
def test_two_boats_fly_their_parts_at_once(tmp_path: Path) -> None:
    p1, p2 = plans(tmp_path)
    starts = [json.loads(p.read_text())["riverine"]["parameters"]["start_lonlat"] for p in (p1, p2)]
    running: list[tuple[Any, Daemon]] = []
    try:
        for name, st in zip(("alpha", "bravo"), starts, strict=True):
            running.append(boat(tmp_path, name, st))
        (_, da), (_, db) = running
        fleet = fleet_file(tmp_path / "fleet.toml", [("alpha", da.sock, p1), ("bravo", db.sock, p2)])

        # Bad input first: nothing reaches either boat.
        same = fleet_file(tmp_path / "same.toml", [("alpha", da.sock, p1), ("bravo", db.sock, p1)])
        r = riverine("fleet", "load", "--fleet", str(same))
        assert r.returncode == 2 and "two boats on one plan" in r.stderr and "nothing was sent" in r.stderr
        nohost = tmp_path / "nohost.toml"
        nohost.write_text(f'[[boat]]\nname = "alpha"\nsocket = "{da.sock}"\nplan = "{p1}"\n\n'
                          f'[[boat]]\nname = "charlie"\nssh = "pi@no-such-boat.invalid"\nplan = "{p2}"\n')
        r = riverine("fleet", "load", "--fleet", str(nohost))
        assert r.returncode == 2 and "unknown host" in r.stderr and "no-such-boat.invalid" in r.stderr
        for d in (da, db):
            assert d.status()["mission"]["state"] == "idle"

        # Only alpha's plan loaded: bravo refuses the start, alpha starts all the same.
        r = riverine("fleet", "load", "--fleet", str(fleet), "--boat", "alpha")
        assert r.returncode == 0, r.stdout + r.stderr
        da.wait(lambda s: s["mission"]["state"] == "ready", 60, "alpha's upload")
        assert db.status()["mission"]["state"] == "idle"
        r = riverine("fleet", "start", "--fleet", str(fleet))
        assert r.returncode == 1, r.stdout + r.stderr
        out = dict(ln.split(": ", 1) for ln in r.stdout.splitlines() if ": " in ln)
        assert out["bravo"].startswith("FAILED") and not out["alpha"].startswith("FAILED"), r.stdout
        da.wait(lambda s: s["mission"]["state"] == "running", 60, "alpha's start")
        r = riverine("fleet", "load", "--fleet", str(fleet), "--boat", "bravo")
        assert r.returncode == 0, r.stdout + r.stderr
        db.wait(lambda s: s["mission"]["state"] == "ready", 60, "bravo's upload")
        r = riverine("fleet", "start", "--fleet", str(fleet), "--boat", "bravo")
        assert r.returncode == 0, r.stdout + r.stderr

        # A third boat whose daemon is not there: reported, and the two others still shown.
        ghost = fleet_file(tmp_path / "ghost.toml", [("alpha", da.sock, p1), ("bravo", db.sock, p2),
                                                     ("ghost", tmp_path / "nobody.sock", tmp_path / "x.plan")])
        view = riverine("fleet", "status", "--fleet", str(ghost), timeout_s=120)
        assert view.returncode == 1
        rows = {ln.split()[0]: ln for ln in view.stdout.splitlines()[1:] if ln.strip()}
        assert set(rows) == {"alpha", "bravo", "ghost"}
        assert "ERROR" in rows["ghost"] and "does not exist" in rows["ghost"]
        assert all("running" in rows[n] or "complete" in rows[n] for n in ("alpha", "bravo")), view.stdout

        deadline = time.monotonic() + 300
        while True:
            sts = fleet_status(fleet)
            states = [s["result"]["mission"]["state"] if s["ok"] else "?" for s in sts]
            if states == ["complete", "complete"]:
                break
            assert not {"aborted", "overridden", "interrupted"} & set(states), sts
            assert time.monotonic() < deadline, states
            time.sleep(1.0)
        watch = riverine("fleet", "status", "--fleet", str(fleet), "--watch", "--count", "1", timeout_s=120)
        assert watch.returncode == 0
        lines = watch.stdout.splitlines()
        assert lines[1].startswith("alpha") and lines[2].startswith("bravo")
        assert "complete" in lines[1] and "complete" in lines[2] and "100.0%" in lines[1]
        # Each mission is its own plan's.
        names = [s["result"]["mission"]["name"] for s in fleet_status(fleet)]
        assert names == ["reach.boat1.plan", "reach.boat2.plan"]
    finally:
        stop_all(running)
    # The two boats' logs are one survey: their plans merged (the qc of the seams: tests/test_demo_fleet.py).
    logs = [str(f) for n in ("alpha", "bravo") for f in sorted((tmp_path / n / "data" / "logs").glob("*.mcap"))
            if "_idle" not in f.name]
    assert len(logs) >= 2
    for f in logs:  # the MCAP spec's checks on each boat's log
        summary, findings = mcap_doctor(Path(f))
        assert summary["messages"] > 0
        assert not [x for x in findings if x.get("severity") not in ("info", "warning")], (f, findings[:5])
    cov = riverine("survey", "coverage", *logs, "--json", timeout_s=300)
    assert cov.returncode == 0, cov.stderr
    res = json.loads(cov.stdout)
    assert res["plan"].startswith("2 boats' plans of")
    # Corrected boat by boat: each sounding placed with its own boat's fixes and attitude.
    from missions.survey.boats import boat_groups, process_boats
    from missions.survey.logs import read_logs
    from missions.survey.plans import plan_of_logs
    from missions.survey.process import DatumOptions, process
    from missions.survey.sensors import read_sensors

    groups = boat_groups(logs)
    assert [len(g) for g in groups] == [len([f for f in logs if "/alpha/" in f]), len([f for f in logs if "/bravo/" in f])]
    log = read_logs(logs)
    plan = plan_of_logs(log.plans, logs)
    merged = process_boats(logs, log, plan, DatumOptions())
    apart = [process(read_logs(g), read_sensors(g), plan, DatumOptions()) for g in groups]
    assert merged.corrected.n == sum(a.corrected.n for a in apart) > 1000
    assert np.array_equal(merged.corrected.x, np.concatenate([a.corrected.x for a in apart]))
    assert np.array_equal(merged.rejected, np.concatenate([a.rejected for a in apart]))
    assert len(set(merged.piece[: apart[0].corrected.n]) & set(merged.piece[apart[0].corrected.n:])) == 0


def test_bad_fleet_files_exit_2(tmp_path: Path) -> None:
    cases = {
        "notoml.toml": ("[[boat]\nname=", "not TOML"),
        "none.toml": ("", "[[boat]]"),
        "both.toml": ('[[boat]]\nname = "a"\nssh = "pi@x"\nsocket = "/s"\n', "either ssh"),
        "dup.toml": ('[[boat]]\nname = "a"\nsocket = "/s1"\n[[boat]]\nname = "a"\nsocket = "/s2"\n', "two boats"),
        "key.toml": ('[[boat]]\nname = "a"\nsocket = "/s1"\nspeed = 2\n', "unknown key"),
        "host.toml": ('[[boat]]\nname = "a"\nssh = "pi@no-such-boat.invalid"\n', "unknown host"),
    }
    for name, (text, says) in cases.items():
        f = tmp_path / name
        f.write_text(text)
        r = riverine("fleet", "status", "--fleet", str(f), timeout_s=60)
        assert r.returncode == 2, (name, r.stderr)
        assert says in r.stderr and name in r.stderr, (name, r.stderr)
    r = riverine("fleet", "load", "--fleet", str(fleet_file(tmp_path / "noplan.toml", [("a", tmp_path / "s",
                                                                                        tmp_path / "none.plan")])))
    assert r.returncode == 2 and "none.plan" in r.stderr


@pytest.mark.timeout(300)
def test_one_boat_over_ssh_one_on_a_socket(tmp_path: Path) -> None:
    """The SSH path: the plan copied with the real ``scp``, loaded and started with the real
    ``ssh`` against a real SSH server standing in for the boat's (tests/ssh_boat.py)."""
    ssh_boat = pytest.importorskip("ssh_boat", reason="asyncssh (a test dependency) is not installed")
    if ssh_boat.SSH is None or ssh_boat.SCP is None:
        pytest.skip("no OpenSSH ssh/scp on this machine")
    from test_over_ssh import boat_env

    p1, p2 = plans(tmp_path)
    starts = [json.loads(p.read_text())["riverine"]["parameters"]["start_lonlat"] for p in (p1, p2)]
    running = [boat(tmp_path, "alpha", starts[0]), boat(tmp_path, "bravo", starts[1])]
    (_, da), (_, db) = running
    home = tmp_path / "pi"
    home.mkdir()
    try:
        env = boat_env(HOME=str(home), RIVERINE_CONTROL_SOCKET=str(da.sock))
        with ssh_boat.BoatSSH.running(home, env) as sshd:
            opts = json.dumps(["-p", str(sshd.port), *sshd.options()])
            fleet = tmp_path / "fleet.toml"
            fleet.write_text(f'[[boat]]\nname = "alpha"\nssh = "pi@127.0.0.1"\nssh_options = {opts}\n'
                             f'plan = "{p1}"\n\n[[boat]]\nname = "bravo"\nsocket = "{db.sock}"\nplan = "{p2}"\n')
            r = riverine("fleet", "load", "--fleet", str(fleet))
            assert r.returncode == 0, r.stdout + r.stderr
            assert (home / p1.name).read_bytes() == p1.read_bytes()  # scp'd onto the boat
            for d in (da, db):
                d.wait(lambda s: s["mission"]["state"] == "ready", 60, "the upload")
            r = riverine("fleet", "start", "--fleet", str(fleet))
            assert r.returncode == 0, r.stdout + r.stderr
            for d in (da, db):
                d.wait(lambda s: s["mission"]["state"] == "running", 60, "the start")
            sts = fleet_status(fleet)
            assert [s["boat"] for s in sts] == ["alpha", "bravo"]
            assert [s["result"]["mission"]["name"] for s in sts] == [p1.name, p2.name]
            r = riverine("fleet", "abort", "--fleet", str(fleet))
            assert r.returncode == 0, r.stdout + r.stderr
            ran = [c.split()[:3] for c in sshd.commands]
            assert ["riverine", "mission", "start"] in ran and ["riverine", "mission", "abort"] in ran
    finally:
        stop_all(running)
