"""The run directory's guarantees (docs/quickstart.md#run-directories).

- **Unique**: a default directory is created with an exclusive ``mkdir``; a name already
  taken (two runs started in the same second) gets a suffix ``-2``, ``-3``, ...
- **Locked**: a run or a resume holds an exclusive lock (``flock`` on ``DIR/.lock``, which
  holds the owner's PID) for its lifetime; a second run into a locked directory is refused,
  naming that PID. The operating system releases the lock when its process dies, so a killed
  run leaves no stale lock.
- **Read back safely**: ``checkpoint.pt`` is loaded with ``torch.load(weights_only=True)``
  (tensors and plain data only, never code), and its config must equal ``config.yaml``.
"""

from __future__ import annotations

import fcntl
import itertools
import os
from collections.abc import Mapping
from pathlib import Path
from types import TracebackType
from typing import IO, Any

import torch

from torch_irl.config import ConfigError

__all__ = [
    "LOCK_NAME",
    "RunDirectoryError",
    "RunLock",
    "config_differences",
    "create_unique",
    "is_empty",
    "load_checkpoint",
]

#: The lock file inside a run directory.
LOCK_NAME = ".lock"


class RunDirectoryError(ConfigError):
    """The run directory cannot be used as asked (in use, not empty, unreadable, edited)."""


def create_unique(base: Path) -> Path:
    """Create ``base``, or ``base-2``, ``base-3``, ... : the first that does not exist yet.

    Raises:
        RunDirectoryError: the parent cannot be created or written.
    """
    try:
        base.parent.mkdir(parents=True, exist_ok=True)
        for i in itertools.count(1):
            path = base if i == 1 else base.with_name(f"{base.name}-{i}")
            try:
                path.mkdir()
            except FileExistsError:
                continue
            return path
    except OSError as err:
        raise RunDirectoryError(f"cannot create a run directory in {base.parent}: {err}") from None
    raise AssertionError("unreachable")  # pragma: no cover


def is_empty(run_dir: Path) -> bool:
    """Whether ``run_dir`` holds nothing but (at most) its lock file."""
    return all(p.name == LOCK_NAME for p in run_dir.iterdir())


class RunLock:
    """An exclusive, non-blocking lock on a run directory, as a context manager (a sweep
    directory too: ``what`` and ``instead`` word the refusal).

    Raises (on entry):
        RunDirectoryError: another process holds the lock (its PID is named), or the
            directory is not a writable directory.
    """

    def __init__(
        self, run_dir: Path, *, what: str = "run directory", instead: str = "another --run-dir"
    ) -> None:
        self.run_dir, self.what, self.instead = run_dir, what, instead
        self._file: IO[str] | None = None

    def __enter__(self) -> RunLock:
        path = self.run_dir / LOCK_NAME
        if not self.run_dir.is_dir():
            raise RunDirectoryError(f"{self.what} {self.run_dir} is not a directory")
        try:
            f = open(path, "a+", encoding="utf-8")
        except OSError as err:
            raise RunDirectoryError(f"cannot lock {self.run_dir}: {err}") from None
        try:
            fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            f.seek(0)
            holder = f.read().strip() or "unknown"
            f.close()
            raise RunDirectoryError(
                f"{self.what} {self.run_dir} is in use by process {holder}; wait for it to "
                f"finish or choose {self.instead}"
            ) from None
        f.seek(0)
        f.truncate()
        f.write(f"{os.getpid()}\n")
        f.flush()
        self._file = f
        return self

    def __exit__(
        self,
        kind: type[BaseException] | None,
        error: BaseException | None,
        trace: TracebackType | None,
    ) -> None:
        # The file stays: unlinking it could let two later runs lock two different files.
        if self._file is not None:
            fcntl.flock(self._file.fileno(), fcntl.LOCK_UN)
            self._file.close()
            self._file = None


def load_checkpoint(path: Path, *, version: int) -> dict[str, Any]:
    """Read ``checkpoint.pt`` safely: tensors and plain data only.

    Raises:
        RunDirectoryError: the file is truncated, empty, not a checkpoint, from another
            version, or holds anything but tensors and plain data (which could run code).
    """
    try:
        state = torch.load(path, weights_only=True, map_location="cpu")
    except Exception as err:  # torch raises several types for unreadable files
        first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        raise RunDirectoryError(f"{path}: not a readable checkpoint ({first})") from None
    if not isinstance(state, dict) or not {"version", "config", "trainer"} <= state.keys():
        raise RunDirectoryError(f"{path}: not a torch_irl checkpoint")
    if state["version"] != version:
        raise RunDirectoryError(
            f"{path}: checkpoint version {state['version']!r}, this torch_irl reads {version}"
        )
    return state


def _flat(data: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in data.items():
        if isinstance(v, Mapping):
            out.update(_flat(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def config_differences(saved: Mapping[str, Any], current: Mapping[str, Any]) -> list[str]:
    """``key: saved → current`` for every key whose value differs between two resolved
    configs (a key missing on one side shows as ``<absent>``)."""
    a, b = _flat(saved), _flat(current)
    return [
        f"{key}: {a.get(key, '<absent>')!r} → {b.get(key, '<absent>')!r}"
        for key in sorted(a.keys() | b.keys())
        if a.get(key, "<absent>") != b.get(key, "<absent>")
    ]
