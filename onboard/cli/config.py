"""Subcommand ``config``: check the daemon's configuration, list its keys.

Standard library only (the config model is).
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    c = subparsers.add_parser("config", help="check the daemon's configuration")
    csub = c.add_subparsers(dest="action", metavar="ACTION", required=True)
    chk = csub.add_parser("check", help="validate a config file (and the environment)")
    chk.add_argument("file", nargs="?", type=Path, help="TOML file (default as for the daemon)")
    chk.add_argument("--set", action="append", metavar="KEY=VALUE", dest="set_")
    chk.add_argument("--json", action="store_true", help="print the effective config as JSON")
    keys = csub.add_parser("keys", help="list every key with its type, default and meaning")
    keys.add_argument("--json", action="store_true")
    c.set_defaults(func=_cmd_config)


def overrides(args: argparse.Namespace) -> dict[str, str]:
    from onboard.common.config import parse_set_options
    out = parse_set_options(getattr(args, "set_", None))
    for attr, key in (("vehicle_url", "vehicle.url"), ("data_dir", "data.dir"),
                      ("socket", "control.socket")):
        value = getattr(args, attr, None)
        if value:
            out[key] = str(value)
    return out


def _cmd_config(args: argparse.Namespace) -> int:
    from onboard.common import config as cfgmod
    if args.action == "keys":
        rows = cfgmod.describe_keys()
        if args.json:
            print(json.dumps([dict(zip(("key", "type", "default", "doc"), r, strict=True))
                              for r in rows], indent=2))
        else:
            for key, tp, default, doc in rows:
                print(f"{key:32} {tp:28} {default:28} {doc}")
        return 0
    cfg = cfgmod.load_config(args.file, overrides=overrides(args))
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
