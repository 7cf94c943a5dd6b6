"""A sensor kind added in one module (tests/thermometer_kind.py) and nowhere else shows in
``riverine config check`` and ``config keys``, in ``riverine status`` (over the control
socket), in the MCAP log (read back with the mcap reader) and in the live view (a
Foxglove WebSocket client): the registry is the only place the product finds kinds.

Real parts: the thermometer's simulated twin writes MTW sentences on a real pty, the
daemon reads it through its driver session, the recorder writes a real MCAP file and
the live view serves it over a real socket. The run's file is opened by calling the
recorder's ``start_run`` (no vehicle or mission: the sensor is what is under test).
"""

from __future__ import annotations

import asyncio
import importlib
import json
import socket
import struct
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from types import ModuleType
from typing import Any

import jsonschema
import pytest
from mcap.reader import make_reader

from onboard.cli.main import main
from onboard.common.config import load_config
from onboard.daemon.app import Daemon
from onboard.daemon.supervisor import Supervisor
from onboard.recorder import schemas
from onboard.sensors import registry
from onboard.sim.clock import SimClock
from onboard.sim.sensors import World, run_twins
from onboard.sim.serialport import PtyDevice

WATER_C = 17.4


@pytest.fixture
def thermometer() -> Iterator[ModuleType]:
    """The kind registered by importing its module (again, if an earlier test did), then removed."""
    mod = sys.modules.get("thermometer_kind")
    mod = importlib.reload(mod) if mod is not None else importlib.import_module("thermometer_kind")
    try:
        yield mod
    finally:
        registry.unregister("thermometer")


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_config_check_and_keys_know_the_new_kind(
        thermometer: ModuleType, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    good = tmp_path / "boat.toml"
    good.write_text('[sensors.water]\nkind = "thermometer"\nurl = "/dev/ttyUSB7"\n'
                    "baud = 9600\nmax_temperature_c = 30\n")
    assert main(["config", "check", str(good)]) == 0
    out = capsys.readouterr().out
    assert "water (thermometer, /dev/ttyUSB7)" in out
    assert main(["config", "check", str(good), "--json"]) == 0
    sensor = json.loads(capsys.readouterr().out)["sensors"]["water"]
    assert sensor["kind"] == "thermometer" and sensor["max_temperature_c"] == 30.0

    # its own key is checked like every key: named, with its value and where it came from
    bad = tmp_path / "bad.toml"
    bad.write_text('[sensors.water]\nkind = "thermometer"\nurl = "/dev/ttyUSB7"\n'
                   "max_temperature_c = 99\n")
    assert main(["config", "check", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "sensors.water.max_temperature_c = 99" in err and "bad.toml" in err
    # ... and is no key of the other kinds
    other = tmp_path / "other.toml"
    other.write_text('[sensors.depth]\nurl = "/dev/ttyUSB7"\nmax_temperature_c = 30\n')
    assert main(["config", "check", str(other)]) == 2
    assert "sensors.depth.max_temperature_c = 30" in capsys.readouterr().err

    assert main(["config", "keys", "--json"]) == 0
    keys = {r["key"]: r for r in json.loads(capsys.readouterr().out)}
    assert "'thermometer'" in keys["sensors.<name>.kind"]["type"]
    assert "(thermometer sensors)" in keys["sensors.<name>.max_temperature_c"]["doc"]


async def _live_message(port: int, topic: str, timeout_s: float) -> tuple[dict[str, Any], Any]:
    """The advertised channel of ``topic`` and its first message, as a Foxglove client sees them."""
    import websockets

    async with websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.websocket.v1"],
                                  open_timeout=30) as ws:
        async with asyncio.timeout(timeout_s):
            channel: dict[str, Any] | None = None
            while True:
                frame = await ws.recv()
                if isinstance(frame, str):
                    op = json.loads(frame)
                    if op["op"] == "advertise" and channel is None:
                        channel = next(ch for ch in op["channels"] if ch["topic"] == topic)
                        await ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                            {"id": 1, "channelId": channel["id"]}]}))
                    continue
                if frame[0] == 0x01 and channel is not None:
                    sub_id, _log_time = struct.unpack_from("<IQ", frame, 1)
                    assert sub_id == 1
                    return channel, json.loads(frame[13:])


async def _until(pred: Any, timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not pred():
        if time.monotonic() > deadline:
            raise AssertionError(f"{what}: not within {timeout_s} s")
        await asyncio.sleep(0.05)


@pytest.mark.timeout(120)
async def test_a_new_kind_reaches_status_the_log_and_the_live_view(
        thermometer: ModuleType, tmp_path: Path) -> None:
    pytest.importorskip("foxglove")
    pytest.importorskip("websockets")
    dev = PtyDevice(tmp_path / "thermometer", 9600)
    clock = SimClock(1.0)
    twin = registry.get("thermometer").twin(dev, clock, rate_hz=5.0, baud=9600)
    stop = asyncio.Event()
    sim = asyncio.create_task(run_twins([twin], clock, lambda t: World(t, water_temperature_c=WATER_C),
                                        stop.is_set))
    toml = tmp_path / "boat.toml"
    toml.write_text(
        f'[vehicle]\nurl = "udpin://127.0.0.1:{_free_udp_port()}"\nconnect_timeout_s = 1\n'
        f'[data]\ndir = "{tmp_path / "data"}"\nmin_free_mb = 0\n'
        f'[control]\nsocket = "{tmp_path / "c.sock"}"\ngroup = ""\n'
        "[live]\nenabled = true\nport = 0\n"
        f'[sensors.water]\nkind = "thermometer"\nurl = "{dev.path}"\nbaud = 9600\n'
        "max_temperature_c = 15\n")
    daemon = Daemon(load_config(toml, environ={}))
    daemon.supervisor = Supervisor(backoff_initial_s=0.05, backoff_max_s=0.2)
    run = asyncio.create_task(daemon.run(), name="daemon-under-test")
    try:
        await _until(lambda: daemon.status()["thermometer"].get("temperature_c") == WATER_C, 60,
                     "the twin's temperature in the daemon's status")
        path = daemon.recording.recorder.start_run("thermometer-test")
        assert path is not None
        await _until(lambda: daemon.sensors.states["water"].readings >= 10, 60, "10 readings")

        # status, as the crew reads it over the control socket
        out = await asyncio.to_thread(_status, str(tmp_path / "c.sock"))
        assert "therm 17.4 C" in out["text"] and "HOT" in out["text"], out["text"]
        st = out["json"]
        assert st["thermometer"]["temperature_c"] == WATER_C and st["thermometer"]["hot"] is True
        assert st["sensors"]["water"]["kind"] == "thermometer"
        assert st["sensors"]["water"]["state"] == "connected"

        # the live view: the kind's channel with its schema, and its messages
        assert daemon.live is not None
        channel, msg = await _live_message(daemon.live.port, "/thermometer", 60)
        assert channel["schemaName"] == "riverine.test.Thermometer"
        assert json.loads(channel["schema"]) == thermometer.SCHEMA == schemas.TOPICS["/thermometer"]
        assert channel["encoding"] == "json" and channel["schemaEncoding"] == "jsonschema"
        jsonschema.Draft202012Validator(thermometer.SCHEMA).validate(msg)
        assert msg["temperature_c"] == WATER_C
        daemon.recording.recorder.end_run()
    finally:
        daemon.request_stop("test over")
        assert await asyncio.wait_for(run, 30) == 0
        stop.set()
        await sim
        dev.close()

    # the log, read back with the mcap reader
    _check_log(path, thermometer.SCHEMA)


def _check_log(path: Path, schema: dict[str, Any]) -> None:
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        channels = {c.topic: c for c in summary.channels.values()}
        therm = channels["/thermometer"]
        assert therm.message_encoding == "json"
        sch = summary.schemas[therm.schema_id]
        assert (sch.name, sch.encoding) == ("riverine.test.Thermometer", "jsonschema")
        assert json.loads(sch.data) == schema
        # registered at its first message: the file's other channels are where they were
        order = [c.topic for c in sorted(summary.channels.values(), key=lambda c: c.id)]
        assert order[:6] == ["/gps/fix", "/depth", "/sidescan/status", "/vehicle/state",
                             "/mission/events", "/log"]
        temps = [json.loads(m.data) for _s, _c, m in reader.iter_messages(topics=["/thermometer"])]
    assert len(temps) >= 5
    validator = jsonschema.Draft202012Validator(schema)
    for m in temps:
        validator.validate(m)
        assert m["temperature_c"] == WATER_C and m["sentence"].startswith("$YXMTW,17.40,C*")


def _status(sock: str) -> dict[str, Any]:
    """``riverine status`` and ``status --json`` as a crew's command (in a thread: the daemon's
    loop must keep running)."""
    import contextlib
    import io

    text, js = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(text):
        assert main(["status", "--socket", sock]) == 0
    with contextlib.redirect_stdout(js):
        assert main(["status", "--socket", sock, "--json"]) == 0
    return {"text": text.getvalue(), "json": json.loads(js.getvalue())}


def test_the_simulator_runs_a_kinds_twin_found_in_the_registry(
        thermometer: ModuleType, tmp_path: Path) -> None:
    """``riverine sim --twin thermometer:PATH``: the simulator asks the registry for the
    kind's twin and runs it on its clock, on a pty published at PATH."""
    import os

    from support.inproc import InProcessSim

    from onboard.sim.errors import SimConfigError
    from onboard.sim.runner import SimConfig

    reach = str(Path(__file__).parent / "data" / "rhine_ketsch_mannheim_de.geojson")
    cfg = SimConfig(map_path=reach, listen=[], depth_link=str(tmp_path / "depth"),
                    sidescan_link=str(tmp_path / "sidescan"),
                    twins=[f"thermometer:{tmp_path / 'therm'}"])
    sim = InProcessSim(cfg)
    try:
        fd = os.open(tmp_path / "therm", os.O_RDONLY | os.O_NONBLOCK | os.O_NOCTTY)
        got = b""
        end = sim.clock.t + 5.0
        while sim.clock.t < end:
            sim.run_until(min(end, sim.clock.t + 0.5))
            try:
                got += os.read(fd, 65536)
            except BlockingIOError:
                pass
        os.close(fd)
    finally:
        sim.close()
    lines = [ln for ln in got.split(b"\r\n") if ln]
    assert len(lines) >= 8, lines  # 2 a second for 5 simulated seconds
    assert all(ln.startswith(b"$YXMTW,12.50,C*") for ln in lines), lines[:3]

    with pytest.raises(SimConfigError, match="no sensor kind 'lidar'"):
        InProcessSim(SimConfig(map_path=reach, listen=[], depth_link=str(tmp_path / "d2"),
                               sidescan_link=str(tmp_path / "s2"), twins=["lidar:/tmp/x"]))


def test_the_places_that_handle_sensors_name_no_kind() -> None:
    """The hub, the daemon's recording, the recorder, its topic table, the live view, the
    status view, the config and the simulator's runner find kinds in the registry: none
    imports a kind's driver or module, or dispatches on a kind's reading type."""
    import re

    root = Path(__file__).resolve().parents[1]
    places = ["onboard/daemon/sensor_hub.py", "onboard/daemon/recording.py", "onboard/daemon/app.py",
              "onboard/daemon/live.py", "onboard/recorder/recorder.py", "onboard/recorder/schemas.py",
              "onboard/recorder/sink.py", "onboard/cli/status_view.py", "onboard/cli/config.py",
              "onboard/common/config.py", "onboard/common/config_sections.py"]
    kind_code = re.compile(r"drivers\.(depth|sidescan)\b|onboard\.sensors\.(depth|sidescan)\b|"
                           r"\b(DepthReading|TemperatureReading|SidescanStatus|DepthSession|"
                           r"SidescanSession)\b|kind\s*==\s*.(depth|sidescan)|Literal\[.depth")
    found = {p: kind_code.findall((root / p).read_text(encoding="utf-8")) for p in places}
    assert {p: f for p, f in found.items() if f} == {}
