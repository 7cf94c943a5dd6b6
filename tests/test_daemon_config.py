"""Daemon configuration: the example, precedence, and errors that name key and value."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from onboard.cli.main import main
from onboard.common.config import Config, describe_keys, load_config
from onboard.common.errors import ConfigError

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "systemd" / "riverine.toml.example"


def test_example_passes_check_and_means_what_it_says(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["config", "check", str(EXAMPLE)]) == 0
    cfg = load_config(EXAMPLE, environ={})
    assert cfg.vehicle.url == "serial:///dev/ttyAMA0:921600"
    assert [s.name for s in cfg.sensors] == ["depth", "sidescan"]
    assert cfg.sensors[0].baud == 4800 and cfg.sensors[0].required
    assert not cfg.sensors[1].required
    assert cfg.control.tcp_port == 0, "the example must not open a TCP port"
    assert cfg.mission.pause == "loiter"


def test_every_key_of_the_model_is_in_the_example() -> None:
    text = EXAMPLE.read_text()
    for key, *_ in describe_keys():
        leaf = key.rsplit(".", 1)[-1]
        assert f"{leaf} =" in text, f"{key} is not documented in the example"


def test_defaults_alone_are_valid_and_open_no_tcp_port() -> None:
    cfg = load_config(None, environ={}, use_default_path=False)
    assert cfg == Config()
    assert cfg.control.tcp_port == 0
    assert cfg.control.socket == "/run/riverine/control.sock"
    assert cfg.data.dir == "/var/lib/riverine"


def test_precedence_defaults_file_environment_command_line(tmp_path: Path) -> None:
    f = tmp_path / "r.toml"
    f.write_text('boat_id = "file"\n[vehicle]\nurl = "udpin://0.0.0.0:1"\n'
                 'connect_timeout_s = 5\n[sensors.depth]\nurl = "/dev/ttyUSB3"\n')
    env = {"RIVERINE_VEHICLE_URL": "udpin://0.0.0.0:2", "RIVERINE_BOAT_ID": "env",
           "RIVERINE_SENSORS_DEPTH_BAUD": "9600", "RIVERINE_LINK_GCS_HEARTBEATS": "false",
           "RIVERINE_EXECUTOR_MIN_BATTERY_PCT": "45"}
    cfg = load_config(f, environ=env, overrides={"vehicle.url": "udpin://0.0.0.0:3"})
    assert cfg.vehicle.url == "udpin://0.0.0.0:3"          # command line wins
    assert cfg.boat_id == "env"                            # environment beats file
    assert cfg.vehicle.connect_timeout_s == 5.0            # file beats default
    assert cfg.vehicle.position_rate_hz == 10.0            # default
    assert cfg.sensors[0].baud == 9600 and cfg.sensors[0].url == "/dev/ttyUSB3"
    assert cfg.link.gcs_heartbeats is False
    assert cfg.executor.min_battery_pct == 45


def test_config_file_from_environment(tmp_path: Path) -> None:
    f = tmp_path / "r.toml"
    f.write_text('boat_id = "from-env-path"\n')
    assert load_config(environ={"RIVERINE_CONFIG": str(f)}).boat_id == "from-env-path"


BAD = [
    ('version = 3\n', "version", "3"),
    ('boat_id = "has space"\n', "boat_id", "'has space'"),
    ('log_level = "loud"\n', "log_level", "'loud'"),
    ('[vehicle]\nurl = "COM3"\n', "vehicle.url", "'COM3'"),
    ('[vehicle]\nconnect_timeout_s = "soon"\n', "vehicle.connect_timeout_s", "'soon'"),
    ('[vehicle]\nposition_rate_hz = 50\n', "vehicle.position_rate_hz", "50"),
    ('[vehicle]\nspeed = 2\n', "vehicle.speed", "2"),
    ('[sensors.depth]\nbaud = 4801\n', "sensors.depth.baud", "4801"),
    ('[sensors.depth]\nkind = "lidar"\n', "sensors.depth.kind", "'lidar'"),
    ('[sensors.depth]\nurl = "COM4"\n', "sensors.depth.url", "'COM4'"),
    ('[sensors.depth]\nrequired = "yes"\n', "sensors.depth.required", "'yes'"),
    ('[sensors.a]\nurl = "/dev/x"\n[sensors.b]\nurl = "/dev/x"\n', "sensors.b.url", "'/dev/x'"),
    ('[sensors.Depth]\n', "sensors.Depth", "'Depth'"),
    ('[data]\ndir = "relative/dir"\n', "data.dir", "'relative/dir'"),
    ('[control]\ntcp_port = 70000\n', "control.tcp_port", "70000"),
    ('[control]\nallowed_uids = ["pi"]\n', "control.allowed_uids", "['pi']"),
    ('[mission]\npause = "drift"\n', "mission.pause", "'drift'"),
    ('[mission]\nabort = "sink"\n', "mission.abort", "'sink'"),
    ('[link]\ngcs_heartbeats = 1\n', "link.gcs_heartbeats", "1"),
    ('[link]\nsystem_id = 0\n', "link.system_id", "0"),
    ('[executor]\nmin_battery_pct = 150\n', "executor.min_battery_pct", "150"),
    ('[executor]\nflying = true\n', "executor.flying", "True"),
    ('[executor]\npause_mode = "hold"\n', "executor.pause_mode", "'hold'"),
    ('[recorder]\nflush_interval_s = 0\n', "recorder.flush_interval_s", "0"),
    ('vehicle = 1\n', "vehicle", "1"),
    ('[geometry]\nantenna_to_transducer_m = [50.0, 0.4, 0.3]\n', "geometry.antenna_to_transducer_m",
     "[50.0, 0.4, 0.3]"),
    ('[geometry]\nantenna_to_transducer_m = [1.0, 0.4]\n', "geometry.antenna_to_transducer_m",
     "[1.0, 0.4]"),
    ('[geometry]\nantenna_to_transducer_m = [1.0, nan, 0.3]\n', "geometry.antenna_to_transducer_m",
     "[1.0, nan, 0.3]"),
    ('[geometry]\nantenna_height_above_waterline_m = -2\n', "geometry.antenna_height_above_waterline_m",
     "-2"),
    ('[geometry]\nmeasured_sound_speed_mps = 150\n', "geometry.measured_sound_speed_mps", "150"),
    ('[sensors.depth]\nsound_speed_mps = 1200\n', "sensors.depth.sound_speed_mps", "1200"),
]


@pytest.mark.parametrize(("text", "key", "value"), BAD, ids=[b[1] for b in BAD])
def test_each_error_names_key_and_value(tmp_path: Path, text: str, key: str, value: str,
                                        capsys: pytest.CaptureFixture[str]) -> None:
    f = tmp_path / "bad.toml"
    f.write_text(text)
    with pytest.raises(ConfigError) as info:
        load_config(f, environ={})
    msg = str(info.value)
    assert f"{key} = {value}" in msg, msg
    assert str(f) in msg
    assert main(["config", "check", str(f)]) == 2
    err = capsys.readouterr().err
    assert f"{key} = {value}" in err


def test_all_errors_reported_at_once_with_their_origin(tmp_path: Path) -> None:
    f = tmp_path / "bad.toml"
    f.write_text('[vehicle]\nurl = "x"\n[recorder]\nsplit_mb = 0\n')
    env = {"RIVERINE_LINK_LOST_AFTER_S": "never", "RIVERINE_VEHICLE_URLL": "typo"}
    with pytest.raises(ConfigError) as info:
        load_config(f, environ=env, overrides={"mission.arming": "robot"})
    msg = str(info.value)
    assert len(info.value.problems) == 5, msg
    assert "vehicle.url = 'x' (file bad.toml)" in msg
    assert "recorder.split_mb = 0 (file bad.toml)" in msg
    assert "link.lost_after_s = 'never' (environment RIVERINE_LINK_LOST_AFTER_S)" in msg
    assert "RIVERINE_VEHICLE_URLL = 'typo'" in msg
    assert "mission.arming = 'robot' (command line)" in msg


def test_unreadable_and_invalid_toml_are_bad_input(tmp_path: Path,
                                                   capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["config", "check", str(tmp_path / "missing.toml")]) == 2
    assert "missing.toml" in capsys.readouterr().err
    f = tmp_path / "broken.toml"
    f.write_text("[vehicle\nurl=1\n")
    assert main(["config", "check", str(f)]) == 2
    assert "not valid TOML" in capsys.readouterr().err


def test_bad_set_option_is_bad_input(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["config", "check", str(EXAMPLE), "--set", "novalue"]) == 2
    assert "'novalue'" in capsys.readouterr().err


@pytest.mark.parametrize("url", ["serialin:///dev/ttyAMA0:921600", "udpin://0.0.0.0:14550",
                                 "tcpout://127.0.0.1:5760", "serial:///dev/ttyAMA0:921600",
                                 "http://boat", "udpin://"])
def test_config_check_accepts_exactly_the_urls_the_link_opens(url: str) -> None:
    """A URL that passes ``riverine config check`` must not then be refused by the link
    (the vehicle task would restart for ever); one that the link refuses fails the check."""
    from onboard.common.config import vehicle_link_config
    from onboard.vehicle.errors import LinkConfigError

    try:
        cfg = load_config(None, environ={}, overrides={"vehicle.url": url}, use_default_path=False)
    except ConfigError as err:
        assert "vehicle.url" in str(err)
        with pytest.raises(LinkConfigError):
            from onboard.vehicle.link import LinkConfig
            LinkConfig(url=url)
        return
    link = vehicle_link_config(cfg)  # the link's own settings, built from the daemon's config
    assert link.url == url and link.heartbeat_timeout_s == cfg.link.lost_after_s


def test_the_executor_settings_are_one_section_the_check_shows_in_full(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """``[executor]`` is a section like the others: ``config check --json`` shows every
    setting the executor will use (defaults too), and the keys it takes from ``[data]`` and
    ``[mission]`` exist there only."""
    f = tmp_path / "r.toml"
    f.write_text('[mission]\npause = "hold"\n[executor]\nmin_battery_pct = 45\n')
    assert main(["config", "check", "--json", str(f)]) == 0
    shown = json.loads(capsys.readouterr().out)
    assert shown["executor"]["min_battery_pct"] == 45 and shown["executor"]["resume_rewind_m"] == 15.0
    assert shown["mission"]["pause"] == "hold"
    keys = [k for k, *_ in describe_keys()]
    assert len(keys) == len(set(keys))
    leaves = [k.rsplit(".", 1)[-1] for k in keys if not k.startswith("sensors.")]
    for old in ("data_dir", "pause_mode", "abort_mode", "arm", "min_free_disk_mb"):
        assert old not in leaves, old


def test_a_50_m_lever_arm_is_refused_naming_key_value_and_axis(tmp_path: Path) -> None:
    f = tmp_path / "boat.toml"
    f.write_text('[geometry]\nantenna_to_transducer_m = [0.5, -50, 0.3]\n')
    with pytest.raises(ConfigError) as info:
        load_config(f, environ={})
    msg = str(info.value)
    assert "geometry.antenna_to_transducer_m = [0.5, -50, 0.3]" in msg and "starboard -50 m" in msg


def test_the_geometry_and_the_sounder_settings_go_into_every_log(tmp_path: Path) -> None:
    """The daemon's survey_setup metadata, from [geometry] and the depth sensor."""
    from onboard.daemon.recording import settings

    f = tmp_path / "boat.toml"
    f.write_text('[geometry]\nantenna_to_transducer_m = [1.0, 0.4, 0.3]\n'
                 'antenna_height_above_waterline_m = 1.25\n'
                 '[sensors.depth]\nurl = "/dev/ttyUSB0"\noffset_m = 0.3\nlatency_s = 0.05\n'
                 'sound_speed_mps = 1480\n')
    cfg = load_config(f, environ={}, overrides={"data.dir": str(tmp_path)})
    setup = {k: json.loads(v) for k, v in settings(cfg, "boat.toml").survey_setup.items()}
    assert setup == {
        "antenna_to_transducer_m": [1.0, 0.4, 0.3], "antenna_height_above_waterline_m": 1.25,
        "transducer_draft_m": 0.3, "sounder_sound_speed_mps": 1480.0, "sound_speed_mps": None,
        "sounder_latency_s": 0.05, "depth_sensor": "depth", "config_version": 1,
        "source": "boat.toml",
    }
    defaults = {k: json.loads(v) for k, v in settings(Config()).survey_setup.items()}
    assert defaults["antenna_to_transducer_m"] == [0.0, 0.0, 0.0]
    assert defaults["sounder_sound_speed_mps"] == 1500.0 and defaults["transducer_draft_m"] is None
