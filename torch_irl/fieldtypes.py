"""Config dataclasses check the scalar types they declare, wherever they are built from.

YAML configs are type-checked by :mod:`torch_irl.config`; a dataclass built in Python
(``MaxEntConfig(max_steps=2.5)``) gets the same protection from :func:`check_field_types`,
called first in its ``__post_init__``: an ``int`` field refuses 2.5 (which a loop would
round), a ``float`` field refuses ``"1e-3"`` or ``True``, a ``bool`` field refuses 1.

Error messages echo the offending value through :func:`short_repr`, which bounds what it
writes: a value read from a file can be arbitrarily large (a YAML alias nested in aliases
expands a 1 KB file to millions of nodes), and an error message is one line for a person.
"""

from __future__ import annotations

import dataclasses
import types
import typing
from collections.abc import Iterator
from typing import Any

__all__ = ["REPR_LIMIT", "check_field_types", "short_repr", "short_text"]

#: The most characters of a value that an error message echoes.
REPR_LIMIT = 200


def short_text(text: str, limit: int = REPR_LIMIT) -> str:
    """``text`` cut to ``limit`` characters, ending in ``…`` when cut."""
    return text if len(text) <= limit else text[: limit - 1] + "…"


def _tokens(value: Any, limit: int) -> Iterator[str]:
    """``repr(value)`` in pieces, so that a caller can stop early (large or cyclic values)."""
    if isinstance(value, list | tuple):
        left, right = ("[", "]") if isinstance(value, list) else ("(", ")")
        yield left
        for i, item in enumerate(value):
            yield ", " if i else ""
            yield from _tokens(item, limit)
        yield "," + right if isinstance(value, tuple) and len(value) == 1 else right
    elif isinstance(value, dict):
        yield "{"
        for i, (key, item) in enumerate(value.items()):
            yield ", " if i else ""
            yield from _tokens(key, limit)
            yield ": "
            yield from _tokens(item, limit)
        yield "}"
    elif isinstance(value, str) and len(value) > limit:
        yield repr(value[: limit + 1])
    else:
        yield repr(value)


def short_repr(value: Any, limit: int = REPR_LIMIT) -> str:
    """``repr(value)``, cut to ``limit`` characters (ending in ``…``) without ever building
    the whole of a long one."""
    pieces, length = [], 0
    for piece in _tokens(value, limit):
        pieces.append(piece)
        length += len(piece)
        if length > limit:
            break
    return short_text("".join(pieces), limit)


def _accepts(value: Any, annotation: Any) -> bool | None:
    """Whether ``value`` fits a scalar annotation; None for annotations not checked here."""
    origin, args = typing.get_origin(annotation), typing.get_args(annotation)
    if origin in (typing.Union, types.UnionType):
        verdicts = [_accepts(value, a) for a in args]
        if any(v is None for v in verdicts):
            return None
        return any(verdicts)
    if annotation is type(None):
        return value is None
    if annotation is bool:
        return isinstance(value, bool)
    if annotation is int:
        return isinstance(value, int) and not isinstance(value, bool)
    if annotation is float:
        return isinstance(value, int | float) and not isinstance(value, bool)
    if annotation is str:
        return isinstance(value, str)
    if origin is tuple and args and args[-1] is Ellipsis:
        return isinstance(value, tuple) and all(_accepts(v, args[0]) is not False for v in value)
    return None


def check_field_types(instance: Any) -> None:
    """Check every bool, int, float, str (optional, or a tuple of them) field's value.

    Raises:
        TypeError: a value of another type, naming the field, the type and the value.
    """
    hints = typing.get_type_hints(type(instance))
    for f in dataclasses.fields(instance):
        value = getattr(instance, f.name)
        if _accepts(value, hints[f.name]) is False:
            expected = str(hints[f.name]).replace("typing.", "").replace("<class '", "")
            expected = expected.replace("'>", "")
            raise TypeError(f"{f.name} must be {expected}, got {short_repr(value)}")
