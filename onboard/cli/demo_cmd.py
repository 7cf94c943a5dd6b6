"""``riverine demo``'s options and what they run: one boat (:mod:`onboard.cli.demo`) or
several (:mod:`onboard.cli.demo_fleet`, which builds on the one-boat demo's parts)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from onboard.cli.demo import (
    DEMO_CROSSLINES_PCT,
    DEMO_MAP,
    DEMO_TIMEOUT_S,
    STALL_S,
    run_demo,
)
from onboard.cli.demo_fleet import format_fleet, run_fleet_demo
from onboard.cli.demo_report import format_summary


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = subparsers.add_parser(
        "demo", help="a whole simulated survey: plan, fly, record, summarise (about a minute)",
        description="Plan an L-Cover survey of a real river reach with crosslines, fly it on the "
        "simulator (with its hydrographic truths: lever arm, cold water, rising stage, slope, "
        "gauges) through the real daemon, record it to MCAP, summarise it with a picture, and "
        "make the corrected product: bed elevations on the datum with TPU (GeoTIFF, BAG), the "
        "crossline check, IHO S-44 orders and the HTML report, scored against the simulator's bed.")
    p.add_argument("--map", type=Path, default=DEMO_MAP,
                   help="river GeoJSON (default: a 450 m reach of the Neckar at Heidelberg)")
    p.add_argument("--spacing", type=float, default=25.0, help="pass spacing, m (default 25)")
    p.add_argument("--speedup", type=float, default=40.0,
                   help="simulated seconds per second (default 40)")
    p.add_argument("--out", type=Path, default=Path("riverine-demo"),
                   help="directory for the plan, config, logs and picture (default ./riverine-demo)")
    p.add_argument("--timeout", type=float, default=DEMO_TIMEOUT_S,
                   help=f"give up after this many seconds (default {DEMO_TIMEOUT_S:g}; the demo "
                   f"also gives up when the boat makes no progress for {STALL_S:g} s)")
    p.add_argument("--plan", type=Path,
                   help="fly this plan file instead of planning one (it must lie on --map)")
    p.add_argument("--live", type=int, metavar="PORT",
                   help="also serve the live view on ws://127.0.0.1:PORT for Foxglove "
                   "(docs/foxglove-layout.json); e.g. 8765")
    p.add_argument("--crosslines", type=float, default=DEMO_CROSSLINES_PCT, metavar="PCT",
                   help=f"check lines across the main lines, %% of their length (default "
                   f"{DEMO_CROSSLINES_PCT:g}; 0 for none; a --plan is flown as it is)")
    p.add_argument("--boats", type=int, default=1, metavar="N",
                   help="fly N simulated boats at once, the reach split between them (plan --boats N), "
                   "each with its own simulator and daemon under OUT/boatK/ (default 1)")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.set_defaults(func=_cmd_demo)


def _cmd_demo(args: argparse.Namespace) -> int:
    if args.boats != 1:
        return _cmd_fleet_demo(args)
    summary = run_demo(args.map, args.out, spacing_m=args.spacing, speedup=args.speedup,
                       timeout_s=args.timeout, quiet=args.json, plan_file=args.plan,
                       live_port=args.live, crosslines_pct=args.crosslines)
    if args.json:
        print(json.dumps(summary.to_dict(), indent=2))
    else:
        print(format_summary(summary))
    return 0


def _cmd_fleet_demo(args: argparse.Namespace) -> int:
    from onboard.common.errors import CommandError

    if not 2 <= args.boats <= 4:
        raise CommandError(f"--boats: {args.boats}: the demo flies 1 to 4 boats")
    for given, what in ((args.plan, "--plan"), (args.live, "--live")):
        if given is not None:
            raise CommandError(f"{what}: not with --boats {args.boats} (the boats' plans come from plan --boats; "
                               "one live view per daemon)")
    res = run_fleet_demo(args.map, args.out, args.boats, spacing_m=args.spacing, speedup=args.speedup,
                         timeout_s=args.timeout, quiet=args.json)
    print(json.dumps(res, indent=2) if args.json else format_fleet(res))
    return 0
