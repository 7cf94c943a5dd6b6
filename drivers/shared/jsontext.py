"""JSON text read from a user's file: syntax errors and absurd nesting as bad input naming the file."""

from __future__ import annotations

import json
import re
from collections.abc import Callable
from typing import Any

_TOKENS = re.compile(r'"(?:[^"\\]|\\.)*"|[\[{]|[\]}]')


def json_depth(text: str) -> int:
    """How deeply ``[`` and ``{`` nest in JSON text (outside strings), in one linear pass."""
    depth = deepest = 0
    # Strings first (they may hold brackets and escaped quotes), then brackets.
    for m in _TOKENS.finditer(text):
        tok = m.group()
        if tok in "[{":
            depth += 1
            deepest = max(deepest, depth)
        elif tok in "]}":
            depth -= 1
    return deepest


def load_json(text: str, source: str, error: Callable[[str, str, str], Exception]) -> Any:
    """``json.loads`` with its failures as ``error(source, field, message)``: bad syntax, too deep.

    Python's parser recurses once per level: JSON nested deeper than the interpreter's
    recursion limit (~1,000) is refused with its depth, not a RecursionError traceback.
    """
    try:
        return json.loads(text)
    except json.JSONDecodeError as err:
        raise error(source, f"line {err.lineno}", f"not JSON: {err.msg} (column {err.colno})") from err
    except RecursionError as err:
        raise error(source, "file", f"JSON nested {json_depth(text):,} deep; a plan or map is at "
                    "most a few levels deep") from err
