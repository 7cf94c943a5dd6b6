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


def test_every_error_with_an_exit_code_is_below_the_one_root() -> None:
    """The CLI and the control server turn exactly ``RiverineError`` into exit codes; an
    error class with its own ``exit_code`` outside it would become a traceback. It is the
    one root: no other class starts an ``exit_code`` of its own (the packages' own
    ``OnboardError``, ``MissionsError`` and ``DriverError`` are below it)."""
    from drivers.errors import DriverError
    from drivers.shared.errors import RiverineError
    from missions.errors import MissionsError
    from onboard.common.errors import OnboardError

    strays, roots = [], []
    for name in _modules():
        mod = importlib.import_module(name)
        for obj in vars(mod).values():
            if (isinstance(obj, type) and issubclass(obj, BaseException)
                    and obj.__module__ == name and "exit_code" in vars(obj)):
                if not issubclass(obj, RiverineError):
                    strays.append(f"{name}.{obj.__name__}")
                if not any("exit_code" in vars(b) for b in obj.__mro__[1:]):
                    roots.append(f"{name}.{obj.__name__}")
    assert strays == []
    assert roots == ["drivers.shared.errors.RiverineError"]
    assert all(issubclass(e, RiverineError) for e in (OnboardError, MissionsError, DriverError))


def test_the_cli_starts_with_the_standard_library_only() -> None:
    """``riverine status`` over SSH on the Pi must not pay for numpy, shapely or MAVSDK:
    building the whole parser (every package registers its commands) imports none."""
    code = (
        "import sys\n"
        "from onboard.cli.main import build_parser\n"
        "build_parser()\n"
        "heavy = ('numpy', 'shapely', 'mavsdk', 'pyproj', 'matplotlib', 'mcap', 'serial', 'grpc', "
        "'dask', 'distributed', 'pyarrow')\n"
        "print(' '.join(sorted(m for m in sys.modules if m.split('.')[0] in heavy)))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=60, check=True)
    assert out.stdout.split() == [], out.stdout


def test_one_backoff_doubles_to_its_cap_and_starts_again_after_a_success() -> None:
    """The supervisor, the serial session and the vehicle link's reconnect share it."""
    from drivers.shared.backoff import Backoff

    b = Backoff(0.5, 3.0)
    assert [b.take() for _ in range(5)] == [0.5, 1.0, 2.0, 3.0, 3.0]
    b.reset()
    assert b.take() == 0.5


def _import_graph() -> dict[str, set[str]]:
    """Every import of every module (lazy and TYPE_CHECKING ones too), between our modules."""
    import ast
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    files = {}
    for pkg in PACKAGES:
        for p in (root / pkg).rglob("*.py"):
            name = ".".join(p.relative_to(root).with_suffix("").parts).removesuffix(".__init__")
            files[name] = p
    graph: dict[str, set[str]] = {m: set() for m in files}
    for m, p in files.items():
        for node in ast.walk(ast.parse(p.read_text(encoding="utf-8"))):
            targets: list[str] = []
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                subs = [f"{node.module}.{a.name}" for a in node.names]
                targets = [t for t in subs if t in files] or [node.module]
            # importing one's own package (a parent) runs nothing new: not a circle
            graph[m].update(t for t in targets if t in files and t != m and not m.startswith(t + "."))
    return graph


def _circles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return sorted(out)


def test_no_module_imports_itself_through_others() -> None:
    assert _circles(_import_graph()) == []


def test_onboard_folders_say_where_the_code_runs() -> None:
    """``onboard/`` holds folders (daemon/, cli/, common/, the parts, sim/) and no loose
    modules; the daemon and the parts it runs never import a crew's command, and what
    both share (common/) imports neither."""
    from pathlib import Path

    top = Path(__file__).resolve().parents[1] / "onboard"
    loose = sorted(p.name for p in top.glob("*.py") if p.name not in ("__init__.py", "__main__.py"))
    assert loose == []
    graph = _import_graph()
    rules = {  # importer prefix -> prefixes it must not import
        "onboard.common": ("onboard.daemon", "onboard.cli"),
        "onboard.daemon": ("onboard.cli",),
        "onboard.executor": ("onboard.daemon", "onboard.cli"),
        "onboard.recorder": ("onboard.daemon", "onboard.cli"),
        "onboard.vehicle": ("onboard.daemon", "onboard.cli"),
    }
    bad = sorted(f"{m} -> {t}" for m, targets in graph.items() for t in targets
                 for src, banned in rules.items()
                 if (m == src or m.startswith(src + ".")) and any(t == b or t.startswith(b + ".") for b in banned))
    assert bad == []



def _imports_of(path: object) -> list[tuple[int, str]]:
    """Every module a file imports (lazy and TYPE_CHECKING ones too), with its line."""
    import ast
    from pathlib import Path

    assert isinstance(path, Path)
    out: list[tuple[int, str]] = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.append((node.lineno, node.module))
        elif (isinstance(node, ast.Call) and isinstance(node.func, (ast.Name, ast.Attribute))
              and (getattr(node.func, "id", None) or getattr(node.func, "attr", None)) in (
                  "import_module", "importorskip", "__import__")
              and node.args and isinstance(node.args[0], ast.Constant) and isinstance(node.args[0].value, str)):
            out.append((node.lineno, node.args[0].value))
    return out


def test_no_product_module_imports_the_test_support() -> None:
    """The launchers tests use (ArduPilot SITL, the in-process simulator, the faulty link
    relay, generated missions: ``tests/support/``) are not part of what the boat or the crew
    run: no module of ``onboard``, ``missions`` or ``drivers`` imports them, and none of
    those packages holds them any more."""
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    support = {p.stem for p in (root / "tests" / "support").glob("*.py")} - {"__init__"}
    assert {"sitl", "inproc", "missiongen", "proxy", "backends"} <= support
    bad = sorted(f"{p.relative_to(root)}:{line} imports {mod}"
                 for pkg in PACKAGES for p in (root / pkg).rglob("*.py")
                 for line, mod in _imports_of(p)
                 if mod.split(".")[0] == "support" or mod.startswith(("tests.", "conftest")) or mod == "tests")
    assert bad == []
    strays = sorted(str(p.relative_to(root)) for pkg in PACKAGES for p in (root / pkg).rglob("*.py")
                    if p.stem in support)
    assert strays == []


def test_missions_folders_say_what_they_hold() -> None:
    """``missions/`` holds its entry point (``cli.py``, what its commands do: ``service.py``),
    its errors, and folders by what they are: ``river/`` (maps, rasters, projections),
    ``plans/`` (the plan model, exports, checks, metrics, previews), ``planner/``, ``survey/``,
    ``season/`` (many runs' soundings as a dataset, gridded in tiles on dask)."""
    from pathlib import Path

    top = Path(__file__).resolve().parents[1] / "missions"
    loose = sorted(p.name for p in top.glob("*.py"))
    assert loose == ["__init__.py", "cli.py", "errors.py", "service.py"]
    folders = sorted(p.name for p in top.iterdir() if (p / "__init__.py").exists())
    assert folders == ["planner", "plans", "river", "season", "survey"]
    graph = _import_graph()
    # the lower rooms never reach up: maps know nothing of planners, planners nothing of
    # plan files (``plans.assemble`` turns a planned path into a plan), plans nothing of surveys
    top_rooms = ("missions.survey", "missions.season", "missions.service", "missions.cli")
    rules = {"missions.river": ("missions.plans", "missions.planner", *top_rooms),
             "missions.planner": ("missions.plans", *top_rooms),
             "missions.plans": top_rooms}
    bad = sorted(f"{m} -> {t}" for m, targets in graph.items() for t in targets
                 for src, banned in rules.items()
                 if m.startswith(src + ".") and any(t == b or t.startswith(b + ".") for b in banned))
    assert bad == []



#: Sizes a newcomer can read in one sitting (issue 26): lines in a product file, and lines
#: (from ``def`` to its last line) in a function of the onboard code.
MAX_FILE_LINES = 600
MAX_ONBOARD_FUNCTION_LINES = 80


def test_no_product_file_is_over_600_lines() -> None:
    """Every offender is listed with its size, so a failure says what to split."""
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    sizes = {str(p.relative_to(root)): len(p.read_text(encoding="utf-8").splitlines())
             for pkg in PACKAGES for p in sorted((root / pkg).rglob("*.py"))}
    over = [f"{path}: {n} lines" for path, n in sorted(sizes.items()) if n > MAX_FILE_LINES]
    assert over == [], f"over {MAX_FILE_LINES} lines:\n  " + "\n  ".join(over)


def test_no_onboard_function_is_over_80_lines() -> None:
    """Every offender is listed (file, line, name and size), so a failure says what to split."""
    import ast
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    over = []
    for p in sorted((root / "onboard").rglob("*.py")):
        for node in ast.walk(ast.parse(p.read_text(encoding="utf-8"))):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                n = (node.end_lineno or node.lineno) - node.lineno + 1
                if n > MAX_ONBOARD_FUNCTION_LINES:
                    over.append(f"{p.relative_to(root)}:{node.lineno} {node.name}: {n} lines")
    assert over == [], f"over {MAX_ONBOARD_FUNCTION_LINES} lines:\n  " + "\n  ".join(over)


#: Concepts with one definition in the code (issue 13): the name, and the one module that
#: defines it. A second class or function of the same name anywhere in the packages (a
#: second plan model, a second reader's ``SurveyLine``, ...) fails here, naming both.
ONE_DEFINITION = {
    "Plan": "missions.plans.planfile",
    "PlanItem": "missions.plans.planfile",
    "SurveyLine": "missions.plans.planfile",
    "Leg": "missions.plans.planfile",
    "split_legs": "missions.plans.planfile",
    "plan_sha256": "missions.plans.planfile",
    "fence_water": "missions.plans.flyable",
    "flyable_here": "missions.plans.flyable",
    "bare_riverine_block": "missions.plans.planfile",
    "LinkConfig": "onboard.vehicle.link",
    "LinkState": "onboard.vehicle.link",
    "SessionState": "drivers.session",
    "ConfigError": "onboard.common.errors",
    "atomic_write": "drivers.shared.fileio",
    "Backoff": "drivers.shared.backoff",
    "coerce": "drivers.shared.settings",
    "type_name": "drivers.shared.settings",
}


def _definitions() -> dict[str, list[str]]:
    """Every class and function defined at a module's top level or in a class body, by name."""
    import ast
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    out: dict[str, list[str]] = {}
    for pkg in PACKAGES:
        for p in sorted((root / pkg).rglob("*.py")):
            mod = ".".join(p.relative_to(root).with_suffix("").parts).removesuffix(".__init__")
            tree = ast.parse(p.read_text(encoding="utf-8"))
            nodes = list(tree.body)
            for node in tree.body:
                if isinstance(node, ast.ClassDef):
                    nodes.extend(n for n in node.body if isinstance(n, ast.ClassDef))
            for node in nodes:
                if isinstance(node, (ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)):
                    out.setdefault(node.name, []).append(mod)
    return out


def test_each_concept_has_one_definition() -> None:
    defs = _definitions()
    assert {name: defs.get(name, []) for name in ONE_DEFINITION} == {
        name: [mod] for name, mod in ONE_DEFINITION.items()}


def test_every_timeout_error_is_a_timeout_error() -> None:
    """An error that means "no answer in time" can be caught as the standard library's
    ``TimeoutError`` (as ``asyncio.timeout`` raises it), whichever package raised it."""
    timeouts = []
    for name in _modules():
        for obj in vars(importlib.import_module(name)).values():
            if (isinstance(obj, type) and issubclass(obj, Exception) and obj.__module__ == name
                    and "Timeout" in obj.__name__ and not obj.__name__.startswith("_")):
                timeouts.append(obj)
    assert timeouts and [t.__qualname__ for t in timeouts if not issubclass(t, TimeoutError)] == []


def test_one_type_check_for_the_daemons_config_and_the_drivers_settings() -> None:
    """A TOML ``true`` is no baud rate and ``"4800"`` no number, for the daemon's config and
    for a driver's own settings alike (both call ``drivers.shared.settings``)."""
    from typing import Literal

    from drivers.errors import DriverConfigError
    from drivers.session import PortConfig
    from drivers.shared.settings import coerce
    from onboard.common.config import load_config
    from onboard.common.errors import ConfigError

    assert coerce(int, True) == (False, True) and coerce(float, 3) == (True, 3.0)
    assert coerce(float | None, None) == (True, None) and coerce(tuple[int, ...], [1, 2]) == (True, (1, 2))
    assert coerce(Literal["rtl", "hold"], "sink")[0] is False
    for bad in (True, "4800"):
        with pytest.raises(DriverConfigError, match="port baudrate: expected int"):
            PortConfig(url="/dev/x", baudrate=bad)  # type: ignore[arg-type]
        with pytest.raises(ConfigError, match="sensors.depth.baud = .*expected an integer"):
            load_config(None, environ={}, use_default_path=False, values={"sensors.depth.baud": bad})
