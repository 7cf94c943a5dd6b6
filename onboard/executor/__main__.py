"""Fly one plan without the daemon: ``python -m onboard.executor``.

For bench tests, the simulator and field checks. It connects, re-attaches to a
mission it left in progress (a previous run killed mid-mission) or loads,
uploads and starts the given plan, prints every mission event as one JSON line
on stdout, and exits 0 when the mission completes or is aborted (1 on a failure,
2 on bad input). The daemon does the same through :class:`MissionExecutor`.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import logging
import signal
import sys
from collections.abc import Sequence
from pathlib import Path

from drivers.shared.errors import RiverineError
from onboard.common.config import load_config, parse_set_options
from onboard.common.errors import ConfigError
from onboard.common.signals import on_signals
from onboard.common.threads import run_to_exit
from onboard.executor.events import MissionEvent
from onboard.executor.executor import MissionExecutor
from onboard.executor.machine import ExecState
from onboard.vehicle.errors import VehicleError
from onboard.vehicle.link import LinkConfig, VehicleLink


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m onboard.executor", description=__doc__.splitlines()[0])
    p.add_argument("--url", required=True, help="MAVSDK connection URL, e.g. tcpout://127.0.0.1:5760")
    p.add_argument("--data-dir", required=True, type=Path, help="where the mission record lives")
    p.add_argument("--plan", type=Path, help="plan file to load, upload and start (if nothing to re-attach)")
    p.add_argument("--executor", default="{}", help="[executor] settings as a JSON object")
    p.add_argument("--set", action="append", metavar="SECTION.KEY=VALUE",
                   help="any other setting of the daemon's config (mission.pause=hold, "
                        "data.min_free_mb=1, ...); mission.arming is daemon unless set")
    p.add_argument("--link", default="{}", help="link settings as a JSON object")
    p.add_argument("-v", "--verbose", action="store_true")
    return p


def _print_event(ev: MissionEvent) -> None:
    sys.stdout.write(json.dumps(ev.to_dict(), default=str) + "\n")
    sys.stdout.flush()


async def _run(args: argparse.Namespace) -> int:
    table = json.loads(args.executor)
    if not isinstance(table, dict):
        raise ConfigError([f"--executor {args.executor!r}: expected a JSON object"], "command line")
    cfg = load_config(None, environ={}, use_default_path=False,
                      values={"data.dir": str(args.data_dir.resolve()), "mission.arming": "daemon",
                              **{f"executor.{k}": v for k, v in table.items()}},
                      overrides=parse_set_options(args.set))
    link_cfg = LinkConfig(url=args.url, **json.loads(args.link))
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    on_signals(loop, (signal.SIGTERM,), lambda _name: stop.set())
    async with VehicleLink(link_cfg) as link:
        executor = MissionExecutor(link, cfg)
        executor.events.add_callback(_print_event)
        async with executor:
            if not await executor.attach():
                if args.plan is None:
                    print("nothing to re-attach to and no --plan given", file=sys.stderr)
                    return 2
                await executor.load(args.plan)
            if executor.state == ExecState.READY:
                await executor.start()
            while executor.state not in (ExecState.COMPLETE, ExecState.ABORTED) and not stop.is_set():
                try:
                    async with asyncio.timeout(0.2):
                        await stop.wait()
                except TimeoutError:
                    pass
            # The last MISSION_ITEM_REACHED may trail "mission complete": let it in.
            rec, plan = executor.record, executor.plan
            if executor.state == ExecState.COMPLETE and rec is not None and plan is not None \
                    and rec.reached_index < len(plan.items) - 1:
                try:
                    await link.item_reached.next(lambda r: r.seq >= len(plan.items), 2.0,
                                                 "the last MISSION_ITEM_REACHED")
                except VehicleError:
                    pass
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.WARNING,
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
        stream=sys.stderr,
    )
    try:
        return run_to_exit(_run(args))
    except RiverineError as err:
        print(f"error: {err}", file=sys.stderr)
        return int(getattr(err, "exit_code", 1))
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
