"""The estimation outputs of a run whose trainer yields an estimate (the ``mle`` trainer):
the estimate tables (``estimates.csv``, ``estimates.json``), the first stage
(``transitions.csv``), the bootstrap over units, and the counterfactuals
(``counterfactuals.csv``, ``counterfactuals.json`` and a figure).
docs/algorithms/maximum_likelihood.md documents the files."""

from __future__ import annotations

import csv
import io
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

import torch_irl.experiment.layout as layout
from torch_irl.config import ConfigError
from torch_irl.envs.registry import WORLDS
from torch_irl.experiment.build import Setup, refit, seeded
from torch_irl.files import atomic_write_text
from torch_irl.inference import (
    Estimable,
    EstimateTable,
    NotIdentified,
    bootstrap_units,
    counterfactual,
    covariance,
    estimate_table,
    tables_csv,
    tables_json,
)
from torch_irl.mdp import TabularMDP
from torch_irl.plots import interval_curve

__all__ = ["Estimation", "estimation", "transitions_csv"]


@dataclass(frozen=True)
class Estimation:
    """What a run reports of an estimate.

    Attributes:
        tables: one :class:`EstimateTable` per method of ``inference.methods`` (then the
            bootstrap's), the first being the one printed.
        counterfactuals: one row per counterfactual (the ``counterfactuals.csv`` columns).
        figures: named RGB images (the counterfactual curve).
        warnings: what makes the estimates doubtful (a parameter not identified, ...).
        transitions: the first stage's estimates as ``transitions.csv`` text (None where the
            transitions were not estimated).
    """

    tables: list[EstimateTable]
    counterfactuals: list[dict[str, Any]] = field(default_factory=list)
    figures: dict[str, np.ndarray] = field(default_factory=dict)
    warnings: tuple[str, ...] = ()
    transitions: str | None = None

    def summary(self) -> dict[str, Any]:
        """The part of ``metrics.json``: ``estimate/<name>`` and ``std_error/<name>``
        (:meth:`scalars`), the tables as data and the printed table."""
        return {
            **self.scalars(),
            "estimates": tables_json(self.tables),
            "estimate_table": self.tables[0].format(),
            **({"counterfactuals": self.counterfactuals} if self.counterfactuals else {}),
        }

    def scalars(self) -> dict[str, float]:
        """``estimate/<name>`` and ``std_error/<name>`` of the first table."""
        table = self.tables[0]
        out = {f"estimate/{n}": float(v) for n, v in zip(table.names, table.estimates, strict=True)}
        if table.std_errors is not None:
            for n, v in zip(table.names, table.std_errors, strict=True):
                out[f"std_error/{n}"] = float(v)
        return out

    def write(self, run_dir: Path) -> None:
        """``estimates.csv``/``.json``, ``transitions.csv`` (the first stage, for panel data)
        and, where there are some, ``counterfactuals.csv``/``.json`` (atomically)."""
        atomic_write_text(run_dir / layout.ESTIMATES_CSV, tables_csv(self.tables))
        text = json.dumps(tables_json(self.tables), indent=1) + "\n"
        atomic_write_text(run_dir / layout.ESTIMATES_JSON, text)
        if self.transitions is not None:
            atomic_write_text(run_dir / layout.TRANSITIONS, self.transitions)
        if self.counterfactuals:
            columns = list(self.counterfactuals[0])
            buffer = io.StringIO()
            writer = csv.DictWriter(buffer, fieldnames=columns, lineterminator="\n")
            writer.writeheader()
            for row in self.counterfactuals:
                writer.writerow({k: "" if row[k] is None else row[k] for k in columns})
            atomic_write_text(run_dir / layout.COUNTERFACTUALS_CSV, buffer.getvalue())
            text = json.dumps({"counterfactuals": self.counterfactuals}, indent=1) + "\n"
            atomic_write_text(run_dir / layout.COUNTERFACTUALS_JSON, text)


def transitions_csv(estimate: Any) -> str:
    """The first stage as CSV: the bus engine's increments (``increment, probability,
    std_error, count``) or, for the frequency estimator, every stored cell (``state,
    action, next_state, probability, std_error, count``)."""
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    if hasattr(estimate, "increments"):
        writer.writerow(["increment", "probability", "std_error", "count"])
        for j, (p, se, n) in enumerate(
            zip(estimate.increments, estimate.std_errors, estimate.counts, strict=True)
        ):
            writer.writerow([j, float(p), float(se), int(n)])
        return buffer.getvalue()
    writer.writerow(["state", "action", "next_state", "probability", "std_error", "count"])
    mdp = estimate.mdp
    live = (mdp.prob > 0).nonzero().tolist()
    for s, a, k in live:
        writer.writerow(
            [
                s,
                a,
                int(mdp.next_state[s, a, k]),
                float(mdp.prob[s, a, k]),
                float(estimate.std_errors[s, a, k]),
                int(estimate.counts[s, a, k]),
            ]
        )
    return buffer.getvalue()


def _bootstrap_table(
    setup: Setup, result: Estimable, replicates: int, level: float
) -> EstimateTable:
    """A table whose standard errors are the spread of refits on resampled units."""
    panel = setup.panel
    if panel is None:
        raise ConfigError("inference.bootstrap: a bootstrap over units needs panel data (data.*)")

    failures: list[str] = []

    def fit(sample: Any) -> torch.Tensor:
        try:  # a draw may be degenerate (no replacement at all): it counts as failed
            theta: torch.Tensor = refit(setup, sample).fit().theta  # type: ignore[attr-defined]
        except (ConfigError, ValueError) as err:
            failures.append(str(err))
            return torch.full_like(result.theta, float("nan"))
        return theta

    draws = bootstrap_units(fit, panel, n_replicates=replicates, generator=seeded(setup.config, 8))
    draws = draws[torch.isfinite(draws).all(1)]
    note = f"{replicates} bootstrap replicates over units"
    if failures:
        note += f"; {len(failures)} could not be fitted (the first: {failures[0]})"
    choices = result.choices
    common: dict[str, Any] = {
        "names": result.parameter_names,
        "estimates": result.theta.detach().clone(),
        "method": "bootstrap",
        "level": level,
        "n_observations": choices.n_observations,
        "n_units": choices.n_units,
        "log_likelihood": float(result.log_likelihood),
        "note": note,
    }
    if len(draws) < 2:
        return EstimateTable(std_errors=None, **common)
    spread = draws.std(0, unbiased=True)
    cov = torch.cov(draws.T).reshape(len(spread), len(spread))
    return EstimateTable(std_errors=spread, covariance=cov, **common)


def _counterfactuals(
    setup: Setup, result: Estimable, cov: torch.Tensor | None
) -> tuple[list[dict[str, Any]], dict[str, np.ndarray]]:
    cfg = setup.config.counterfactuals
    names = list(result.parameter_names)
    if cfg.parameter not in names:
        raise ConfigError(
            f"counterfactuals.parameter: {cfg.parameter!r} is not an estimated parameter "
            f"({', '.join(names)})"
        )
    index = names.index(cfg.parameter)
    mdp = setup.learner_mdp
    if cfg.world:
        world_cfg = setup.config.world
        params = {**world_cfg.params, **dict(cfg.world)}
        try:
            other = WORLDS[world_cfg.kind].make(params, seed=setup.config.seed, dtype=mdp.dtype)
        except (KeyError, TypeError, ValueError) as err:
            raise ConfigError(f"counterfactuals.world: {err}") from None
        mdp = other.mdp.replace(initial=mdp.initial, discount=mdp.discount)
    if cfg.action >= mdp.n_actions:
        raise ConfigError(
            f"counterfactuals.action: {cfg.action} is not an action (A = {mdp.n_actions})"
        )
    trainer: Any = setup.trainer
    theta = result.theta.detach()
    temperature = float(getattr(trainer.config, "temperature", 1.0))
    rows: list[dict[str, Any]] = []
    xs, ys, lows, highs = [], [], [], []
    for factor in cfg.scale:
        scale = torch.ones_like(theta)
        scale[index] = factor

        def changed(t: torch.Tensor, scale: torch.Tensor = scale) -> torch.Tensor:
            reward: torch.Tensor = trainer.reward(t * scale)
            return reward

        outcome = counterfactual(
            _on(mdp),
            changed,
            theta,
            covariance=cov,
            temperature=temperature,
            name=f"{cfg.parameter} × {factor:g}",
        )
        value = float(theta[index]) * factor
        row: dict[str, Any] = {"name": outcome.name, cfg.parameter: value}
        ses = outcome.action_rate_std_errors
        for a in range(mdp.n_actions):
            rate = float(outcome.action_rates[a])
            se = None if ses is None else float(ses[a])
            interval = outcome.interval(rate, se)
            row[f"rate_{a}"] = rate
            row[f"rate_{a}_std_error"] = se
            row[f"rate_{a}_ci_low"] = None if interval is None else interval[0]
            row[f"rate_{a}_ci_high"] = None if interval is None else interval[1]
        row["value"] = outcome.value
        row["value_std_error"] = outcome.value_std_error
        rows.append(row)
        xs.append(value)
        ys.append(row[f"rate_{cfg.action}"])
        lows.append(row[f"rate_{cfg.action}_ci_low"])
        highs.append(row[f"rate_{cfg.action}_ci_high"])
    names_of_actions = setup.world.action_names
    action = names_of_actions[cfg.action] if cfg.action < len(names_of_actions) else cfg.action
    banded = all(v is not None for v in lows)
    figure = interval_curve(
        xs,
        ys,
        lows if banded else None,
        highs if banded else None,
        xlabel=cfg.parameter,
        ylabel=f"long-run share of '{action}' per decision",
        title=f"counterfactual: {cfg.parameter} changed (estimate marked)",
        marker=float(theta[index]),
        band=f"{100 * setup.config.inference.level:g}% interval (delta method)",
    )
    return rows, {f"counterfactual_{cfg.parameter}": figure}


def _on(mdp: TabularMDP) -> TabularMDP:
    """The MDP on the CPU (the delta method's dense solves)."""
    return mdp.to(device="cpu")


def estimation(setup: Setup, result: Any) -> Estimation | None:
    """The estimation outputs of a result (None for a trainer that yields no estimate).

    Raises:
        ConfigError: a bootstrap without panel data, or a counterfactual naming no
            parameter.
    """
    if not isinstance(result, Estimable):
        return None
    cfg = setup.config.inference
    tables = [estimate_table(result, method=m, level=cfg.level) for m in cfg.methods]
    if cfg.bootstrap:
        tables.append(_bootstrap_table(setup, result, cfg.bootstrap, cfg.level))
    warnings = [f"{t.method} standard errors: {t.note}" for t in tables if t.std_errors is None]
    warnings += [
        f"bootstrap: {t.note}" for t in tables if t.method == "bootstrap" and "could not" in t.note
    ]
    rows: list[dict[str, Any]] = []
    figures: dict[str, np.ndarray] = {}
    if setup.config.counterfactuals.parameter is not None:
        cov: torch.Tensor | None
        try:
            cov = covariance(result, cfg.methods[0])
        except (NotIdentified, ValueError):
            cov = None  # the counterfactuals come without intervals; the warning says why
        rows, figures = _counterfactuals(setup, result, cov)
    first = None if setup.transitions is None else transitions_csv(setup.transitions)
    unobserved = getattr(setup.transitions, "unobserved", None)
    if unobserved is not None and len(unobserved):  # filled as data.unobserved says
        warnings.append(
            f"{len(unobserved)} (state, action) pairs were never observed in the panel; their "
            f"transitions were filled ({setup.transitions.fill}), not estimated "
            "(transitions.csv lists the estimated cells)"
        )
    return Estimation(tables, rows, figures, tuple(warnings), first)
