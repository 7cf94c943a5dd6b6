"""The code's structure, pinned: one error root per package, the CLI's light start-up.

These read the code itself (imports, classes), so a change that breaks the rule
fails here, naming the module or class.
"""

from __future__ import annotations

import importlib
import pkgutil
import subprocess
import sys

import pytest

pytestmark = pytest.mark.timeout(120)

PACKAGES = ("onboard", "missions", "drivers")


def _modules() -> list[str]:
    names = []
    for pkg in PACKAGES:
        mod = importlib.import_module(pkg)
        names.append(pkg)
        for info in pkgutil.walk_packages(mod.__path__, prefix=f"{pkg}."):
            if not info.name.endswith("__main__"):
                names.append(info.name)
    return names


def test_every_error_with_an_exit_code_is_below_a_package_root() -> None:
    """The CLI and the control server turn exactly ``ERROR_ROOTS`` into exit codes; an
    error class with its own ``exit_code`` outside them would become a traceback."""
    from onboard.errors import ERROR_ROOTS

    strays = []
    for name in _modules():
        mod = importlib.import_module(name)
        for obj in vars(mod).values():
            if (isinstance(obj, type) and issubclass(obj, BaseException)
                    and obj.__module__ == name and "exit_code" in vars(obj)
                    and not issubclass(obj, ERROR_ROOTS)):
                strays.append(f"{name}.{obj.__name__}")
    assert strays == []


def test_the_cli_starts_with_the_standard_library_only() -> None:
    """``riverine status`` over SSH on the Pi must not pay for numpy, shapely or MAVSDK:
    building the whole parser (every package registers its commands) imports none."""
    code = (
        "import sys\n"
        "from onboard.cli import build_parser\n"
        "build_parser()\n"
        "heavy = ('numpy', 'shapely', 'mavsdk', 'pyproj', 'matplotlib', 'mcap', 'serial', 'grpc')\n"
        "print(' '.join(sorted(m for m in sys.modules if m.split('.')[0] in heavy)))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=60, check=True)
    assert out.stdout.split() == [], out.stdout


def test_one_backoff_doubles_to_its_cap_and_starts_again_after_a_success() -> None:
    """The supervisor, the serial session and the vehicle link's reconnect share it."""
    from drivers.backoff import Backoff

    b = Backoff(0.5, 3.0)
    assert [b.take() for _ in range(5)] == [0.5, 1.0, 2.0, 3.0, 3.0]
    b.reset()
    assert b.take() == 0.5
