"""Refuse to allocate what cannot fit: the memory estimate of a big tensor, checked first.

A 31623² gridworld or one-hot features of 2·10⁵ states would otherwise fail minutes later
with an allocator traceback; :func:`check_memory` fails at once, saying how much is needed.
"""

from __future__ import annotations

import os

__all__ = ["TooLarge", "check_memory", "machine_memory"]


class TooLarge(ValueError):
    """A tensor would need more memory than the machine has."""


def machine_memory() -> int:
    """The machine's physical memory in bytes (0 where the system does not say)."""
    try:
        return int(os.sysconf("SC_PAGE_SIZE")) * int(os.sysconf("SC_PHYS_PAGES"))
    except (ValueError, OSError, AttributeError):
        return 0


def _size(n: float) -> str:
    for unit in ("bytes", "KiB", "MiB", "GiB", "TiB", "PiB"):
        if n < 1024 or unit == "PiB":
            return f"{n:.0f} {unit}" if unit == "bytes" else f"{n:.1f} {unit}"
        n /= 1024
    raise AssertionError("unreachable")  # pragma: no cover


def check_memory(n_bytes: float, what: str) -> None:
    """Raise :class:`TooLarge` when ``n_bytes`` exceeds the machine's physical memory.

    Args:
        n_bytes: the estimate.
        what: what needs it, for the message (e.g. ``"one-hot features of 200000 states"``).
    """
    total = machine_memory()
    if total and n_bytes > total:
        raise TooLarge(
            f"{what} would need about {_size(n_bytes)}, more than this machine's "
            f"{_size(total)} of memory"
        )
