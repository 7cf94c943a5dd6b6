"""Issue 25: a season's map on a real dask.distributed cluster, the same as one process.

A real ``dask scheduler`` and ``dask worker`` processes on localhost (the CLIs a crew runs
on its machines); the map goes through ``survey map --dataset --scheduler``. One test
kills a worker mid-run: the map still completes, with the same answer.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import season_fixture

from missions.season.dataset import select
from missions.season.tiles import TileResult, grid_season, grid_single
from missions.survey.raster import read_geotiff
from onboard.cli.main import main

pytestmark = pytest.mark.timeout(150)

DASK = str(Path(sys.executable).parent / "dask")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _worker(addr: str, name: str) -> subprocess.Popen[bytes]:
    # --no-nanny: the process is the worker, so killing it kills the worker (no restart)
    return subprocess.Popen([DASK, "worker", addr, "--nthreads", "1", "--no-nanny", "--no-dashboard",
                             "--name", name], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


def _wait_workers(addr: str, n: int, timeout_s: float = 90.0) -> None:
    from distributed import Client

    with Client(addr, timeout=timeout_s) as c:
        c.wait_for_workers(n, timeout=timeout_s)


@pytest.fixture(scope="module")
def cluster() -> Iterator[str]:
    port = _free_port()
    addr = f"tcp://127.0.0.1:{port}"
    procs = [subprocess.Popen([DASK, "scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard"],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)]
    try:
        procs += [_worker(addr, "w1"), _worker(addr, "w2")]
        _wait_workers(addr, 2)
        yield addr
    finally:
        for p in procs:  # test processes of ours, nothing to keep: no graceful close
            p.kill()
        for p in procs:
            p.wait(timeout=20)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("season_cluster")
    runs = season_fixture.season_runs(d, 2)
    ds = d / "ds"
    assert main(["survey", "ingest", *map(str, runs), "--into", str(ds), "--reach", "meander"]) == 0
    return ds


def test_the_map_through_a_real_scheduler_equals_one_process(cluster: str, dataset: Path, tmp_path: Path) -> None:
    out = tmp_path / "season.tif"
    r = subprocess.run([str(Path(sys.executable).parent / "riverine"), "survey", "map", "--dataset", str(dataset),
                        "--scheduler", cluster, "--tile", "100", "-o", str(out), "--json"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    res = json.loads(r.stdout)
    assert res["workers"] == 2 and res["tiles"] > 4 and res["crs"] == "EPSG:32617"
    bands, _ = read_geotiff(out)
    from missions.season.tiles import Model
    from missions.survey.gridding import Variogram

    v = res["variogram"]
    sel = select(dataset)
    from missions.season.tiles import fit_selection_model

    model = fit_selection_model(sel)
    assert Model(Variogram(v["nugget_m2"], v["sill_m2"], v["range_m"]), res["sigma_scale"], model.bin_m,
                 model.origin, res["model_sample"]) == model
    _, depth, sigma = grid_single(sel, model)
    for band, ref in ((bands[0], depth), (bands[1], sigma)):
        assert np.array_equal(np.isfinite(band), np.isfinite(ref))
        ok = np.isfinite(ref)
        assert ok.sum() > 1000 and float(np.max(np.abs(band[ok] - ref[ok].astype(np.float32)))) <= 1e-6
    assert (tmp_path / "season.png").stat().st_size > 10_000


def test_a_worker_killed_mid_run_and_the_map_completes_the_same(cluster: str, dataset: Path) -> None:
    from distributed import Client

    victim = _worker(cluster, "victim")
    try:
        _wait_workers(cluster, 3)
        with Client(cluster, timeout=30) as client:
            pids = client.run(os.getpid)
            vpid = victim.pid
            assert vpid in pids.values()
            done: list[int] = []
            killed: list[int] = []  # tiles done when the victim was killed

            def on_tile(r: TileResult) -> None:
                done.append(r.pid)
                if r.pid == vpid and not killed:
                    victim.send_signal(signal.SIGKILL)
                    killed.append(len(done))

            g = grid_season(select(dataset), client, tile_m=40, halo_m=20, on_tile=on_tile)
    finally:
        victim.kill()
        victim.wait(timeout=20)
    assert killed, "the victim worker got no tile before the map finished"
    assert killed[0] < g.tiles - 5, (killed, g.tiles)  # mid-run: tiles were left to do
    assert len(done) == g.tiles
    _, depth, sigma = grid_single(select(dataset), g.model)
    assert np.array_equal(np.isfinite(g.depth_m), np.isfinite(depth))
    ok = np.isfinite(depth)
    assert float(np.max(np.abs(g.depth_m[ok] - depth[ok]))) <= 1e-6
    assert float(np.max(np.abs(g.sigma_m[ok] - sigma[ok]))) <= 1e-6
