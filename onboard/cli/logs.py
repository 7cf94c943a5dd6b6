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

    p = sub.add_parser(
        "recover",
        help="rebuild a cut-short or damaged log from every chunk that verifies",
        description="Rebuild a log cut short (power cut) or damaged (bad SD card): every chunk "
        "whose CRC verifies is kept, what was lost is reported by time and topic. In place, "
        "the original is kept beside it as FILE.orig.",
    )
    p.add_argument("file", help="the .mcap file")
    p.add_argument("-o", "--output", help="write the rebuilt file here (the original is not touched)")
    p.add_argument("--force", action="store_true",
                   help="rebuild even a complete, intact file (the original is still kept as .orig)")
    p.add_argument("--json", action="store_true", help="machine-readable output")
    p.set_defaults(func=_cmd_recover)


def _output_path(value: str, option: str) -> Path:
    """``value`` as an output file whose directory exists (else bad input, exit 2)."""
    from onboard.recorder.errors import LogFileError

    path = Path(value)
    parent = path.parent
    if not parent.is_dir():
        raise LogFileError(f"{option} {value}: directory {parent} does not exist")
    if path.is_dir():
        raise LogFileError(f"{option} {value}: is a directory")
    return path


def _stdout_gone() -> None:
    """The reader of stdout has gone (``... | head``): not an error.

    Python would complain again when flushing stdout at exit (see the "Note on
    SIGPIPE" in the signal module's documentation).
    """
    os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())


def _dump_json(obj: Any) -> None:
    try:
        json.dump(obj, sys.stdout, indent=1)
        sys.stdout.write("\n")
        sys.stdout.flush()
    except BrokenPipeError:
        _stdout_gone()


def _fmt_time(ns: int | None) -> str:
    if ns is None:
        return "-"
    import time

    return time.strftime("%Y-%m-%d %H:%M:%S", time.gmtime(ns / 1e9))


def _cmd_list(args: argparse.Namespace) -> int:
    from onboard.recorder.catalog import list_logs

    files = list_logs(_logs_dir(args))
    if args.json:
        _dump_json([f.to_json() for f in files])
        return 0
    try:
        _print_list(files, _logs_dir(args))
    except BrokenPipeError:
        _stdout_gone()
    return 0


def _print_list(files: list[Any], logs_dir: Path) -> None:
    if not files:
        print(f"no logs in {logs_dir}")
        return
    print(f"{'file':<44} {'MiB':>7} {'start (UTC)':<19} {'min':>6} {'depth':>7} {'fixes':>7}  state")
    for f in files:
        dur = "-" if f.start_ns is None or f.end_ns is None else f"{(f.end_ns - f.start_ns) / 60e9:.1f}"
        state = "complete" if f.complete else "unfinished (recording, or run `logs recover`)"
        print(f"{f.path.name:<44} {f.size / 2**20:7.2f} {_fmt_time(f.start_ns):<19} {dur:>6} "
              f"{f.messages.get('/depth', 0):7d} {f.messages.get('/gps/fix', 0):7d}  {state}")
    sys.stdout.flush()


def _cmd_pull(args: argparse.Namespace) -> int:
    from drivers.shared.fileio import check_distinct
    from onboard.recorder.pull import pull

    if Path(args.source).is_dir():  # a local copy: copying a directory onto itself truncates its files
        check_distinct([("SOURCE", args.source)], [("DEST", args.dest)])
    got = pull(args.source, Path(args.dest))
    if args.json:
        _dump_json([g.to_json() for g in got])
        return 0
    for g in got:
        note = "" if g.complete else "  (unfinished: still recording, or recover it)"
        note += "  (resumed after a dropped connection)" if g.resumed else ""
        print(f"{g.action:8} {g.name} ({g.bytes} bytes){note}")
    print(f"{sum(g.action != 'skipped' for g in got)} copied, "
          f"{sum(g.action == 'skipped' for g in got)} already here, into {args.dest}")
    return 0


def _cmd_export(args: argparse.Namespace) -> int:
    from drivers.shared.fileio import check_distinct, replace_file
    from onboard.recorder.catalog import export_depth, run_files
    from onboard.recorder.errors import RecorderError

    output = _output_path(args.output, "-o") if args.output else None
    paths = run_files(_logs_dir(args), args.run)
    if output is not None:  # before the temp file: -o onto the run's own log would replace it
        check_distinct([("RUN", p) for p in paths], [("-o", output), ("-o (its temp file)", output.with_name(output.name + ".tmp"))])
    valid_only = False if args.all else None
    if output is not None:
        tmp = output.with_name(output.name + ".tmp")
        try:
            with open(tmp, "w", encoding="utf-8", newline="") as f:
                n = export_depth(paths, args.format, f, valid_only)
            replace_file(tmp, output)  # fsynced, as every output
        except OSError as err:
            raise RecorderError(f"-o {output}: cannot write: {err.strerror or err}") from err
        finally:
            tmp.unlink(missing_ok=True)  # a failed export leaves no half file behind
        print(f"{n} soundings from {len(paths)} file(s) -> {output}", file=sys.stderr)
    else:
        try:
            export_depth(paths, args.format, sys.stdout, valid_only)
            sys.stdout.flush()
        except BrokenPipeError:
            _stdout_gone()
    return 0


def _cmd_recover(args: argparse.Namespace) -> int:
    from drivers.shared.fileio import check_distinct
    from onboard.recorder.recover import recover

    output = _output_path(args.output, "-o") if args.output else None
    if output is not None:  # -o is the copy beside an untouched original: never the original itself
        check_distinct([("FILE", args.file)], [("-o", output)])
    rep = recover(Path(args.file), output, force=args.force)
    if args.json:
        _dump_json(rep.to_json())
    else:
        print(f"{args.file}: {rep.summary(sep=chr(10) + '  ')}")
    return 0
