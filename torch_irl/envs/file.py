"""A user's own world as an ``.npz`` file (format documented in docs/worlds/file.md)."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np
import torch

from torch_irl.envs.world import World
from torch_irl.features import one_hot_features
from torch_irl.files import atomic_write, read_npz
from torch_irl.mdp import TabularMDP

__all__ = ["WORLD_FORMAT_VERSION", "load_world", "save_world"]

#: Version written to and expected in world files.
WORLD_FORMAT_VERSION = 1


def save_world(world: World, path: str | os.PathLike[str]) -> None:
    """Write a world in the sparse form of the documented format (atomically)."""
    mdp = world.mdp
    arrays: dict[str, Any] = {
        "format_version": np.int64(WORLD_FORMAT_VERSION),
        "next_state": mdp.next_state.cpu().numpy(),
        "prob": mdp.prob.cpu().numpy(),
        "initial": mdp.initial.cpu().numpy(),
        "discount": np.float64(mdp.discount),
        "horizon": np.int64(0 if mdp.horizon is None else mdp.horizon),
        "terminal": mdp.terminal.cpu().numpy(),
        "allowed": mdp.allowed.cpu().numpy(),
        "features": world.features.cpu().numpy(),
        "true_reward": world.true_reward.cpu().numpy(),
    }
    atomic_write(path, lambda f: np.savez(f, **arrays))


def load_world(path: str | os.PathLike[str], *, dtype: torch.dtype = torch.float64) -> World:
    """Read a world ``.npz``: dense ``transitions`` (S, A, S) or sparse ``next_state`` and
    ``prob`` (S, A, K); ``initial``; ``discount``; optional ``horizon`` (0 or absent:
    infinite), ``terminal``, ``allowed``, ``features`` (default one-hot) and ``true_reward``
    (default zeros).

    Raises:
        FileNotFoundError: no such file.
        ValueError: a missing or malformed array, named with the file.
    """
    path = Path(path)
    a = read_npz(path, "world")
    try:
        version = _integer(a, "format_version") if "format_version" in a else WORLD_FORMAT_VERSION
        if version != WORLD_FORMAT_VERSION:
            raise ValueError(f"format_version {version}, expected {WORLD_FORMAT_VERSION}")
        for key in ("initial", "discount"):
            if key not in a:
                raise ValueError(f"missing array {key!r}")
        dense = "transitions" in a
        if dense == ("next_state" in a or "prob" in a):
            raise ValueError(
                "give either 'transitions' (dense) or 'next_state' and 'prob' (sparse)"
            )
        horizon = _integer(a, "horizon") if "horizon" in a else 0
        masks: dict[str, torch.Tensor] = {
            k: torch.from_numpy(np.asarray(a[k])).to(torch.bool)
            for k in ("terminal", "allowed")
            if k in a
        }
        for k in masks:
            if a[k].dtype != np.bool_:
                raise ValueError(f"{k} must be a bool array, got {a[k].dtype}")
        discount = _real(a, "discount", dtype)
        if discount.ndim != 0:
            raise ValueError(f"discount must be a number, got shape {tuple(discount.shape)}")
        kwargs: dict[str, Any] = {"discount": float(discount), "horizon": horizon or None}
        kwargs.update(masks)
        initial = _real(a, "initial", dtype)
        if dense:
            mdp = TabularMDP.from_dense(_real(a, "transitions", dtype), initial, **kwargs)
        else:
            if "next_state" not in a or "prob" not in a:
                raise ValueError("the sparse form needs both 'next_state' and 'prob'")
            if not np.issubdtype(a["next_state"].dtype, np.integer):
                raise ValueError(f"next_state must be integers, got {a['next_state'].dtype}")
            ns = torch.from_numpy(np.asarray(a["next_state"])).to(torch.int64)
            mdp = TabularMDP(ns, _real(a, "prob", dtype), initial, **kwargs)
        n = mdp.n_states
        features = (
            _real(a, "features", dtype) if "features" in a else one_hot_features(n, dtype=dtype)
        )
        sa = (n, mdp.n_actions)
        if not (
            (features.ndim == 2 and features.shape[0] == n)
            or (features.ndim == 3 and tuple(features.shape[:2]) == sa)
        ):
            raise ValueError(
                f"features must be (S, F) or (S, A, F) with S = {n}, A = {mdp.n_actions}; got "
                f"{tuple(features.shape)}"
            )
        if not bool(torch.isfinite(features).all()):
            raise ValueError("features must be finite (they hold NaN or infinity)")
        reward = (
            _real(a, "true_reward", dtype) if "true_reward" in a else torch.zeros(n, dtype=dtype)
        )
        mdp.check_reward(reward)
    except (TypeError, ValueError) as err:
        raise ValueError(f"{path}: {err}") from err
    return World(name=path.stem, mdp=mdp, true_reward=reward, features=features)


def _integer(arrays: dict[str, np.ndarray], key: str) -> int:
    """A scalar integer array (a float such as 2.7 is refused rather than truncated)."""
    value = np.asarray(arrays[key])
    if value.ndim != 0 or not np.issubdtype(value.dtype, np.integer):
        raise ValueError(f"{key} must be an integer scalar, got {value!r}")
    return int(value)


def _real(arrays: dict[str, np.ndarray], key: str, dtype: torch.dtype) -> torch.Tensor:
    """A real-valued (int, bool or float) array as a tensor; complex values are refused."""
    value = np.asarray(arrays[key])
    if not (np.issubdtype(value.dtype, np.number) or value.dtype == np.bool_):
        raise ValueError(f"{key} must be numbers, got {value.dtype}")
    if np.iscomplexobj(value):
        raise ValueError(f"{key} must be real numbers, got {value.dtype}")
    return torch.from_numpy(value.astype(np.float64)).to(dtype)
