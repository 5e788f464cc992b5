"""Atomic file writes: a temporary file in the same folder, then a rename.

A reader (or a resumed run) sees either the old file or the new one, never a torn write.
The rename replaces the directory entry itself: a ``path`` that is a symbolic link is
replaced by the new file, and what the link pointed to is left as it was. A process killed
mid-write leaves its temporary file, ``.<name>.<8 characters>.tmp``, which
:func:`remove_temporaries` finds by that pattern.
"""

from __future__ import annotations

import os
import re
import stat
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any

import numpy as np
import torch

__all__ = [
    "atomic_torch_save",
    "atomic_write",
    "atomic_write_text",
    "is_temporary",
    "read_npz",
    "remove_temporaries",
]

#: The temporary files of :func:`atomic_write`: ``mkstemp``'s prefix ``.<name>.``, its 8
#: random characters, then ``.tmp``.
_TEMPORARY = re.compile(r"\..+\.[a-z0-9_]{8}\.tmp")


def atomic_write(path: str | os.PathLike[str], write: Callable[[IO[bytes]], Any]) -> None:
    """Call ``write(f)`` on a temporary binary file beside ``path``, then rename it over it.

    The rename replaces ``path`` itself: if it is a symbolic link, the link is replaced and
    its target is not written.

    Raises:
        OSError: the write failed (a full disk: the error names ``path``); the temporary
            file is removed.
    """
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    # The name _TEMPORARY matches; mkstemp creates it exclusively (O_EXCL follows no link).
    fd, tmp = tempfile.mkstemp(dir=target.parent, prefix=f".{target.name}.", suffix=".tmp")
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes 0600; give the file the usual permissions
    try:
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, target)
    except BaseException as err:
        Path(tmp).unlink(missing_ok=True)
        if isinstance(err, OSError) and err.filename is None and err.errno is not None:
            raise OSError(err.errno, err.strerror, str(target)) from err  # a full disk: where
        raise


def is_temporary(name: str) -> bool:
    """Whether a file name is one of :func:`atomic_write`'s temporary files."""
    return _TEMPORARY.fullmatch(name) is not None


def remove_temporaries(folder: str | os.PathLike[str]) -> list[Path]:
    """Delete the temporary files that killed atomic writes left in ``folder``.

    Only names matching the temporary-file pattern, and only files or links (a link is
    removed itself, never what it points to); call it only while no other process writes
    there (a run directory's lock).

    Returns:
        The paths removed.
    """
    removed = []
    for entry in os.scandir(folder):
        if is_temporary(entry.name) and not stat.S_ISDIR(entry.stat(follow_symlinks=False).st_mode):
            Path(entry.path).unlink(missing_ok=True)
            removed.append(Path(entry.path))
    return removed


def atomic_write_text(path: str | os.PathLike[str], text: str) -> None:
    """Write UTF-8 text atomically."""
    atomic_write(path, lambda f: f.write(text.encode("utf-8")))


def atomic_torch_save(path: str | os.PathLike[str], obj: object) -> None:
    """``torch.save`` atomically."""
    atomic_write(path, lambda f: torch.save(obj, f))


def read_npz(path: str | os.PathLike[str], what: str) -> dict[str, np.ndarray]:
    """All arrays of an ``.npz`` file (no pickles).

    Raises:
        FileNotFoundError: ``no <what> file <path>``.
        ValueError: the file is not a readable ``.npz``, named in the message.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no {what} file {path}")
    try:
        with np.load(path, allow_pickle=False) as data:
            return {k: data[k] for k in data.files}
    except Exception as err:
        raise ValueError(f"{path}: not a readable .npz file ({err})") from err
