"""Subcommands ``daemon``, ``status``, ``mission``, ``config``.

Standard library only at module level (``riverine status`` over SSH must start
fast); the daemon's own imports happen inside its handler.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

SOCKET_ENV = "RIVERINE_CONTROL_SOCKET"


def _socket_path(args: argparse.Namespace) -> str:
    if args.socket:
        return str(args.socket)
    if os.environ.get(SOCKET_ENV):
        return os.environ[SOCKET_ENV]
    from onboard.config import ControlConfig  # stdlib-only module
    return ControlConfig().socket


def _add_socket(p: argparse.ArgumentParser) -> None:
    p.add_argument("--socket", metavar="PATH",
                   help=f"control socket (default ${SOCKET_ENV}, else /run/riverine/control.sock)")


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    d = subparsers.add_parser("daemon", help="run the onboard daemon (under systemd)")
    d.add_argument("--config", metavar="FILE", type=Path,
                   help="TOML config (default $RIVERINE_CONFIG, else /etc/riverine/riverine.toml)")
    d.add_argument("--set", action="append", metavar="KEY=VALUE", dest="set_",
                   help="override a config key, e.g. vehicle.url=udpin://0.0.0.0:14550")
    d.add_argument("--vehicle-url", help="shorthand for --set vehicle.url=URL")
    d.add_argument("--data-dir", help="shorthand for --set data.dir=DIR")
    d.add_argument("--socket", help="shorthand for --set control.socket=PATH")
    d.set_defaults(func=_cmd_daemon)

    s = subparsers.add_parser("status", help="the daemon's status (progress, depth, fix, sonar)")
    _add_socket(s)
    s.add_argument("--json", action="store_true", help="print the status as JSON")
    s.add_argument("--watch", action="store_true", help="live view, 60 columns wide")
    s.add_argument("--interval", type=float, default=1.0, help="--watch refresh, seconds")
    s.add_argument("--count", type=int, default=0, help=argparse.SUPPRESS)
    s.set_defaults(func=_cmd_status)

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
        _add_socket(p)
        p.add_argument("--json", action="store_true", help="print the reply as JSON")
    m.set_defaults(func=_cmd_mission)

    c = subparsers.add_parser("config", help="check the daemon's configuration")
    csub = c.add_subparsers(dest="action", metavar="ACTION", required=True)
    chk = csub.add_parser("check", help="validate a config file (and the environment)")
    chk.add_argument("file", nargs="?", type=Path, help="TOML file (default as for the daemon)")
    chk.add_argument("--set", action="append", metavar="KEY=VALUE", dest="set_")
    chk.add_argument("--json", action="store_true", help="print the effective config as JSON")
    keys = csub.add_parser("keys", help="list every key with its type, default and meaning")
    keys.add_argument("--json", action="store_true")
    c.set_defaults(func=_cmd_config)


# ---------------------------------------------------------------------- handlers


def _overrides(args: argparse.Namespace) -> dict[str, str]:
    from onboard.config import parse_set_options
    out = parse_set_options(getattr(args, "set_", None))
    for attr, key in (("vehicle_url", "vehicle.url"), ("data_dir", "data.dir"),
                      ("socket", "control.socket")):
        value = getattr(args, attr, None)
        if value:
            out[key] = str(value)
    return out


def _cmd_config(args: argparse.Namespace) -> int:
    from onboard import config as cfgmod
    if args.action == "keys":
        rows = cfgmod.describe_keys()
        if args.json:
            print(json.dumps([dict(zip(("key", "type", "default", "doc"), r, strict=True))
                              for r in rows], indent=2))
        else:
            for key, tp, default, doc in rows:
                print(f"{key:32} {tp:28} {default:28} {doc}")
        return 0
    cfg = cfgmod.load_config(args.file, overrides=_overrides(args))
    if args.json:
        print(json.dumps(cfg.to_dict(), indent=2))
    else:
        where = args.file or cfgmod.default_path(os.environ) or "defaults only"
        sensors = ", ".join(f"{s.name} ({s.kind}, {s.url})" for s in cfg.sensors) or "none"
        print(f"{where}: OK (config version {cfg.version}, boat {cfg.boat_id!r})")
        print(f"  vehicle  {cfg.vehicle.url}")
        print(f"  sensors  {sensors}")
        print(f"  data     {cfg.data.dir}")
        tcp = f", TCP {cfg.control.tcp_bind}:{cfg.control.tcp_port}" if cfg.control.tcp_port \
            else ", no TCP port"
        print(f"  control  {cfg.control.socket} (group {cfg.control.group or 'own'}{tcp})")
    return 0


def _cmd_daemon(args: argparse.Namespace) -> int:
    import asyncio
    import logging

    from onboard.config import load_config
    from onboard.daemon import run_daemon

    cfg = load_config(args.config, overrides=_overrides(args))
    # Under systemd, journald adds the time; elsewhere a timestamp helps.
    fmt = "%(levelname)s %(name)s: %(message)s" if os.environ.get("INVOCATION_ID") \
        else "%(asctime)s %(levelname)s %(name)s: %(message)s"
    logging.basicConfig(level=cfg.log_level.upper(), format=fmt, stream=sys.stderr)
    return asyncio.run(run_daemon(cfg))


def _cmd_status(args: argparse.Namespace) -> int:
    from onboard.control import ControlClient
    from onboard.errors import ControlError
    from onboard.status_view import render

    with ControlClient(_socket_path(args)) as client:
        if not args.watch:
            status = client.request("status")
            if args.json:
                print(json.dumps(status, indent=2))
            else:
                print("\n".join(render(status)))
            return 0
        tty = sys.stdout.isatty()
        n = 0
        try:
            while True:
                try:
                    status = client.request("status")
                except ControlError as err:
                    # The daemon restarting (systemd) must not end a crew's watch.
                    client.close()
                    status = {"boat_id": "?", "health": {"ok": False,
                                                         "detail": f"no daemon: {err}"[:58]}}
                if args.json:
                    print(json.dumps(status), flush=True)
                else:
                    text = "\n".join(render(status))
                    stamp = time.strftime("%H:%M:%S")
                    if tty:
                        sys.stdout.write("\x1b[H\x1b[2J" + text + f"\n{stamp}\n")
                    else:
                        sys.stdout.write(text + f"\n--- {stamp}\n")
                    sys.stdout.flush()
                n += 1
                if args.count and n >= args.count:
                    return 0
                time.sleep(max(0.1, args.interval))
        except KeyboardInterrupt:
            return 0


def _cmd_mission(args: argparse.Namespace) -> int:
    from onboard.control import ControlClient
    from onboard.errors import CommandError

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
    budget_s = 300.0  # start may wait for the operator to arm (executor.operator_arm_timeout_s, 120 s)
    if args.action in ("load", "resume"):  # a mission transfer: as long as the daemon may take
        from onboard.executor.executor import mission_reply_budget_s

        plan = extra.get("plan")
        items = (plan.get("mission") or {}).get("items") if isinstance(plan, dict) else None
        budget_s = mission_reply_budget_s(args.action, len(items) if isinstance(items, list) else 0)
    with ControlClient(_socket_path(args), timeout_s=budget_s) as client:
        result = client.request(f"mission.{args.action}", **extra)
    for warning in result.get("warnings") or []:
        print(f"warning: {warning}", file=sys.stderr)
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        print(result.get("message") or f"mission {args.action}: ok")
    return 0
