"""Apprenticeship learning via inverse RL (Abbeel & Ng 2004), the projection method.

The reward is linear in features, r = wᵀφ, and a policy's feature expectations are
μ(π) = E[Σ_t γ^t φ(s_t)] = Σ_s D_π(s) φ(s) (exact, from its discounted visitation). Starting
from μ̄⁽⁰⁾ = μ(π⁽⁰⁾), iteration i sets

    w⁽ⁱ⁾ = μ_E − μ̄⁽ⁱ⁻¹⁾,   t⁽ⁱ⁾ = ‖w⁽ⁱ⁾‖₂,

plans π⁽ⁱ⁾ optimally for r = w⁽ⁱ⁾ᵀφ, and projects μ_E onto the line through μ̄⁽ⁱ⁻¹⁾ and
μ⁽ⁱ⁾ = μ(π⁽ⁱ⁾):

    μ̄⁽ⁱ⁾ = μ̄⁽ⁱ⁻¹⁾ + α (μ⁽ⁱ⁾ − μ̄⁽ⁱ⁻¹⁾),   α = (μ⁽ⁱ⁾ − μ̄⁽ⁱ⁻¹⁾)ᵀ(μ_E − μ̄⁽ⁱ⁻¹⁾) / ‖μ⁽ⁱ⁾ − μ̄⁽ⁱ⁻¹⁾‖²,

until t⁽ⁱ⁾ ≤ ε. Keeping α in [0, 1] keeps μ̄ a convex combination of the μ⁽ʲ⁾, whose weights
are tracked: the result is that mixture of policies. Its stationary equivalent (the same
visitation, hence the same feature expectations and the same value for every reward wᵀφ) is
π(a|s) = Σ_j λ_j D_j(s) π_j(a|s) / Σ_j λ_j D_j(s).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import torch

from torch_irl.data import Demonstrations
from torch_irl.features import check_reward_features
from torch_irl.fieldtypes import check_field_types, require
from torch_irl.mdp import TabularMDP
from torch_irl.planning import policy_iteration, state_visitation, value_iteration
from torch_irl.plots import convergence_curve
from torch_irl.trainers.loop import TrainingLoop
from torch_irl.trainers.protocol import Logger, RewardResult, check_arguments

__all__ = [
    "AbbeelNgConfig",
    "AbbeelNgProjection",
    "AbbeelNgResult",
    "feature_expectations",
    "mixture_policy",
]


def feature_expectations(
    mdp: TabularMDP, policy: torch.Tensor, features: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """(μ(π), D_π): discounted feature expectations Σ D_π φ and the visitation behind them,
    (S,) for (S, F) features or (S, A) for (S, A, F) ones."""
    visitation = state_visitation(mdp, policy, state_action=features.ndim == 3)
    flat = visitation.reshape(-1)
    return flat @ features.reshape(flat.shape[0], -1), visitation


def mixture_policy(
    mdp: TabularMDP,
    policies: torch.Tensor,
    weights: torch.Tensor,
    visits: torch.Tensor | None = None,
) -> torch.Tensor:
    """The stationary policy with the visitation of a mixture of policies (policy j chosen
    with probability λ_j at the start, then followed): π(a|s) ∝ Σ_j λ_j D_j(s) π_j(a|s).

    Args:
        mdp: an infinite-horizon MDP.
        policies: (n, S, A) policies.
        weights: (n,) mixture weights, non-negative, summing to 1.
        visits: (n, S) the policies' state visitations, if known (else computed).

    Returns:
        (S, A) policy; on states no policy visits, the λ-weighted average of the policies.
    """
    if policies.ndim != 3 or weights.shape != policies.shape[:1]:
        raise ValueError(
            f"policies must be (n, S, A) and weights (n,), got {tuple(policies.shape)} and "
            f"{tuple(weights.shape)}"
        )
    if visits is None:
        visits = torch.stack([state_visitation(mdp, p) for p in policies])  # (n, S)
    mass = weights[:, None, None] * visits[..., None] * policies
    total = mass.sum(0)
    fallback = (weights[:, None, None] * policies).sum(0)
    seen = total.sum(-1, keepdim=True) > 0
    return torch.where(seen, total / torch.where(seen, total.sum(-1, keepdim=True), 1.0), fallback)


@dataclass(frozen=True)
class AbbeelNgConfig:
    """Hyper-parameters of :class:`AbbeelNgProjection` (documented in
    docs/algorithms/abbeel_ng.md).

    Attributes:
        epsilon: stop when t = ‖μ_E − μ̄‖₂ ≤ ε.
        max_steps: most iterations (one optimal planning each).
        planner: the inner RL step, ``"value_iteration"`` or ``"policy_iteration"``.
        planner_tol: its tolerance (None: the dtype's default).
    """

    epsilon: float = 1e-3
    max_steps: int = 50
    planner: Literal["value_iteration", "policy_iteration"] = "value_iteration"
    planner_tol: float | None = None

    def __post_init__(self) -> None:
        check_field_types(self)
        require(
            math.isfinite(self.epsilon) and self.epsilon >= 0,
            "epsilon",
            f"must be a non-negative number, got {self.epsilon!r}",
        )
        require(self.max_steps >= 0, "max_steps", f"must be >= 0, got {self.max_steps}")
        require(
            self.planner in ("value_iteration", "policy_iteration"),
            "planner",
            f"must be 'value_iteration' or 'policy_iteration', got {self.planner!r}",
        )
        require(
            self.planner_tol is None or self.planner_tol > 0,
            "planner_tol",
            f"must be positive or None, got {self.planner_tol!r}",
        )


@dataclass(frozen=True, kw_only=True)
class AbbeelNgResult(RewardResult):
    """What :meth:`AbbeelNgProjection.fit` returns: the fields of :class:`RewardResult`
    (``reward`` the last reward wᵀφ with ‖w‖₂ = 1, ``policy`` the stationary equivalent of
    the mixture (:func:`mixture_policy`), ``history``, ``converged`` (t ≤ ε), ``n_steps``
    (iterations), ``metrics``, ``status``), and:

    Attributes:
        weights: (F,) that w.
        policies: (n, S, A) the policies π⁽⁰⁾ … π⁽ⁿ⁻¹⁾ found.
        mixture: (n,) their weights λ; Σ λ_j μ⁽ʲ⁾ = μ̄.
    """

    weights: torch.Tensor
    policies: torch.Tensor = field(repr=False)
    mixture: torch.Tensor


class AbbeelNgProjection(TrainingLoop[AbbeelNgResult]):
    """Abbeel & Ng's apprenticeship learning by the projection method.

    Args:
        mdp: an infinite-horizon discounted MDP (γ < 1).
        features: (S, F) or (S, A, F) features in the MDP's dtype.
        demos: demonstrations (μ_E is their empirical discounted feature expectation, and
            their start distribution replaces the MDP's) or μ_E itself, an (F,) tensor.
        config: hyper-parameters.
        logger: optional ``logger(step, metrics)``.

    Raises:
        ValueError: an MDP with a horizon or γ = 1, features of the wrong shape, μ_E of the
            wrong length or not finite, demonstrations outside the MDP or without a
            decision.
        TypeError: an argument of the wrong type, or features of another dtype than the
            MDP's.
    """

    #: The checkpoint: the policies found, their feature expectations and visitations, the
    #: mixture and the current reward (besides the loop's step and history).
    state = ("converged", "policies", "mus", "visits", "mixture", "mu_bar", "weights")

    def __init__(
        self,
        mdp: TabularMDP,
        features: torch.Tensor,
        demos: Demonstrations | torch.Tensor,
        *,
        config: AbbeelNgConfig | None = None,
        logger: Logger | None = None,
    ) -> None:
        check_arguments(
            "AbbeelNgProjection",
            mdp=(mdp, TabularMDP),
            features=(features, torch.Tensor),
            demos=(demos, (Demonstrations, torch.Tensor)),
            config=(config, (AbbeelNgConfig, None)),
            logger=(logger, (Callable, None)),
        )
        self.config = config if config is not None else AbbeelNgConfig()
        mdp.check_discounted("Abbeel & Ng's projection method here")
        check_reward_features(features, mdp)
        n_features = features.shape[-1]
        if isinstance(demos, Demonstrations):
            demos.validate(mdp)
            if int(demos.lengths.sum()) == 0:
                raise ValueError(
                    "the demonstrations have no decisions (every trajectory has length 0): "
                    "their feature expectations would be 0"
                )
            start = demos.start_distribution(mdp.n_states, dtype=mdp.dtype).to(mdp.device)
            mdp = mdp.replace(initial=start)
            flat = demos.visitation(mdp, state_action=features.ndim == 3).reshape(-1)
            expert = flat @ features.reshape(flat.shape[0], -1)
        else:
            expert = demos.detach().to(device=mdp.device, dtype=mdp.dtype)
        if tuple(expert.shape) != (n_features,):
            raise ValueError(
                f"the expert's feature expectations must have {n_features} entries (one per "
                f"feature), got shape {tuple(expert.shape)}"
            )
        bad = ~torch.isfinite(expert)
        if bool(bad.any()):
            i = int(bad.nonzero()[0])
            raise ValueError(
                f"the expert's feature expectations must be finite: entry {i} is {float(expert[i])}"
            )
        super().__init__(logger=logger)
        self.mdp = mdp
        self.features = features
        self.expert = expert
        self.converged = False
        # π⁽⁰⁾: uniform over the allowed actions.
        allowed = mdp.allowed.to(mdp.dtype)
        uniform = allowed / allowed.sum(-1, keepdim=True).clamp_min(1.0)
        mu0, d0 = feature_expectations(mdp, uniform, features)
        self.policies = [uniform]
        self.mus = [mu0]
        self.visits = [self._states(d0)]
        self.mixture = torch.ones(1, dtype=mdp.dtype, device=mdp.device)
        self.mu_bar = mu0
        self.weights = self._unit(expert - mu0)

    @staticmethod
    def _states(visitation: torch.Tensor) -> torch.Tensor:
        """(S,) state visitation of an (S,) or (S, A) one."""
        return visitation.sum(-1) if visitation.ndim == 2 else visitation

    @staticmethod
    def _unit(w: torch.Tensor) -> torch.Tensor:
        norm = torch.linalg.vector_norm(w)
        return w / norm if float(norm) > 0 else w

    def reward(self) -> torch.Tensor:
        """The current reward wᵀφ (‖w‖₂ = 1)."""
        return self.features @ self.weights

    def _plan(self, reward: torch.Tensor) -> tuple[torch.Tensor, int]:
        cfg = self.config
        plan = value_iteration if cfg.planner == "value_iteration" else policy_iteration
        res = plan(self.mdp, reward, tol=cfg.planner_tol)
        return res.policy, res.n_iters

    def _step(self) -> dict[str, float]:
        """One iteration: plan for w = μ_E − μ̄, project (t ≤ ε: converged, no step)."""
        gap = self.expert - self.mu_bar
        t = float(torch.linalg.vector_norm(gap))
        metrics = {"abbeel_ng/t": t}
        if t <= self.config.epsilon:
            self.converged = True
            return metrics
        self.weights = gap / t
        policy, n_iters = self._plan(self.reward())
        mu, visitation = feature_expectations(self.mdp, policy, self.features)
        step = mu - self.mu_bar
        size = float(step @ step)
        alpha = 0.0 if size == 0 else min(1.0, max(0.0, float(step @ gap) / size))
        self.mu_bar = self.mu_bar + alpha * step
        self.mixture = torch.cat([(1 - alpha) * self.mixture, self.mixture.new([alpha])])
        self.policies.append(policy)
        self.mus.append(mu)
        self.visits.append(self._states(visitation))
        self.step += 1
        distance = float(torch.linalg.vector_norm(self.expert - self.mu_bar))
        # (the rule holds already: an iteration more would only find t ≤ ε, and a step
        # budget ending here would report the run as not converged)
        self.converged = distance <= self.config.epsilon
        metrics.update(
            {
                "abbeel_ng/distance": distance,
                "abbeel_ng/policy_distance": float(torch.linalg.vector_norm(self.expert - mu)),
                "abbeel_ng/alpha": alpha,
                "abbeel_ng/n_policies": float(len(self.policies)),
                "planner/n_iters": float(n_iters),
            }
        )
        return metrics

    def result(self) -> AbbeelNgResult:
        """The mixture found so far (``fit`` iterates until t ≤ ε or ``max_steps``)."""
        policies = torch.stack(self.policies)
        return AbbeelNgResult(
            reward=self.reward(),
            weights=self.weights.clone(),
            policy=mixture_policy(self.mdp, policies, self.mixture, torch.stack(self.visits)),
            policies=policies,
            mixture=self.mixture.clone(),
            **self.outcome(),
        )

    def _status(self) -> str:
        t = float(torch.linalg.vector_norm(self.expert - self.mu_bar))
        eps = self.config.epsilon
        n = len(self.policies)
        if self.converged:
            return (
                f"converged: ‖μ_E − μ̄‖₂ = {t:.3e} ≤ ε {eps:g} after {self.step} iterations "
                f"({n} policies)"
            )
        if self.step >= self.config.max_steps:
            return f"step budget reached ({self.step} iterations): ‖μ_E − μ̄‖₂ = {t:.3e} > ε {eps:g}"
        return f"iteration {self.step} of {self.config.max_steps}: ‖μ_E − μ̄‖₂ = {t:.3e}"

    def named_parameters(self) -> Iterator[tuple[str, torch.Tensor]]:
        """The reward weights w and the mixture weights λ."""
        yield "weights", self.weights
        yield "mixture", self.mixture

    def figures(self) -> dict[str, np.ndarray]:
        """The distance ‖μ_E − μ̄‖₂ against the iteration."""
        steps = [h for h in self.history if "abbeel_ng/distance" in h]
        if not steps:
            return {}
        curves = {
            "‖μ_E − μ̄‖₂ (the mixture)": [h["abbeel_ng/distance"] for h in steps],
            "‖μ_E − μ(π_i)‖₂ (policy i)": [h["abbeel_ng/policy_distance"] for h in steps],
        }
        return {
            "feature_distance": convergence_curve(
                curves,
                xlabel="iteration",
                ylabel="feature-expectation distance",
                title="Abbeel & Ng, projection method",
            )
        }
