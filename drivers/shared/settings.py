"""Typed settings: whether a value (from TOML, JSON or the environment) fits a field's type.

The one check behind the daemon's configuration (``onboard.common.config``) and the
drivers' own settings (``drivers.session.PortConfig``, ``drivers.depth.DepthConfig``).
Standard library only, and here because ``drivers`` may import nothing from
``onboard``. Ranges and choices stay with each setting (they are its meaning);
this is only the type.
"""

from __future__ import annotations

import dataclasses
import types
import typing
from typing import Any, Literal


def coerce(tp: Any, value: Any) -> tuple[bool, Any]:
    """Whether ``value`` is of type ``tp``, and the value as the field holds it.

    ints are accepted for floats (and become floats), lists for tuples; ``bool`` is
    not an ``int`` here (TOML's ``true`` is no baud rate). Types this does not know
    are accepted as they are.
    """
    origin = typing.get_origin(tp)
    if origin is Literal:
        return value in typing.get_args(tp), value
    if origin is types.UnionType or origin is typing.Union:
        for arg in typing.get_args(tp):
            if arg is type(None):
                if value is None:
                    return True, None
                continue
            ok, typed = coerce(arg, value)
            if ok:
                return True, typed
        return False, value
    if origin is tuple:
        if not isinstance(value, list | tuple):
            return False, value
        args = typing.get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis or len(args) == 1:
            inner = [args[0]] * len(value)
        elif len(args) == len(value):
            inner = list(args)
        else:
            return False, value
        out = []
        for t, item in zip(inner, value, strict=True):
            ok, item = coerce(t, item)
            if not ok:
                return False, value
            out.append(item)
        return True, tuple(out)
    if tp is bool:
        return isinstance(value, bool), value
    if tp is int:
        return isinstance(value, int) and not isinstance(value, bool), value
    if tp is float:
        ok = isinstance(value, int | float) and not isinstance(value, bool)
        return ok, float(value) if ok else value
    if tp is str:
        return isinstance(value, str), value
    return True, value


def type_name(tp: Any) -> str:
    """``tp`` in words, for an error message ("an integer", "one of 'rtl', 'hold'")."""
    origin = typing.get_origin(tp)
    if origin is Literal:
        return "one of " + ", ".join(repr(a) for a in typing.get_args(tp))
    if origin is tuple:
        return f"a list of {type_name(typing.get_args(tp)[0])}"
    if origin is types.UnionType or origin is typing.Union:
        return " or ".join("nothing" if a is type(None) else type_name(a) for a in typing.get_args(tp))
    return {str: "a string", int: "an integer", float: "a number", bool: "true or false"}.get(
        tp, str(tp))


def wrong_types(obj: Any) -> list[tuple[str, str, Any]]:
    """The fields of dataclass instance ``obj`` whose value is not of the field's type:
    ``(name, the type as written, value)``."""
    hints = typing.get_type_hints(type(obj))
    out = []
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        if not coerce(hints[f.name], value)[0]:
            out.append((f.name, str(f.type), value))
    return out
