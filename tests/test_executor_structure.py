"""The executor changes its state only by carrying out the state machine's decisions.

A scan of the source (``ast``) of ``onboard/executor/``: the state is assigned in one
method, ``_set_state``, whose argument is a machine ``Decision``; decisions are made
only in ``machine.py``; and the package stays small enough to read (files under 600
lines, functions of at most 80).
"""

from __future__ import annotations

import ast
from pathlib import Path

PKG = Path(__file__).resolve().parents[1] / "onboard" / "executor"
FILES = sorted(PKG.glob("*.py"))


def _trees() -> list[tuple[Path, ast.Module]]:
    return [(f, ast.parse(f.read_text(encoding="utf-8"), str(f))) for f in FILES]


def _functions(tree: ast.Module) -> list[ast.FunctionDef | ast.AsyncFunctionDef]:
    return [n for n in ast.walk(tree) if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef))]


def _enclosing(tree: ast.Module, node: ast.AST) -> str:
    """The innermost function around ``node`` (ast.walk goes outer to inner)."""
    inner = "<module>"
    for fn in _functions(tree):
        if fn.lineno <= getattr(node, "lineno", -1) <= (fn.end_lineno or 0):
            inner = fn.name
    return inner


def test_the_state_is_set_only_by_set_state_from_a_decision() -> None:
    setters = []
    for f, tree in _trees():
        for fn in _functions(tree):
            if fn.name == "_set_state":
                setters.append(f.name)
                ann = fn.args.args[1].annotation
                assert isinstance(ann, ast.Name) and ann.id == "Decision", f"{f.name}: _set_state(d: Decision)"
        for node in ast.walk(tree):
            targets: list[ast.expr] = []
            if isinstance(node, ast.Assign):
                targets = list(node.targets)
            elif isinstance(node, (ast.AugAssign, ast.AnnAssign)):
                targets = [node.target]
            for t in targets:
                for el in ast.walk(t):
                    if isinstance(el, ast.Attribute) and el.attr == "state":
                        where = _enclosing(tree, node)
                        initial = where == "__init__" and isinstance(node, ast.Assign) and \
                            ast.unparse(node.value) == "ExecState.IDLE"
                        assert where == "_set_state" or initial, (
                            f"{f.name}:{node.lineno}: {ast.unparse(node)} outside _set_state")
    assert setters == ["core.py"], setters


def test_decisions_are_made_only_by_the_machine() -> None:
    for f, tree in _trees():
        if f.name == "machine.py":
            continue
        for node in ast.walk(tree):
            if isinstance(node, ast.Call):
                name = ast.unparse(node.func)
                assert name not in ("Decision", "machine.Decision", "replace", "dataclasses.replace"), (
                    f"{f.name}:{node.lineno}: {ast.unparse(node)}: only machine.py decides")


def test_set_state_is_given_decisions_not_states() -> None:
    for f, tree in _trees():
        for node in ast.walk(tree):
            if isinstance(node, ast.Call) and ast.unparse(node.func).endswith("_set_state"):
                assert len(node.args) == 1 and not node.keywords, ast.unparse(node)
                arg = ast.unparse(node.args[0])
                assert "ExecState" not in arg, f"{f.name}:{node.lineno}: {ast.unparse(node)}"


def test_the_executor_is_small_enough_to_read() -> None:
    for f, tree in _trees():
        n = len(f.read_text(encoding="utf-8").splitlines())
        assert n < 600, f"{f.name}: {n} lines"
        for fn in _functions(tree):
            size = (fn.end_lineno or fn.lineno) - fn.lineno + 1
            assert size <= 80, f"{f.name}:{fn.lineno}: {fn.name} has {size} lines"
