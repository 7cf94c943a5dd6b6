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
    p.add_argument("--gps-noise", type=float, default=0.3, metavar="M", help="GPS position error sigma")
    p.add_argument("--max-speed", type=float, default=5.0, metavar="MPS", help="hull speed limit")
    p.add_argument("--fault", action="append", default=[], metavar="NAME@T[:ARG]",
                   help="inject a fault at simulated time T (e.g. link_drop@60:5); see docs/simulator.md")
    p.add_argument("--mission-capacity", type=int, metavar="N",
                   help="mission items the autopilot stores, home included (default 700)")
    p.add_argument("--storage-delay", type=float, default=3.0, metavar="S",
                   help="simulated seconds after boot before mission uploads are accepted (default 3)")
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
    if not 50 <= args.depth_baud <= 4_000_000:
        raise SimConfigError(f"--depth-baud {args.depth_baud}: expected 50..4000000")
    if not (math.isfinite(args.storage_delay) and 0.0 <= args.storage_delay <= 3600.0):
        raise SimConfigError(f"--storage-delay {args.storage_delay}: expected a number in [0, 3600]")
    if args.mission_capacity is not None and args.mission_capacity < 2:
        raise SimConfigError(f"--mission-capacity {args.mission_capacity}: expected >= 2 (home and one item)")


def _check_paths(args: argparse.Namespace) -> None:
    """Files the simulator creates must have an existing directory (URLs are opened later)."""
    from pathlib import Path

    from onboard.sim.errors import SimConfigError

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
    cfg = SimConfig(
        map_path=args.map,
        listen=args.listen or ["tcpin://127.0.0.1:5760"],
        speedup=args.speedup,
        depth_link=args.depth_link,
        sidescan_link=args.sidescan_link,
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
        gps_noise_m=args.gps_noise,
        max_speed_mps=args.max_speed,
        faults=list(args.fault),
        parent_pid=args.parent_pid,
        mission_capacity=args.mission_capacity,
        storage_delay_s=args.storage_delay,
    )
    return asyncio.run(run(cfg))
