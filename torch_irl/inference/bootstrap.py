"""The bootstrap over units: standard errors that need no likelihood, from refits on panels
of units drawn with replacement (Efron 1979; units, not rows, so that a unit's dependent
periods stay together)."""

from __future__ import annotations

from collections.abc import Callable

import torch

from torch_irl.data import Panel

__all__ = ["bootstrap_units", "resample_units"]


def resample_units(panel: Panel, generator: torch.Generator) -> Panel:
    """A panel of ``panel.n_units`` units drawn with replacement (a drawn-twice unit is two
    units)."""
    index = torch.randint(panel.n_units, (panel.n_units,), generator=generator)
    return panel.units(index)


def bootstrap_units(
    fit: Callable[[Panel], torch.Tensor],
    panel: Panel,
    *,
    n_replicates: int,
    generator: torch.Generator,
) -> torch.Tensor:
    """The estimates of ``fit`` on ``n_replicates`` resampled panels.

    Args:
        fit: panel ↦ (P,) estimate (the whole estimator, first stage included, so that its
            uncertainty is in the spread).
        panel: the data.
        n_replicates: B ≥ 2.
        generator: the random source of the draws.

    Returns:
        (B, P) the replicates' estimates; their standard deviation over B is the bootstrap
        standard error.

    Raises:
        ValueError: B < 2.
    """
    if n_replicates < 2:
        raise ValueError(f"n_replicates must be >= 2, got {n_replicates}")
    draws = [fit(resample_units(panel, generator)).detach() for _ in range(n_replicates)]
    return torch.stack(draws)
