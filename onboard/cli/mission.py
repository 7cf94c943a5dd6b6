"""Subcommand ``mission``: load, start, pause, resume or abort the daemon's mission.

Standard library only at module level.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from onboard.cli.control_client import ControlClient, add_socket_option, socket_of


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    m = subparsers.add_parser("mission", help="load, start, pause, resume or abort the mission")
    msub = m.add_subparsers(dest="action", metavar="ACTION", required=True)
    load = msub.add_parser("load", help="send a plan file to the daemon")
    load.add_argument("plan", type=Path, help="a .plan file written by riverine plan")
    for name, text in (("start", "start (or restart) the loaded mission"),
                       ("pause", "pause: LOITER on station (or HOLD, per config)"),
                       ("resume", "resume from where the boat paused"),
                       ("abort", "abort: RTL (or as configured)")):
        msub.add_parser(name, help=text)
    for p in msub.choices.values():
        add_socket_option(p)
        p.add_argument("--json", action="store_true", help="print the reply as JSON")
    m.set_defaults(func=_cmd_mission)


def _cmd_mission(args: argparse.Namespace) -> int:
    from onboard.common.errors import CommandError

    extra: dict[str, Any] = {}
    if args.action == "load":
        from missions.plans.planfile import MAX_PLAN_CHARS

        try:
            size = args.plan.stat().st_size
            if size > MAX_PLAN_CHARS:  # before reading it: a wrong file given by mistake
                raise CommandError(f"{args.plan}: {size:,} bytes; a plan file is at most "
                                   f"{MAX_PLAN_CHARS:,} bytes (100,000 items are ~25 MB)")
            raw = args.plan.read_bytes()
        except OSError as err:
            raise CommandError(f"{args.plan}: cannot read: {err.strerror or err}") from err
        try:
            text = raw.decode("utf-8")
        except UnicodeDecodeError as err:
            raise CommandError(f"{args.plan}: not a plan file: not UTF-8 text (byte "
                               f"0x{raw[err.start]:02x} at offset {err.start})") from err
        extra["plan"] = _plan_json(args.plan, text)
        extra["name"] = args.plan.name
        # Too large for the socket first (the plan may be fine otherwise), then the plan
        # file's own contract: either way nothing is sent.
        _check_request_size(args.plan, len(raw), f"mission.{args.action}", extra)
        _check_plan(args.plan, text)
    budget_s = 300.0  # start may wait for the operator to arm (executor.operator_arm_timeout_s, 120 s)
    if args.action in ("load", "resume"):  # a mission transfer: as long as the daemon may take
        from onboard.executor.executor import mission_reply_budget_s

        plan = extra.get("plan")
        items = (plan.get("mission") or {}).get("items") if isinstance(plan, dict) else None
        budget_s = mission_reply_budget_s(args.action, len(items) if isinstance(items, list) else 0)
    with ControlClient(socket_of(args), timeout_s=budget_s) as client:
        result = client.request(f"mission.{args.action}", **extra)
    for warning in result.get("warnings") or []:
        print(f"warning: {warning}", file=sys.stderr)
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        print(result.get("message") or f"mission {args.action}: ok")
    return 0


def _check_request_size(path: Path, file_bytes: int, cmd: str, extra: dict[str, Any]) -> None:
    """Refuse, before connecting, a plan the control socket would not take whole."""
    from onboard.common import control_protocol as protocol
    from onboard.common.errors import CommandError

    size = len(protocol.encode_request(0, cmd, extra))
    if size > protocol.MAX_LINE_BYTES:
        raise CommandError(
            f"{path}: a plan of {file_bytes} bytes ({size} bytes as a request) is over the"
            f" daemon's control-socket request limit of {protocol.MAX_LINE_BYTES} bytes"
            f" ({protocol.MAX_LINE_BYTES // 2**20} MiB); nothing was sent")


#: How far (m) outside its own geofence an item may lie before the client refuses the
#: plan. The daemon checks again against its configured tolerance (executor.
#: water_tolerance_m, 0.5 m by default); this catches, before anything is sent, a plan
#: whose fence and items plainly disagree (edited, or a fence from another reach),
#: without second-guessing a daemon configured more leniently.
CLIENT_FENCE_TOLERANCE_M = 25.0


def _checked_plan(path: Path, text: str) -> Any:
    """The plan's JSON after every check the client makes but the request size."""
    doc = _plan_json(path, text)
    _check_plan(path, text)
    return doc


def _plan_json(path: Path, text: str) -> Any:
    """The plan file's JSON (syntax and nesting depth checked: exit 2 naming the file)."""
    from drivers.shared.jsontext import load_json
    from missions.errors import PlanFileError

    return load_json(text, str(path), PlanFileError)


def _check_plan(path: Path, text: str) -> None:
    """The checks the daemon makes, before anything is sent (file, field and value; exit 2).

    Refuses a plan that breaks the plan-file contract (numbers not finite or out of
    range included) or has items far outside its geofence.
    """
    from missions.plans.flyable import flyable_here
    from missions.plans.planfile import parse_plan

    plan = parse_plan(text, str(path))
    flyable_here(plan, max_items=plan.capacity, water_tolerance_m=CLIENT_FENCE_TOLERANCE_M)
