"""Subcommand ``fleet``: several boats from one handheld (docs/fleet.md, issue 24).

``riverine fleet status|load|start|pause|resume|abort --fleet FLEET.toml`` runs the
single-boat commands (``riverine status``, ``riverine mission ...``) for every boat at
once, each in its own thread: over SSH (``ssh TARGET riverine ...``, the plan copied
with ``scp`` first) or on a control socket of this machine (``riverine ... --socket``).
One boat failing (unreachable, a refused start, an override) is reported beside the
others and never stops or hides them. The fleet file is checked whole before anything
is sent: unknown keys, two boats of one name or one plan, a plan that is not a plan, an
SSH host that does not resolve: exit 2, nothing sent to any boat.

Standard library only at module level.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import shlex
import shutil
import socket
import subprocess
import sys
import time
import tomllib
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

ACTIONS = ("status", "load", "start", "pause", "resume", "abort")
BOAT_KEYS = {"name", "ssh", "socket", "plan", "ssh_options", "riverine"}
#: How long one boat may take to answer ``status`` (s): a boat out of Wi-Fi is shown as
#: unreachable after this, the others go on.
STATUS_TIMEOUT_S = 20.0
#: ``mission.start`` may wait for the operator to arm (120 s) and a load for its transfer.
ACTION_TIMEOUT_S = 330.0


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    f = subparsers.add_parser("fleet", help="several boats at once: status, load, start, pause, resume, abort",
                              description="Drive every boat of a fleet file at once (docs/fleet.md).")
    f.add_argument("action", choices=ACTIONS)
    f.add_argument("--fleet", required=True, type=Path, metavar="FLEET.toml", help="the boats: name, SSH target "
                   "or control socket, plan")
    f.add_argument("--boat", action="append", default=[], metavar="NAME", help="only this boat (repeatable)")
    f.add_argument("--json", action="store_true", help="print every boat's result as JSON")
    f.add_argument("--watch", action="store_true", help="status: one screen of every boat, refreshed")
    f.add_argument("--interval", type=float, default=2.0, help="--watch refresh, seconds")
    f.add_argument("--count", type=int, default=0, help=argparse.SUPPRESS)
    f.set_defaults(func=_cmd_fleet)


@dataclass(frozen=True)
class Boat:
    name: str
    ssh: str | None = None
    socket: str | None = None
    plan: Path | None = None
    ssh_options: tuple[str, ...] = ()
    riverine: str = "riverine"  # the command on the boat

    @property
    def where(self) -> str:
        return f"ssh {self.ssh}" if self.ssh else f"socket {self.socket}"


@dataclass
class Outcome:
    boat: str
    ok: bool
    result: dict[str, Any] = field(default_factory=dict)
    error: str = ""
    exit_code: int = 0


def _fail(path: Path, field_: str, message: str) -> Exception:
    from onboard.common.errors import CommandError

    return CommandError(f"{path}: {field_}: {message}; nothing was sent to any boat")


def read_fleet(path: Path) -> list[Boat]:
    """The fleet file's boats, every check made (exit 2 naming the file, field and value)."""
    try:
        doc = tomllib.loads(path.read_text(encoding="utf-8"))
    except OSError as err:
        raise _fail(path, "file", f"cannot read: {err.strerror or err}") from err
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as err:
        raise _fail(path, "file", f"not TOML: {err}") from err
    raw = doc.get("boat")
    if not isinstance(raw, list) or not raw or not all(isinstance(b, dict) for b in raw):
        raise _fail(path, "boat", "expected one [[boat]] table per boat")
    if set(doc) - {"boat"}:
        raise _fail(path, sorted(set(doc) - {"boat"})[0], "unknown key (expected only [[boat]] tables)")
    boats: list[Boat] = []
    for k, b in enumerate(raw):
        where = f"boat[{k}]"
        unknown = sorted(set(b) - BOAT_KEYS)
        if unknown:
            raise _fail(path, f"{where}.{unknown[0]}", f"unknown key (expected {', '.join(sorted(BOAT_KEYS))})")
        name = b.get("name")
        if not isinstance(name, str) or not name.strip() or any(c.isspace() for c in name):
            raise _fail(path, f"{where}.name", f"expected a name without spaces, got {name!r}")
        if ("ssh" in b) == ("socket" in b):
            raise _fail(path, f"boat {name!r}", "give either ssh = \"user@host\" or socket = \"PATH\"")
        for key in ("ssh", "socket", "plan", "riverine"):
            if key in b and (not isinstance(b[key], str) or not b[key]):
                raise _fail(path, f"boat {name!r}.{key}", f"expected a string, got {b[key]!r}")
        opts = b.get("ssh_options", [])
        if not isinstance(opts, list) or not all(isinstance(o, str) for o in opts):
            raise _fail(path, f"boat {name!r}.ssh_options", f"expected a list of strings, got {opts!r}")
        plan = (path.parent / b["plan"]) if "plan" in b else None
        boats.append(Boat(name, b.get("ssh"), b.get("socket"), plan, tuple(opts), b.get("riverine", "riverine")))
    _check_distinct(path, boats)
    return boats


def _check_distinct(path: Path, boats: list[Boat]) -> None:
    seen: dict[str, str] = {}
    for b in boats:
        if b.name in seen:
            raise _fail(path, f"boat {b.name!r}.name", "two boats have this name")
        seen[b.name] = b.name
    where: dict[str, str] = {}
    for b in boats:
        key = b.ssh or f"socket:{Path(str(b.socket)).resolve()}"
        if key in where and b.socket:
            raise _fail(path, f"boat {b.name!r}.socket", f"{b.socket!r} is boat {where[key]!r}'s too")
        where[key] = b.name


def check_plans(path: Path, boats: list[Boat]) -> dict[str, bytes]:
    """Every boat's plan read and checked as ``riverine mission load`` checks it; two boats
    given one plan (the same file, or the same contents) refused."""
    from onboard.cli.mission import _checked_plan
    from onboard.common.errors import CommandError

    out: dict[str, bytes] = {}
    by_digest: dict[str, str] = {}
    for b in boats:
        if b.plan is None:
            raise _fail(path, f"boat {b.name!r}.plan", "no plan to load")
        try:
            raw = b.plan.read_bytes()
        except OSError as err:
            raise _fail(path, f"boat {b.name!r}.plan", f"{b.plan}: cannot read: {err.strerror or err}") from err
        digest = hashlib.sha256(raw).hexdigest()
        if digest in by_digest:
            raise _fail(path, f"boat {b.name!r}.plan", f"{b.plan} is the plan of boat {by_digest[digest]!r} too: "
                        "two boats on one plan would survey the same water into each other")
        by_digest[digest] = b.name
        try:
            _checked_plan(b.plan, raw.decode("utf-8"))
        except UnicodeDecodeError as err:
            raise _fail(path, f"boat {b.name!r}.plan", f"{b.plan}: not a plan file (not UTF-8)") from err
        except CommandError:
            raise
        out[b.name] = raw
    return out


def check_hosts(path: Path, boats: list[Boat]) -> None:
    """Every SSH target's host resolves (after ``ssh -G`` applies the crew's ssh config)."""
    for b in boats:
        if not b.ssh:
            continue
        host = _ssh_hostname(b)
        try:
            socket.getaddrinfo(host, None)
        except (socket.gaierror, UnicodeError) as err:
            raise _fail(path, f"boat {b.name!r}.ssh", f"{b.ssh!r}: unknown host {host!r} ({err})") from err


def _ssh_hostname(b: Boat) -> str:
    assert b.ssh is not None
    exe = shutil.which("ssh")
    if exe is not None:
        try:
            out = subprocess.run([exe, *b.ssh_options, "-G", b.ssh], capture_output=True, text=True,
                                 timeout=10, check=False).stdout
            for line in out.splitlines():
                if line.startswith("hostname "):
                    return line.split(None, 1)[1].strip()
        except (OSError, subprocess.TimeoutExpired):
            pass
    return b.ssh.rsplit("@", 1)[-1]


def _scp_options(opts: tuple[str, ...]) -> list[str]:
    """ssh's options as scp takes them (its port is -P)."""
    out = list(opts)
    for i, o in enumerate(out[:-1]):
        if o == "-p":
            out[i] = "-P"
    return out


def _run(argv: list[str], timeout_s: float) -> tuple[int, str, str]:
    try:
        p = subprocess.run(argv, capture_output=True, text=True, timeout=timeout_s, check=False)
    except subprocess.TimeoutExpired:
        return 124, "", f"no answer after {timeout_s:g} s"
    except OSError as err:
        return 127, "", f"{argv[0]}: {err}"
    return p.returncode, p.stdout, p.stderr


def _riverine(b: Boat, args: list[str], timeout_s: float) -> tuple[int, str, str]:
    """The single-boat command on this boat: ``ssh TARGET riverine ...`` or ``riverine ... --socket``."""
    if b.ssh:
        remote = " ".join(shlex.quote(a) for a in [b.riverine, *args])
        return _run(["ssh", *b.ssh_options, "-o", "BatchMode=yes", "-o", f"ConnectTimeout={int(STATUS_TIMEOUT_S)}",
                     b.ssh, remote], timeout_s)
    return _run([sys.executable, "-m", "onboard.cli", *args, "--socket", str(b.socket)], timeout_s)


def boat_action(b: Boat, action: str, plan: bytes | None = None) -> Outcome:
    """One boat's ``status`` or ``mission ACTION``; never raises."""
    try:
        if action == "status":
            code, out, err = _riverine(b, ["status", "--json"], STATUS_TIMEOUT_S)
        elif action == "load":
            assert b.plan is not None
            target = b.plan
            if b.ssh:  # onto the boat first, as a crew does: scp, then load it there
                code, out, err = _run(["scp", *_scp_options(b.ssh_options), "-o", "BatchMode=yes", "-q",
                                       str(b.plan), f"{b.ssh}:{b.plan.name}"], ACTION_TIMEOUT_S)
                if code != 0:
                    return Outcome(b.name, False, error=f"copying {b.plan.name}: {_last(err)}", exit_code=code)
                target = Path(b.plan.name)
            else:
                target = b.plan.resolve()
            code, out, err = _riverine(b, ["mission", "load", str(target), "--json"], ACTION_TIMEOUT_S)
        else:
            code, out, err = _riverine(b, ["mission", action, "--json"], ACTION_TIMEOUT_S)
    except Exception as bug:  # one boat's bug must not hide the others
        return Outcome(b.name, False, error=f"{type(bug).__name__}: {bug}", exit_code=1)
    if code != 0:
        return Outcome(b.name, False, error=_last(err) or f"exit {code}", exit_code=code)
    try:
        result = json.loads(out)
    except ValueError:
        return Outcome(b.name, False, error=f"not JSON from the boat: {out[:80]!r}", exit_code=1)
    return Outcome(b.name, True, result if isinstance(result, dict) else {"value": result})


def _last(text: str) -> str:
    lines = [ln for ln in text.strip().splitlines() if ln.strip()]
    return lines[-1].removeprefix("riverine: ") if lines else ""


def run_all(boats: list[Boat], action: str, plans: dict[str, bytes] | None = None) -> list[Outcome]:
    """Every boat at once; the outcomes in the fleet file's order."""
    with ThreadPoolExecutor(max_workers=max(1, len(boats))) as pool:
        futs = [pool.submit(boat_action, b, action, (plans or {}).get(b.name)) for b in boats]
        return [f.result() for f in futs]


def _num(x: Any, fmt: str, unit: str = "") -> str:
    return f"{x:{fmt}}{unit}" if isinstance(x, (int, float)) and not isinstance(x, bool) else "--"


def fleet_lines(outcomes: list[Outcome]) -> list[str]:
    """One screen: a row per boat (state, progress, line, depth, fix, battery)."""
    rows = [f"{'boat':10s} {'state':9s} {'prog':>5s} {'line':>7s} {'depth':>7s} {'fix':9s} {'batt':>11s}"]
    for o in outcomes:
        if not o.ok:
            rows.append(f"{o.boat:10s} {'UNREACH' if o.exit_code in (124, 255) else 'ERROR':9s} {o.error[:160]}")
            continue
        s = o.result
        m, v = s.get("mission") or {}, s.get("vehicle") or {}
        line = m.get("line") or {}
        ln = f"{line.get('index', 0)}/{line['count']}" if isinstance(line, dict) and line.get("count") else "--"
        fix = v.get("fix") or {}
        b = v.get("battery") or {}
        d = s.get("depth") or {}
        state = str(m.get("state", "?"))
        if v.get("mode") and state == "running" and v.get("mode") != "AUTO":
            state = f"{state}!{v['mode']}"[:9]  # an override: the crew must see it
        rows.append(f"{o.boat:10s} {state:9s} {_num(100 * float(m.get('progress') or 0.0), '5.1f', '%'):>6s}"
                    f"{ln:>7s} {_num(d.get('depth_m'), '.2f', ' m'):>7s} "
                    f"{str(fix.get('type') or '--')[:5]:5s}{_num(fix.get('satellites'), 'd'):>3s} "
                    f"{_num(b.get('voltage_v'), '.1f', 'V'):>5s} {_num(b.get('remaining_pct'), '.0f', '%'):>4s}")
    return rows


def _cmd_fleet(args: argparse.Namespace) -> int:
    boats = read_fleet(args.fleet)
    if args.boat:
        names = {b.name for b in boats}
        for n in args.boat:
            if n not in names:
                raise _fail(args.fleet, "--boat", f"{n!r} is not in the fleet ({', '.join(sorted(names))})")
        boats = [b for b in boats if b.name in args.boat]
    check_hosts(args.fleet, boats)
    plans = check_plans(args.fleet, boats) if args.action == "load" else None
    if args.watch and args.action == "status":
        return _watch(boats, args)
    outcomes = run_all(boats, args.action, plans)
    if args.json:
        print(json.dumps([{"boat": o.boat, "ok": o.ok, "result": o.result, "error": o.error or None}
                          for o in outcomes], indent=1))
    elif args.action == "status":
        print("\n".join(fleet_lines(outcomes)))
    else:
        for o in outcomes:
            print(f"{o.boat}: " + ((o.result.get("message") or f"{args.action}: ok") if o.ok else f"FAILED: {o.error}"))
    return 0 if all(o.ok for o in outcomes) else 1


def _watch(boats: list[Boat], args: argparse.Namespace) -> int:
    tty = sys.stdout.isatty()
    n = 0
    try:
        while True:
            outcomes = run_all(boats, "status")
            if args.json:
                print(json.dumps([{"boat": o.boat, "ok": o.ok, "result": o.result, "error": o.error or None}
                                  for o in outcomes]), flush=True)
            else:
                text = "\n".join(fleet_lines(outcomes)) + f"\n{time.strftime('%H:%M:%S')}\n"
                sys.stdout.write(("\x1b[H\x1b[2J" if tty else "") + text + ("" if tty else "---\n"))
                sys.stdout.flush()
            n += 1
            if args.count and n >= args.count:
                return 0
            time.sleep(max(0.2, args.interval))
    except KeyboardInterrupt:
        return 0
