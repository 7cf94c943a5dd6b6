"""``riverine sensors``: watch the sounder (and the side-scan) live.

What a crew runs on the bank to see that the sounder is alive. Prints every
reading as it arrives and the statistics at the end (``--duration`` elapsed or
Ctrl-C). With ``--json``: one JSON object per reading on stdout (``"type"``:
``"depth"``, ``"temperature"`` or ``"sidescan"``), then one ``"statistics"``
object; link and side-scan events go to stderr as text in both modes.

Exit code 0 if the sounder gave at least one valid depth reading, 1 if not
(device missing, silent, wrong baud rate: the statistics say which), 2 for bad
arguments.
"""

from __future__ import annotations

import argparse
import os
import sys
from typing import Any


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "sensors",
        help="watch the depth sounder and side-scan serial devices live",
        description="Print live readings from the NMEA depth sounder (and the side-scan "
        "status), then the statistics. URLs: a device path, a pty, socket://host:port, "
        "rfc2217://host:port, loop://.",
    )
    p.add_argument("--depth", required=True, metavar="URL", help="depth sounder port")
    p.add_argument("--sidescan", metavar="URL", help="side-scan status port")
    p.add_argument("--baud", type=int, default=4800, help="baud rate (default 4800)")
    p.add_argument("--sidescan-baud", type=int, metavar="N",
                   help="baud rate of the side-scan port if it differs from --baud")
    p.add_argument("--duration", type=float, metavar="S", help="stop after S seconds (default: Ctrl-C)")
    p.add_argument("--draft", type=float, metavar="M", help="transducer draft in metres")
    p.add_argument("--latency", type=float, default=0.0, metavar="S",
                   help="sounder latency, ping to sentence, in seconds (default 0)")
    p.add_argument("--no-checksum", action="store_true",
                   help="accept sentences without a *hh checksum (some units omit it)")
    p.add_argument("--json", action="store_true", help="one JSON object per reading, then statistics")
    p.add_argument("-v", "--verbose", action="store_true", help="log the drivers' details to stderr")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import asyncio

    from drivers.errors import DriverConfigError

    if args.duration is not None and not args.duration > 0:
        raise DriverConfigError(f"--duration: expected seconds > 0, got {args.duration}")
    return asyncio.run(_watch(args))


def _fmt(value: float | None, unit: str) -> str:
    return "--" if value is None else f"{value:.2f} {unit}"


async def _watch(args: argparse.Namespace) -> int:
    import asyncio
    import datetime
    import json
    import logging
    import signal

    from drivers.depth import DepthConfig, DepthReading, DepthSession, TemperatureReading
    from drivers.session import PortConfig, SerialSession, SessionEvent
    from drivers.sidescan import SidescanSession, SidescanStatus

    # The events are printed below; the drivers' log is for --verbose only
    # (without a handler, Python's last-resort handler would print warnings twice).
    drivers_log = logging.getLogger("drivers")
    if args.verbose:
        logging.basicConfig(level=logging.DEBUG, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    else:
        drivers_log.addHandler(logging.NullHandler())
    checksum = not args.no_checksum
    sessions: list[SerialSession[Any]] = [
        DepthSession(
            PortConfig(args.depth, baudrate=args.baud, require_checksum=checksum),
            DepthConfig(transducer_draft_m=args.draft, sensor_latency_s=args.latency),
            queues=False,  # everything goes through the listener below
        )
    ]
    if args.sidescan:
        sessions.append(
            SidescanSession(
                PortConfig(
                    args.sidescan,
                    baudrate=args.baud if args.sidescan_baud is None else args.sidescan_baud,
                    require_checksum=checksum,
                ),
                queues=False,
            )
        )
    valid = 0

    def clock(t_utc_ns: int) -> str:
        t = datetime.datetime.fromtimestamp(t_utc_ns / 1e9, datetime.UTC)
        return t.strftime("%H:%M:%S.%f")[:-3]

    stop = asyncio.Event()

    def show(item: object) -> None:
        try:
            _show(item)
        except BrokenPipeError:  # `riverine sensors | head`: the reader has gone
            stop.set()

    def _show(item: object) -> None:
        nonlocal valid
        if isinstance(item, SessionEvent):
            print(f"{clock(item.t_utc_ns)} {item.device} {item.kind}: {item.message}",
                  file=sys.stderr, flush=True)
            return
        if isinstance(item, DepthReading):
            valid += item.valid
            kind, text = "depth", (
                f"depth {_fmt(item.depth_m, 'm')} (below transducer {_fmt(item.raw_depth_m, 'm')})"
                f" {item.talker}{item.source}" + (f" [{', '.join(item.flags)}]" if item.flags else "")
            )
        elif isinstance(item, TemperatureReading):
            kind, text = "temperature", f"water {_fmt(item.temperature_c, '°C')}"
        elif isinstance(item, SidescanStatus):
            rec = {True: "recording", False: "NOT recording", None: "recording ?"}[item.recording]
            kind, text = "sidescan", (
                f"side-scan {rec} {item.file or ''} ping {_fmt(item.ping_hz, 'Hz')}"
                f" range {_fmt(item.range_m, 'm')} errors {', '.join(item.errors) or 'none'}"
            )
        else:
            return
        t_utc_ns: int = getattr(item, "t_utc_ns", 0)
        if args.json:
            print(json.dumps({"type": kind, **item.as_dict()}), flush=True)
        else:
            print(f"{clock(t_utc_ns)} {text}", flush=True)

    loop = asyncio.get_running_loop()
    try:
        loop.add_signal_handler(signal.SIGINT, stop.set)
    except (NotImplementedError, RuntimeError):  # not the main thread, or no signals here
        pass
    for s in sessions:
        s.add_listener(show)
        await s.start()
    try:
        try:
            async with asyncio.timeout(args.duration):
                await stop.wait()
        except TimeoutError:
            pass  # --duration elapsed: the normal end
    finally:
        for s in sessions:
            await s.close()
        try:
            loop.remove_signal_handler(signal.SIGINT)
        except (NotImplementedError, RuntimeError):
            pass

    stats = [s.statistics() for s in sessions]
    try:
        _print_statistics(stats, [s.status.message for s in sessions], args.json)
    except BrokenPipeError:
        # Python would complain again when flushing stdout at exit (see the
        # "Note on SIGPIPE" in the signal module's documentation).
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
    return 0 if valid else 1


def _print_statistics(stats: list[Any], messages: list[str], as_json: bool) -> None:
    import json

    from drivers.session import rejected_text

    if as_json:
        print(json.dumps({"type": "statistics", **{st.device: st.as_dict() for st in stats}}))
    else:
        print()
        for st, message in zip(stats, messages, strict=True):
            print(f"{st.device} ({st.url}): {st.state}: {message}")
            for key, value in st.as_dict().items():
                depth_only = key in ("duplicates", "out_of_range") and st.device != "depth"
                if key == "rejected":
                    value = rejected_text(value) or "none"
                if key not in ("device", "url", "state") and not depth_only:
                    print(f"  {key:16} {value}")
    sys.stdout.flush()
