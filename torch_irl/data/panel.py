"""Panel data: behaviour logs with one row per unit and period, as used in dynamic discrete
choice (Rust 1987, "Optimal replacement of GMC bus engines", Econometrica 55(5)).

A panel row says that unit i, in period t, was in state x_it and chose action d_it. Rows are
kept sorted by (unit, time); consecutive periods of one unit form a *segment*, and a gap in a
unit's periods (t, then t + 2) ends one segment and starts the next, so that no transition is
read across missing periods. Within a segment, rows t and t + 1 give one observed transition
(x_t, d_t) → x_{t+1}, the data of the transition estimator in :mod:`torch_irl.data.transitions`.
The file format, column mapping, grids and every error are documented in
``docs/concepts/panel_data.md``.
"""

from __future__ import annotations

import csv
import datetime
import difflib
import io
import math
import os
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import torch

from torch_irl.data.demonstrations import Demonstrations
from torch_irl.files import atomic_write_text

__all__ = ["PARQUET_MISSING", "Panel", "PanelTransitions", "read_panel"]

#: The message when a Parquet file is read without pyarrow.
PARQUET_MISSING = (
    "reading Parquet files needs pyarrow: pip install -e '.[parquet]' (or pip install pyarrow)"
)

_INTEGER = re.compile(r"[+-]?[0-9]+")
_INT64_MAX = int(np.iinfo(np.int64).max)
# A column of integers joined by newlines (the fast path for CSV text; anything else is
# parsed value by value, which names the first bad one).
_INTEGER_LINES = re.compile(r" *[+-]?[0-9]{1,18} *(?:\n *[+-]?[0-9]{1,18} *)*")
_PARQUET_SUFFIXES = (".parquet", ".pq")


class PanelTransitions(NamedTuple):
    """The observed transitions of a panel, one per pair of consecutive rows in a segment.

    Attributes:
        state: (N,) int64 state of the earlier row.
        action: (N,) int64 action chosen there.
        next_state: (N,) int64 state of the next period.
        unit: (N,) int64 the unit (for clustering or a bootstrap over units).
    """

    state: torch.Tensor
    action: torch.Tensor
    next_state: torch.Tensor
    unit: torch.Tensor


def _segments(unit: torch.Tensor, time: torch.Tensor) -> torch.Tensor:
    """(R,) segment index of rows sorted by (unit, time): a new segment at every new unit and
    at every gap in a unit's periods."""
    if unit.numel() == 0:
        return torch.zeros(0, dtype=torch.int64)
    starts = torch.ones_like(unit, dtype=torch.bool)
    starts[1:] = (unit[1:] != unit[:-1]) | (time[1:] != time[:-1] + 1)
    return torch.cumsum(starts.to(torch.int64), 0) - 1


@dataclass(frozen=True, eq=False)
class Panel:
    """A panel of R rows (one per unit and period) from U units in G segments.

    Attributes:
        unit: (R,) int64 dense unit index in [0, U), in order of the units' first appearance.
        time: (R,) int64 period; rows are sorted by (unit, time), each pair at most once.
        state: (R,) int64 state index in [0, n_states).
        action: (R,) int64 action index in [0, n_actions).
        segment: (R,) int64 segment index in [0, G): runs of consecutive periods of a unit.
        line: (R,) int64 where each row came from: its line in a CSV file (the header is line
            1), otherwise its 0-based row position in the source.
        unit_names: the U original unit ids, as strings.
        n_states: S.
        n_actions: A.
        source: the file the panel was read from, or ``<DataFrame>`` / ``<arrays>``.

    Raises:
        TypeError, ValueError: fields that break these invariants (the message names them).
    """

    unit: torch.Tensor
    time: torch.Tensor
    state: torch.Tensor
    action: torch.Tensor
    segment: torch.Tensor
    line: torch.Tensor
    unit_names: tuple[str, ...]
    n_states: int
    n_actions: int
    source: str = "<arrays>"

    def __post_init__(self) -> None:
        names = ("unit", "time", "state", "action", "segment", "line")
        for name in names:
            value = getattr(self, name)
            if not isinstance(value, torch.Tensor):
                raise TypeError(f"{name} must be a torch.Tensor, got {type(value).__name__}")
            if value.dtype != torch.int64 or value.ndim != 1:
                raise TypeError(
                    f"{name} must be a 1-D int64 tensor, got {value.dtype} "
                    f"of shape {tuple(value.shape)}"
                )
        n = self.unit.shape[0]
        for name in names:
            if getattr(self, name).shape[0] != n:
                raise ValueError(f"{name} has {getattr(self, name).shape[0]} rows but unit has {n}")
        for name, size in (("n_states", self.n_states), ("n_actions", self.n_actions)):
            if isinstance(size, bool) or not isinstance(size, int) or size < 1:
                raise ValueError(f"{name} must be an int >= 1, got {size!r}")
        if not all(isinstance(u, str) for u in self.unit_names):
            raise TypeError("unit_names must be strings")
        if len(set(self.unit_names)) != len(self.unit_names):
            raise ValueError("unit_names must be distinct")
        for name, tensor, size in (
            ("unit", self.unit, len(self.unit_names)),
            ("state", self.state, self.n_states),
            ("action", self.action, self.n_actions),
        ):
            bad = (tensor < 0) | (tensor >= size)
            if bool(bad.any()):
                i = int(bad.nonzero()[0])
                raise ValueError(f"row {i}: {name} {int(tensor[i])} is out of range [0, {size})")
        if n and not bool(torch.equal(torch.unique(self.unit), torch.arange(len(self.unit_names)))):
            raise ValueError("every unit of unit_names must have rows")
        later = (self.unit[1:] > self.unit[:-1]) | (
            (self.unit[1:] == self.unit[:-1]) & (self.time[1:] > self.time[:-1])
        )
        if not bool(later.all()):
            i = int((~later).nonzero()[0]) + 1
            raise ValueError(f"row {i}: rows must be sorted by (unit, time), each pair once")
        if not torch.equal(self.segment, _segments(self.unit, self.time)):
            raise ValueError("segment does not number the runs of consecutive periods")

    # ------------------------------------------------------------------- construction
    @classmethod
    def from_arrays(
        cls,
        unit: Sequence[object] | torch.Tensor | np.ndarray,
        time: Sequence[int] | torch.Tensor | np.ndarray,
        state: Sequence[int] | torch.Tensor | np.ndarray,
        action: Sequence[int] | torch.Tensor | np.ndarray,
        *,
        n_states: int,
        n_actions: int,
        min_periods: int = 2,
        source: str = "<arrays>",
    ) -> Panel:
        """A panel from per-row arrays in any order (they are sorted by unit and time).

        Args:
            unit: (R,) unit ids (any values; their string forms name the units).
            time, state, action: (R,) integers.
            n_states, n_actions: S and A.
            min_periods: the fewest rows a unit may have.
            source: the name used in messages (``<arrays>``).

        Raises:
            ValueError: arrays of different lengths, a missing or non-integer value, a state
                or action out of range, a duplicate (unit, time) or a unit with fewer than
                ``min_periods`` rows (each names the row and the array).
        """
        columns: dict[str, Any] = {}
        for name, values in (("unit", unit), ("time", time), ("state", state), ("action", action)):
            columns[name] = values.numpy() if isinstance(values, torch.Tensor) else values
        lengths = {name: len(values) for name, values in columns.items()}
        if len(set(lengths.values())) > 1:
            raise ValueError(f"{source}: the arrays differ in length: {lengths}")
        _, sizes = _state_spec("state", None, n_states)
        return _from_columns(
            _Source(source, "row", None),
            columns,
            np.arange(lengths["unit"], dtype=np.int64),
            unit="unit",
            time="time",
            state=("state",),
            action="action",
            grid=sizes,
            n_actions=n_actions,
            min_periods=min_periods,
        )

    # ------------------------------------------------------------------------ views
    @property
    def n_rows(self) -> int:
        """R, the number of rows."""
        return int(self.unit.shape[0])

    @property
    def n_units(self) -> int:
        """U, the number of units."""
        return len(self.unit_names)

    @property
    def n_segments(self) -> int:
        """G, the number of segments (runs of consecutive periods)."""
        return int(self.segment[-1]) + 1 if self.n_rows else 0

    def __repr__(self) -> str:
        return (
            f"Panel(n_rows={self.n_rows}, n_units={self.n_units}, "
            f"n_segments={self.n_segments}, n_states={self.n_states}, "
            f"n_actions={self.n_actions}, source={self.source!r})"
        )

    def locate(self, row: int) -> str:
        """Where row ``row`` came from, for messages: ``data.csv, line 8`` (CSV) or
        ``<DataFrame>, row 7`` (other sources)."""
        by_row = self.source.startswith("<") or self.source.lower().endswith(_PARQUET_SUFFIXES)
        return f"{self.source}, {'row' if by_row else 'line'} {int(self.line[row])}"

    def choices(self) -> tuple[torch.Tensor, torch.Tensor]:
        """(states, actions) of every row, (R,) each: every observed choice, including the
        last row of each segment."""
        return self.state, self.action

    def _transition_rows(self) -> torch.Tensor:
        """(N,) the rows followed by a row of the same segment."""
        return (self.segment[1:] == self.segment[:-1]).nonzero().squeeze(1)

    def transitions(self) -> PanelTransitions:
        """The observed transitions: (state, action) of a row and the state of the next row,
        for consecutive rows of one segment (N = R − G of them)."""
        rows = self._transition_rows()
        return PanelTransitions(
            self.state[rows], self.action[rows], self.state[rows + 1], self.unit[rows]
        )

    def start_distribution(self, *, dtype: torch.dtype = torch.float64) -> torch.Tensor:
        """(S,) the empirical distribution of the segments' first states.

        Raises:
            ValueError: the panel has no rows.
        """
        if self.n_rows == 0:
            raise ValueError(f"{self.source}: the panel has no rows")
        first = torch.ones(self.n_rows, dtype=torch.bool)
        first[1:] = self.segment[1:] != self.segment[:-1]
        counts = torch.bincount(self.state[first], minlength=self.n_states).to(dtype)
        return counts / counts.sum()

    def to_demonstrations(self) -> Demonstrations:
        """One trajectory per segment: its rows' states, and the actions of all rows but the
        last, whose state becomes the trajectory's final state (its action is not a decision
        of the trajectory; :meth:`choices` still has it). A segment of one row is a
        trajectory of length 0."""
        g = self.n_segments
        size = torch.bincount(self.segment, minlength=g)
        start = torch.cumsum(size, 0) - size
        pos = torch.arange(self.n_rows) - start[self.segment]
        t = int(size.max()) - 1 if g else 0
        states = torch.zeros(g, t + 1, dtype=torch.int64)
        actions = torch.zeros(g, t, dtype=torch.int64)
        states[self.segment, pos] = self.state
        decision = pos < size[self.segment] - 1
        actions[self.segment[decision], pos[decision]] = self.action[decision]
        return Demonstrations(states, actions, size - 1)

    def units(self, index: Sequence[int] | torch.Tensor) -> Panel:
        """The sub-panel of the units at ``index``, in that order (e.g. a bootstrap draw).

        A unit drawn k > 1 times becomes k distinct units; its copies after the first are
        named ``name#2``, ``name#3``, ... so that the names stay distinct.

        Raises:
            ValueError: an index that is not a unit (in [0, U)), or not 1-D.
        """
        idx = torch.as_tensor(index, dtype=torch.int64)
        if idx.ndim != 1:
            raise ValueError(f"index must be 1-D, got shape {tuple(idx.shape)}")
        bad = (idx < 0) | (idx >= self.n_units)
        if bool(bad.any()):
            raise ValueError(
                f"index {int(idx[bad][0])} is not a unit of the panel (in [0, {self.n_units}))"
            )
        counts = torch.bincount(self.unit, minlength=self.n_units)
        starts = torch.cumsum(counts, 0) - counts
        lengths = counts[idx]
        total = int(lengths.sum())
        offset = torch.arange(total) - torch.repeat_interleave(
            torch.cumsum(lengths, 0) - lengths, lengths
        )
        rows = torch.repeat_interleave(starts[idx], lengths) + offset
        unit = torch.repeat_interleave(torch.arange(idx.shape[0]), lengths)
        names: list[str] = []
        taken: set[str] = set()
        seen: dict[int, int] = {}
        for u in idx.tolist():
            seen[u] = seen.get(u, 0) + 1
            name, k = self.unit_names[u], seen[u]
            candidate = name if k == 1 else f"{name}#{k}"
            while candidate in taken:  # an original name already of the form name#k
                k += 1
                candidate = f"{name}#{k}"
            taken.add(candidate)
            names.append(candidate)
        time = self.time[rows]
        return Panel(
            unit=unit,
            time=time,
            state=self.state[rows],
            action=self.action[rows],
            segment=_segments(unit, time),
            line=self.line[rows],
            unit_names=tuple(names),
            n_states=self.n_states,
            n_actions=self.n_actions,
            source=self.source,
        )

    # --------------------------------------------------------------------- files
    def to_csv(
        self,
        path: str | os.PathLike[str],
        *,
        unit: str = "unit",
        time: str = "time",
        state: str = "state",
        action: str = "action",
    ) -> None:
        """Write the panel as CSV (a header, then one row per unit and period, sorted),
        atomically; :func:`read_panel` with the same column names reads it back."""
        buffer = io.StringIO()
        writer = csv.writer(buffer, lineterminator="\n")
        writer.writerow([unit, time, state, action])
        names = self.unit_names
        for u, t, s, a in zip(
            self.unit.tolist(),
            self.time.tolist(),
            self.state.tolist(),
            self.action.tolist(),
            strict=True,
        ):
            writer.writerow([names[u], t, s, a])
        atomic_write_text(path, buffer.getvalue())


# ----------------------------------------------------------------------------- reading
class _Source:
    """How a source and its rows are named in messages."""

    def __init__(self, name: str, row_word: str, header_line: int | None) -> None:
        self.name = name
        self.row_word = row_word
        self.header_line = header_line

    def at(self, line: int, column: str | None = None) -> str:
        place = f"{self.name}, {self.row_word} {line}"
        return place if column is None else f"{place}, column {column!r}"

    def header(self) -> str:
        return self.name if self.header_line is None else f"{self.name}, line {self.header_line}"


class _Bad(Exception):
    """One value that is not what its column needs (the reason; the caller adds where)."""


def _is_missing(value: object) -> bool:
    if value is None:
        return True
    if isinstance(value, float | np.floating):
        return math.isnan(value)
    # pandas' NA and NaT, without importing pandas
    return type(value).__name__ in ("NAType", "NaTType")


def _as_int(value: object) -> int:
    if isinstance(value, np.datetime64 | np.timedelta64 | datetime.date | datetime.timedelta):
        # (a datetime64[ns]'s .item() is an int, its nanoseconds since 1970)
        raise _Bad(
            f"{value} is a date or a duration, not an integer: number the periods "
            "(months since the first, say), so that consecutive periods differ by 1"
        )
    if isinstance(value, np.generic):
        value = value.item()  # NumPy scalars as Python ones (and their plain reprs)
    if isinstance(value, str):
        text = value.strip()
        if not text:
            raise _Bad("missing value")
        if not _INTEGER.fullmatch(text):
            raise _Bad(f"{text!r} is not an integer")
        return int(text)
    if _is_missing(value):
        raise _Bad("missing value")
    if isinstance(value, bool):
        raise _Bad(f"{value!r} is a boolean, not an integer")
    if isinstance(value, int):
        return value
    if isinstance(value, float):
        if math.isfinite(value) and value.is_integer():
            return int(value)
        raise _Bad(f"{float(value)!r} is not an integer")
    raise _Bad(f"{value!r} is not an integer")


def _unit_key(value: object) -> str:
    if isinstance(value, str):
        text = value.strip()
        if not text:
            raise _Bad("missing value")
        return text
    if _is_missing(value):
        raise _Bad("missing value")
    if isinstance(value, float | np.floating) and float(value).is_integer():
        return str(int(value))  # an integer id stored as float (a column with gaps)
    if isinstance(value, np.generic):
        return str(value.item())
    return str(value)


def _unit_column(
    values: Any, lines: np.ndarray, src: _Source, column: str
) -> tuple[np.ndarray, tuple[str, ...]]:
    """(R,) dense unit indices, in order of first appearance, and the units' names."""
    if isinstance(values, np.ndarray) and values.dtype.kind in "iu":
        distinct, first, inverse = np.unique(values, return_index=True, return_inverse=True)
        order = np.argsort(first, kind="stable")
        rank = np.empty_like(order)
        rank[order] = np.arange(order.shape[0])
        return rank[inverse.reshape(-1)], tuple(str(int(x)) for x in distinct[order])
    keys = []
    for i, value in enumerate(values):
        try:
            keys.append(_unit_key(value))
        except _Bad as err:
            raise ValueError(f"{src.at(int(lines[i]), column)}: {err}") from None
    ids: dict[str, int] = {}
    index = np.fromiter((ids.setdefault(k, len(ids)) for k in keys), np.int64, len(keys))
    return index, tuple(ids)


def _int_column(values: Any, lines: np.ndarray, src: _Source, column: str) -> torch.Tensor:
    """(R,) int64 from a column of strings, numbers or a NumPy array."""
    array = values if isinstance(values, np.ndarray) else None
    # The casts below only where every value fits int64 (a cast wraps or saturates silently);
    # other arrays (and dates) go through the checks of each value.
    if array is not None and array.dtype.kind == "i":
        return torch.from_numpy(array.astype(np.int64))
    if (
        array is not None
        and array.dtype.kind == "u"
        and (array.size == 0 or int(array.max()) <= _INT64_MAX)
    ):
        return torch.from_numpy(array.astype(np.int64))
    if array is not None and array.dtype.kind == "f":
        ok = np.isfinite(array) & (array == np.floor(array)) & (np.abs(array) < 2.0**63)
        if bool(ok.all()):
            return torch.from_numpy(array.astype(np.int64))
    if isinstance(values, list) and values and isinstance(values[0], str):
        try:
            if _INTEGER_LINES.fullmatch("\n".join(values)):
                return torch.tensor(list(map(int, values)), dtype=torch.int64)
        except TypeError:  # not all strings
            pass
    out = np.empty(len(values), dtype=np.int64)
    for i, value in enumerate(values):
        try:
            out[i] = _as_int(value)
        except _Bad as err:
            raise ValueError(f"{src.at(int(lines[i]), column)}: {err}") from None
        except OverflowError:
            plain = value.item() if isinstance(value, np.generic) else value
            raise ValueError(
                f"{src.at(int(lines[i]), column)}: {plain!r} is too large (beyond int64)"
            ) from None
    return torch.from_numpy(out)


def _check_range(
    values: torch.Tensor, size: int, lines: np.ndarray, src: _Source, column: str
) -> None:
    bad = (values < 0) | (values >= size)
    if bool(bad.any()):
        i = int(bad.nonzero()[0])
        raise ValueError(
            f"{src.at(int(lines[i]), column)}: {int(values[i])} is out of range [0, {size})"
        )


def _find_column(name: str, available: Sequence[str], src: _Source, role: str) -> None:
    if name in available:
        return
    close = difflib.get_close_matches(name, available, n=1)
    hint = f"; did you mean {close[0]!r}?" if close else ""
    raise ValueError(
        f"{src.header()}: no column {name!r} (the {role} column{hint}); the columns are "
        f"{', '.join(repr(c) for c in available)}"
    )


def _positive_int(name: str, value: object) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer):
        raise TypeError(f"{name} must be an int, got {type(value).__name__}")
    if value < 1:
        raise ValueError(f"{name} must be >= 1, got {value}")
    return int(value)


def _state_spec(
    state: str | Sequence[str], grid: Sequence[int] | None, n_states: int | None
) -> tuple[tuple[str, ...], tuple[int, ...]]:
    """The state columns and their sizes (one column of n_states, or a grid)."""
    columns = (state,) if isinstance(state, str) else tuple(state)
    if not columns or not all(isinstance(c, str) for c in columns):
        raise TypeError(f"state must be a column name or a sequence of them, got {state!r}")
    if grid is None:
        if len(columns) > 1:
            raise ValueError(
                f"state has {len(columns)} columns {columns}; give grid=(sizes) to map them "
                "to one state index"
            )
        if n_states is None:
            raise ValueError("n_states is required (or a grid that gives it)")
        return columns, (_positive_int("n_states", n_states),)
    sizes = tuple(_positive_int("grid size", g) for g in grid)
    if len(sizes) != len(columns):
        raise ValueError(
            f"grid {tuple(grid)} has {len(sizes)} sizes for {len(columns)} state columns {columns}"
        )
    total = math.prod(sizes)
    if n_states is not None and _positive_int("n_states", n_states) != total:
        raise ValueError(f"n_states = {n_states} but the grid {sizes} has {total} states")
    return columns, sizes


def _from_columns(
    src: _Source,
    columns: dict[str, Any],
    lines: np.ndarray,
    *,
    unit: str,
    time: str,
    state: tuple[str, ...],
    action: str,
    grid: tuple[int, ...],
    n_actions: int,
    min_periods: int,
) -> Panel:
    """The panel of named columns (each a sequence of R values), validated and sorted."""
    n_actions = _positive_int("n_actions", n_actions)
    min_periods = _positive_int("min_periods", min_periods)
    n = len(lines)
    if n == 0:
        raise ValueError(f"{src.name}: no rows")
    unit_idx, names = _unit_column(columns[unit], lines, src, unit)
    first_line = lines[np.unique(unit_idx, return_index=True)[1]].tolist()
    units = torch.from_numpy(unit_idx.astype(np.int64))
    times = _int_column(columns[time], lines, src, time)
    index = torch.zeros(n, dtype=torch.int64)
    for column, size in zip(state, grid, strict=True):
        part = _int_column(columns[column], lines, src, column)
        _check_range(part, size, lines, src, column)
        index = index * size + part  # row-major ravel over the grid
    actions = _int_column(columns[action], lines, src, action)
    _check_range(actions, n_actions, lines, src, action)

    order = torch.argsort(times, stable=True)
    order = order[torch.argsort(units[order], stable=True)]
    units, times, index, actions = units[order], times[order], index[order], actions[order]
    row_lines = torch.from_numpy(np.asarray(lines, dtype=np.int64))[order]
    same = (units[1:] == units[:-1]) & (times[1:] == times[:-1])
    if bool(same.any()):
        i = int(same.nonzero()[0]) + 1
        raise ValueError(
            f"{src.at(int(row_lines[i]))}, columns {unit!r}, {time!r}: unit "
            f"{names[int(units[i])]!r} has period {int(times[i])} twice (also at "
            f"{src.row_word} {int(row_lines[i - 1])})"
        )
    counts = torch.bincount(units, minlength=len(names))
    short = counts < min_periods
    if bool(short.any()):
        u = int(short.nonzero()[0])
        raise ValueError(
            f"{src.at(first_line[u], unit)}: unit {names[u]!r} has {int(counts[u])} row(s), "
            f"fewer than min_periods = {min_periods}"
        )
    return Panel(
        unit=units,
        time=times,
        state=index,
        action=actions,
        segment=_segments(units, times),
        line=row_lines,
        unit_names=names,
        n_states=math.prod(grid),
        n_actions=n_actions,
        source=src.name,
    )


def _read_csv(path: Path, delimiter: str) -> tuple[_Source, list[str], dict[str, Any], Any]:
    """A CSV file's header, its columns of strings and each row's line."""
    src = _Source(str(path), "line", 1)
    data = path.read_bytes()
    bom = data.startswith(b"\xef\xbb\xbf")
    try:
        text = data[3 if bom else 0 :].decode("utf-8")
    except UnicodeDecodeError as err:
        offset = err.start + (3 if bom else 0)
        line = data.count(b"\n", 0, offset) + 1
        raise ValueError(
            f"{path}, line {line}: not UTF-8 text (byte {offset} is 0x{data[offset]:02x}); "
            "save the file as UTF-8"
        ) from None
    if not text.strip():
        raise ValueError(f"{path}, line 1: the file is empty (a header and rows are needed)")
    reader = csv.reader(io.StringIO(text, newline=""), delimiter=delimiter)
    rows: list[list[str]] = []
    lines: list[int] = []
    header: list[str] | None = None
    previous = 0
    try:
        for record in reader:
            start, previous = previous + 1, reader.line_num
            if not record or (len(record) == 1 and not record[0].strip()):
                continue  # blank line
            if header is None:
                header = [name.strip() for name in record]
                src = _Source(str(path), "line", start)
                continue
            if len(record) != len(header):
                what = "a truncated row?" if len(record) < len(header) else "an unquoted delimiter?"
                raise ValueError(
                    f"{path}, line {start}: {len(record)} field(s) where the header has "
                    f"{len(header)} ({what})"
                )
            rows.append(record)
            lines.append(start)
    except csv.Error as err:
        raise ValueError(f"{path}, line {reader.line_num}: not valid CSV ({err})") from None
    assert header is not None  # the text is not blank
    if not rows:
        raise ValueError(f"{src.header()}: a header but no rows")
    columns = {
        name: list(values) for name, values in zip(header, zip(*rows, strict=True), strict=True)
    }
    duplicated = sorted({n for n in header if header.count(n) > 1})
    for name in duplicated:
        columns.pop(name)  # an ambiguous column is named in the error if it is asked for
    return src, header, columns, np.asarray(lines, dtype=np.int64)


def _read_parquet(path: Path) -> tuple[_Source, list[str], dict[str, Any], Any]:
    try:
        import pyarrow.parquet as pq
    except ImportError:
        raise ImportError(PARQUET_MISSING) from None
    try:
        table = pq.read_table(path)
    except Exception as err:
        raise ValueError(f"{path}: not a readable Parquet file ({err})") from None
    src = _Source(str(path), "row", None)
    if table.num_rows == 0:
        raise ValueError(f"{path}: the Parquet file has no rows")
    header = [str(c) for c in table.column_names]
    columns: dict[str, Any] = {}
    for name in table.column_names:
        try:
            columns[str(name)] = table.column(name).to_numpy()
        except Exception:  # a type NumPy cannot hold; its Python values are checked one by one
            columns[str(name)] = table.column(name).to_pylist()
    return src, header, columns, np.arange(table.num_rows, dtype=np.int64)


def _read_frame(frame: Any) -> tuple[_Source, list[str], dict[str, Any], Any]:
    src = _Source("<DataFrame>", "row", None)
    names = list(frame.columns)
    header = [str(c) for c in names]
    columns = {str(c): np.asarray(frame[c].to_numpy()) for c in names}
    n = len(frame)
    if n == 0:
        raise ValueError("<DataFrame>: the DataFrame has no rows")
    return src, header, columns, np.arange(n, dtype=np.int64)


def read_panel(
    source: str | os.PathLike[str] | Any,
    *,
    unit: str,
    time: str,
    state: str | Sequence[str],
    action: str,
    n_states: int | None = None,
    n_actions: int,
    grid: Sequence[int] | None = None,
    min_periods: int = 2,
    delimiter: str = ",",
) -> Panel:
    """Read a panel: a CSV or Parquet file, or a DataFrame, with one row per unit and period.

    Args:
        source: a path (``.parquet``/``.pq`` files are read as Parquet, which needs the
            ``parquet`` extra, anything else as CSV with a header row), or a DataFrame
            (anything with ``columns`` whose ``frame[name].to_numpy()`` gives a column, such
            as pandas'; pandas is not imported here).
        unit, time, action: the columns of the unit id (any text), the period (an integer)
            and the action index (an integer in [0, n_actions)).
        state: the state column (an integer in [0, n_states)), or several columns mapped to
            one index through ``grid``.
        n_states: S; optional with a grid (whose product it must equal).
        n_actions: A.
        grid: the sizes of several state columns: column j lies in [0, grid[j]) and the state
            index is their row-major ravel, e.g. (x, y) on grid (90, 3) is 3x + y.
        min_periods: the fewest rows a unit may have (2: at least one transition).
        delimiter: the CSV field separator.

    Returns:
        The :class:`Panel`, rows sorted by (unit, time).

    Raises:
        FileNotFoundError: no such file.
        ImportError: a Parquet file without pyarrow (naming the ``parquet`` extra).
        TypeError: an argument of the wrong type.
        ValueError: one line naming the file, line (CSV) or row and column: an unknown
            column (with the closest name), a missing, non-integer or out-of-range state or
            action, a duplicate (unit, time), a unit with fewer than ``min_periods`` rows, an
            empty file, a header without rows, a row with too few or too many fields, text
            that is not UTF-8 (the byte offset), or a Parquet file that cannot be read.
    """
    columns_of_state, sizes = _state_spec(state, grid, n_states)
    if isinstance(source, str | os.PathLike):
        path = Path(source)
        if not path.is_file():
            raise FileNotFoundError(f"no panel file {path}")
        if path.suffix.lower() in _PARQUET_SUFFIXES:
            src, header, columns, lines = _read_parquet(path)
        else:
            src, header, columns, lines = _read_csv(path, delimiter)
    elif hasattr(source, "columns") and hasattr(source, "__getitem__"):
        src, header, columns, lines = _read_frame(source)
    else:
        raise TypeError(f"source must be a path or a DataFrame, got {type(source).__name__}")
    roles = [("unit", unit), ("time", time), *(("state", c) for c in columns_of_state)]
    for role, name in [*roles, ("action", action)]:
        if not isinstance(name, str):
            raise TypeError(f"the {role} column must be named by a string, got {name!r}")
        _find_column(name, header, src, role)
        if name not in columns:
            raise ValueError(f"{src.header()}: the header has column {name!r} more than once")
    return _from_columns(
        src,
        columns,
        lines,
        unit=unit,
        time=time,
        state=columns_of_state,
        action=action,
        grid=sizes,
        n_actions=n_actions,
        min_periods=min_periods,
    )
