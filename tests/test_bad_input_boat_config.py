"""Issue 28, item 7: ``riverine config check`` knows every limit the daemon meets at
start, and ``riverine status`` never says "ready to start" when ``mission start``
would refuse. Plus a hypothesis fuzz over daemon configs: ``config check`` on
generated TOML gives exit 0 or 2 with a message, never a traceback.

Fail on main: a 121-byte control socket path, an unusable bind address, a vehicle
URL with port 0, ``inf`` seconds and the same TCP port twice all passed ``config
check`` (the daemon then stopped with ``OSError: AF_UNIX path too long``, a
``gaierror``, or started and failed); and status said "ready to start" with the
required sounder disconnected.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tomllib
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from onboard.cli.main import main
from onboard.common.config import load_config
from onboard.common.errors import ConfigError

RIVERINE = [sys.executable, "-m", "onboard.cli"]


def _check(tmp_path: Path, body: str, capsys: pytest.CaptureFixture[str]) -> tuple[int, str]:
    path = tmp_path / "riverine.toml"
    path.write_text(body)
    code = main(["config", "check", str(path)])
    out = capsys.readouterr()
    return code, out.out + out.err


LONG_SOCKET = "/run/riverine/" + "s" * 100 + ".sock"  # 119 bytes
CASES = [
    # (TOML, the key named, words the message must have)
    (f'[control]\nsocket = "{LONG_SOCKET}"\n', "control.socket",
     [f"{len(LONG_SOCKET)} bytes", "at most 107 bytes", "AF_UNIX"]),
    ('[control]\ntcp_port = 8800\ntcp_bind = "999.0.0.1"\n', "control.tcp_bind", ["IP address"]),
    ('[live]\nenabled = true\nbind = "nohost.invalid"\n', "live.bind", ["IP address"]),
    ('[live]\nenabled = true\nport = 8801\n[control]\ntcp_port = 8801\n', "live.port",
     ["control.tcp_port"]),
    ('[vehicle]\nurl = "udpin://0.0.0.0:0"\n', "vehicle.url", ["1-65535"]),
    ('[vehicle]\nurl = "udpin://0.0.0.0:99999"\n', "vehicle.url", ["1-65535"]),
    ('[vehicle]\nurl = "serial:///dev/ttyAMA0:12345"\n', "vehicle.url", ["baud rate"]),
    ('[vehicle]\nurl = "tcpout://:5760"\n', "vehicle.url", ["HOST:PORT"]),
    ('[executor]\npersist_interval_s = inf\n', "executor.persist_interval_s", ["finite"]),
    ('[executor]\nready_wait_s = nan\n', "executor.ready_wait_s", ["finite"]),
    ('[control]\nallowed_uids = [-1]\n', "control.allowed_uids", ["uids"]),
    ('[sensors.depth]\nurl = "/dev/ttyAMA0"\n', "sensors.depth.url", ["autopilot's port"]),
    ('[sensors.depth]\nurl = "/dev/ttyUSB0"\nbaud = 4801\n', "sensors.depth.baud", ["baud rate"]),
    ('[data]\ndir = "/var/lib/river\\u0000ine"\n', "data.dir", ["NUL"]),
]


@pytest.mark.parametrize(("body", "key", "words"), CASES, ids=[c[1] for c in CASES])
def test_config_check_names_the_key_and_the_limit(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], body: str, key: str, words: list[str]
) -> None:
    code, text = _check(tmp_path, body, capsys)
    assert code == 2, text
    assert "Traceback" not in text
    assert f"{key} = " in text, text
    for w in words:
        assert w in text, (w, text)


def test_the_limits_config_check_passes_are_the_ones_the_daemon_meets(tmp_path: Path) -> None:
    """A 107-byte socket path is the longest that binds; 108 is refused by both."""
    import socket

    base = tmp_path / "s"
    base.mkdir()
    room = 107 - len(os.fsencode(str(base))) - 1
    assert room > 5
    for extra, ok in ((0, True), (1, False)):
        path = f"{base}/{'x' * (room + extra)}"
        assert len(os.fsencode(path)) == 107 + extra
        try:
            load_config(None, use_default_path=False, environ={},
                        values={"control.socket": path})
            checked = True
        except ConfigError as err:
            checked = False
            assert "control.socket" in str(err)
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        try:
            sock.bind(path)
            bound = True
        except OSError:
            bound = False
        finally:
            sock.close()
            Path(path).unlink(missing_ok=True)
        assert checked == bound == ok, (len(path), checked, bound)


def test_good_configs_still_pass(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    for body in ('[vehicle]\nurl = "udp://:14540"\n', '[vehicle]\nurl = "serial:///dev/ttyAMA0"\n',
                 '[vehicle]\nurl = "tcpout://127.0.0.1:5760"\n[control]\ntcp_port = 8800\n'
                 'tcp_bind = "::1"\n[live]\nenabled = true\nbind = "localhost"\n',
                 '[sensors.depth]\nurl = "/dev/ttyUSB0"\nbaud = 38400\n'):
        code, text = _check(tmp_path, body, capsys)
        assert code == 0, (body, text)


# ----------------------------------------------------------------- readiness


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_status_never_says_ready_while_the_required_sounder_is_disconnected(tmp_path: Path) -> None:
    from test_daemon_mission_e2e import Daemon, start_sim_and_config

    sim, cfg, plan = start_sim_and_config(tmp_path)
    try:
        cfg.write_text(cfg.read_text().replace(sim.depth_path, str(tmp_path / "no-sounder")))
        d = Daemon(tmp_path, cfg)
        try:
            load = d.cli("mission", "load", str(plan))
            assert load.returncode == 0, load.stderr

            def settled(s: dict[str, Any]) -> bool:  # nothing left but the sounder
                r = s["vehicle"].get("readiness") or {}
                problems = str(r.get("reason", "")).split("; ")
                return bool(r.get("ready")) or all(p.startswith("sensors:") for p in problems)

            st = d.wait(settled, 180, "the autopilot ready")
            readiness = st["vehicle"]["readiness"]
            assert not readiness["ready"], readiness
            assert readiness["reason"] == "sensors: depth is disconnected", readiness
            text = d.cli("status").stdout
            assert "ready to start" not in text and "! not ready: sensors: depth" in text, text
            start = d.cli("mission", "start")
            assert start.returncode != 0 and "sensors: depth is disconnected" in start.stderr, start.stderr
        finally:
            d.stop()
    finally:
        sim.stop()


# ----------------------------------------------------------------------- fuzz

_KEYS: dict[str, list[str]] = {
    "vehicle": ["url", "connect_timeout_s", "position_rate_hz"],
    "data": ["dir", "min_free_mb"],
    "control": ["socket", "group", "allowed_uids", "tcp_port", "tcp_bind", "tcp_allow_commands"],
    "mission": ["pause", "abort", "arming"],
    "link": ["gcs_heartbeats", "system_id", "lost_after_s"],
    "recorder": ["flush_interval_s", "split_mb", "split_minutes"],
    "live": ["enabled", "bind", "port"],
    "executor": ["min_battery_pct", "max_mission_items", "ready_wait_s", "on_link_regained"],
    "sensors.depth": ["kind", "url", "baud", "latency_s", "offset_m", "required"],
}
_text = st.text(st.characters(codec="utf-8", exclude_categories=("Cs",)), max_size=150)
_values = st.one_of(
    st.integers(min_value=-2**70, max_value=2**70),
    st.floats(allow_nan=True, allow_infinity=True),
    st.booleans(),
    _text,
    st.sampled_from(["udpin://0.0.0.0:14550", "serial:///dev/ttyAMA0:921600", "/dev/ttyUSB0",
                     "loop://", "127.0.0.1", "::", "/run/x.sock", "/" + "y" * 200, "loiter",
                     "depth", "sidescan", "tcpout://h:0", "udp://:", "serial://", "inf"]),
    st.lists(st.integers(min_value=-2**40, max_value=2**40), max_size=3),
    st.dictionaries(st.text(max_size=5), st.integers(), max_size=2),
)


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return "nan" if v != v else ("inf" if v == float("inf") else "-inf" if v == float("-inf") else repr(v))
    if isinstance(v, str):
        return json.dumps(v)  # a JSON string is a TOML basic string
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{json.dumps(k)} = {_toml_value(x)}" for k, x in v.items()) + "}"
    return str(v)


@st.composite
def configs(draw: st.DrawFn) -> str:
    lines = []
    if draw(st.booleans()):
        lines.append(f"version = {_toml_value(draw(_values))}")
    for section in draw(st.lists(st.sampled_from(sorted(_KEYS)), unique=True, max_size=5)):
        lines.append(f"[{section}]")
        keys = draw(st.lists(st.sampled_from(_KEYS[section] + ["bogus"]), unique=True, max_size=4))
        for key in keys:
            lines.append(f"{key} = {_toml_value(draw(_values))}")
    return "\n".join(lines) + "\n"


FUZZ_EXAMPLES = int(os.environ.get("RIVERINE_FUZZ_EXAMPLES", "150"))


@settings(max_examples=FUZZ_EXAMPLES, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(body=configs())
def test_fuzz_config_check_never_tracebacks(tmp_path: Path, body: str) -> None:
    """In-process (fast): exit 0 or 2, and on 2 a ConfigError naming the file."""
    path = tmp_path / "fuzz.toml"
    path.write_text(body, encoding="utf-8")
    try:
        tomllib.loads(body)
    except tomllib.TOMLDecodeError:
        pass
    try:
        load_config(path, environ={})
    except ConfigError as err:
        assert str(path) in str(err) or path.name in str(err)


def test_hostile_configs_through_the_real_cli_print_no_traceback(tmp_path: Path) -> None:
    bodies = [c[0] for c in CASES] + [
        "[control\n", "version = 99\n", "[sensors]\ndepth = 3\n", "[sensors.A]\nurl = 1\n",
        "[control]\nsocket = " + json.dumps("/" + "é" * 60) + "\n",
        "[vehicle]\nurl = 5\n", "[executor]\nmax_mission_items = 1e400\n",
    ]
    for k, body in enumerate(bodies):
        path = tmp_path / f"c{k}.toml"
        path.write_text(body)
        out = subprocess.run([*RIVERINE, "config", "check", str(path)], capture_output=True,
                             text=True, timeout=60, check=False)
        assert out.returncode == 2, (body, out.stdout, out.stderr)
        assert "Traceback" not in out.stderr and str(path.name) in out.stderr, (body, out.stderr)
