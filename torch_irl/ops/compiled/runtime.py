"""The compiled backend's runtime: the Numba guard, the thread setting and array views.

Numba is a dependency, but the package imports and runs without it (the torch reference
then serves every op): :data:`numba` is the module, or None where it cannot be imported.
A kernel writes into zero-copy NumPy views of CPU tensors (:func:`as_numpy`) and takes its
scalars in the arrays' dtype (:func:`scalar_type`), so that a float32 table is summed in
float32.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch

numba: Any
try:  # pragma: no cover - exercised by whichever branch the environment has
    import numba
except ImportError:  # pragma: no cover
    numba = None

__all__ = [
    "SERIAL_MAX_ENTRIES",
    "as_numpy",
    "available",
    "chunk_size",
    "numba",
    "scalar_type",
    "serial",
    "set_threads",
]

#: A call over fewer entries than this runs on one thread: starting and joining a parallel
#: region costs more than the work (docs/performance.md, "One thread below 2¹⁵ entries").
SERIAL_MAX_ENTRIES = 1 << 15


def available() -> bool:
    """Whether Numba is installed, so that the compiled kernels can run at all."""
    return numba is not None


def chunk_size(n_states: int) -> int:
    """States per parallel chunk: up to 4096 (amortising the scheduling), and small enough
    that a few thousand states still make 32 chunks to share among the threads."""
    return int(min(4096, max(64, 2 ** int(math.log2(max(1, n_states // 32))))))


def serial(entries: int) -> bool:
    """Whether a call over ``entries`` entries runs on one thread: below
    :data:`SERIAL_MAX_ENTRIES`."""
    return entries < SERIAL_MAX_ENTRIES


def set_threads(entries: int) -> None:
    """Numba's thread count for a call over ``entries`` entries: one where :func:`serial`,
    else torch's (so that ``torch.set_num_threads`` governs both), at most Numba's own
    limit."""
    assert numba is not None
    if serial(entries):
        numba.set_num_threads(1)
        return
    numba.set_num_threads(max(1, min(torch.get_num_threads(), numba.config.NUMBA_NUM_THREADS)))


def as_numpy(t: torch.Tensor) -> np.ndarray:
    """A NumPy view of a CPU tensor (a contiguous copy if it is not contiguous)."""
    return t.detach().contiguous().numpy()


def scalar_type(dtype: torch.dtype) -> Any:
    """The NumPy scalar type of a float dtype (kernel arguments must match the arrays')."""
    return np.float32 if dtype == torch.float32 else np.float64
