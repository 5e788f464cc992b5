"""The sweep file: a base config, a grid (and zipped lists) of ``--set`` overrides, seeds.

Every trial is checked by the same strict config checks as a single run before anything
runs: one bad value fails the whole sweep with the trial and the key named.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from torch_irl.config import (
    ConfigError,
    ExperimentConfig,
    apply_overrides,
    config_to_dict,
    is_plain_name,
    parse_config,
    read_yaml,
)
from torch_irl.fieldtypes import short_repr, short_text

__all__ = [
    "MAX_TRIALS",
    "SWEEP_KEYS",
    "FigureSpec",
    "SweepError",
    "SweepSpec",
    "Trial",
    "load_sweep",
    "sweep_reference",
    "trial_name",
    "trials_hash",
]

#: The most trials a sweep file may hold (grid sizes × zipped rows × seeds), counted before
#: any is expanded: a grid of a few long lists multiplies to millions.
MAX_TRIALS = 10_000


class SweepError(ValueError):
    """A problem with a sweep file or one of its trials, with the file and key named."""


#: The keys of a sweep file and what each holds.
SWEEP_KEYS = {
    "name": "the sweep's name: its directory under the runs root, a plain name "
    "([A-Za-z0-9._-], not `.` or `..`; default: the file's stem)",
    "base": "the base config file, relative to the sweep file",
    "grid": "override key → list of values (config values, not mappings: a key, not a "
    "section); every combination is a trial (the key `base` sweeps over config files); at "
    f"most {MAX_TRIALS:,} trials in all",
    "zip": "override key → list of values, all of one length, varied together (one value "
    "of each per trial), combined with the grid",
    "seeds": "the number of seeds (0, 1, …, n − 1) or a list of seeds; each grid point runs "
    "once per seed",
    "set": "overrides applied to every trial, as --set takes them (`key=value`)",
    "figure": "`metric` (default eval/evd) drawn against `x` (default the first grid key), "
    "one line per value of the other keys; `log_x` for a log axis. A metric that no finished "
    "trial has draws nothing and is warned about, with the metrics that exist",
}
_FIGURE_KEYS = ("metric", "x", "log_x")


def sweep_reference() -> str:
    """The sweep file's keys as a Markdown table (docs/sweeps.md holds it; a test checks)."""
    rows = "\n".join(f"| `{k}` | {v} |" for k, v in SWEEP_KEYS.items())
    return "| key | meaning |\n|---|---|\n" + rows


@dataclass(frozen=True)
class FigureSpec:
    """The sweep's figure: ``metric`` against the swept key ``x``."""

    metric: str = "eval/evd"
    x: str | None = None
    log_x: bool = False


@dataclass(frozen=True)
class Trial:
    """One run of a sweep.

    Attributes:
        name: its directory name, from its overrides and seed.
        point: the grid point, override key → value (``base`` included when swept).
        seed: its seed.
        config: the checked config of the run.
    """

    name: str
    point: dict[str, Any]
    seed: int
    config: ExperimentConfig = field(repr=False)


@dataclass(frozen=True)
class SweepSpec:
    """A checked sweep file (see :data:`SWEEP_KEYS`)."""

    name: str
    base: str
    grid: dict[str, list[Any]]
    zipped: dict[str, list[Any]]
    seeds: tuple[int, ...]
    fixed: tuple[str, ...]
    figure: FigureSpec
    source: str

    @property
    def keys(self) -> list[str]:
        """The swept keys, grid first."""
        return [*self.grid, *self.zipped]

    def points(self) -> list[dict[str, Any]]:
        """Every grid point: the grid's product, each combined with every zipped row."""
        grid = [dict(zip(self.grid, values, strict=True)) for values in _product(self.grid)]
        n_rows = len(next(iter(self.zipped.values()))) if self.zipped else 1
        rows = [{k: v[i] for k, v in self.zipped.items()} for i in range(n_rows)]
        return [{**g, **z} for g in grid for z in rows]

    def trials(self) -> list[Trial]:
        """Every trial, checked.

        Raises:
            SweepError: a trial's config is invalid (the trial and key are named), or two
                trials would share a directory name.
        """
        out: list[Trial] = []
        here = Path(self.source).parent
        read: dict[str, dict[str, Any]] = {}  # each base file read once (load_config, by parts)
        for point in self.points():
            base = str(here / point["base"]) if "base" in point else self.base
            overrides = [f"{k}={json.dumps(v)}" for k, v in point.items() if k != "base"]
            for seed in self.seeds:
                name = trial_name(point, seed)
                try:
                    if base not in read:
                        read[base] = read_yaml(base)
                    data = apply_overrides(read[base], [*self.fixed, *overrides, f"seed={seed}"])
                    config = parse_config(data, source=base)
                except ConfigError as err:
                    raise SweepError(f"{self.source}: trial {name}: {err}") from None
                out.append(Trial(name, dict(point), seed, config))
        names = [t.name for t in out]
        if len(set(names)) != len(names):
            dup = next(n for n in names if names.count(n) > 1)
            raise SweepError(
                f"{self.source}: two trials are named {dup!r}; their values differ "
                "only in characters a directory name cannot hold"
            )
        return out


def _product(grid: Mapping[str, list[Any]]) -> list[tuple[Any, ...]]:
    return list(itertools.product(*grid.values())) if grid else [()]


def trial_name(point: Mapping[str, Any], seed: int) -> str:
    """``key=value__…__seed=k`` with characters outside [A-Za-z0-9._=-] made ``_``."""

    def text(value: Any) -> str:
        raw = Path(value).stem if isinstance(value, str) and value.endswith(".yaml") else value
        return json.dumps(raw) if not isinstance(raw, str) else raw

    parts = [f"{k}={text(v)}" for k, v in point.items()] + [f"seed={seed}"]
    return re.sub(r"[^A-Za-z0-9._=-]+", "_", "__".join(parts)).strip("_")


def trials_hash(trials: Sequence[Trial]) -> str:
    """A SHA-256 of what the trials run: their names, grid points, seeds and resolved configs
    (so an edit of the sweep file's grid, zip, seeds or set, or of its base config, changes
    it; the figure does not)."""
    content = [
        {"name": t.name, "point": t.point, "seed": t.seed, "config": config_to_dict(t.config)}
        for t in trials
    ]
    text = json.dumps(content, sort_keys=True, default=str)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def _values(data: Any, where: str) -> dict[str, list[Any]]:
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise SweepError(f"{where}: expected a mapping of override keys to lists of values")
    out: dict[str, list[Any]] = {}
    for key, values in data.items():
        if not isinstance(values, list):
            raise SweepError(f"{where}.{key}: expected a list of values, got {short_repr(values)}")
        if not values:
            raise SweepError(f"{where}.{key}: the list of values is empty")
        section = next((v for v in values if isinstance(v, dict)), None)
        if section is not None:
            # A column of the tables holds one value; a mapping is a section of keys.
            raise SweepError(
                f"{where}.{key}: {short_repr(section)} is a mapping: a swept key names one "
                f"config key, not a section; sweep the keys inside it ({key}.KEY), or whole "
                "config files with the key base"
            )
        out[str(key)] = values
    return out


def _seeds(value: Any, where: str) -> tuple[int, ...]:
    if isinstance(value, bool):
        raise SweepError(
            f"{where}: expected a number of seeds or a list of seeds, got {short_repr(value)}"
        )
    if isinstance(value, int):
        if value < 1:
            raise SweepError(f"{where}: the number of seeds must be >= 1, got {value}")
        if value > MAX_TRIALS:
            raise SweepError(
                f"{where}: {value:,} seeds, more than the {MAX_TRIALS:,} trials a sweep may hold"
            )
        return tuple(range(value))
    if (
        isinstance(value, list)
        and value
        and all(isinstance(s, int) and not isinstance(s, bool) and 0 <= s < 2**32 for s in value)
    ):
        if len(set(value)) != len(value):
            raise SweepError(f"{where}: the seeds repeat: {short_repr(value)}")
        return tuple(value)
    raise SweepError(
        f"{where}: expected a number of seeds or a non-empty list of seeds in [0, 2^32), got "
        f"{short_repr(value)}"
    )


def _check_count(
    grid: dict[str, list[Any]], zipped: dict[str, list[Any]], n_seeds: int, where: str
) -> None:
    """Refuse more than :data:`MAX_TRIALS` trials, counted from the lists' lengths."""
    sizes = {k: len(v) for k, v in grid.items()}
    rows = len(next(iter(zipped.values()))) if zipped else 1
    count = math.prod(sizes.values()) * rows * n_seeds
    if count > MAX_TRIALS:
        parts = [f"{k} ({n})" for k, n in sizes.items()]
        parts += [f"zip {', '.join(zipped)} ({rows})"] if zipped else []
        parts += [f"seeds ({n_seeds})"]
        raise SweepError(
            f"{where}: {count:,} trials, more than the {MAX_TRIALS:,} a sweep may hold: "
            f"{' × '.join(parts)}"
        )


def load_sweep(path: str | Path) -> SweepSpec:
    """Read and check a sweep file (its trials are checked by :meth:`SweepSpec.trials`).

    Raises:
        SweepError: a missing file, an unknown key, a list where a scalar is needed (or the
            reverse), an empty list of values, a mapping among a key's values (a section),
            zipped lists of different lengths, a key both in the grid and zipped, a missing
            base, a name that is not a plain name, more than :data:`MAX_TRIALS` trials, a file
            too large or too deep for the YAML reader.
    """
    path = Path(path)
    try:
        data = read_yaml(path)
    except ConfigError as err:
        raise SweepError(str(err)) from None
    for key in data:
        if key not in SWEEP_KEYS:
            import difflib

            close = difflib.get_close_matches(short_text(str(key)), list(SWEEP_KEYS), n=1)
            hint = f"; did you mean {close[0]!r}?" if close else ""
            raise SweepError(
                f"{path}: {short_text(str(key))}: unknown key{hint} (valid keys: "
                f"{', '.join(SWEEP_KEYS)})"
            )
    grid = _values(data.get("grid"), f"{path}: grid")
    zipped = _values(data.get("zip"), f"{path}: zip")
    both = set(grid) & set(zipped)
    if both:
        raise SweepError(f"{path}: {sorted(both)[0]} is both in grid and in zip")
    lengths = {k: len(v) for k, v in zipped.items()}
    if len(set(lengths.values())) > 1:
        raise SweepError(f"{path}: zip: the lists must have one length, got {lengths}")
    base = data.get("base")
    if "base" not in grid and "base" not in zipped:
        if not isinstance(base, str):
            raise SweepError(f"{path}: base: expected the base config file, got {short_repr(base)}")
        if not (path.parent / base).is_file():
            raise SweepError(f"{path}: base: no such config file {path.parent / base}")
    for where, values in (("grid", grid), ("zip", zipped)):
        for b in values.get("base", []):
            if not isinstance(b, str) or not (path.parent / b).is_file():
                raise SweepError(f"{path}: {where}.base: no such config file {short_repr(b)}")
    fixed = data.get("set", [])
    if not isinstance(fixed, list) or not all(isinstance(s, str) and "=" in s for s in fixed):
        raise SweepError(
            f"{path}: set: expected a list of key=value overrides, got {short_repr(fixed)}"
        )
    figure = data.get("figure") or {}
    if not isinstance(figure, dict):
        raise SweepError(f"{path}: figure: expected a mapping, got {short_repr(figure)}")
    for key in figure:
        if key not in _FIGURE_KEYS:
            raise SweepError(
                f"{path}: figure.{short_text(str(key))}: unknown key (valid keys: "
                f"{', '.join(_FIGURE_KEYS)})"
            )
    metric, x = figure.get("metric", "eval/evd"), figure.get("x")
    if not isinstance(metric, str):
        raise SweepError(f"{path}: figure.metric: expected a metric name, got {short_repr(metric)}")
    keys = [*grid, *zipped]
    if x is not None and x not in keys:
        raise SweepError(
            f"{path}: figure.x: {short_repr(x)} is not a swept key ({', '.join(keys)})"
        )
    log_x = figure.get("log_x", False)
    if not isinstance(log_x, bool):
        raise SweepError(f"{path}: figure.log_x: expected true or false, got {short_repr(log_x)}")
    name = data.get("name", path.stem)
    if not (is_plain_name(name) and re.fullmatch(r"[A-Za-z0-9._-]+", name)):
        raise SweepError(
            f"{path}: name: a plain name ([A-Za-z0-9._-], not '.' or '..'), got {short_repr(name)}"
        )
    seeds = _seeds(data.get("seeds", 1), f"{path}: seeds")
    _check_count(grid, zipped, len(seeds), str(path))
    return SweepSpec(
        name=name,
        base=str(path.parent / base) if isinstance(base, str) else "",
        grid=grid,
        zipped=zipped,
        seeds=seeds,
        fixed=tuple(fixed),
        figure=FigureSpec(
            metric=metric, x=x if x is not None else (keys[0] if keys else None), log_x=log_x
        ),
        source=str(path),
    )
