"""Feature maps: functions returning (S, F) state or (S, A, F) state-action feature tensors.

Rewards are built on these: a linear reward is θᵀφ(s) (or θᵀφ(s, a)), a tabular reward is the
linear reward on one-hot features.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Literal

import torch

from torch_irl.mdp import TabularMDP
from torch_irl.memory import check_memory

__all__ = [
    "DEFAULT_KERNEL_C",
    "KERNEL_FLOOR",
    "check_finite_features",
    "check_reward_features",
    "coordinate_features",
    "grid_waypoints",
    "macro_cell_features",
    "most_likely_successor",
    "object_distance_features",
    "one_hot_features",
    "rbf_features",
    "state_action_features",
    "state_action_one_hot",
    "successor_kernel_features",
]

#: Kernel values below this are 0 in :func:`successor_kernel_features`.
KERNEL_FLOOR = 1e-12
#: Default c of :func:`successor_kernel_features`, per encoding: on coordinates (cell units)
#: c = 0.25 is a kernel of width √2 cells (c = 1/(2·width²)), for waypoints every 2 cells
#: (c = 1/k² for a spacing of k); on raw state indices it is the drone study's 1e-4.
DEFAULT_KERNEL_C = {"coordinates": 0.25, "index": 1e-4}


def check_finite_features(features: torch.Tensor) -> None:
    """Refuse features with NaN or infinity, naming the first entry.

    Raises:
        ValueError: a non-finite feature.
    """
    bad = ~torch.isfinite(features)
    if bool(bad.any()):
        index = tuple(int(i) for i in bad.nonzero()[0])
        raise ValueError(f"features{list(index)} is not finite: {float(features[index])}")


def check_reward_features(features: torch.Tensor, mdp: TabularMDP) -> None:
    """Check features a reward is learned on: a tensor of shape (S, F) or (S, A, F) in the
    MDP's dtype, finite.

    Raises:
        TypeError: not a tensor, or another dtype than the MDP's.
        ValueError: a wrong shape (the expected one is named) or a non-finite entry.
    """
    if not isinstance(features, torch.Tensor):
        raise TypeError(f"features must be a torch.Tensor, got {type(features).__name__}")
    if (
        features.ndim not in (2, 3)
        or features.shape[0] != mdp.n_states
        or (features.ndim == 3 and features.shape[1] != mdp.n_actions)
    ):
        raise ValueError(
            f"features must be (S, F) or (S, A, F) with S = {mdp.n_states}, A = "
            f"{mdp.n_actions}; got {tuple(features.shape)}"
        )
    if features.dtype != mdp.dtype:
        raise TypeError(f"features have dtype {features.dtype} but the MDP has {mdp.dtype}")
    check_finite_features(features)


def one_hot_features(n_states: int, *, dtype: torch.dtype = torch.float64) -> torch.Tensor:
    """φ(s) = e_s, the (S, S) identity.

    Raises:
        TooLarge: S² entries do not fit in memory (use other features for large worlds).
    """
    check_memory(n_states**2 * dtype.itemsize, f"one-hot features of {n_states} states")
    return torch.eye(n_states, dtype=dtype)


def state_action_one_hot(
    n_states: int, n_actions: int, *, dtype: torch.dtype = torch.float64
) -> torch.Tensor:
    """φ(s, a) = e_{s·A + a}, an (S, A, S·A) tensor (a tabular state-action reward).

    Raises:
        TooLarge: (S·A)² entries do not fit in memory.
    """
    size = n_states * n_actions
    check_memory(size**2 * dtype.itemsize, f"one-hot features of {size} state-action pairs")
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


def _check_coords(coords: torch.Tensor, n_states: int) -> torch.Tensor:
    if not isinstance(coords, torch.Tensor) or coords.ndim != 2 or coords.shape[0] != n_states:
        shape = tuple(coords.shape) if isinstance(coords, torch.Tensor) else type(coords)
        raise ValueError(f"coords must have shape (S, d) with S = {n_states}, got {shape}")
    if coords.shape[1] not in (2, 3):
        raise ValueError(
            f"coords must be (row, column) or (row, column, layer), got {coords.shape[1]} columns"
        )
    return coords


def _check_states(states: torch.Tensor, n_states: int, what: str) -> torch.Tensor:
    states = torch.as_tensor(states)
    if states.ndim != 1 or states.dtype.is_floating_point or states.dtype == torch.bool:
        raise ValueError(f"{what} must be a 1-D list of state indices, got {states.tolist()}")
    bad = (states < 0) | (states >= n_states)
    if bool(bad.any()):
        s = int(states[bad][0])
        raise ValueError(f"{what}: state {s} is outside the state space [0, {n_states})")
    return states.to(torch.int64)


def grid_waypoints(
    coords: torch.Tensor, *, every: int = 2, offset: int | None = None, include: Sequence[int] = ()
) -> torch.Tensor:
    """Waypoint states for kernel features: ``include`` first, then every k-th row and column.

    A state is a grid waypoint when row ≡ column ≡ ``offset`` (mod ``every``); for worlds with
    a layer coordinate (the drone's carrying flag) every layer of such a cell is one. The
    drone study used the pick-up and drop-off states and every second row and column
    (``every=2``, ``offset=1``): 134 waypoints on its map.

    Args:
        coords: (S, 2) (row, column) or (S, 3) (row, column, layer) integer coordinates.
        every: k ≥ 1, the spacing in cells.
        offset: the residue of the chosen rows and columns (default k // 2, so that the
            waypoints sit away from the top and left edges).
        include: states that are always waypoints (e.g. the stations), kept in this order;
            duplicates of grid waypoints are dropped.

    Returns:
        (F,) int64 state indices, ``include`` first, then grid waypoints in state order.

    Raises:
        ValueError: bad coordinates, ``every`` < 1, an offset outside [0, every), or an
            included state outside the state space.
    """
    if not isinstance(coords, torch.Tensor) or coords.ndim != 2:
        raise ValueError("coords must be an (S, 2) or (S, 3) tensor of grid coordinates")
    coords = _check_coords(coords, coords.shape[0])
    if every < 1:
        raise ValueError(f"every must be >= 1, got {every}")
    offset = every // 2 if offset is None else offset
    if not 0 <= offset < every:
        raise ValueError(f"offset must lie in [0, {every}), got {offset}")
    first = _check_states(
        torch.tensor(list(include), dtype=torch.int64), coords.shape[0], "include"
    )
    on_grid = ((coords[:, 0] % every) == offset) & ((coords[:, 1] % every) == offset)
    order = dict.fromkeys([*first.tolist(), *on_grid.nonzero().squeeze(1).tolist()])
    return torch.tensor(list(order), dtype=torch.int64)


def successor_kernel_features(
    mdp: TabularMDP,
    waypoints: torch.Tensor | Sequence[int],
    *,
    coords: torch.Tensor | None = None,
    encoding: Literal["coordinates", "index"] = "coordinates",
    c: float | None = None,
    layer_gap: float | None = None,
) -> torch.Tensor:
    """Gaussian-kernel state-action features φ_i(x, a) = exp(−c‖y(x, a) − y(w_i)‖²).

    The drone study's apprenticeship features (after Hanawal et al.): y(x, a) encodes a
    state-action pair by its most likely successor under the known model
    (:func:`most_likely_successor`), and each waypoint state w_i is a kernel centre. Values lie
    in (0, 1] (1 where the successor is the waypoint itself), the study's normalisation;
    values below :data:`KERNEL_FLOOR` are set to 0 (the kernel is cut at 7.4 widths), since
    arithmetic on the subnormal numbers that a Gaussian tail reaches is ~40 times slower.

    Encodings of a state:

    - ``"coordinates"`` (the study's stated intent): its grid coordinates in cell units,
      (row, column), or (row, column, layer) where a third coordinate is a layer such as the
      drone's carrying flag; layers are ``layer_gap`` cells apart.
    - ``"index"`` (as the study's code): the state index as one number, so that the kernel
      compares index distances: on the drone world, index = 2·cell + carrying, a kernel
      nearly blind to carrying whose neighbours across a row are ~2·columns apart.

    Disallowed actions and terminal states are encoded by the state itself (their features
    are never used: their probability is 0, or no decision is taken).

    Args:
        mdp: the MDP (its most likely successors).
        waypoints: (F,) waypoint states (:func:`grid_waypoints`, or any list).
        coords: (S, 2) or (S, 3) coordinates, required for ``"coordinates"``.
        encoding: ``"coordinates"`` or ``"index"``.
        c: the kernel's c > 0 (c = 1/(2·width²)); default :data:`DEFAULT_KERNEL_C`.
        layer_gap: distance between layers in cells (default: rows + columns of the grid,
            so that a waypoint acts on its own layer only; 1 is the raw carrying flag).

    Returns:
        (S, A, F) features in the MDP's dtype.

    Raises:
        ValueError: a waypoint outside the state space, no waypoints, an unknown encoding,
            ``"coordinates"`` without coordinates, or a non-positive c or layer gap.
    """
    if encoding not in DEFAULT_KERNEL_C:
        raise ValueError(f"encoding must be 'coordinates' or 'index', got {encoding!r}")
    w = _check_states(torch.as_tensor(waypoints), mdp.n_states, "waypoints")
    if w.numel() == 0:
        raise ValueError("waypoints: give at least one waypoint state")
    c = DEFAULT_KERNEL_C[encoding] if c is None else c
    if not (isinstance(c, int | float) and math.isfinite(c) and c > 0):
        raise ValueError(f"c must be a positive number, got {c!r}")
    if encoding == "coordinates":
        if coords is None:
            raise ValueError(
                "the 'coordinates' encoding needs grid coordinates, and this MDP has none; "
                "use encoding='index' or pass coords"
            )
        points = _check_coords(coords, mdp.n_states).to(mdp.dtype).clone()
        if points.shape[1] == 3:
            span = float(points[:, 0].max() + points[:, 1].max() + 2)
            gap = span if layer_gap is None else layer_gap
            if not (math.isfinite(gap) and gap > 0):
                raise ValueError(f"layer_gap must be positive, got {layer_gap!r}")
            points[:, 2] *= gap
    else:
        points = torch.arange(mdp.n_states, dtype=mdp.dtype)[:, None]
    y = most_likely_successor(mdp)
    here = torch.arange(mdp.n_states, device=y.device)[:, None].expand_as(y)
    y = torch.where(mdp.decides, y, here).cpu()
    phi = rbf_features(points[y], points[w], width=math.sqrt(1.0 / (2.0 * c)))
    return torch.where(phi < KERNEL_FLOOR, torch.zeros_like(phi), phi).to(mdp.device)


def macro_cell_features(
    rows: torch.Tensor,
    cols: torch.Tensor,
    n_rows: int,
    n_cols: int,
    m: int,
    dtype: torch.dtype = torch.float64,
) -> torch.Tensor:
    """(S, m²) indicators of m × m blocks of a grid: cell (r, c) is in block
    (⌊r·m/n_rows⌋, ⌊c·m/n_cols⌋), numbered row-major."""
    block = (rows * m // n_rows) * m + cols * m // n_cols
    return torch.nn.functional.one_hot(block, m * m).to(dtype)
