"""``riverine sim``: run the simulated survey boat (stdlib-only at import time)."""

from __future__ import annotations

import argparse
from typing import Any


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "sim",
        help="run a simulated survey boat (ArduPilot Rover, depth sounder, side-scan)",
        description="Simulate an ArduPilot Rover boat on a river map, with a depth sounder and a "
        "side-scan on serial ports. Prints one JSON line saying where everything is, then runs "
        "until interrupted. See docs/simulator.md.",
    )
    p.add_argument("--map", required=True, metavar="FILE", help="GeoJSON water polygon of the river")
    p.add_argument("--listen", action="extend", nargs="+", metavar="URL",
                   help="MAVLink endpoint, MAVSDK-style: tcpin://HOST:PORT, tcpout://, udpin://, "
                   "udpout://, serial:///PATH:BAUD (a pty published at PATH, as the autopilot's UART) "
                   "(repeatable; port 0 picks a free port; default tcpin://127.0.0.1:5760)")
    p.add_argument("--speedup", type=float, default=1.0, metavar="N",
                   help="simulated seconds per wall second (default 1)")
    p.add_argument("--depth-link", metavar="PATH_OR_URL",
                   help="where the sounder writes: a path (a pty is published there as a symlink) "
                   "or a serial port / pyserial URL (default: a pty in a temporary directory)")
    p.add_argument("--sidescan-link", metavar="PATH_OR_URL", help="same, for the side-scan status")
    p.add_argument("--twin", action="append", default=[], metavar="KIND:PATH",
                   help="also simulate a sensor of a registered kind (onboard/sensors) on a pty "
                   "published at PATH (repeatable)")
    p.add_argument("--truth", metavar="FILE", help="append ground truth of every sounding (JSON lines)")
    p.add_argument("--home", metavar="LON,LAT", help="launch point (default: mid-channel at the upstream end)")
    p.add_argument("--control", metavar="PATH", help="Unix socket of the fault-control interface")
    p.add_argument("--seed", type=int, default=0, help="seed of bathymetry, noise and garbage (default 0)")
    p.add_argument("--depth-baud", type=int, default=4800, help="sounder line speed (default 4800)")
    p.add_argument("--depth-rate", type=float, default=5.0, metavar="HZ", help="soundings per second (default 5)")
    p.add_argument("--depth-latency", type=float, default=0.05, metavar="S",
                   help="sounding to first byte on the wire, simulated seconds (default 0.05)")
    p.add_argument("--depth-noise", type=float, default=0.02, metavar="M", help="sounder noise sigma (default 0.02)")
    p.add_argument("--draft", type=float, default=0.2, metavar="M", help="transducer depth below the surface")
    p.add_argument("--current", type=float, default=0.5, metavar="MPS",
                   help="mid-channel surface current (default 0.5; 0 for still water)")
    p.add_argument("--wind", metavar="MPS,FROM_DEG", help="wind speed and the direction it blows from")
    p.add_argument("--gps-noise", type=float, default=None, metavar="M",
                   help="GPS position error sigma (default 0.3; 0.02 in --scenario hydro21)")
    p.add_argument("--max-speed", type=float, default=5.0, metavar="MPS", help="hull speed limit")
    p.add_argument("--fault", action="append", default=[], metavar="NAME@T[:ARG]",
                   help="inject a fault at simulated time T (e.g. link_drop@60:5); see docs/simulator.md")
    p.add_argument("--mission-capacity", type=int, metavar="N",
                   help="mission items the autopilot stores, home included (default 724, as the planner)")
    p.add_argument("--storage-delay", type=float, default=3.0, metavar="S",
                   help="simulated seconds after boot before mission uploads are accepted (default 3)")
    h = p.add_argument_group("hydrographic truths (issue 21; any of these turns them on, docs/simulator.md)")
    h.add_argument("--scenario", choices=["hydro21"],
                   help="hydro21: lever arm (1.0, 0.4, 0.3) m, water at 8 °C with the sounder set to "
                   "1500 m/s, stage rising 0.4 m over 1200 s, a 0.2 m/km slope, RTK fixed heights, "
                   "roll 2° and pitch 1° oscillations; the options below change single values")
    h.add_argument("--lever-arm", metavar="F,S,D", help="antenna -> transducer, forward, starboard, down (m)")
    h.add_argument("--level0", type=float, metavar="M", help="water level on the datum at chainage 0, t=0 (100)")
    h.add_argument("--stage-rise", type=float, metavar="M", help="the level rises this much (0) ...")
    h.add_argument("--stage-rise-time", type=float, metavar="S", help="... over these simulated seconds (3600) ...")
    h.add_argument("--stage-rise-start", type=float, metavar="S", help="... from this simulated time (0)")
    h.add_argument("--slope", type=float, metavar="M_PER_KM", help="the level's fall along the river (0)")
    h.add_argument("--water-temp", type=float, metavar="C", help="water temperature, MTW (12.5)")
    h.add_argument("--sounder-sound-speed", type=float, metavar="MPS",
                   help="sound speed the sounder assumes (default: the water's own, no error)")
    h.add_argument("--geoid-separation", type=float, metavar="M", help="ellipsoid minus datum height (0)")
    h.add_argument("--gnss-fix", choices=["3d", "dgps", "rtk_float", "rtk_fixed"],
                   help="GPS_RAW_INT's fix type, with ellipsoid heights and h_acc/v_acc")
    h.add_argument("--gnss-v-sigma", type=float, metavar="M", help="vertical GNSS error sigma (0.03)")
    h.add_argument("--roll", type=float, metavar="DEG", help="roll oscillation amplitude (0)")
    h.add_argument("--pitch", type=float, metavar="DEG", help="pitch oscillation amplitude (0)")
    h.add_argument("--gauges", metavar="DIR", help="write two gauges' levels as CSV files into DIR")
    h.add_argument("--gauge-interval", type=float, default=60.0, metavar="S",
                   help="simulated seconds between gauge readings (default 60)")
    p.add_argument("--parent-pid", type=int, metavar="PID",
                   help="exit when process PID is no longer the parent (test harnesses)")
    p.add_argument("-v", "--verbose", action="store_true", help="log to stderr")
    p.set_defaults(func=_run)


def _pair(text: str | None, flag: str) -> tuple[float, float] | None:
    from onboard.sim.errors import SimConfigError

    if text is None:
        return None
    try:
        a, b = (float(v) for v in text.split(","))
    except ValueError as err:
        raise SimConfigError(f"{flag} {text!r}: expected two numbers separated by a comma") from err
    return a, b


def _check_numbers(args: argparse.Namespace) -> None:
    """Every numeric option is finite and in range, or a :class:`SimConfigError` naming it."""
    import math

    from onboard.sim.errors import SimConfigError

    # option, value, lowest, lowest allowed itself?, highest
    ranges: list[tuple[str, float | None, float, bool, float]] = [
        ("--speedup", args.speedup, 0.0, False, 1e6),
        ("--depth-rate", args.depth_rate, 0.0, False, 50.0),
        ("--depth-latency", args.depth_latency, 0.0, True, 10.0),
        ("--depth-noise", args.depth_noise, 0.0, True, 10.0),
        ("--draft", args.draft, 0.0, True, 10.0),
        ("--current", args.current, 0.0, True, 10.0),
        ("--gps-noise", args.gps_noise, 0.0, True, 100.0),
        ("--max-speed", args.max_speed, 0.0, False, 50.0),
    ]
    for flag, value, low, low_ok, high in ranges:
        if value is None:
            continue
        above = value >= low if low_ok else value > low
        if not (math.isfinite(value) and above and value <= high):
            bracket = "[" if low_ok else "("
            raise SimConfigError(f"{flag} {value}: expected a number in {bracket}{low:g}, {high:g}]")
    if args.current >= args.max_speed:  # the hull could never make way upstream
        raise SimConfigError(f"--current {args.current:g}: as fast as the hull (--max-speed {args.max_speed:g} m/s): "
                             "the boat could not make way upstream")
    if not 50 <= args.depth_baud <= 4_000_000:
        raise SimConfigError(f"--depth-baud {args.depth_baud}: expected 50..4000000")
    if not (math.isfinite(args.storage_delay) and 0.0 <= args.storage_delay <= 3600.0):
        raise SimConfigError(f"--storage-delay {args.storage_delay}: expected a number in [0, 3600]")
    if args.mission_capacity is not None and args.mission_capacity < 2:
        raise SimConfigError(f"--mission-capacity {args.mission_capacity}: expected >= 2 (home and one item)")


_FIX_TYPES = {"3d": 3, "dgps": 4, "rtk_float": 5, "rtk_fixed": 6}


def hydro_settings(args: argparse.Namespace) -> Any:
    """The :class:`~onboard.sim.bathymetry.HydroSettings` the options ask for, or None."""
    import math

    from onboard.sim.bathymetry import SCENARIOS, HydroSettings
    from onboard.sim.errors import SimConfigError

    given: dict[str, Any] = {}
    if args.lever_arm is not None:
        try:
            arm = tuple(float(v) for v in args.lever_arm.split(","))
        except ValueError as err:
            raise SimConfigError(f"--lever-arm {args.lever_arm!r}: expected F,S,D metres") from err
        if len(arm) != 3:
            raise SimConfigError(f"--lever-arm {args.lever_arm!r}: expected three numbers F,S,D")
        given["lever_arm_m"] = arm
    for opt, key in (("level0", "level0_m"), ("stage_rise", "stage_rise_m"),
                     ("stage_rise_time", "stage_rise_s"), ("stage_rise_start", "stage_rise_start_s"),
                     ("slope", "slope_m_per_km"), ("water_temp", "water_temperature_c"),
                     ("sounder_sound_speed", "sounder_sound_speed_mps"),
                     ("geoid_separation", "geoid_separation_m"), ("gnss_v_sigma", "gnss_v_sigma_m"),
                     ("roll", "roll_amplitude_deg"), ("pitch", "pitch_amplitude_deg")):
        value = getattr(args, opt)
        if value is not None:
            if not math.isfinite(value):
                raise SimConfigError(f"--{opt.replace('_', '-')} {value}: expected a finite number")
            given[key] = value
    if args.gnss_fix is not None:
        given["gnss_heights"] = True
        given["gnss_fix_type"] = _FIX_TYPES[args.gnss_fix]
    if args.scenario is None and not given:
        if args.gauges is not None:
            raise SimConfigError("--gauges: needs the hydrographic truths (--scenario or --stage-rise, "
                                 "--slope, ...)")
        return None
    base = dict(SCENARIOS[args.scenario]) if args.scenario else {}
    return HydroSettings(**{**base, **given, "draft_m": args.draft})


def _gps_noise(args: argparse.Namespace) -> float:
    from onboard.sim.bathymetry import SCENARIO_GPS_NOISE_M

    if args.gps_noise is not None:
        return float(args.gps_noise)
    return SCENARIO_GPS_NOISE_M.get(args.scenario or "", 0.3)


def _check_paths(args: argparse.Namespace) -> None:
    """Files the simulator creates must have an existing directory (URLs are opened later)."""
    from pathlib import Path

    from onboard.sim.errors import SimConfigError

    if args.gauges is not None and not Path(args.gauges).parent.is_dir():
        raise SimConfigError(f"--gauges {args.gauges}: directory {Path(args.gauges).parent} does not exist")
    for flag, value in (("--truth", args.truth), ("--depth-link", args.depth_link),
                        ("--sidescan-link", args.sidescan_link), ("--control", args.control)):
        if value is None or "://" in value:
            continue
        parent = Path(value.removeprefix("pty:")).parent
        if not parent.is_dir():
            raise SimConfigError(f"{flag} {value}: directory {parent} does not exist")


def _run(args: argparse.Namespace) -> int:
    import asyncio
    import logging
    import math

    from onboard.sim.errors import SimConfigError
    from onboard.sim.runner import SimConfig, parse_fault, run

    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="%(asctime)s %(name)s %(levelname)s %(message)s")
    _check_numbers(args)
    _check_paths(args)
    wind = _pair(args.wind, "--wind")
    if wind is not None and not (all(math.isfinite(v) for v in wind) and wind[0] >= 0):
        raise SimConfigError(f"--wind {args.wind}: expected a speed >= 0 and a direction in degrees")
    for f in args.fault:
        parse_fault(f)
    hydro = hydro_settings(args)
    if not (math.isfinite(args.gauge_interval) and 1.0 <= args.gauge_interval <= 86400.0):
        raise SimConfigError(f"--gauge-interval {args.gauge_interval}: expected 1..86400 s")
    cfg = SimConfig(
        map_path=args.map,
        listen=args.listen or ["tcpin://127.0.0.1:5760"],
        speedup=args.speedup,
        depth_link=args.depth_link,
        sidescan_link=args.sidescan_link,
        twins=list(args.twin),
        truth=args.truth,
        home=_pair(args.home, "--home"),
        control=args.control,
        seed=args.seed,
        depth_baud=args.depth_baud,
        depth_rate_hz=args.depth_rate,
        depth_latency_s=args.depth_latency,
        depth_noise_m=args.depth_noise,
        draft_m=args.draft,
        current_mps=args.current,
        wind=wind or (0.0, 0.0),
        gps_noise_m=_gps_noise(args),
        max_speed_mps=args.max_speed,
        faults=list(args.fault),
        parent_pid=args.parent_pid,
        mission_capacity=args.mission_capacity,
        storage_delay_s=args.storage_delay,
        hydro=hydro,
        gauges_dir=args.gauges,
        gauge_interval_s=args.gauge_interval,
    )
    return asyncio.run(run(cfg))
