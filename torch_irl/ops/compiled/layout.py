"""The compiled kernels' copy of the transition table, built once per MDP and cached.

Every kernel reads the table through one sparse product (``_gather`` in
``torch_irl.ops.compiled.kernels``) in one of three layouts:

- by rows: the forward table as (S·A, K) int32 successors next to the MDP's own
  probabilities, the transposed one (states by incoming entry) as CSR;
- by blocks (:func:`use_blocks`), for a large table whose successors lie far from their
  states: both tables as entries in blocks of rows sorted by column within a block, each
  with its row within the block as uint16, so that a block reads the values in order instead
  of at random.

The axes of K successors and A actions are passed to the kernels as :func:`axis` gives them:
compiled for the table's K and A (unrolled loops) from :data:`UNROLL_MIN_ENTRIES` entries on.
The measurements behind each threshold are in docs/performance.md ("How a sweep runs").
The cache is keyed by the table (weakly: the copy goes with the table's tensors), so that
MDPs that share a table share its copy.
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from torch_irl.ops.compiled.runtime import as_numpy, chunk_size

if TYPE_CHECKING:
    from torch_irl.mdp import TabularMDP

__all__ = [
    "BLOCKED_MIN_STATES",
    "BLOCK_ROWS",
    "NEAR",
    "UNROLL_MIN_ENTRIES",
    "Layout",
    "axis",
    "fits",
    "layout_of",
    "unrolled",
    "use_blocks",
]

#: Tables of at least this many entries (times the horizon, if finite) get kernels compiled
#: for their K and A (see :func:`axis`).
UNROLL_MIN_ENTRIES = 2**16
#: The blocked layout (see :func:`use_blocks`): for tables of at least this many states, in
#: blocks of at most this many rows (so that a row within its block fits 16 bits), for
#: successors mostly farther than this from their state.
BLOCKED_MIN_STATES = 2**17
BLOCK_ROWS = 2**16
NEAR = 2**14


@dataclass(frozen=True)
class Layout:
    """The table in the kernels' layout (see :func:`layout_of`): the forward table (pairs by
    successor state) and the transposed one (states by incoming entry), as ``_gather``
    takes them."""

    blocked: bool  # by blocks (see use_blocks) or by rows
    chunk: int  # states per parallel chunk (per block where blocked)
    actions: tuple[int, ...] | np.ndarray  # A zeros (see axis)
    forward: tuple[Any, ...]  # (k_axis, next_state, prob, 0) or (ptr, row, next_state, prob)
    incoming_index: tuple[Any, ...]  # (indptr,) or (ptr, row) of the transposed entries
    src_pair: np.ndarray  # (nnz,) int32: s·A + a of each incoming entry
    src_state: np.ndarray  # (nnz,) int32: s
    prob_t: np.ndarray  # (nnz,) P(t | s, a)
    term_ptr: np.ndarray  # (chunks + 1,) int64: terminal states of chunk c are
    term_idx: np.ndarray  # term_idx[term_ptr[c]:term_ptr[c+1]] (int64, sorted)
    terminal: np.ndarray  # (S,) bool
    # The weights π·P of the transposed table for the operator whose token is in
    # weight_owner[0] (allocated on first use).
    weight: np.ndarray = field(default_factory=lambda: np.zeros(0))
    weight_owner: list[Any] = field(default_factory=lambda: [None])

    def incoming(self, col: np.ndarray, w: np.ndarray) -> tuple[Any, ...]:
        """The transposed table with columns ``col`` (source pairs or states) and weights
        ``w``, both in the order of ``src_pair``."""
        return (*self.incoming_index, col, w) + ((0,) if len(self.incoming_index) == 1 else ())


#: The layouts, by the table's successor tensor (weakly: a layout goes with its table), so
#: that MDPs sharing a table (``TabularMDP.replace``) share its layout too. Each entry holds
#: weak references to the probability and terminal tensors it was built from, whether its
#: axes are unrolled (:func:`axis`) and where the table's tensors kept their elements
#: (:func:`_addresses`), which a cached layout must match. (Not keyed by
#: the probabilities: a layout holds views of them, which would keep its key alive.)
#: Keyed by id(), the entry dropped when the tensor goes (tensors compare elementwise, so
#: they cannot key a WeakKeyDictionary).
_CACHE: dict[int, list[tuple[Any, ...]]] = {}


def axis(mdp: TabularMDP, n: int) -> tuple[int, ...] | np.ndarray:
    """An axis of n entries (the K successors of a pair, the A actions of a state) as the
    kernels take it, n zeros: for a table of :data:`UNROLL_MIN_ENTRIES` entries or more a
    tuple, whose length is a constant when Numba compiles, so the loops along the axis are
    unrolled and vectorised; for a smaller table an array, whose length is read at run time,
    so that one compiled kernel serves every size (each size costs a few seconds of
    compilation once). A finite horizon's kernels run all H steps in one call, so its table
    counts H times."""
    return (0,) * n if unrolled(mdp) else np.zeros(n, np.int8)


def unrolled(mdp: TabularMDP) -> bool:
    """Whether :func:`axis` gives the kernels constant-length axes: a table of
    :data:`UNROLL_MIN_ENTRIES` entries or more, a finite horizon's counted H times."""
    return mdp.next_state.numel() * (mdp.horizon or 1) >= UNROLL_MIN_ENTRIES


def use_blocks(mdp: TabularMDP) -> bool:
    """Whether the gathers go by blocks: for a table of many states whose successors lie
    mostly far from their own state (more than half of the entries of 4096 sampled states
    farther than :data:`NEAR` states). Gathered row by row, such a table reads the values at
    random across the whole vector, which misses the per-core caches at every entry; by
    blocks, the entries of 2¹⁶ rows sorted by successor read it in order. A local table (a
    grid world: successors within a row's width) stays by rows, where the gathers hit the
    caches anyway and the blocked scatter would cost more."""
    n_states = mdp.n_states
    if n_states < BLOCKED_MIN_STATES or mdp.n_actions > BLOCK_ROWS:
        return False
    rows = torch.arange(0, n_states, max(1, n_states // 4096))
    live = mdp.prob[rows] > 0
    far = (mdp.next_state[rows] - rows[:, None, None]).abs() > NEAR
    return bool(2 * (far & live).sum() > live.sum())


def _blocks(
    row: torch.Tensor, col: torch.Tensor, rows_per_block: int, n_blocks: int, n_cols: int
) -> tuple[torch.Tensor, np.ndarray, np.ndarray]:
    """The entries (row, col) in ``n_blocks`` blocks of ``rows_per_block`` rows, sorted by
    column within a block: (the order, the block pointers (int64), each entry's row within
    its block (uint16))."""
    block = torch.div(row, rows_per_block, rounding_mode="floor")
    order = torch.argsort(block * n_cols + col, stable=True)
    counts = torch.bincount(block, minlength=n_blocks)
    ptr = torch.zeros(n_blocks + 1, dtype=torch.int64)
    torch.cumsum(counts, 0, out=ptr[1:])
    local = (row - block * rows_per_block)[order]
    return order, as_numpy(ptr), as_numpy(local.to(torch.int32)).astype(np.uint16)


def layout_of(mdp: TabularMDP) -> Layout:
    """The kernels' copy of the table, built on first use and cached for the table's life.

    By rows: the forward table as (S·A, K) int32 successors next to the MDP's own
    probabilities, the transposed one as CSR (the incoming entries of each state, in the
    order of their pairs). By blocks (:func:`use_blocks`): both as entries in blocks of
    rows, sorted by column within a block, with their rows within the block as uint16
    (10 bytes an entry in float32 instead of 8)."""
    constant_axes = unrolled(mdp)  # (every call checks it: no axis built for it)
    key = id(mdp.next_state)
    if key not in _CACHE:
        _CACHE[key] = []
        weakref.finalize(mdp.next_state, _CACHE.pop, key, None)
    entries = _CACHE[key]
    where = _addresses(mdp)
    for entry in entries:
        prob, terminal, unrolled_axes, addresses, cached = entry
        if prob() is mdp.prob and terminal() is mdp.terminal and unrolled_axes == constant_axes:
            if addresses == where:
                return cached
            _drop(entries, entry)  # (a tensor's memory has moved: its views are stale)
            break
    n_states, n_actions, n_succ = mdp.next_state.shape
    n_pairs = n_states * n_actions
    blocked = use_blocks(mdp)
    chunk = max(1, BLOCK_ROWS // n_actions) if blocked else chunk_size(n_states)
    keep = (mdp.prob > 0).reshape(-1)
    flat_next = mdp.next_state.reshape(-1)[keep]
    flat_prob = mdp.prob.reshape(-1)[keep]
    pair = torch.arange(n_pairs, dtype=torch.int64)
    pair = pair[:, None].expand(-1, n_succ).reshape(-1)[keep]
    n_chunks = (n_states + chunk - 1) // chunk
    forward: tuple[Any, ...]
    incoming_index: tuple[Any, ...]
    if blocked:
        order, ptr, row = _blocks(pair, flat_next, chunk * n_actions, n_chunks, n_states)
        forward = (ptr, row, as_numpy(flat_next[order].to(torch.int32)), as_numpy(flat_prob[order]))
        order, ptr, row = _blocks(flat_next, pair, chunk, n_chunks, n_pairs)
        incoming_index = (ptr, row)
    else:
        forward = (
            axis(mdp, n_succ),
            as_numpy(mdp.next_state.to(torch.int32)).reshape(n_pairs, n_succ),
            as_numpy(mdp.prob).reshape(n_pairs, n_succ),
            0,
        )
        order = torch.argsort(flat_next, stable=True)
        indptr = torch.zeros(n_states + 1, dtype=torch.int64)
        torch.cumsum(torch.bincount(flat_next, minlength=n_states), 0, out=indptr[1:])
        incoming_index = (as_numpy(indptr),)
    src_pair = pair[order].to(torch.int32)
    term_idx = mdp.terminal.nonzero().reshape(-1)
    bounds = torch.arange(n_chunks + 1, dtype=torch.int64) * chunk
    table = Layout(
        blocked=blocked,
        chunk=chunk,
        actions=axis(mdp, n_actions),
        forward=forward,
        incoming_index=incoming_index,
        src_pair=as_numpy(src_pair),
        src_state=as_numpy(torch.div(src_pair, n_actions, rounding_mode="floor")),
        prob_t=as_numpy(flat_prob[order]),
        term_ptr=as_numpy(torch.searchsorted(term_idx, bounds)),
        term_idx=as_numpy(term_idx),
        terminal=as_numpy(mdp.terminal),
        weight=np.zeros(0, dtype=as_numpy(mdp.prob).dtype),
    )
    entry = (weakref.ref(mdp.prob), weakref.ref(mdp.terminal), constant_axes, where, table)
    entries.append(entry)
    # A copy of the MDP with tensors of its own but the same successors (``mdp.to(dtype=...)``
    # keeps the int64 ``next_state``) gets an entry of its own: it goes with those tensors.
    weakref.finalize(mdp.prob, _drop, entries, entry)
    weakref.finalize(mdp.terminal, _drop, entries, entry)
    return table


def _addresses(mdp: TabularMDP) -> tuple[int, int, int]:
    """Where the table's tensors keep their elements. A layout holds views of them; a
    tensor whose memory moves (``share_memory_()``, as ``torch.multiprocessing`` does when
    it sends one) keeps its identity but not its address, and the views would read the
    freed memory."""
    return mdp.next_state.data_ptr(), mdp.prob.data_ptr(), mdp.terminal.data_ptr()


def _drop(entries: list[tuple[Any, ...]], entry: tuple[Any, ...]) -> None:
    """Remove ``entry`` from a cache list (a tensor it was built from has gone)."""
    for i, e in enumerate(entries):
        if e is entry:
            del entries[i]
            return


def fits(mdp: TabularMDP) -> bool:
    """Whether int32 indices address the table: fewer than 2³¹ entries (S·A·K, so fewer
    than 2³¹ pairs too)."""
    return mdp.next_state.numel() < 2**31
