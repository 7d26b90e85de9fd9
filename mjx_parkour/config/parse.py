"""Parsing of config values: command-line strings and JSON values to a field's declared type.

Used by ``mjx_parkour.config.configlib`` for overrides (``key=value``, ``text=True``) and for JSON
configs (``text=False``). :func:`convert` raises :class:`BadValue` when a value does not fit the
type; the caller turns it into a ``ConfigError`` naming the key, with :func:`type_name` for the
expected type.
"""

from __future__ import annotations

import ast
import dataclasses
import enum
import os
import types
import typing
from collections.abc import Callable, Sequence
from typing import Any

_NONE_WORDS = ("none", "null")
_TRUE_WORDS = ("true", "1")
_FALSE_WORDS = ("false", "0")


class BadValue(Exception):
    """A value does not parse as (or is not of) the declared type; callers say where."""


def convert(  # noqa: C901
    tp: Any,
    value: Any,
    text: bool,
    path: str = "",
    from_json: Callable[[type, Any, str], Any] | None = None,
) -> Any:
    """Converts a command-line string (``text``) or a JSON value to the declared type ``tp``.

    A JSON value of a dataclass type is built by ``from_json(tp, value, path)``, the caller's
    builder of nested configs (configlib's), which converts each field back through here.

    Raises:
        BadValue: the value does not parse as ``tp``.
    """
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if tp is Any or tp is object:
        if text:
            return _parse_untyped(value)
        return tuple(value) if isinstance(value, list) else value
    is_none = value.lower() in _NONE_WORDS if text else value is None
    if tp is type(None):
        if is_none:
            return None
        raise BadValue
    if origin is typing.Union or origin is types.UnionType:
        if type(None) in args and is_none:
            return None
        # str last, so "3" for `int | str` is the int 3.
        for member in sorted((a for a in args if a is not type(None)), key=lambda a: a is str):
            try:
                return convert(member, value, text, path, from_json)
            except BadValue:
                continue
        raise BadValue
    if origin is typing.Literal:
        for choice in args:
            try:
                if convert(type(choice), value, text) == choice:
                    return choice
            except BadValue:
                continue
        raise BadValue
    if isinstance(tp, type) and dataclasses.is_dataclass(tp) and not text:
        if from_json is None:
            raise TypeError(
                f"{path or 'value'}: converting to dataclass {tp.__name__} needs from_json"
            )
        return from_json(tp, value, path)
    if origin in (tuple, list, Sequence) or tp in (tuple, list):
        return _convert_sequence(tp, value, text, path, from_json)
    if tp in (bool, int, float):
        if text:
            return _parse_number(tp, value)
        if isinstance(value, bool) == (tp is bool) and isinstance(value, int | float):
            if tp is int and not isinstance(value, int):
                raise BadValue
            return tp(value)
        raise BadValue
    if tp is str or (isinstance(tp, type) and issubclass(tp, os.PathLike)):
        if not isinstance(value, str):
            raise BadValue
        value = _unquote(value) if text else value
        return value if tp is str else tp(value)
    if isinstance(tp, type) and issubclass(tp, enum.Enum):
        for member in tp:
            if value in (member.name, member.value) or (text and value == str(member.value)):
                return member
        raise BadValue
    if text:
        raise BadValue
    return value


def _convert_sequence(
    tp: Any, value: Any, text: bool, path: str, from_json: Callable | None
) -> tuple | list:
    origin, args = typing.get_origin(tp) or tp, typing.get_args(tp)
    items, items_text = _sequence_items(value) if text else (value, False)
    if not isinstance(items, list | tuple):
        raise BadValue
    fixed = origin is tuple and bool(args) and args[-1] is not Ellipsis
    if fixed and len(args) != len(items):
        raise BadValue
    elem_types = list(args) if fixed else [args[0] if args else Any] * len(items)
    out = [
        convert(et, x, items_text, f"{path}[{i}]", from_json)
        for i, (et, x) in enumerate(zip(elem_types, items, strict=True))
    ]
    return out if origin is list else tuple(out)


def _sequence_items(text: str) -> tuple[list[Any], bool]:
    """Items of "(512,256)", "512,256", "[8]", "(8,)", "()" or "8"; True if they are still text."""
    body = text.strip()
    try:
        parsed = ast.literal_eval(body or "()")
    except (ValueError, SyntaxError):
        pass
    else:
        return (list(parsed), False) if isinstance(parsed, tuple | list) else ([parsed], False)
    # Bare words such as (relu,elu) or (true,false): split on commas, items parsed as text.
    if len(body) >= 2 and (body[0], body[-1]) in (("(", ")"), ("[", "]")):
        body = body[1:-1]
    items = [item.strip() for item in body.split(",")]
    if items[-1] == "":
        items.pop()
    if "" in items:
        raise BadValue
    return items, True


def _parse_number(tp: type, text: str) -> bool | int | float:
    lowered = text.lower()
    if tp is bool:
        if lowered in _TRUE_WORDS + _FALSE_WORDS:
            return lowered in _TRUE_WORDS
        raise BadValue
    try:
        return tp(text)
    except ValueError:
        pass
    # Integral values in scientific notation are ints, e.g. total_env_steps=3e8.
    try:
        value = float(text)
    except ValueError:
        raise BadValue from None
    if tp is not int or "e" not in lowered or not value.is_integer():
        raise BadValue
    return int(value)


def _unquote(text: str) -> str:
    if len(text) >= 2 and text[0] == text[-1] and text[0] in "'\"":
        return text[1:-1]
    return text


def _parse_untyped(text: str) -> Any:
    try:
        return ast.literal_eval(text)
    except (ValueError, SyntaxError):
        return text


def type_name(tp: Any) -> str:
    """A readable name of a type annotation for error messages, e.g. ``int | None``."""
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if tp is type(None):
        return "None"
    if origin is typing.Literal:
        return "one of " + ", ".join(repr(a) for a in args)
    if origin is typing.Union or origin is types.UnionType:
        return " | ".join(type_name(a) for a in args)
    if origin is not None:
        inner = ", ".join("..." if a is Ellipsis else type_name(a) for a in args)
        return f"{getattr(origin, '__name__', str(origin))}[{inner}]"
    return getattr(tp, "__name__", str(tp))
