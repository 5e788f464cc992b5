"""The YAML reader of configs and sweep files bounds what a small file can make it build, and
error messages bound the values they echo: an alias bomb, a recursive alias, deep nesting,
huge values. The node count is checked against a count by hand of a document built here."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from torch_irl.config import (
    MAX_YAML_DEPTH,
    MAX_YAML_NODES,
    ConfigError,
    apply_overrides,
    load_config,
    parse_config,
    parse_yaml,
)
from torch_irl.fieldtypes import REPR_LIMIT, short_repr

ROOT = Path(__file__).resolve().parents[1]


def _bomb(levels: int = 8, width: int = 9) -> str:
    """``levels`` anchors, each a list of ``width`` aliases of the one before: width^levels
    nodes once expanded, from under 1 KB of text."""
    lines = ["seed:", "  - &a0 [" + ", ".join(["x"] * width) + "]"]
    for i in range(1, levels):
        lines.append(f"  - &a{i} [" + ", ".join([f"*a{i - 1}"] * width) + "]")
    return "\n".join(lines) + "\n"


def test_an_alias_bomb_is_refused_in_one_short_line(tmp_path):
    path = tmp_path / "bomb.yaml"
    path.write_text(_bomb())
    assert path.stat().st_size < 1024
    with pytest.raises(ConfigError) as info:
        load_config(path)
    message = str(info.value)
    assert message.startswith(f"{path}: the YAML expands to more than 100,000 nodes")
    assert len(message) < 300 and "\n" not in message


def _shared_list(items: int, aliases: int) -> str:
    """``x`` a list of ``items`` scalars, ``y`` a list of ``aliases`` aliases of it."""
    return "x: &a [" + ", ".join(["1"] * items) + "]\ny: [" + ", ".join(["*a"] * aliases) + "]\n"


def _count(items: int, aliases: int) -> int:
    # By hand: the root mapping, its two keys, x's list and items, y's list, and every
    # alias of x counted as the list it repeats.
    return 1 + 2 + (1 + items) + 1 + aliases * (1 + items)


def test_the_limit_counts_every_alias_at_the_size_of_what_it_repeats():
    items, aliases = 11, 8332
    assert _count(items, aliases) == MAX_YAML_NODES == 100_000
    data = parse_yaml(_shared_list(items, aliases))  # exactly the limit: read
    assert len(data["y"]) == aliases and all(v == [1] * items for v in data["y"])
    with pytest.raises(ValueError, match=r"expands to more than 100,000 nodes"):
        parse_yaml(_shared_list(items, aliases + 1))  # 12 nodes more


def test_a_recursive_alias_is_refused():
    with pytest.raises(ValueError, match=r"repeats a node inside itself"):
        parse_yaml("seed: &a [1, *a]\n")
    # PyYAML itself builds a list that contains itself.
    loop = yaml.safe_load("seed: &a [1, *a]\n")["seed"]
    assert loop[1] is loop


@pytest.mark.parametrize("depth", [MAX_YAML_DEPTH, MAX_YAML_DEPTH + 1, 450, 5000])
def test_nesting_is_bounded(tmp_path, depth):
    path = tmp_path / "deep.yaml"
    path.write_text("seed: " + "[" * depth + "]" * depth + "\n")
    levels = depth + 1  # the root mapping is a level
    with pytest.raises(ConfigError) as info:
        load_config(path)
    message = str(info.value)
    if levels <= MAX_YAML_DEPTH:
        assert "seed: expected an integer" in message
    else:
        assert "nests" in message and f"{MAX_YAML_DEPTH}" in message
    assert len(message) < 400


def test_sweep_files_are_read_with_the_same_bounds(tmp_path):
    from torch_irl.sweep import SweepError, load_sweep

    path = tmp_path / "sweep.yaml"
    path.write_text(f"base: {ROOT / 'configs' / 'gridworld_maxent.yaml'}\n" + _bomb())
    with pytest.raises(SweepError, match=r"sweep\.yaml: the YAML expands to more than"):
        load_sweep(path)


def test_set_values_are_read_with_the_same_bounds():
    with pytest.raises(ConfigError, match=r"--set seed: the YAML nests"):
        apply_overrides({}, ["seed=" + "[" * 200 + "]" * 200])


@pytest.mark.parametrize(
    "data",
    [
        {"seed": list(range(100_000))},
        {"name": "x/" * 500_000},
        {"trainer": {"optimizer": "a" * 1_000_000}},
        {"trainer": {"planner": "b" * 1_000_000}},
        {"k" * 1_000_000: 1},
        {"world": {"kind": "gridworld", "size": {"a": "c" * 1_000_000}}},
    ],
)
def test_errors_echo_at_most_a_bounded_part_of_a_value(data):
    with pytest.raises(ConfigError) as info:
        parse_config(data)
    message = str(info.value)
    assert len(message) < 3 * REPR_LIMIT + 200, message[:500]


@pytest.mark.parametrize(
    "value",
    [1, -2.5e-7, "text", None, True, [1, [2, (3,)], {"a": None}], (), (1,), {}, {1: "x"}],
)
def test_short_values_are_echoed_exactly_as_repr(value):
    assert short_repr(value) == repr(value)


def test_long_values_are_cut_with_a_mark():
    assert short_repr("x" * 1000) == repr("x" * 1000)[: REPR_LIMIT - 1] + "…"
    assert short_repr(list(range(1000))) == repr(list(range(1000)))[: REPR_LIMIT - 1] + "…"
    cyclic: list = [1]
    cyclic.append(cyclic)
    assert len(short_repr(cyclic)) == REPR_LIMIT


def test_the_cli_prints_one_line_for_an_alias_bomb(tmp_path):
    path = tmp_path / "bomb.yaml"
    path.write_text(_bomb())
    done = subprocess.run(
        [sys.executable, str(ROOT / "train.py"), str(path), "--run-dir", str(tmp_path / "r")],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 2
    assert done.stderr.count("\n") == 1 and "expands to more than" in done.stderr
    assert not (tmp_path / "r").exists()
