"""Reward models: ``nn.Module``s mapping features (S, F) → (S,) or (S, A, F) → (S, A)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Literal

import torch
from torch import nn

from torch_irl.mdp import TabularMDP

__all__ = ["LinearReward", "MLPReward", "check_reward_model"]

Activation = Literal["relu", "tanh", "elu", "softplus"]
_ACTIVATIONS: dict[str, type[nn.Module]] = {
    "relu": nn.ReLU,
    "tanh": nn.Tanh,
    "elu": nn.ELU,
    "softplus": nn.Softplus,
}


def _check_features(features: torch.Tensor, n_features: int) -> None:
    if not isinstance(features, torch.Tensor):
        raise TypeError(f"features must be a torch.Tensor, got {type(features).__name__}")
    if features.ndim not in (2, 3) or features.shape[-1] != n_features:
        raise ValueError(
            f"features must be (S, F) or (S, A, F) with F = {n_features}, got "
            f"{tuple(features.shape)}"
        )


class LinearReward(nn.Module):
    """r(s) = θᵀφ(s) (+ b), or r(s, a) = θᵀφ(s, a) (+ b).

    With one-hot features this is a tabular reward. θ starts at 0 (the uniform-policy
    reward), or is drawn from N(0, init_scale²) with ``generator``.

    Args:
        n_features: F.
        bias: add a learned constant b (it only matters with terminal states or a finite
            horizon combined with terminals; a constant shift never changes a discounted
            soft policy without terminals).
        init_scale: standard deviation of the initial θ (0 = zeros).
        generator: random source for a non-zero initialisation.
        dtype: parameter dtype.
    """

    def __init__(
        self,
        n_features: int,
        *,
        bias: bool = False,
        init_scale: float = 0.0,
        generator: torch.Generator | None = None,
        dtype: torch.dtype = torch.float64,
    ) -> None:
        super().__init__()
        if n_features < 1:
            raise ValueError(f"n_features must be >= 1, got {n_features}")
        self.n_features = n_features
        theta = torch.zeros(n_features, dtype=dtype)
        if init_scale > 0:
            theta = init_scale * torch.randn(n_features, generator=generator, dtype=dtype)
        self.weight = nn.Parameter(theta)
        self.bias = nn.Parameter(torch.zeros((), dtype=dtype)) if bias else None

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        _check_features(features, self.n_features)
        out = features @ self.weight
        return out + self.bias if self.bias is not None else out


class MLPReward(nn.Module):
    """r = MLP(φ): hidden layers with an activation, then a linear output (deep MaxEnt,
    Wulfmeier et al. 2015).

    Args:
        n_features: F.
        hidden_sizes: widths of the hidden layers (e.g. (64, 64)).
        activation: ``"relu"``, ``"tanh"``, ``"elu"`` or ``"softplus"``.
        generator: random source of the initial weights (PyTorch's default initialisation
            otherwise, from the global generator).
        dtype: parameter dtype.
    """

    def __init__(
        self,
        n_features: int,
        hidden_sizes: Sequence[int] = (64, 64),
        *,
        activation: Activation = "relu",
        generator: torch.Generator | None = None,
        dtype: torch.dtype = torch.float64,
    ) -> None:
        super().__init__()
        if n_features < 1:
            raise ValueError(f"n_features must be >= 1, got {n_features}")
        if activation not in _ACTIVATIONS:
            raise ValueError(
                f"activation must be one of {', '.join(sorted(_ACTIVATIONS))}, got {activation!r}"
            )
        if any(h < 1 for h in hidden_sizes):
            raise ValueError(f"hidden_sizes must be positive, got {list(hidden_sizes)}")
        self.n_features = n_features
        layers: list[nn.Module] = []
        width = n_features
        for h in hidden_sizes:
            layers += [nn.Linear(width, h, dtype=dtype), _ACTIVATIONS[activation]()]
            width = h
        layers.append(nn.Linear(width, 1, dtype=dtype))
        self.net = nn.Sequential(*layers)
        if generator is not None:
            for layer in self.net:
                if isinstance(layer, nn.Linear):
                    bound = 1.0 / math.sqrt(layer.in_features)  # PyTorch's default range
                    nn.init.uniform_(layer.weight, -bound, bound, generator=generator)
                    nn.init.uniform_(layer.bias, -bound, bound, generator=generator)

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        _check_features(features, self.n_features)
        return self.net(features).squeeze(-1)


def check_reward_model(model: nn.Module, mdp: TabularMDP) -> None:
    """A reward model's parameters must be in the MDP's dtype and on its device (else the
    first step fails deep inside a matrix product).

    Raises:
        TypeError: naming the parameter, its dtype or device and the MDP's.
    """
    for name, p in model.named_parameters():
        if p.is_floating_point() and p.dtype != mdp.dtype:
            raise TypeError(
                f"reward_model parameter {name} has dtype {p.dtype} but the MDP and its "
                f"features have {mdp.dtype}; build the model with dtype={mdp.dtype}"
            )
        if p.device != mdp.device:
            raise TypeError(
                f"reward_model parameter {name} is on {p.device} but the MDP is on {mdp.device}"
            )
