"""Panel data: reading CSV, Parquet and DataFrames against rows handled in plain Python,
segments at gaps, grids, sub-panels, the CSV round trip and every bad input's message."""

from __future__ import annotations

import csv
import random
import re
import sys

import numpy as np
import pytest
import torch

from torch_irl import Demonstrations, Panel, read_panel
from torch_irl.data import PARQUET_MISSING

COLUMNS = dict(unit="bus", time="period", state="mileage", action="replace")


def _random_rows(seed: int, n_units: int = 7, n_states: int = 5, n_actions: int = 3):
    """Rows (unit, time, state, action) with gaps, shuffled; every unit has >= 2 rows."""
    rng = random.Random(seed)
    rows = []
    for u in range(n_units):
        times = sorted(rng.sample(range(20), rng.randint(2, 9)))
        rows += [
            (f"u{u * 7 % 11}", t, rng.randrange(n_states), rng.randrange(n_actions)) for t in times
        ]
    rng.shuffle(rows)
    return rows


def _write_csv(path, rows, header=("bus", "period", "mileage", "replace")):
    with open(path, "w", newline="", encoding="utf-8") as f:
        writer = csv.writer(f)
        writer.writerow(header)
        writer.writerows(rows)
    return path


def _oracle(rows):
    """Sorted rows, dense units by first appearance, segments: written with loops."""
    first: dict[str, int] = {}
    for u, *_ in rows:
        first.setdefault(u, len(first))
    ordered = sorted(rows, key=lambda r: (first[r[0]], r[1]))
    segments, g = [], -1
    for i, (u, t, _, _) in enumerate(ordered):
        if i == 0 or u != ordered[i - 1][0] or t != ordered[i - 1][1] + 1:
            g += 1
        segments.append(g)
    return first, ordered, segments


def _check_against_oracle(panel: Panel, rows):
    first, ordered, segments = _oracle(rows)
    assert panel.unit_names == tuple(first)
    assert panel.unit.tolist() == [first[r[0]] for r in ordered]
    assert panel.time.tolist() == [r[1] for r in ordered]
    assert panel.state.tolist() == [r[2] for r in ordered]
    assert panel.action.tolist() == [r[3] for r in ordered]
    assert panel.segment.tolist() == segments
    assert (panel.n_rows, panel.n_units, panel.n_segments) == (
        len(rows),
        len(first),
        segments[-1] + 1,
    )


def test_csv_rows_units_and_segments_match_a_loop(tmp_path):
    rows = _random_rows(0)
    panel = read_panel(_write_csv(tmp_path / "p.csv", rows), **COLUMNS, n_states=5, n_actions=3)
    _check_against_oracle(panel, rows)
    # every row remembers its line: the file's line i + 2 is rows[i]
    for r in range(panel.n_rows):
        u, t, _, _ = rows[int(panel.line[r]) - 2]
        assert (panel.unit_names[int(panel.unit[r])], int(panel.time[r])) == (u, t)
    assert panel.locate(0) == f"{tmp_path / 'p.csv'}, line {int(panel.line[0])}"
    states, actions = panel.choices()
    assert states.tolist() == panel.state.tolist() and actions.tolist() == panel.action.tolist()


def test_transitions_are_consecutive_periods_within_segments(tmp_path):
    rows = _random_rows(1)
    panel = read_panel(_write_csv(tmp_path / "p.csv", rows), **COLUMNS, n_states=5, n_actions=3)
    first, ordered, _ = _oracle(rows)
    by_key = {(u, t): (s, a) for u, t, s, a in ordered}
    expected = []
    for u, t, s, a in ordered:
        if (u, t + 1) in by_key:
            expected.append((s, a, by_key[(u, t + 1)][0], first[u]))
    got = panel.transitions()
    assert list(zip(*(x.tolist() for x in got), strict=True)) == expected
    assert len(expected) == panel.n_rows - panel.n_segments


def test_a_gap_ends_a_segment(tmp_path):
    rows = [
        ("a", 1, 0, 0),
        ("a", 2, 1, 1),
        ("a", 4, 2, 0),
        ("a", 5, 0, 1),
        ("b", 4, 1, 0),
        ("b", 5, 2, 1),
    ]
    panel = read_panel(_write_csv(tmp_path / "g.csv", rows), **COLUMNS, n_states=3, n_actions=2)
    assert panel.segment.tolist() == [0, 0, 1, 1, 2, 2]
    s, a, s2, u = panel.transitions()
    assert (s.tolist(), a.tolist(), s2.tolist(), u.tolist()) == (
        [0, 2, 1],
        [0, 0, 0],
        [1, 0, 2],
        [0, 0, 1],
    )
    torch.testing.assert_close(
        panel.start_distribution(), torch.tensor([1 / 3, 1 / 3, 1 / 3], dtype=torch.float64)
    )


def test_to_demonstrations_one_trajectory_per_segment(tmp_path):
    rows = _random_rows(2)
    panel = read_panel(_write_csv(tmp_path / "p.csv", rows), **COLUMNS, n_states=5, n_actions=3)
    _, ordered, segments = _oracle(rows)
    states: list[list[int]] = [[] for _ in range(segments[-1] + 1)]
    actions: list[list[int]] = [[] for _ in range(segments[-1] + 1)]
    for (_, _, s, a), g in zip(ordered, segments, strict=True):
        states[g].append(s)
        actions[g].append(a)
    expected = Demonstrations.from_lists(states, [a[:-1] for a in actions])  # last: final state
    demos = panel.to_demonstrations()
    assert torch.equal(demos.lengths, expected.lengths)
    assert torch.equal(demos.states, expected.states)
    assert torch.equal(demos.actions, expected.actions)


def test_grid_states_are_a_row_major_ravel(tmp_path):
    path = tmp_path / "grid.csv"
    path.write_text(
        "id,t,mileage_bin,region,d\nx,0,0,2,0\nx,1,3,0,1\ny,0,89,1,0\ny,1,45,2,1\n",
        encoding="utf-8",
    )
    grid_columns = dict(unit="id", time="t", state=("mileage_bin", "region"), action="d")
    panel = read_panel(path, **grid_columns, grid=(90, 3), n_actions=2)
    assert panel.n_states == 270
    assert panel.state.tolist() == [0 * 3 + 2, 3 * 3 + 0, 89 * 3 + 1, 45 * 3 + 2]
    with pytest.raises(ValueError, match="n_states = 100 but the grid"):
        read_panel(path, **grid_columns, grid=(90, 3), n_states=100, n_actions=2)
    with pytest.raises(ValueError, match="give grid"):
        read_panel(path, **grid_columns, n_states=270, n_actions=2)
    with pytest.raises(ValueError, match=r"line 2, column 'region': 2 is out of range \[0, 1\)"):
        read_panel(path, **grid_columns, grid=(90, 1), n_actions=2)


def test_csv_round_trip_keeps_every_field(tmp_path):
    quoted = 'name, with "quotes"'
    rows = [*_random_rows(3), (quoted, 0, 1, 2), (quoted, 1, 4, 0)]
    panel = read_panel(_write_csv(tmp_path / "p.csv", rows), **COLUMNS, n_states=5, n_actions=3)
    assert quoted in panel.unit_names
    out = tmp_path / "sub" / "out.csv"
    panel.to_csv(out, unit="bus", time="period", state="mileage", action="replace")
    back = read_panel(out, **COLUMNS, n_states=5, n_actions=3)
    for field in ("unit", "time", "state", "action", "segment"):
        assert torch.equal(getattr(back, field), getattr(panel, field)), field
    assert back.unit_names == panel.unit_names
    assert [p.name for p in out.parent.iterdir()] == ["out.csv"]  # no temporary file left


def test_parquet_round_trip(tmp_path):
    import pyarrow as pa
    import pyarrow.parquet as pq

    rows = _random_rows(4)
    table = pa.table(
        {
            name: [r[j] for r in rows]
            for j, name in enumerate(("bus", "period", "mileage", "replace"))
        }
    )
    pq.write_table(table, tmp_path / "p.parquet")
    panel = read_panel(tmp_path / "p.parquet", **COLUMNS, n_states=5, n_actions=3)
    _check_against_oracle(panel, rows)
    assert panel.locate(0).startswith(f"{tmp_path / 'p.parquet'}, row ")
    # a null in an integer column is named by its row
    values = [r[2] for r in rows]
    values[3] = None
    pq.write_table(table.set_column(2, "mileage", pa.array(values)), tmp_path / "n.parquet")
    with pytest.raises(ValueError, match=r"n\.parquet, row 3, column 'mileage': missing value"):
        read_panel(tmp_path / "n.parquet", **COLUMNS, n_states=5, n_actions=3)


def test_corrupt_parquet_file(tmp_path):
    path = tmp_path / "bad.parquet"
    path.write_bytes(b"PAR1 this is not a parquet file")
    with pytest.raises(ValueError, match=r"bad\.parquet: not a readable Parquet file") as err:
        read_panel(path, **COLUMNS, n_states=5, n_actions=3)
    assert "\n" not in str(err.value)


def test_parquet_without_pyarrow_names_the_extra(tmp_path, monkeypatch):
    path = tmp_path / "p.parquet"
    path.write_bytes(b"")
    monkeypatch.setitem(sys.modules, "pyarrow", None)
    monkeypatch.setitem(sys.modules, "pyarrow.parquet", None)
    with pytest.raises(ImportError) as err:
        read_panel(path, **COLUMNS, n_states=5, n_actions=3)
    assert str(err.value) == PARQUET_MISSING and "[parquet]" in PARQUET_MISSING


def test_dataframe_input(tmp_path):
    import pandas as pd

    rows = _random_rows(5)
    frame = pd.DataFrame(rows, columns=["bus", "period", "mileage", "replace"])
    panel = read_panel(frame, **COLUMNS, n_states=5, n_actions=3)
    _check_against_oracle(panel, rows)
    _, ordered, _ = _oracle(rows)
    assert panel.source == "<DataFrame>"
    assert [rows[i] for i in panel.line.tolist()] == ordered  # line: the row's position
    frame["replace"] = frame["replace"].astype(float)
    frame.loc[4, "replace"] = 2.5
    with pytest.raises(
        ValueError, match=r"<DataFrame>, row 4, column 'replace': 2.5 is not an integer"
    ):
        read_panel(frame, **COLUMNS, n_states=5, n_actions=3)
    frame.loc[4, "replace"] = float("nan")
    with pytest.raises(ValueError, match=r"row 4, column 'replace': missing value"):
        read_panel(frame, **COLUMNS, n_states=5, n_actions=3)


def test_periods_beyond_int64_and_dates_are_refused_not_cast():
    # A cast wrapped 2**63 + 5 to a negative period and saturated 1e30 (the rows then came
    # out in another order); datetime64[ns] periods were read as nanoseconds since 1970, so
    # that consecutive months were 2.6e15 apart and every row a segment of its own.
    import pandas as pd

    names = {"unit": "id", "time": "t", "state": "s", "action": "a"}

    def frame(periods):
        return pd.DataFrame({"id": ["a", "a"], "t": periods, "s": [0, 1], "a": [0, 1]})

    for periods, said in (
        ([1.0, 1e30], "row 1, column 't': 1e+30 is too large"),
        (np.array([1, 2**63 + 5], dtype=np.uint64), "row 1, column 't': 9223372036854775813 is"),
        (pd.date_range("2020-01-01", periods=2, freq="MS").astype("datetime64[ns]"), "a date"),
        (pd.date_range("2020-01-01", periods=2, freq="MS").astype("datetime64[us]"), "a date"),
    ):
        with pytest.raises(ValueError, match=re.escape(said)):
            read_panel(frame(periods), **names, n_states=2, n_actions=2)
    fits = read_panel(
        frame(np.array([7, 2**63 - 1], dtype=np.uint64)), **names, n_states=2, n_actions=2
    )
    assert fits.time.tolist() == [7, 2**63 - 1] and fits.state.tolist() == [0, 1]


def test_units_gives_a_bootstrap_sub_panel(tmp_path):
    rows = _random_rows(6)
    panel = read_panel(_write_csv(tmp_path / "p.csv", rows), **COLUMNS, n_states=5, n_actions=3)
    first, ordered, _ = _oracle(rows)
    names = list(first)
    draw = [3, 0, 3, 5, 3]
    sub = panel.units(draw)
    expected = [r for u in draw for r in ordered if r[0] == names[u]]
    assert sub.n_units == 5
    assert sub.unit_names == (names[3], names[0], f"{names[3]}#2", names[5], f"{names[3]}#3")
    assert sub.state.tolist() == [r[2] for r in expected]
    assert sub.time.tolist() == [r[1] for r in expected]
    assert sub.unit.tolist() == [j for j, u in enumerate(draw) for r in ordered if r[0] == names[u]]
    # copies are distinct units: their transitions are counted once per copy, never across
    assert sub.transitions().state.shape[0] == sum(
        panel.units([u]).transitions().state.shape[0] for u in draw
    )
    with pytest.raises(ValueError, match="index 7 is not a unit"):
        panel.units([7])


def test_from_arrays_sorts_and_validates():
    panel = Panel.from_arrays(
        [10, 20, 10, 20, 10],
        torch.tensor([2, 1, 1, 2, 3]),
        [0, 1, 2, 0, 1],
        [1, 0, 0, 1, 1],
        n_states=3,
        n_actions=2,
    )
    assert panel.unit_names == ("10", "20")
    assert panel.time.tolist() == [1, 2, 3, 1, 2]
    assert panel.state.tolist() == [2, 0, 1, 1, 0]
    assert panel.line.tolist() == [2, 0, 4, 1, 3]
    with pytest.raises(
        ValueError, match=r"<arrays>, row 1, column 'state': 3 is out of range \[0, 3\)"
    ):
        Panel.from_arrays([0, 0], [0, 1], [0, 3], [0, 0], n_states=3, n_actions=2)
    with pytest.raises(ValueError, match="differ in length"):
        Panel.from_arrays([0, 0], [0, 1], [0], [0, 0], n_states=3, n_actions=2)
    with pytest.raises(ValueError, match="<arrays>, row 0, column 'action': False is a boolean"):
        Panel.from_arrays(
            [0, 0], [0, 1], [0, 1], torch.tensor([False, True]), n_states=3, n_actions=2
        )
    with pytest.raises(ValueError, match="rows must be sorted"):
        Panel(
            unit=torch.tensor([0, 0]),
            time=torch.tensor([1, 0]),
            state=torch.tensor([0, 0]),
            action=torch.tensor([0, 0]),
            segment=torch.tensor([0, 1]),
            line=torch.tensor([0, 1]),
            unit_names=("a",),
            n_states=1,
            n_actions=1,
        )


HEADER = "bus,period,mileage,replace\n"

BAD_CSV = [
    # (file content, expected message fragment, line, column)
    (HEADER + "a,1,0,0\na,2,,1\n", "missing value", 3, "mileage"),
    (HEADER + "a,1,0,0\na,2,3.5,1\n", "'3.5' is not an integer", 3, "mileage"),
    (HEADER + "a,1,0,0\na,2,abc,1\n", "'abc' is not an integer", 3, "mileage"),
    (HEADER + "a,1,0,0\na,2,5,1\n", "5 is out of range [0, 5)", 3, "mileage"),
    (HEADER + "a,1,0,-1\na,2,1,1\n", "-1 is out of range [0, 3)", 2, "replace"),
    (HEADER + "a,1,0,0\na,2,1, \n", "missing value", 3, "replace"),
    (HEADER + "a,1,0,0\na,x,1,1\n", "'x' is not an integer", 3, "period"),
    (HEADER + "a,1,0,0\n,2,1,1\n", "missing value", 3, "bus"),
    (
        HEADER + "a,1,0,0\nb,1,1,1\na,1,2,1\nb,2,0,0\n",
        "unit 'a' has period 1 twice (also at line 2)",
        4,
        "bus', 'period",
    ),
    (
        HEADER + "a,1,0,0\nb,1,1,1\na,2,2,1\n",
        "unit 'b' has 1 row(s), fewer than min_periods = 2",
        3,
        "bus",
    ),
    (HEADER + "a,1,0,0\na,2,1\n", "3 field(s) where the header has 4 (a truncated row?)", 3, None),
    (HEADER + "a,1,0,0,7\na,2,1,1\n", "5 field(s) where the header has 4", 2, None),
    ("", "the file is empty", 1, None),
    ("\n\n", "the file is empty", 1, None),
    (HEADER, "a header but no rows", 1, None),
    (
        "bus,period,milage,replace\na,1,0,0\n",
        "no column 'mileage' (the state column; did you mean 'milage'?)",
        1,
        None,
    ),
]


@pytest.mark.parametrize(
    ("text", "message", "line", "column"), BAD_CSV, ids=[m for _, m, _, _ in BAD_CSV]
)
def test_bad_csv_gives_one_line_naming_file_line_and_column(tmp_path, text, message, line, column):
    path = tmp_path / "panel.csv"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(ValueError) as err:
        read_panel(path, **COLUMNS, n_states=5, n_actions=3)
    msg = str(err.value)
    assert "\n" not in msg
    assert msg.startswith(f"{path}, line {line}"), msg
    assert message in msg, msg
    if column is not None:
        assert f"column '{column}'" in msg or f"columns '{column}'" in msg, msg


def test_not_utf8_names_the_byte_and_line(tmp_path):
    path = tmp_path / "latin1.csv"
    data = (HEADER + "a,1,0,0\n").encode() + "é,2,1,1\n".encode("latin-1")
    path.write_bytes(data)
    with pytest.raises(ValueError) as err:
        read_panel(path, **COLUMNS, n_states=5, n_actions=3)
    offset = data.index(b"\xe9")
    assert str(err.value) == (
        f"{path}, line 3: not UTF-8 text (byte {offset} is 0xe9); save the file as UTF-8"
    )


def test_byte_order_mark_blank_lines_and_delimiter(tmp_path):
    path = tmp_path / "p.csv"
    path.write_bytes(b"\xef\xbb\xbfbus;period;mileage;replace\r\n\r\na;1;0;0\r\na;2;1;1\r\n\r\n")
    panel = read_panel(path, **COLUMNS, n_states=5, n_actions=3, delimiter=";")
    assert panel.state.tolist() == [0, 1] and panel.line.tolist() == [3, 4]


def test_arguments_are_checked(tmp_path):
    path = _write_csv(tmp_path / "p.csv", _random_rows(7))
    with pytest.raises(FileNotFoundError, match="no panel file"):
        read_panel(tmp_path / "missing.csv", **COLUMNS, n_states=5, n_actions=3)
    with pytest.raises(ValueError, match="n_states is required"):
        read_panel(path, **COLUMNS, n_actions=3)
    with pytest.raises(ValueError, match="min_periods must be >= 1"):
        read_panel(path, **COLUMNS, n_states=5, n_actions=3, min_periods=0)
    with pytest.raises(TypeError, match="source must be a path or a DataFrame"):
        read_panel(42, **COLUMNS, n_states=5, n_actions=3)
    panel = read_panel(path, **COLUMNS, n_states=5, n_actions=3, min_periods=1)
    assert panel.n_rows == len(_random_rows(7))
    twice = tmp_path / "twice.csv"
    twice.write_text("bus,period,mileage,mileage,replace\na,1,0,0,0\na,2,1,1,1\n", encoding="utf-8")
    with pytest.raises(
        ValueError, match=r"twice\.csv, line 1: the header has column 'mileage' more"
    ):
        read_panel(twice, **COLUMNS, n_states=5, n_actions=3)
