"""``riverine logs list|pull|export|recover``: the MCAP logs on the boat and after."""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path
from typing import Any

DEFAULT_LOGS_DIR = "/var/lib/riverine/logs"


def _logs_dir(args: argparse.Namespace) -> Path:
    return Path(args.logs_dir or os.environ.get("RIVERINE_LOGS_DIR") or DEFAULT_LOGS_DIR)


def _add_dir(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--logs-dir", metavar="DIR",
        help=f"the logs directory (default: $RIVERINE_LOGS_DIR or {DEFAULT_LOGS_DIR})",
    )


def register(subparsers: Any) -> None:
    logs = subparsers.add_parser("logs", help="list, pull, export and recover MCAP logs")
    sub = logs.add_subparsers(dest="logs_command", metavar="ACTION", required=True)

    p = sub.add_parser("list", help="the log files, by run")
    _add_dir(p)
    p.add_argument("--json", action="store_true", help="machine-readable output")
    p.set_defaults(func=_cmd_list)

    p = sub.add_parser("pull", help="copy the logs off the boat (over ssh)")
    p.add_argument("source", help="[user@]boat[:dir] (dir default /var/lib/riverine/logs) or a local dir")
    p.add_argument("dest", nargs="?", default="riverine-logs", help="local directory (default ./riverine-logs)")
    p.add_argument("--json", action="store_true", help="machine-readable output")
    p.set_defaults(func=_cmd_pull)

    p = sub.add_parser("export", help="a run's soundings as csv, xyz (lon lat depth) or geojson")
    _add_dir(p)
    p.add_argument("run", help="run id, <stamp>_<run id>, file name or path of an .mcap")
    p.add_argument("--format", choices=("csv", "xyz", "geojson"), default="csv")
    p.add_argument("-o", "--output", help="output file (default stdout)")
    p.add_argument("--all", action="store_true",
                   help="include invalid soundings in xyz/geojson (csv always has all)")
    p.set_defaults(func=_cmd_export)

    p = sub.add_parser("recover", help="rebuild a truncated log's index and summary")
    p.add_argument("file", help="the .mcap file")
    p.add_argument("-o", "--output", help="write the rebuilt file here instead of in place")
    p.add_argument("--force", action="store_true", help="rebuild even a complete file")
    p.add_argument("--json", action="store_true", help="machine-readable output")
    p.set_defaults(func=_cmd_recover)


def _fmt_time(ns: int | None) -> str:
    if ns is None:
        return "-"
    import time

    return time.strftime("%Y-%m-%d %H:%M:%S", time.gmtime(ns / 1e9))


def _cmd_list(args: argparse.Namespace) -> int:
    from onboard.recorder.catalog import list_logs

    files = list_logs(_logs_dir(args))
    if args.json:
        json.dump([f.to_json() for f in files], sys.stdout, indent=1)
        sys.stdout.write("\n")
        return 0
    if not files:
        print(f"no logs in {_logs_dir(args)}")
        return 0
    print(f"{'file':<44} {'MiB':>7} {'start (UTC)':<19} {'min':>6} {'depth':>7} {'fixes':>7}  state")
    for f in files:
        dur = "-" if f.start_ns is None or f.end_ns is None else f"{(f.end_ns - f.start_ns) / 60e9:.1f}"
        state = "complete" if f.complete else "unfinished (recording, or run `logs recover`)"
        print(f"{f.path.name:<44} {f.size / 2**20:7.2f} {_fmt_time(f.start_ns):<19} {dur:>6} "
              f"{f.messages.get('/depth', 0):7d} {f.messages.get('/gps/fix', 0):7d}  {state}")
    return 0


def _cmd_pull(args: argparse.Namespace) -> int:
    from onboard.recorder.pull import pull

    got = pull(args.source, Path(args.dest))
    if args.json:
        json.dump([g.to_json() for g in got], sys.stdout, indent=1)
        sys.stdout.write("\n")
        return 0
    for g in got:
        note = "" if g.complete else "  (unfinished: still recording, or recover it)"
        print(f"{g.action:8} {g.name} ({g.bytes} bytes){note}")
    print(f"{sum(g.action != 'skipped' for g in got)} copied, "
          f"{sum(g.action == 'skipped' for g in got)} already here, into {args.dest}")
    return 0


def _cmd_export(args: argparse.Namespace) -> int:
    from onboard.recorder.catalog import export_depth, run_files

    paths = run_files(_logs_dir(args), args.run)
    valid_only = False if args.all else None
    if args.output:
        tmp = Path(args.output + ".tmp")
        with open(tmp, "w", encoding="utf-8", newline="") as f:
            n = export_depth(paths, args.format, f, valid_only)
        os.replace(tmp, args.output)
        print(f"{n} soundings from {len(paths)} file(s) -> {args.output}", file=sys.stderr)
    else:
        try:
            export_depth(paths, args.format, sys.stdout, valid_only)
            sys.stdout.flush()
        except BrokenPipeError:
            # `... | head`: the reader has had enough; not an error.
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
    return 0


def _cmd_recover(args: argparse.Namespace) -> int:
    from onboard.recorder.recover import recover

    rep = recover(Path(args.file), Path(args.output) if args.output else None, force=args.force)
    if args.json:
        json.dump(rep.to_json(), sys.stdout, indent=1)
        sys.stdout.write("\n")
    else:
        print(f"{args.file}: {rep.summary()}")
    return 0
