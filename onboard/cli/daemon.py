"""Subcommand ``daemon``: run the onboard daemon (under systemd).

Standard library only at module level; the daemon's own imports happen inside its
handler.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from onboard.cli.config import overrides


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


def _cmd_daemon(args: argparse.Namespace) -> int:
    import logging

    from onboard.common.config import load_config
    from onboard.common.threads import run_to_exit
    from onboard.daemon.app import run_daemon

    cfg = load_config(args.config, overrides=overrides(args))
    # Under systemd, journald adds the time; elsewhere a timestamp helps.
    fmt = "%(levelname)s %(name)s: %(message)s" if os.environ.get("INVOCATION_ID") \
        else "%(asctime)s %(levelname)s %(name)s: %(message)s"
    logging.basicConfig(level=cfg.log_level.upper(), format=fmt, stream=sys.stderr)
    return run_to_exit(run_daemon(cfg))
