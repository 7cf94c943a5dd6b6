"""The ``riverine`` command.

One entry point; each package registers its own subcommands. A registering module
exposes ``register(subparsers)``, which adds its parsers and sets ``func`` to a
handler ``(argparse.Namespace) -> int``. Registering modules must import only the
standard library at module level: heavy imports (numpy, shapely, matplotlib,
mavsdk) go inside the handlers so that ``riverine status`` over SSH starts fast.

Exit codes: 0 success, 2 bad input, 1 failure at run time. An error below the one
root (``drivers.shared.errors.RiverineError``) is reported as one line on
stderr and exits with its ``exit_code``; anything else is a bug and keeps its
traceback.
"""

from __future__ import annotations

import argparse
import importlib
import re
import sys
from collections.abc import Sequence
from typing import Any

from drivers.shared.errors import RiverineError
from onboard import __version__

# Order is the order of ``riverine --help``.
COMMAND_MODULES: tuple[str, ...] = (
    "missions.cli",
    "onboard.sim.cli",
    "drivers.cli",
    "onboard.cli.logs",
    "missions.survey.cli",
    "onboard.cli.daemon",
    "onboard.cli.status",
    "onboard.cli.mission",
    "onboard.cli.config",
    "onboard.cli.demo_cmd",
    "onboard.cli.fleet",
)


class RiverineArgumentParser(argparse.ArgumentParser):
    """``argparse`` with two traps for users closed; subcommand parsers inherit it.

    - A negative coordinate pair (``--start -80.0,37.2``, every start west of Greenwich
      or south of the equator) is a value, not an unknown option: argparse takes only
      ``-5`` and ``-5.0`` for negative numbers, so ``-80.0,37.2`` read as an option and
      "expected one argument" followed. Numbers separated by commas are values too.
    - ``--spacing=--`` gives the value ``--`` to the option's type (which refuses it:
      exit 2); argparse would drop the ``--`` and hand the handler an empty list.
    """

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._negative_number_matcher = NEGATIVE_NUMBERS

    def _get_values(self, action: argparse.Action, arg_strings: list[str]) -> Any:
        if action.nargs is None and arg_strings == ["--"] and action.option_strings:
            return self._get_value(action, "--")
        return super()._get_values(action, arg_strings)


#: A negative number, or numbers separated by commas the first of which is negative
#: (``-80.0,37.2``, ``-1e-3``): values, never options.
NEGATIVE_NUMBERS = re.compile(
    r"^-(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?(,\s*[-+]?(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?)*$"
)


def build_parser() -> argparse.ArgumentParser:
    parser = RiverineArgumentParser(
        prog="riverine",
        description="Plan, fly and record bathymetric river surveys with an autonomous boat.",
    )
    parser.add_argument("--version", action="version", version=f"riverine {__version__}")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(subparsers)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    func = getattr(args, "func", None)
    if func is None:
        parser.print_help(sys.stderr)
        return 2
    try:
        return int(func(args))
    except KeyboardInterrupt:
        return 130
    except RiverineError as err:
        print(f"riverine: {err}", file=sys.stderr)
        return err.exit_code


if __name__ == "__main__":
    sys.exit(main())
