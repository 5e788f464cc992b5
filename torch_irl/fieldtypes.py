"""The one checker of type annotations, and errors that carry the key they are about.

:func:`check_value` checks a value against an annotation in two modes: ``parse=True`` for
values read from a file (:mod:`torch_irl.config`: every annotation a config may use, lists
read as tuples, YAML's ``1e-3`` string read as a number), and ``parse=False`` for a
dataclass built in Python (``MaxEntConfig(max_steps=2.5)``), through
:func:`check_field_types`, called first in its ``__post_init__``: an ``int`` field refuses
2.5 (which a loop would round), a ``float`` field refuses ``"1e-3"`` or ``True``, a ``bool``
field refuses 1 (scalars, optional scalars and tuples of them; other annotations are the
dataclass's own to check).

A problem with one field is a :class:`FieldError`: its ``key`` is the field (or a path below
it, ``hidden_sizes[1]``) and its ``reason`` the rest, so that the config reader prefixes the
section's path (``reward.hidden_sizes[1]: expected an integer``) without reading the message.

Error messages echo the offending value through :func:`short_repr`, which bounds what it
writes: a value read from a file can be arbitrarily large (a YAML alias nested in aliases
expands a 1 KB file to millions of nodes), and an error message is one line for a person.
"""

from __future__ import annotations

import dataclasses
import difflib
import types
import typing
from collections.abc import Iterator, Mapping, Sequence
from typing import Any, Literal

import torch

__all__ = [
    "REPR_LIMIT",
    "FieldError",
    "FieldTypeError",
    "check_choice",
    "check_field_types",
    "check_value",
    "require",
    "short_repr",
    "short_text",
    "type_hints",
]

#: The most characters of a value that an error message echoes.
REPR_LIMIT = 200


_HINTS: dict[Any, dict[str, Any]] = {}


def type_hints(declaration: Any) -> dict[str, Any]:
    """``typing.get_type_hints(declaration)``, once per class or function (the config
    checks ask for the same ones hundreds of times a sweep; do not modify the dict)."""
    hints = _HINTS.get(declaration)
    if hints is None:
        hints = _HINTS[declaration] = typing.get_type_hints(declaration)
    return hints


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


class FieldError(ValueError):
    """A value that a field (``key``) refuses, and why (``reason``).

    ``str(err)`` is the sentence ``"{key} {reason}"`` (``lr must be positive, got -1``).

    Attributes:
        key: the field's name, or a path below it (``hidden_sizes[1]``, ``lr``).
        reason: what is wrong, without the key (``must be positive, got -1``).
    """

    def __init__(self, key: str, reason: str) -> None:
        super().__init__(key, reason)
        self.key, self.reason = key, reason

    def __str__(self) -> str:
        return f"{self.key} {self.reason}"


class FieldTypeError(FieldError, TypeError):
    """A value of the wrong type for its field (also a ``TypeError``)."""


def require(ok: bool, key: str, reason: str) -> None:
    """Raise ``FieldError(key, reason)`` unless ``ok`` (a dataclass's range checks).

    Raises:
        FieldError: ``ok`` is false.
    """
    if not ok:
        raise FieldError(key, reason)


def check_choice(value: Any, choices: Sequence[Any], key: str) -> Any:
    """``value`` if it is one of ``choices``.

    Raises:
        FieldError: another value, listing the choices and the closest one.
    """
    if value in choices:
        return value
    listed = ", ".join(repr(c) for c in choices)
    text = value if isinstance(value, str) else short_repr(value)
    close = difflib.get_close_matches(short_text(text), [str(c) for c in choices], n=1)
    hint = f" (did you mean {close[0]!r}?)" if close else ""
    raise FieldError(key, f"{short_repr(value)} is not one of {listed}{hint}")


def _type_name(annotation: Any) -> str:
    text = getattr(annotation, "__name__", None) if not typing.get_args(annotation) else None
    return text or str(annotation).replace("typing.", "").replace("collections.abc.", "")


def _annotation_text(annotation: Any) -> str:
    text = str(annotation).replace("typing.", "").replace("<class '", "")
    return text.replace("'>", "")


#: How a parse-mode error names what a scalar annotation expects.
_EXPECTED = {bool: "true or false", int: "an integer", float: "a number", str: "a string"}


def _is_scalar(value: Any, annotation: Any) -> bool:
    if annotation is bool:
        return isinstance(value, bool)
    if annotation is float:
        return isinstance(value, int | float) and not isinstance(value, bool)
    if annotation is int:
        return isinstance(value, int) and not isinstance(value, bool)
    return isinstance(value, str)


def _mismatch(value: Any, annotation: Any, key: str, parse: bool) -> FieldTypeError:
    if not parse:
        return FieldTypeError(
            key, f"must be {_annotation_text(annotation)}, got {short_repr(value)}"
        )
    what = _EXPECTED.get(annotation) or _type_name(annotation)
    return FieldTypeError(key, f"expected {what}, got {short_repr(value)}")


def check_value(value: Any, annotation: Any, key: str, *, parse: bool = False) -> Any:
    """Check ``value`` against a type annotation; return it (read from a file: converted).

    With ``parse`` (a value read from YAML) every annotation a config uses is checked:
    ``bool``, ``int``, ``float`` (a string such as ``1e-3`` read as a number, an integer as
    a float), ``str``, unions, ``Literal``, ``torch.Tensor`` (from nested lists, float64),
    lists and tuples (fixed or variadic; read as tuples for a ``tuple``), mappings and
    ``Any``. Without it (a value set in Python) only scalars, unions of them and variadic
    tuples of them are checked and nothing is converted; other annotations pass.

    Raises:
        FieldTypeError: a value of another type (``key`` the field, or ``key[i]`` an item
            of a list read from a file).
        FieldError: a value outside a ``Literal``'s choices, or an annotation that a file's
            values cannot be checked against.
    """
    origin, args = typing.get_origin(annotation), typing.get_args(annotation)
    if annotation is Any:
        return value
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        for option in (a for a in args if a is not type(None)):
            try:
                return check_value(value, option, key, parse=parse)
            except FieldError:
                continue
        raise _mismatch(value, annotation, key, parse)
    if annotation is type(None):
        if value is None:
            return None
        raise _mismatch(value, annotation, key, parse)
    if annotation in _EXPECTED:
        if parse and annotation is float and isinstance(value, str):
            try:  # YAML 1.1 reads 1e-3 (no dot) as a string
                return float(value)
            except ValueError:
                pass
        if not _is_scalar(value, annotation):
            raise _mismatch(value, annotation, key, parse)
        return float(value) if parse and annotation is float else value
    if not parse:
        if origin is tuple and args and args[-1] is Ellipsis:
            if not isinstance(value, tuple):
                raise _mismatch(value, annotation, key, parse)
            for item in value:
                try:
                    check_value(item, args[0], key)
                except FieldError:
                    raise _mismatch(value, annotation, key, parse) from None
        return value
    if origin is Literal:
        return check_choice(value, args, key)
    if annotation is torch.Tensor:
        try:
            return torch.tensor(value, dtype=torch.float64)
        except (TypeError, ValueError) as err:
            raise FieldTypeError(
                key, f"expected a nested list of numbers, got {short_repr(value)}"
            ) from err
    if origin in (list, tuple, Sequence) or annotation in (list, tuple):
        if not isinstance(value, list | tuple):
            raise FieldTypeError(key, f"expected a list, got {short_repr(value)}")
        if origin is tuple and args and args[-1] is not Ellipsis:
            if len(value) != len(args):
                raise FieldTypeError(key, f"expected {len(args)} items, got {len(value)}")
            return tuple(
                check_value(v, a, f"{key}[{i}]", parse=True)
                for i, (v, a) in enumerate(zip(value, args, strict=True))
            )
        item = args[0] if args else Any
        items = [check_value(v, item, f"{key}[{i}]", parse=True) for i, v in enumerate(value)]
        return tuple(items) if origin is tuple else items
    if origin in (dict, Mapping) or annotation is dict:
        if not isinstance(value, dict):
            raise FieldTypeError(key, f"expected a mapping, got {short_repr(value)}")
        return dict(value)
    raise FieldError(key, f"cannot check values of type {_type_name(annotation)}")


def check_field_types(instance: Any) -> None:
    """Check every bool, int, float, str (optional, or a tuple of them) field's value.

    Raises:
        FieldTypeError: a value of another type, naming the field, the type and the value
            (a ``TypeError``).
    """
    hints = type_hints(type(instance))
    for f in dataclasses.fields(instance):
        check_value(getattr(instance, f.name), hints[f.name], f.name)
