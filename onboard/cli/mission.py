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
        try:
            raw = args.plan.read_bytes()
        except OSError as err:
            raise CommandError(f"{args.plan}: cannot read: {err.strerror or err}") from err
        try:
            text = raw.decode("utf-8")
        except UnicodeDecodeError as err:
            raise CommandError(f"{args.plan}: not a plan file: not UTF-8 text (byte "
                               f"0x{raw[err.start]:02x} at offset {err.start})") from err
        try:
            extra["plan"] = json.loads(text)
        except json.JSONDecodeError as err:
            raise CommandError(f"{args.plan}: not JSON (line {err.lineno}): {err.msg}") from err
        extra["name"] = args.plan.name
        _check_request_size(args.plan, len(raw), f"mission.{args.action}", extra)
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
