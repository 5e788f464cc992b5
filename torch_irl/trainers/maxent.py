"""Maximum-entropy IRL (Ziebart et al. 2008; max-causal-entropy, Ziebart 2010), linear or
deep (Wulfmeier et al. 2015).

The trainer maximises the dual

    L(θ) = r_θ · μ̃ − p̃₀ · V_θ,

with μ̃ the demonstrations' (discounted or finite-horizon) visitation, p̃₀ their start
distribution and V_θ the soft values of r_θ. Because ∂(p̃₀·V)/∂r is the soft policy's
visitation D, ∇_θ L = (μ̃ − D) · ∂r_θ/∂θ; for a linear reward that is f̃ − Σ_s D_s f_s, the
gradient of the lecture's Algorithm. The *classic* mode replaces the soft planner by the greedy
policy of value or policy iteration and D by its visitation (the lecture's steps 2-4). The
``maxent_2008`` planner is Algorithm 1 of Ziebart et al. 2008 (``path_maxent``): the path
partition functions in log space, the local action probabilities, and D from their forward
pass; it equals the causal planner when the transitions are deterministic.
"""

from __future__ import annotations

import difflib
import math
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from functools import partial
from typing import Any, Literal, Protocol

import numpy as np
import torch
from torch import nn

from torch_irl.data import Demonstrations
from torch_irl.features import check_reward_features
from torch_irl.fieldtypes import (
    FieldError,
    check_field_types,
    require,
    short_repr,
    short_text,
)
from torch_irl.mdp import TabularMDP
from torch_irl.planning import (
    PlanningResult,
    SoftValueIteration,
    path_maxent,
    policy_iteration,
    soft_value_iteration,
    state_visitation,
    value_iteration,
)
from torch_irl.planning.path_maxent import check_path_mdp
from torch_irl.rewards import check_reward_model
from torch_irl.trainers.fused import linear_step
from torch_irl.trainers.loop import TrainingLoop
from torch_irl.trainers.protocol import Logger, RewardResult, check_arguments

__all__ = [
    "ExpertVisitation",
    "MaxEntConfig",
    "MaxEntIRL",
    "MaxEntResult",
    "TrainingDiverged",
    "optimizer_class",
]


class TrainingDiverged(FloatingPointError):
    """The loss or gradient became non-finite (the parameters are those of the last good
    step), or the visitation gap stayed far above its best (they are the best step's)."""


#: Optimisers that cannot take MaxEnt's dense gradients.
_UNSUITABLE = {"sparseadam"}


def _optimizers() -> dict[str, type[torch.optim.Optimizer]]:
    return {
        name.lower(): cls
        for name, cls in vars(torch.optim).items()
        if isinstance(cls, type)
        and issubclass(cls, torch.optim.Optimizer)
        and cls is not torch.optim.Optimizer
        and name.lower() not in _UNSUITABLE
    }


def optimizer_class(name: str) -> type[torch.optim.Optimizer]:
    """The ``torch.optim`` optimiser called ``name`` (case-insensitive: adam, sgd, lbfgs, ...).

    Raises:
        FieldError: no such optimiser (key ``optimizer``, a ``ValueError``); the message
            lists them and suggests the closest.
    """
    table = _optimizers()
    key = name.lower()
    if key not in table:
        close = difflib.get_close_matches(short_text(key), table, n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        raise FieldError(
            "optimizer",
            f"must name a torch.optim optimizer: unknown optimizer {short_repr(name)}{hint}; "
            f"choose one of {', '.join(sorted(table))}",
        )
    return table[key]


@dataclass(frozen=True)
class MaxEntConfig:
    """Hyper-parameters of :class:`MaxEntIRL` (all scalars; documented in
    docs/algorithms/maxent.md).

    Attributes:
        planner: ``"soft"`` (the max-causal-entropy dual, autograd through soft value
            iteration), ``"maxent_2008"`` (Ziebart et al. 2008's Algorithm 1: path partition
            functions, local action probabilities, forward pass; a finite horizon and
            γ = 1), or the classic mode ``"value_iteration"`` / ``"policy_iteration"``
            (greedy policy, its visitation, explicit gradient).
        temperature: τ of soft value iteration.
        optimizer: a ``torch.optim`` name (``"adam"``, ``"sgd"``, ``"lbfgs"``, ...).
        lr: learning rate.
        l1, l2: weights of λ₁‖θ‖₁ + λ₂‖θ‖² on all parameters.
        grad_clip: clip the gradient's global norm to this value (None: no clipping).
        max_steps: step budget.
        tol: stop when ‖μ̃ − D‖∞ ≤ tol.
        planner_tol: tolerance of the planner (None: its dtype default).
        planner_max_iters: most planner sweeps per step.
        warm_start: start each soft planning and its adjoint solve from the last steps'
            solutions, extrapolated (``SoftValueIteration``; docs/concepts/planning.md).
        gradient: ``"implicit"`` or ``"unrolled"`` soft value iteration gradient.
        solver: how the soft planner solves an infinite horizon: ``"sweeps"``
            (Anderson-accelerated), ``"newton"`` (Newton's method, soft policy iteration) or
            ``"auto"`` (Newton up to 256 states at any γ < 1, and for γ ≥ 0.99 on grid- or
            chain-like tables; the sweeps otherwise; ``torch_irl.planning.soft.choose_solver``).
            Only the soft planner reads it.
        divergence_factor: the run has diverged when the visitation gap ‖μ̃ − D‖₁ stays
            above this multiple of its best value ...
        divergence_patience: ... for this many consecutive steps (0: never stop for it);
            the parameters are then put back to the best step's.
        divergence_floor: gaps up to ``divergence_factor`` × this fraction of the first
            step's gap never count as diverging: a run that has converged to there
            wanders about its optimum (Adam's constant step) without diverging.
        reward_limit: the run has also diverged when the learned reward's range
            max r − min r exceeds this multiple of ``temperature`` (None: no limit): beyond
            ~40τ the soft policy is deterministic to below float resolution, and no
            gradient information comes back.
    """

    planner: Literal["soft", "maxent_2008", "value_iteration", "policy_iteration"] = "soft"
    temperature: float = 1.0
    optimizer: str = "adam"
    lr: float = 0.05
    l1: float = 0.0
    l2: float = 0.0
    grad_clip: float | None = None
    max_steps: int = 500
    tol: float = 1e-4
    planner_tol: float | None = None
    planner_max_iters: int = 10_000
    warm_start: bool = True
    gradient: Literal["implicit", "unrolled"] = "implicit"
    solver: Literal["auto", "sweeps", "newton"] = "auto"
    divergence_factor: float = 2.0
    divergence_patience: int = 20
    divergence_floor: float = 0.01
    reward_limit: float | None = 1e6

    def __post_init__(self) -> None:
        check_field_types(self)
        require(
            self.planner in PLANNERS,
            "planner",
            f"must be one of {', '.join(map(repr, PLANNERS))}, got {self.planner!r}",
        )
        optimizer_class(self.optimizer)
        for name in ("temperature", "lr"):
            value = getattr(self, name)
            require(
                isinstance(value, int | float) and math.isfinite(value) and value > 0,
                name,
                f"must be a positive number, got {value!r}",
            )
        for name in ("l1", "l2", "tol"):
            value = getattr(self, name)
            require(
                isinstance(value, int | float) and math.isfinite(value) and value >= 0,
                name,
                f"must be a non-negative number, got {value!r}",
            )
        require(
            self.grad_clip is None or self.grad_clip > 0,
            "grad_clip",
            f"must be positive or None, got {self.grad_clip!r}",
        )
        require(self.max_steps >= 0, "max_steps", f"must be >= 0, got {self.max_steps}")
        require(
            self.planner_max_iters >= 1,
            "planner_max_iters",
            f"must be >= 1, got {self.planner_max_iters}",
        )
        require(
            self.gradient in ("implicit", "unrolled"),
            "gradient",
            f"must be 'implicit' or 'unrolled', got {self.gradient!r}",
        )
        require(
            self.solver in ("auto", "sweeps", "newton"),
            "solver",
            f"must be 'auto', 'sweeps' or 'newton', got {self.solver!r}",
        )
        require(
            not (self.solver == "newton" and self.gradient == "unrolled"),
            "solver",
            "'newton' needs gradient 'implicit' (unrolled sweeps)",
        )
        require(
            self.planner_tol is None or (math.isfinite(self.planner_tol) and self.planner_tol > 0),
            "planner_tol",
            f"must be positive or None, got {self.planner_tol!r}",
        )
        require(
            math.isfinite(self.divergence_factor) and self.divergence_factor > 1,
            "divergence_factor",
            f"must be > 1, got {self.divergence_factor!r}",
        )
        require(
            math.isfinite(self.divergence_floor) and 0 <= self.divergence_floor < 1,
            "divergence_floor",
            f"must be >= 0 and < 1, got {self.divergence_floor!r}",
        )
        require(
            self.divergence_patience >= 0,
            "divergence_patience",
            f"must be >= 0, got {self.divergence_patience}",
        )
        require(
            self.reward_limit is None or self.reward_limit > 0,
            "reward_limit",
            f"must be positive or None, got {self.reward_limit!r}",
        )


# ------------------------------------------------------------------------------ planners
class _Planner(Protocol):
    """What MaxEnt needs of a planner: the visitation D at a reward, with the start value
    p₀·V and the planner's metrics, and the policy the result reports. Its
    ``state_dict()`` is part of the trainer's checkpoint."""

    def visitation(
        self, r: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, dict[str, float]]: ...

    def policy(self, r: torch.Tensor) -> torch.Tensor: ...


class _Stateless:
    """A planner with nothing to checkpoint."""

    def __init__(self, mdp: TabularMDP, config: MaxEntConfig) -> None:
        self.mdp, self.config = mdp, config

    def state_dict(self) -> dict[str, Any]:
        return {}

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        if state:
            raise ValueError(f"the {self.config.planner} planner has no state, got {sorted(state)}")


def _metrics(res: PlanningResult) -> dict[str, float]:
    return {"planner/n_iters": float(res.n_iters), "planner/converged": float(res.converged)}


def _start_value(mdp: TabularMDP, res: PlanningResult) -> torch.Tensor:
    return mdp.initial @ (res.values[0] if res.values.ndim == 2 else res.values)


class _Soft(SoftValueIteration):
    """The max-causal-entropy dual: D = ∂(p₀·V)/∂r through soft value iteration (its warm
    starts are the module's state)."""

    def __init__(self, mdp: TabularMDP, config: MaxEntConfig) -> None:
        super().__init__(
            mdp,
            temperature=config.temperature,
            tol=config.planner_tol,
            max_iters=config.planner_max_iters,
            gradient=config.gradient,
            warm_start=config.warm_start,
            solver=config.solver,
        )

    def visitation(self, r: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, dict[str, float]]:
        r_leaf = r.detach().requires_grad_(True)
        res = self(r_leaf)
        start_value = _start_value(self.mdp, res)
        (visitation,) = torch.autograd.grad(start_value, r_leaf)
        info = _metrics(res)
        if self.last_adjoint_iters is not None:
            info["planner/adjoint_iters"] = float(self.last_adjoint_iters)
        return visitation, start_value.detach(), info

    def policy(self, r: torch.Tensor) -> torch.Tensor:
        # Plan from the warm start without moving it, so that resuming stays exact.
        return soft_value_iteration(
            self.mdp,
            r,
            temperature=self.temperature,
            tol=self.tol,
            max_iters=self.max_iters,
            values=self.warm_values,
            solver=self.solver,
        ).policy


class _Path(_Stateless):
    """Ziebart et al. 2008's Algorithm 1: D from its forward pass, not ∂(p₀·V)/∂r."""

    def __init__(self, mdp: TabularMDP, config: MaxEntConfig) -> None:
        check_path_mdp(mdp)
        super().__init__(mdp, config)

    def visitation(self, r: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, dict[str, float]]:
        res = path_maxent(self.mdp, r.detach(), temperature=self.config.temperature)
        visitation = state_visitation(self.mdp, res.policy, state_action=r.ndim == 2)
        return visitation, self.mdp.initial @ res.values[0], _metrics(res)

    def policy(self, r: torch.Tensor) -> torch.Tensor:
        return path_maxent(self.mdp, r, temperature=self.config.temperature).policy


class _Greedy(_Stateless):
    """The classic mode: the greedy policy of value or policy iteration, its visitation."""

    def __init__(
        self,
        plan: Callable[..., PlanningResult],
        mdp: TabularMDP,
        config: MaxEntConfig,
    ) -> None:
        super().__init__(mdp, config)
        self.plan = plan

    def visitation(self, r: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, dict[str, float]]:
        res = self.plan(self.mdp, r.detach(), tol=self.config.planner_tol)
        visitation = state_visitation(self.mdp, res.policy, state_action=r.ndim == 2)
        return visitation, _start_value(self.mdp, res), _metrics(res)

    def policy(self, r: torch.Tensor) -> torch.Tensor:
        return self.plan(self.mdp, r, tol=self.config.planner_tol).policy


#: The planners of :class:`MaxEntConfig`, by name: the one place that maps a name to one.
_PLANNERS: dict[str, Callable[[TabularMDP, MaxEntConfig], _Planner]] = {
    "soft": _Soft,
    "maxent_2008": _Path,
    "value_iteration": partial(_Greedy, value_iteration),
    "policy_iteration": partial(_Greedy, policy_iteration),
}
PLANNERS = tuple(_PLANNERS)


@dataclass(frozen=True)
class ExpertVisitation:
    """What MaxEnt needs of the expert: its visitation μ̃ and start distribution p̃₀.

    Attributes:
        visitation: (S,) or (S, A) (discounted) visitation, in the MDP's convention.
        start: (S,) start distribution.
    """

    visitation: torch.Tensor
    start: torch.Tensor

    @classmethod
    def from_demonstrations(
        cls, demos: Demonstrations, mdp: TabularMDP, *, state_action: bool = False
    ) -> ExpertVisitation:
        """Empirical μ̃ and p̃₀ of validated demonstrations.

        Raises:
            ValueError: invalid demonstrations, or one longer than the MDP's horizon (its
                later decisions would count in μ̃ but never in the learner's visitation).
        """
        demos.validate(mdp)
        if mdp.horizon is not None and int(demos.lengths.max()) > mdp.horizon:
            i = int(demos.lengths.argmax())
            raise ValueError(
                f"trajectory {i} has {int(demos.lengths[i])} decisions, more than the horizon "
                f"{mdp.horizon}"
            )
        return cls(
            visitation=demos.visitation(mdp, state_action=state_action),
            start=demos.start_distribution(mdp.n_states, dtype=mdp.dtype).to(mdp.device),
        )


def _step_metrics(
    loss: float,
    grad_norm: float,
    objective: float,
    gaps: tuple[float, float],
    spread: float,
    planner: dict[str, float],
) -> dict[str, float]:
    """A step's metrics (docs/algorithms/maxent.md#logged-metrics): the loss, the gradient's norm,
    the dual objective, ‖μ̃ − D‖₁ and ‖μ̃ − D‖∞, the reward's range, the planner's."""
    return {
        "train/loss": loss,
        "train/grad_norm": grad_norm,
        "irl/objective": objective,
        "irl/visitation_gap_l1": gaps[0],
        "irl/visitation_gap_linf": gaps[1],
        "irl/reward_range": spread,
        **planner,
    }


class MaxEntResult(RewardResult):
    """What :meth:`MaxEntIRL.fit` returns: ``reward`` (S,) or (S, A), ``policy`` its
    soft-optimal (classic mode: greedy) policy, ``history``, ``converged`` (the visitation gap
    fell below ``tol``), ``n_steps`` (optimiser steps), ``metrics``, ``status``."""


class MaxEntIRL(TrainingLoop[MaxEntResult]):
    """Fit a reward model to demonstrations by maximum entropy IRL.

    Args:
        mdp: the MDP (its discount and horizon are used everywhere).
        features: (S, F) or (S, A, F) features in the MDP's dtype.
        reward_model: an ``nn.Module`` mapping features to rewards (e.g. ``LinearReward``).
        demos: :class:`Demonstrations` (validated against the MDP) or an exact
            :class:`ExpertVisitation`.
        config: hyper-parameters.
        logger: optional ``logger(step, metrics)`` called after every step.

    ``fit(steps)`` runs until the visitation gap ‖μ̃ − D‖∞ ≤ ``tol`` or ``max_steps`` steps in
    all; it raises :class:`TrainingDiverged` on a non-finite loss or gradient (the parameters
    stay at the last good step) or when a divergence rule ends the run. ``planner`` is built
    once from ``config.planner``: a :class:`SoftValueIteration` for ``"soft"`` (its warm
    starts are its state, and so the checkpoint's), a stateless planner otherwise.

    Raises:
        ValueError: features of the wrong shape, demonstrations outside the MDP or empty.
        TypeError: an argument of the wrong type, features or reward model parameters of
            another dtype (or device) than the MDP's.
    """

    #: The checkpoint: the model, the optimiser, the planner's warm starts, the divergence
    #: rule's record (besides the loop's step and history).
    state = ("converged", "model", "optimizer", "planner", "_best", "_above")

    def __init__(
        self,
        mdp: TabularMDP,
        features: torch.Tensor,
        reward_model: nn.Module,
        demos: Demonstrations | ExpertVisitation,
        *,
        config: MaxEntConfig | None = None,
        logger: Logger | None = None,
    ) -> None:
        check_arguments(
            "MaxEntIRL",
            mdp=(mdp, TabularMDP),
            features=(features, torch.Tensor),
            reward_model=(reward_model, nn.Module),
            demos=(demos, (Demonstrations, ExpertVisitation)),
            config=(config, (MaxEntConfig, None)),
            logger=(logger, (Callable, None)),
        )
        self.config = config if config is not None else MaxEntConfig()
        check_reward_features(features, mdp)
        check_reward_model(reward_model, mdp)
        state_action = features.ndim == 3
        if isinstance(demos, Demonstrations):
            demos = ExpertVisitation.from_demonstrations(demos, mdp, state_action=state_action)
        expected = (mdp.n_states, mdp.n_actions) if state_action else (mdp.n_states,)
        if tuple(demos.visitation.shape) != expected:
            raise ValueError(
                f"expert visitation must have shape {expected} for these features, got "
                f"{tuple(demos.visitation.shape)}"
            )
        super().__init__(logger=logger)
        self.mdp = mdp.replace(initial=demos.start)
        self.planner = _PLANNERS[self.config.planner](self.mdp, self.config)
        self.expert = demos
        self.features = features
        self.model = reward_model
        self._scale = float(demos.visitation.sum())  # expected decisions per trajectory
        if not self._scale > 0:
            raise ValueError(
                "the demonstrations have no decisions (every trajectory has length 0): there "
                "is no visitation to match"
            )
        cfg = self.config
        opt_cls: Any = optimizer_class(cfg.optimizer)
        self.optimizer: torch.optim.Optimizer = opt_cls(self.model.parameters(), lr=cfg.lr)
        self.converged = False
        # The best step so far by the visitation gap, for the divergence rule.
        self._best: dict[str, Any] = {"gap": math.inf, "step": 0, "model": None}
        self._above = 0

    # ---------------------------------------------------------------------- pieces
    def reward(self) -> torch.Tensor:
        """The current reward r_θ (detached)."""
        with torch.no_grad():
            return self.model(self.features)

    def policy(self, reward: torch.Tensor | None = None) -> torch.Tensor:
        """The policy of the current (or given) reward under this trainer's planner."""
        return self.planner.policy(self.reward() if reward is None else reward.detach())

    def _visitation(self, r: torch.Tensor) -> tuple[torch.Tensor, float, dict[str, float]]:
        """(D, dual objective, planner metrics) at reward r."""
        visitation, start_value, info = self.planner.visitation(r)
        objective = float((r.detach() * self.expert.visitation).sum() - start_value)
        return visitation.detach(), objective, info

    def _penalty(self) -> torch.Tensor:
        cfg = self.config
        total = torch.zeros((), dtype=self.mdp.dtype)
        for p in self.model.parameters():
            if cfg.l1:
                total = total + cfg.l1 * p.abs().sum()
            if cfg.l2:
                total = total + cfg.l2 * (p**2).sum()
        return total

    def _diverged(self, what: str) -> TrainingDiverged:
        last = self.history[-1] if self.history else {}
        return TrainingDiverged(
            f"MaxEnt step {self.step}: {what}; the parameters are kept at the last good step; "
            f"last finite metrics: {last}"
        )

    def _closure(self, metrics: dict[str, float]) -> Callable[[], float]:
        def closure() -> float:
            self.optimizer.zero_grad()
            r = self.model(self.features)
            if not bool(torch.isfinite(r.detach()).all()):
                raise self._diverged("the reward is not finite")
            spread = float(r.detach().max() - r.detach().min())
            visitation, objective, info = self._visitation(r)
            gap = self.expert.visitation - visitation
            # −∂L/∂r, scaled by the expected number of decisions so that lr is scale-free.
            r.backward(-gap / self._scale)
            loss = -objective / self._scale
            if self.config.l1 or self.config.l2:
                penalty = self._penalty()
                if penalty.requires_grad:
                    penalty.backward()
                loss += float(penalty.detach())
            grads = [p.grad for p in self.model.parameters() if p.grad is not None]
            norms = [torch.linalg.vector_norm(g) for g in grads]
            grad_norm = float(
                norms[0] if len(norms) == 1 else torch.linalg.vector_norm(torch.stack(norms))
            )
            if not (math.isfinite(loss) and math.isfinite(grad_norm)):
                raise self._diverged(f"loss {loss} or gradient norm {grad_norm} is not finite")
            if self.config.grad_clip is not None:
                torch.nn.utils.clip_grad_norm_(self.model.parameters(), self.config.grad_clip)
            if not metrics:  # LBFGS evaluates several times; keep the first (at θ_k)
                abs_gap = gap.abs()
                gaps = float(abs_gap.sum()), float(abs_gap.max())
                metrics.update(_step_metrics(loss, grad_norm, objective, gaps, spread, info))
            return loss

        return closure

    # ----------------------------------------------------------------------- loop
    def _step(self) -> dict[str, float]:
        """One optimiser step (the gap ≤ ``tol`` at θ_k: converged, no step).

        Raises:
            TrainingDiverged: a non-finite loss or gradient (parameters stay at the last
                good step), or a divergence rule (they are the best step's).
        """
        metrics: dict[str, float] = {}
        snapshot = {k: v.detach().clone() for k, v in self.model.state_dict().items()}
        try:
            taken = linear_step(self, self._scale)
            if taken is not None:  # (the same step in one compiled call: trainers.fused)
                info = {"planner/n_iters": float(taken.n_iters), "planner/converged": 1.0}
                if self.mdp.horizon is None:  # (a finite horizon has no adjoint solve)
                    info["planner/adjoint_iters"] = 1.0
                gaps = taken.gap_l1, taken.gap_linf
                metrics = _step_metrics(
                    taken.loss, taken.grad_norm, taken.objective, gaps, taken.reward_range, info
                )
            else:
                self.optimizer.step(self._closure(metrics))
                # An optimiser may step to non-finite parameters after its last evaluation
                # (LBFGS moves without re-evaluating).
                if not all(bool(torch.isfinite(p).all()) for p in self.model.parameters()):
                    raise self._diverged("the optimiser stepped to non-finite parameters")
        except TrainingDiverged:
            self.model.load_state_dict(snapshot)
            raise
        self._watch_divergence(metrics, snapshot)
        if metrics["irl/visitation_gap_linf"] <= self.config.tol:
            # θ_k already matched; undo the step taken from it.
            self.model.load_state_dict(snapshot)
            self.converged = True
        else:
            self.step += 1
        return metrics

    def result(self) -> MaxEntResult:
        """The current reward, its policy and the training so far."""
        reward = self.reward()
        return MaxEntResult(reward=reward, policy=self.policy(reward), **self.outcome())

    def _status(self) -> str:
        tol = self.config.tol
        gap = self.history[-1]["irl/visitation_gap_linf"] if self.history else math.nan
        if self.converged:
            return f"converged: ‖μ̃ − D‖∞ = {gap:.2e} ≤ tol {tol:g} at step {self.step}"
        if self.step >= self.config.max_steps:
            return (
                f"step budget reached ({self.config.max_steps} steps): ‖μ̃ − D‖∞ = {gap:.2e} "
                f"> tol {tol:g}"
            )
        return f"step {self.step} of {self.config.max_steps}: ‖μ̃ − D‖∞ = {gap:.2e}"

    def _watch_divergence(
        self, metrics: dict[str, float], snapshot: dict[str, torch.Tensor]
    ) -> None:
        """The divergence rules (docs/algorithms/maxent.md#divergence): a gap above
        ``divergence_factor`` × its best (or × ``divergence_floor`` × the first step's gap,
        if that is larger) for ``divergence_patience`` steps in a row, or a reward range
        beyond ``reward_limit`` × τ, ends the run at the best parameters."""
        cfg, best = self.config, self._best
        gap, spread = metrics["irl/visitation_gap_l1"], metrics["irl/reward_range"]
        if cfg.reward_limit is not None and spread > cfg.reward_limit * cfg.temperature:
            self._fall_back(
                f"the reward's range {spread:.3g} exceeds reward_limit × temperature = "
                f"{cfg.reward_limit * cfg.temperature:g}"
            )
        if gap < best["gap"]:
            self._best = {"gap": gap, "step": self.step, "model": snapshot}
            self._above = 0
            return
        first = self.history[0]["irl/visitation_gap_l1"] if self.history else gap
        level = max(best["gap"], cfg.divergence_floor * first)
        if not cfg.divergence_patience or gap <= cfg.divergence_factor * level:
            self._above = 0
            return
        self._above += 1
        if self._above >= cfg.divergence_patience:
            what = (
                f"its best ({best['gap']:.3g})"
                if level == best["gap"]
                else f"divergence_floor × the first step's gap ({level:.3g})"
            )
            self._fall_back(
                f"the visitation gap ‖μ̃ − D‖₁ = {gap:.3g} has stayed above "
                f"{cfg.divergence_factor:g}× {what} for {cfg.divergence_patience} steps"
            )

    def _fall_back(self, what: str) -> None:
        best = self._best
        if best["model"] is not None:
            self.model.load_state_dict(best["model"])
        raise TrainingDiverged(
            f"MaxEnt step {self.step}: {what}: the optimisation diverges (a learning rate of "
            f"{self.config.lr:g} too large?); the parameters are those of step {best['step']}, "
            f"whose gap {best['gap']:.3g} was the best"
        )

    def named_parameters(self) -> Iterator[tuple[str, torch.Tensor]]:
        """The reward model's parameters, for histograms."""
        for name, p in self.model.named_parameters():
            yield name, p.detach()

    def figures(self) -> dict[str, np.ndarray]:
        """None: MaxEnt's pictures are the reward and policy images the runner draws."""
        return {}
