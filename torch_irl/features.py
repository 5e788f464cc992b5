"""Feature maps: functions returning (S, F) state or (S, A, F) state-action feature tensors.

Rewards are built on these: a linear reward is θᵀφ(s) (or θᵀφ(s, a)), a tabular reward is the
linear reward on one-hot features.
"""

from __future__ import annotations

import math

import torch

from torch_irl.mdp import TabularMDP

__all__ = [
    "coordinate_features",
    "most_likely_successor",
    "object_distance_features",
    "one_hot_features",
    "rbf_features",
    "state_action_features",
    "state_action_one_hot",
]


def one_hot_features(n_states: int, *, dtype: torch.dtype = torch.float64) -> torch.Tensor:
    """φ(s) = e_s, the (S, S) identity."""
    return torch.eye(n_states, dtype=dtype)


def state_action_one_hot(
    n_states: int, n_actions: int, *, dtype: torch.dtype = torch.float64
) -> torch.Tensor:
    """φ(s, a) = e_{s·A + a}, an (S, A, S·A) tensor (a tabular state-action reward)."""
    return torch.eye(n_states * n_actions, dtype=dtype).reshape(n_states, n_actions, -1)


def coordinate_features(
    coords: torch.Tensor, *, dtype: torch.dtype = torch.float64
) -> torch.Tensor:
    """φ(s) = coords(s) / max(coords), each column scaled to [0, 1].

    Args:
        coords: (S, d) integer or float coordinates (e.g. row, column).

    Returns:
        (S, d) features; a constant column stays 0.
    """
    x = coords.to(dtype)
    span = x.max(0).values - x.min(0).values
    return (x - x.min(0).values) / torch.where(span > 0, span, torch.ones_like(span))


def rbf_features(points: torch.Tensor, centres: torch.Tensor, *, width: float) -> torch.Tensor:
    """Gaussian kernel features φ_j(x) = exp(−‖x − c_j‖² / (2·width²)).

    The drone-delivery study writes the kernel exp(−c‖x − y‖²); its c = 1/(2·width²).

    Args:
        points: (S, d) or (S, A, d) encodings of states (or state-action pairs).
        centres: (F, d) kernel centres (waypoints).
        width: kernel width (> 0), in the units of the encodings.

    Returns:
        (S, F) or (S, A, F) features in (0, 1].
    """
    if not width > 0:
        raise ValueError(f"width must be positive, got {width}")
    x = points.to(centres.dtype)
    sq = ((x[..., None, :] - centres) ** 2).sum(-1)
    return torch.exp(-sq / (2.0 * width**2))


def most_likely_successor(mdp: TabularMDP) -> torch.Tensor:
    """y(s, a) = argmax_{s'} P(s' | s, a), (S, A) int64 (lowest index among ties).

    The drone-delivery study's encoding of a state-action pair for its kernel features.
    """
    k = mdp.prob.argmax(-1)  # successors are sorted, so ties go to the lowest state
    return mdp.next_state.gather(-1, k[..., None]).squeeze(-1)


def state_action_features(mdp: TabularMDP, state_features: torch.Tensor) -> torch.Tensor:
    """φ(s, a) = φ(y(s, a)): state features of the most likely successor, (S, A, F)."""
    if state_features.ndim != 2 or state_features.shape[0] != mdp.n_states:
        raise ValueError(
            f"state_features must have shape (S, F) with S = {mdp.n_states}, got "
            f"{tuple(state_features.shape)}"
        )
    return state_features[most_likely_successor(mdp)]


def object_distance_features(
    coords: torch.Tensor,
    object_coords: torch.Tensor,
    outer: torch.Tensor,
    inner: torch.Tensor,
    *,
    n_outer: int,
    n_inner: int,
    grid_size: int,
    discrete: bool = False,
    dtype: torch.dtype = torch.float64,
) -> torch.Tensor:
    """Objectworld features (Levine, Popović & Koltun 2011).

    Continuous: the Euclidean distance from each state to the nearest object of each outer
    colour, then of each inner colour (√2·N when a colour has no object): (S, C1 + C2).
    Discrete: the indicators [distance < d] for d = 1..N−1, per colour: (S, (C1 + C2)(N − 1)),
    ordered colour-major.

    Args:
        coords: (S, 2) state cells.
        object_coords: (M, 2) object cells; outer, inner: (M,) colour indices.
        n_outer, n_inner: C1, C2.
        grid_size: N.
        discrete: return the indicator features.
    """
    x = coords.to(dtype)
    dist = torch.cdist(x, object_coords.to(dtype)) if object_coords.numel() else None
    far = math.sqrt(2.0) * grid_size
    columns = []
    for colours, n in ((outer, n_outer), (inner, n_inner)):
        for c in range(n):
            if dist is None or not bool((colours == c).any()):
                columns.append(torch.full((x.shape[0],), far, dtype=dtype))
            else:
                columns.append(dist[:, colours == c].min(1).values)
    d = torch.stack(columns, dim=1)
    if not discrete:
        return d
    thresholds = torch.arange(1, grid_size, dtype=dtype)
    return (d[:, :, None] < thresholds).to(dtype).reshape(x.shape[0], -1)
