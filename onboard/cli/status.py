"""Subcommand ``status``: the daemon's status, once or as a live view.

Standard library only: ``riverine status`` over SSH must start fast.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

from onboard.cli.control_client import ControlClient, add_socket_option, socket_of


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    s = subparsers.add_parser("status", help="the daemon's status (progress, depth, fix, sonar)")
    add_socket_option(s)
    s.add_argument("--json", action="store_true", help="print the status as JSON")
    s.add_argument("--watch", action="store_true", help="live view, 60 columns wide")
    s.add_argument("--interval", type=float, default=1.0, help="--watch refresh, seconds")
    s.add_argument("--count", type=int, default=0, help=argparse.SUPPRESS)
    s.set_defaults(func=_cmd_status)


def _cmd_status(args: argparse.Namespace) -> int:
    from onboard.cli.status_view import render
    from onboard.common.errors import ControlError

    with ControlClient(socket_of(args)) as client:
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
