"""The simulated sounder and side-scan as a reader sees them on their ptys."""

from __future__ import annotations

import errno
import json
import math
import os
from functools import reduce
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from support.inproc import InProcessSim

from onboard.sim.bathymetry import Bathymetry
from onboard.sim.runner import SimConfig
from onboard.sim.sensors import nmea

MAP = str(Path(__file__).parent / "data" / "rhine_ketsch_mannheim_de.geojson")


def checksum_ok(line: bytes) -> bool:
    if not line.startswith(b"$") or b"*" not in line:
        return False
    body, _, cs = line[1:].partition(b"*")
    try:
        return reduce(lambda a, c: a ^ c, body, 0) == int(cs[:2], 16) and len(cs.strip()) == 2
    except ValueError:
        return False


class Reader:
    """Reads a pty path the way a driver would (non-blocking, reopening by path)."""

    def __init__(self, path: str) -> None:
        self.path = path
        self.fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_NOCTTY)
        self.buf = b""

    def read(self) -> bytes:
        out = b""
        while True:
            try:
                chunk = os.read(self.fd, 65536)
            except BlockingIOError:
                break
            if not chunk:
                break
            out += chunk
        self.buf += out
        return out

    def close(self) -> None:
        os.close(self.fd)


def make(tmp: Path, **kw: Any) -> InProcessSim:
    cfg = SimConfig(map_path=MAP, listen=[], depth_link=str(tmp / "depth"), sidescan_link=str(tmp / "sidescan"),
                    truth=str(tmp / "truth.jsonl"), **kw)
    return InProcessSim(cfg)


def run_reading(sim: InProcessSim, reader: Reader, seconds: float) -> None:
    end = sim.clock.t + seconds
    while sim.clock.t < end:
        sim.run_until(min(end, sim.clock.t + 0.5))
        reader.read()


def truth(tmp: Path) -> list[dict[str, Any]]:
    return [json.loads(line) for line in (tmp / "truth.jsonl").read_text().splitlines()]


def test_nmea_checksum_roundtrip() -> None:
    assert nmea("SDDPT,3.40,0.20") == b"$SDDPT,3.40,0.20*" + b"%02X" % reduce(lambda a, c: a ^ ord(c), "SDDPT,3.40,0.20", 0) + b"\r\n"
    assert checksum_ok(nmea("SDMTW,12.5,C").strip())


def test_depth_sentences_match_truth_and_bathymetry(tmp_path: Path) -> None:
    sim = make(tmp_path)
    try:
        r = Reader(str(tmp_path / "depth"))
        run_reading(sim, r, 20.0)
        lines = [ln for ln in r.buf.split(b"\r\n") if ln]
        assert all(checksum_ok(ln) for ln in lines)
        kinds = [ln[1:6] for ln in lines]
        n_dpt = kinds.count(b"SDDPT")
        assert n_dpt == pytest.approx(100, abs=2)  # 5 Hz for 20 s
        assert kinds.count(b"SDDBT") == n_dpt
        assert kinds.count(b"SDMTW") == pytest.approx(20, abs=1)
        recs = [t for t in truth(tmp_path) if t["sent"]]
        dpts = [ln.decode() for ln in lines if ln.startswith(b"$SDDPT")]
        assert [t["sentence"] for t in recs][: len(dpts)] == dpts
        bathy = Bathymetry(sim.sim.river, 0)
        errs: list[float] = []
        for t in recs:
            raw = float(t["sentence"].split(",")[1])
            assert raw == pytest.approx(t["raw_depth_m"], abs=0.006)
            true = float(bathy.depth(t["x_m"], t["y_m"]))
            assert t["depth_m"] == pytest.approx(true, abs=1e-3)
            errs.append((raw + t["offset_m"] - true) / (0.02 + 0.005 * true))
            # latency (0.05 s) plus the sentence's bytes at 4800 baud, plus an MTW
            # sentence ahead of it on the line now and then
            wire = (len(t["sentence"]) + 2) * 10 / 4800
            lat = t["t_sim_sent_s"] - t["t_sim_s"]
            assert 0.05 + wire - 0.002 <= lat <= 0.05 + wire + 20 * 10 / 4800
        # Sounder noise: unbiased, sigma = 2 cm + 0.5 % of depth (errs are in sigmas).
        assert abs(float(np.mean(errs))) < 0.35 and 0.7 < float(np.std(errs)) < 1.3
        assert max(abs(e) for e in errs) < 5.0
        exact = [t for t in recs if abs(t["t_sim_sent_s"] - t["t_sim_s"] - 0.05
                                        - (len(t["sentence"]) + 2) * 10 / 4800) < 0.002]
        assert len(exact) > 0.7 * len(recs)
        r.close()
    finally:
        sim.close()


def test_line_overflow_at_10_hz_on_4800_baud_drops_and_counts(tmp_path: Path) -> None:
    sim = make(tmp_path, depth_rate_hz=10.0)
    try:
        r = Reader(str(tmp_path / "depth"))
        run_reading(sim, r, 30.0)
        recs = truth(tmp_path)
        dropped = [t for t in recs if t["reason"] == "overflow"]
        # DPT+DBT at 10 Hz is 580 B/s on a 480 B/s line: sentences are dropped and counted.
        assert sim.sim.sounder.wire.dropped_sentences > 20
        assert sim.sim.sounder.wire.dropped_sentences >= len(dropped)
        lat = [t["t_sim_sent_s"] - t["t_sim_s"] for t in recs if t["sent"]]
        assert max(lat) < 1.2  # the queue is bounded at one second
        r.close()
    finally:
        sim.close()


def test_garbage_silence_and_recovery(tmp_path: Path) -> None:
    sim = make(tmp_path)
    try:
        r = Reader(str(tmp_path / "depth"))
        run_reading(sim, r, 2.0)
        sim.sim.inject("sounder_garbage", 5.0)
        run_reading(sim, r, 0.3)  # sentences already on their way
        r.buf = b""
        run_reading(sim, r, 4.7)
        garbage = r.buf
        assert garbage
        lines = garbage.split(b"\r\n")
        assert not any(checksum_ok(ln) and ln.startswith(b"$SDDPT") for ln in lines[:-1] if len(ln) < 80)
        sim.sim.inject("sounder_silent", 3.0)
        run_reading(sim, r, 0.3)  # what was already on the wire
        r.buf = b""
        run_reading(sim, r, 2.5)
        assert r.buf == b""
        run_reading(sim, r, 3.0)
        assert sum(1 for ln in r.buf.split(b"\r\n") if checksum_ok(ln)) >= 20
        reasons = {t["reason"] for t in truth(tmp_path)}
        assert {"garbage", "silent", None} <= reasons
        r.close()
    finally:
        sim.close()


def test_hangup_removes_the_device_and_it_reappears_at_the_same_path(tmp_path: Path) -> None:
    sim = make(tmp_path)
    try:
        path = tmp_path / "depth"
        r = Reader(str(path))
        run_reading(sim, r, 2.0)
        assert r.buf
        sim.sim.inject("sounder_hangup", 4.0)
        assert not os.path.lexists(path)
        # The reader sees the device go: end of file or EIO, as after a USB unplug.
        try:
            r.read()
            gone = os.read(r.fd, 100) == b""
        except OSError as err:
            gone = err.errno == errno.EIO
        assert gone
        r.close()
        sim.run_until(sim.clock.t + 4.5)
        assert os.path.islink(path)
        r2 = Reader(str(path))
        run_reading(sim, r2, 2.0)
        assert sum(1 for ln in r2.buf.split(b"\r\n") if checksum_ok(ln)) >= 10
        assert "unplugged" in {t["reason"] for t in truth(tmp_path)}
        r2.close()
    finally:
        sim.close()


def test_sidescan_status_sentence(tmp_path: Path) -> None:
    sim = make(tmp_path)
    try:
        r = Reader(str(tmp_path / "sidescan"))
        run_reading(sim, r, 5.0)
        lines = [ln for ln in r.buf.split(b"\r\n") if ln]
        assert len(lines) == pytest.approx(5, abs=1) and all(checksum_ok(ln) for ln in lines)
        fields = lines[-1].split(b"*")[0].decode().split(",")
        assert fields[0] == "$PRVNS" and fields[1] == "1" and float(fields[2]) > 0 and int(fields[3]) > 0
        assert fields[4].startswith("SS_") and fields[4].endswith(".xtf") and fields[5] == "00"
        sim.sim.inject("sidescan_stop", float(0x02))
        r.buf = b""
        run_reading(sim, r, 3.0)
        last = r.buf.strip().split(b"\r\n")[-1].split(b"*")[0].decode().split(",")
        assert last[1] == "0" and last[4] == "" and last[5] == "02"
        sim.sim.inject("sidescan_start")
        r.buf = b""
        run_reading(sim, r, 2.0)
        assert r.buf.strip().split(b"\r\n")[-1].split(b",")[1] == b"1"
        r.close()
    finally:
        sim.close()


def test_bathymetry_is_a_seeded_vectorised_river_bed(tmp_path: Path) -> None:
    b = Bathymetry.from_map(MAP, seed=3)
    f = b.river.field
    ii, jj = np.nonzero(f.wet)
    ii, jj = ii[::5], jj[::5]
    x = f.x0 + jj * f.cell_m
    y = f.y0 + ii * f.cell_m
    d = b.depth(x, y)
    assert d.shape == x.shape and np.isfinite(d).mean() > 0.95
    assert np.array_equal(d, Bathymetry.from_map(MAP, seed=3).depth(x, y), equal_nan=True)
    assert not np.array_equal(d, Bathymetry.from_map(MAP, seed=4).depth(x, y), equal_nan=True)
    assert np.isnan(b.depth(f.x0, f.y0))  # outside the water
    assert np.nanmin(d) >= 0.2
    cen = f.centrality(x, y)
    assert np.nanmedian(d[cen > 0.9]) > 2.5 * np.nanmedian(d[cen < 0.15])  # thalweg vs banks
    hole, bar = b.features
    around = lambda ft, r: b.depth(ft.x + r * np.cos(np.linspace(0, 6.28, 16)),  # noqa: E731
                                   ft.y + r * np.sin(np.linspace(0, 6.28, 16)))
    assert float(b.depth(hole.x, hole.y)) > np.nanmean(around(hole, 3 * hole.sigma_m)) + 1.5
    assert float(b.depth(bar.x, bar.y)) < 0.5 * np.nanmean(around(bar, 3 * bar.sigma_m))
    lon, lat = b.river.proj.to_wgs84(hole.x, hole.y)
    assert float(b.depth_lonlat(lon, lat)) == pytest.approx(float(b.depth(hole.x, hole.y)), abs=1e-6)
    assert math.isfinite(b.thalweg_depth_m)


def test_truth_lets_a_test_score_georeferencing(tmp_path: Path) -> None:
    """Interpolating GLOBAL_POSITION_INT at each sounding's time lands on the truth."""
    from pymavlink.dialects.v20 import ardupilotmega as mav
    from support.missiongen import river_survey

    sim = make(tmp_path, gps_noise_m=0.0)
    try:
        gcs = sim.gcs()
        sim.run_until(11.0)  # the EKF uses GPS from 10 s: AUTO is refused before
        ap = sim.vehicle
        ap.params.set("WP_SPEED", 4.0)
        send = gcs.send_to_vehicle
        send(mav.MAVLink_command_long_message(1, 1, 511, 0, 33, 100_000, 0, 0, 0, 0, 0))
        gcs.upload_mission(river_survey(sim.sim.river, 8, per_line=4, spacing_m=20.0))
        gcs.start_mission()
        r = Reader(str(tmp_path / "depth"))
        run_reading(sim, r, 40.0)
        r.close()
        fixes = [(m.time_boot_ms, m.lat / 1e7, m.lon / 1e7) for m in gcs.received("GLOBAL_POSITION_INT")
                 if m.lat != 0]
        ft = np.array([f[0] for f in fixes], float)
        recs = [t for t in truth(tmp_path) if t["sent"] and ft[0] < t["t_boot_ms"] < ft[-1]]
        assert len(recs) > 100
        tb = np.array([t["t_boot_ms"] for t in recs], float)
        lat = np.interp(tb, ft, [f[1] for f in fixes])
        lon = np.interp(tb, ft, [f[2] for f in fixes])
        x, y = sim.sim.river.proj.to_local(lon, lat)
        err = np.hypot(x - np.array([t["x_m"] for t in recs]), y - np.array([t["y_m"] for t in recs]))
        speed = max(m.groundspeed for m in gcs.received("VFR_HUD"))
        assert speed > 3.0
        # 1e-7 degree quantisation (~1 cm) and turns between 10 Hz fixes; no timing error.
        assert float(np.median(err)) < 0.03 and float(np.percentile(err, 99)) < 0.25
    finally:
        sim.close()


def test_pty_advertises_the_baud_rate(tmp_path: Path) -> None:
    import termios

    sim = make(tmp_path, depth_baud=9600)
    try:
        fd = os.open(str(tmp_path / "depth"), os.O_RDONLY | os.O_NONBLOCK | os.O_NOCTTY)
        try:
            attrs = termios.tcgetattr(fd)
            assert attrs[4] == attrs[5] == termios.B9600
        finally:
            os.close(fd)
    finally:
        sim.close()


def test_sounder_writes_to_a_serial_url(tmp_path: Path) -> None:
    """``--depth-link socket://...`` (any pyserial URL): the same sentences over TCP."""
    import socket

    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(1)
    port = srv.getsockname()[1]
    cfg = SimConfig(map_path=MAP, listen=[], depth_link=f"socket://127.0.0.1:{port}",
                    sidescan_link=str(tmp_path / "sidescan"))
    sim = InProcessSim(cfg)
    conn, _ = srv.accept()
    conn.settimeout(2.0)
    try:
        sim.run_until(3.0)
        data = b""
        while data.count(b"\r\n") < 10:
            data += conn.recv(4096)
        lines = [ln for ln in data.split(b"\r\n") if ln]
        assert any(ln.startswith(b"$SDDPT") for ln in lines)
        assert all(checksum_ok(ln) for ln in lines[:-1])
    finally:
        conn.close()
        srv.close()
        sim.close()
