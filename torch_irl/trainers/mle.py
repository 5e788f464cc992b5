"""Maximum-likelihood IRL: the dynamic discrete choice model of econometrics (Rust 1987,
nested fixed point), and maximum-likelihood IRL in machine learning.

Observed choices (s_i, a_i) are modelled as draws from the soft-optimal policy of a reward
r_θ, the Boltzmann policy of the soft Bellman fixed point at temperature τ:

    L(θ) = Σ_i log π_θ(a_i | s_i),   π_θ(a|s) = exp((Q_θ(s, a) − V_θ(s))/τ).

With type-1 extreme-value choice shocks of scale 1 (Rust's model) π_θ is exactly the
conditional choice probability at τ = 1: τ fixes the scale of the reward, which is not
identified otherwise (doubling r and τ leaves π unchanged). The log-likelihood is
differentiated through the implicit backward pass of soft value iteration
(``torch_irl.planning.soft``): the inner fixed point is solved, never unrolled, by sweeps or by
Newton's method (``solver``), and its second derivatives are exact (autograd through the
differentiable backward pass), so the optimiser is Newton's method on L with a line search,
BHHH (the outer product of the per-observation scores) or L-BFGS. A finite horizon gives a
time-indexed policy and L = Σ_i log π_{θ,t_i}(a_i | s_i).

What the result holds (the Hessian, per-observation scores, their units) is what
:mod:`torch_irl.inference` turns into standard errors.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
import torch
from torch import nn
from torch.func import functional_call

from torch_irl.data import Demonstrations, Panel
from torch_irl.features import check_reward_features
from torch_irl.fieldtypes import check_field_types, require
from torch_irl.mdp import TabularMDP
from torch_irl.planning import soft_value_iteration
from torch_irl.planning.tangents import log_policy_jacobian
from torch_irl.rewards import check_reward_model
from torch_irl.trainers.loop import TrainingLoop
from torch_irl.trainers.protocol import Logger, RewardResult, check_arguments

__all__ = [
    "ChoiceData",
    "MLEConfig",
    "MLEResult",
    "MaximumLikelihoodIRL",
    "choice_log_likelihood",
]


@dataclass(frozen=True)
class MLEConfig:
    """Hyper-parameters of :class:`MaximumLikelihoodIRL` (docs/algorithms/maximum_likelihood.md).

    Attributes:
        optimizer: ``"newton"`` (Newton's method on L with a backtracking line search; the
            outer product of scores where the Hessian is not negative definite), ``"bhhh"``
            (Berndt, Hall, Hall & Hausman 1974: the outer product of scores as the curvature)
            or ``"lbfgs"`` (for reward models with many parameters, e.g. an MLP).
        max_steps: the most optimiser iterations.
        tol: stop when the predicted gain of another step, ½ gᵀM⁻¹g, is ≤ tol (in
            log-likelihood units), M the curvature: the negative Hessian (newton) or the
            outer product of the scores (bhhh; lbfgs, which only tests it).
        temperature: τ, the scale of the choice shocks (1: Rust's normalisation).
        solver: how the inner fixed point is solved (``"auto"``, ``"sweeps"``, ``"newton"``;
            ``torch_irl.soft_value_iteration``).
        planner_tol: the inner fixed point's tolerance (None: its dtype default).
        planner_max_iters: the inner solver's most sweeps.
    """

    optimizer: Literal["newton", "bhhh", "lbfgs"] = "newton"
    max_steps: int = 100
    tol: float = 1e-8
    temperature: float = 1.0
    solver: Literal["auto", "sweeps", "newton"] = "auto"
    planner_tol: float | None = None
    planner_max_iters: int = 100_000

    def __post_init__(self) -> None:
        check_field_types(self)
        require(
            self.optimizer in ("newton", "bhhh", "lbfgs"),
            "optimizer",
            f"must be 'newton', 'bhhh' or 'lbfgs', got {self.optimizer!r}",
        )
        require(self.max_steps >= 1, "max_steps", f"must be >= 1, got {self.max_steps}")
        require(
            math.isfinite(self.tol) and self.tol > 0,
            "tol",
            f"must be a positive number, got {self.tol}",
        )
        require(
            math.isfinite(self.temperature) and self.temperature > 0,
            "temperature",
            f"must be a positive number, got {self.temperature}",
        )
        require(
            self.solver in ("auto", "sweeps", "newton"),
            "solver",
            f"must be 'auto', 'sweeps' or 'newton', got {self.solver!r}",
        )
        require(
            self.planner_tol is None or (math.isfinite(self.planner_tol) and self.planner_tol > 0),
            "planner_tol",
            f"must be a positive number, got {self.planner_tol}",
        )
        require(
            self.planner_max_iters >= 1,
            "planner_max_iters",
            f"must be >= 1, got {self.planner_max_iters}",
        )


@dataclass(frozen=True)
class ChoiceData:
    """Observed choices, grouped by cell (the distinct (t,) s, a they fall in).

    Attributes:
        cells: (C, 2) distinct (state, action), or (C, 3) (period, state, action) for a
            finite horizon.
        counts: (C,) the observations in each cell.
        observation_cells: (R,) the cell of each observation.
        observation_units: (R,) the unit (panel unit, or trajectory) of each observation.
        n_units: the number of units.
    """

    cells: torch.Tensor
    counts: torch.Tensor
    observation_cells: torch.Tensor
    observation_units: torch.Tensor
    n_units: int

    @property
    def n_observations(self) -> int:
        """R."""
        return int(self.observation_cells.shape[0])

    @classmethod
    def of(
        cls,
        states: torch.Tensor,
        actions: torch.Tensor,
        units: torch.Tensor,
        *,
        periods: torch.Tensor | None = None,
    ) -> ChoiceData:
        """Group (R,) observations (with their (R,) periods for a finite horizon)."""
        columns = [states, actions] if periods is None else [periods, states, actions]
        keys = torch.stack([c.to(torch.int64) for c in columns], dim=1)
        cells, inverse, counts = torch.unique(keys, dim=0, return_inverse=True, return_counts=True)
        n_units = int(units.max()) + 1 if units.numel() else 0
        return cls(cells, counts, inverse, units.to(torch.int64), n_units)

    @classmethod
    def from_panel(cls, panel: Panel, *, horizon: int | None = None) -> ChoiceData:
        """Every row of a panel; with a horizon, the period of a row is its position since
        its unit's first row.

        Raises:
            ValueError: a row whose period is not below the horizon.
        """
        periods = None
        if horizon is not None:
            first = torch.zeros(panel.n_units, dtype=torch.int64).scatter_reduce(
                0, panel.unit, panel.time, reduce="amin", include_self=False
            )
            periods = panel.time - first[panel.unit]
            late = periods >= horizon
            if bool(late.any()):
                row = int(late.nonzero()[0])
                raise ValueError(
                    f"{panel.locate(row)}: period {int(periods[row])} of its unit is beyond "
                    f"the horizon {horizon}"
                )
        return cls.of(panel.state, panel.action, panel.unit, periods=periods)

    @classmethod
    def from_demonstrations(cls, demos: Demonstrations, *, horizon: int | None) -> ChoiceData:
        """Every decision of the demonstrations; a trajectory is a unit and its step index the
        period."""
        mask = demos.mask
        units = torch.arange(demos.n_trajectories)[:, None].expand_as(mask)[mask]
        periods = None
        if horizon is not None:
            periods = torch.arange(demos.max_length)[None, :].expand_as(mask)[mask]
        states, actions = demos.pairs()
        return cls.of(states, actions, units, periods=periods)


def choice_log_likelihood(log_policy: torch.Tensor, data: ChoiceData) -> torch.Tensor:
    """L = Σ_c n_c log π(a_c | s_c) (log π_t for a time-indexed (H, S, A) log-policy).

    Args:
        log_policy: (S, A) or (H, S, A) log-policy, differentiable.
        data: the choices.

    Returns:
        The scalar log-likelihood (−inf if an observed choice has probability 0).
    """
    return (data.counts.to(log_policy.dtype) * _cell_log_policy(log_policy, data)).sum()


def _cell_log_policy(log_policy: torch.Tensor, data: ChoiceData) -> torch.Tensor:
    idx = tuple(data.cells.to(log_policy.device).T)
    return log_policy[idx]


@dataclass(frozen=True, kw_only=True)
class MLEResult(RewardResult):
    """What :meth:`MaximumLikelihoodIRL.fit` returns: the fields of
    :class:`~torch_irl.trainers.protocol.RewardResult` (``reward`` r_θ̂, ``policy`` its
    soft-optimal policy, ``history``, ``converged``, ``n_steps``, ``metrics``, ``status``,
    ``warnings``), and:

    Attributes:
        theta: (P,) the estimate θ̂ (the reward model's parameters, flattened).
        parameter_names: one name per θ component.
        log_likelihood: L(θ̂).
        hessian: (P, P) ∂²L/∂θ² at θ̂ (exact, by autograd through the fixed point).
        cell_scores: (C, P) ∂ log π(a_c|s_c)/∂θ at θ̂, the score of one observation of
            each cell of ``choices``.
        choices: the observations.
    """

    theta: torch.Tensor
    parameter_names: tuple[str, ...]
    log_likelihood: float
    hessian: torch.Tensor = field(repr=False)
    cell_scores: torch.Tensor = field(repr=False)
    choices: ChoiceData = field(repr=False)

    @property
    def n_observations(self) -> int:
        """The number of observed choices."""
        return self.choices.n_observations


def _parameter_names(model: nn.Module, names: Sequence[str] | None) -> tuple[str, ...]:
    params = dict(model.named_parameters())
    total = sum(p.numel() for p in params.values())
    if names is not None:
        out = tuple(str(n) for n in names)
        if len(out) != total:
            raise ValueError(
                f"parameter_names lists {len(out)} names but the reward model has {total} "
                "parameters"
            )
        if len(set(out)) != len(out):
            raise ValueError(f"parameter_names must be distinct, got {list(out)}")
        return out
    generated = []
    for name, p in params.items():
        if p.numel() == 1:
            generated.append(name)
        else:
            generated += [f"{name}[{i}]" for i in range(p.numel())]
    return tuple(generated)


class MaximumLikelihoodIRL(TrainingLoop[MLEResult]):
    """Fit a reward model to observed choices by maximum likelihood (NFXP).

    Args:
        mdp: the model's MDP: its transitions (e.g. estimated from the same data,
            :func:`torch_irl.estimate_transitions`), discount and horizon.
        features: (S, A, F) (or (S, F)) features in the MDP's dtype.
        reward_model: an ``nn.Module`` mapping the features to the reward (a
            ``LinearReward`` for the econometric model, an ``MLPReward``); its parameters
            are θ (the estimate starts from their current values).
        data: the observed choices: a :class:`Panel` (every row; a unit is a panel unit), or
            :class:`Demonstrations` (every decision; a unit is a trajectory).
        parameter_names: one name per parameter (default: the model's parameter names, e.g.
            ``weight[0]``); a linear reward's names are its features' names.
        config: hyper-parameters.
        logger: optional ``logger(step, metrics)`` called after every step.

    Raises:
        TypeError: an argument of the wrong type, or a model or features of another dtype.
        ValueError: features of the wrong shape, data outside the MDP or taking an action
            not allowed where it was taken or in a terminal state (where no choice is
            made), no observations, or observations that all take one action (the
            likelihood then grows without bound).
    """

    #: The checkpoint: θ and the inner solve's warm start (besides the loop's step and
    #: history).
    state = ("converged", "theta", "_values")

    def __init__(
        self,
        mdp: TabularMDP,
        features: torch.Tensor,
        reward_model: nn.Module,
        data: Panel | Demonstrations,
        *,
        parameter_names: Sequence[str] | None = None,
        config: MLEConfig | None = None,
        logger: Logger | None = None,
    ) -> None:
        check_arguments(
            "MaximumLikelihoodIRL",
            mdp=(mdp, TabularMDP),
            features=(features, torch.Tensor),
            reward_model=(reward_model, nn.Module),
            data=(data, (Panel, Demonstrations)),
            config=(config, (MLEConfig, None)),
            logger=(logger, (Callable, None)),
        )
        self.config = config if config is not None else MLEConfig()
        check_reward_features(features, mdp)
        check_reward_model(reward_model, mdp)
        if isinstance(data, Panel):
            if (data.n_states, data.n_actions) != (mdp.n_states, mdp.n_actions):
                raise ValueError(
                    f"the panel has S = {data.n_states}, A = {data.n_actions} but the MDP has "
                    f"S = {mdp.n_states}, A = {mdp.n_actions}"
                )
            choices = ChoiceData.from_panel(data, horizon=mdp.horizon)
        else:
            data.validate(mdp)
            choices = ChoiceData.from_demonstrations(data, horizon=mdp.horizon)
        if choices.n_observations == 0:
            raise ValueError("there are no observed choices to fit")
        actions = choices.cells[:, -1].unique()
        if actions.numel() < 2:
            raise ValueError(
                f"every observed choice is action {int(actions[0])}: without variation in the "
                "actions the likelihood grows without bound and θ is not identified"
            )
        state_action = choices.cells[:, -2:]
        allowed = mdp.allowed[state_action[:, 0], state_action[:, 1]]
        if not bool(allowed.all()):
            s, a = (int(v) for v in state_action[~allowed][0])
            raise ValueError(f"an observed choice takes action {a} in state {s}, not allowed there")
        ended = mdp.terminal[state_action[:, 0]]
        if bool(ended.any()):
            n_ended = int(choices.counts[ended].sum())
            raise ValueError(
                f"{n_ended} observed choice(s) are in terminal states (the first in state "
                f"{int(state_action[ended][0, 0])}), where no choice is made: leave those rows "
                "out of the data, or make the state non-terminal"
            )
        super().__init__(logger=logger)
        self.mdp, self.features, self.model = mdp, features, reward_model
        self.choices = choices
        self.parameter_names = _parameter_names(reward_model, parameter_names)
        self._shapes = [(n, p.shape) for n, p in reward_model.named_parameters()]
        self.theta = torch.cat([p.detach().reshape(-1) for p in reward_model.parameters()])
        self.converged = False
        self._values: torch.Tensor | None = None  # the inner solve's warm start
        self._final: MLEResult | None = None

    # ---------------------------------------------------------------------- maths
    def reward(self, theta: torch.Tensor) -> torch.Tensor:
        """r_θ, differentiable in the flat parameter vector θ."""
        params: dict[str, torch.Tensor] = {}
        offset = 0
        for name, shape in self._shapes:
            size = int(math.prod(shape))
            params[name] = theta[offset : offset + size].reshape(shape)
            offset += size
        reward: torch.Tensor = functional_call(self.model, params, (self.features,))
        return reward

    def _plan(self, theta: torch.Tensor, *, twice: bool) -> Any:
        cfg = self.config
        # A finite horizon's backward pass is once differentiable: unroll it for a Hessian.
        gradient: Literal["implicit", "unrolled"] = (
            "unrolled" if twice and self.mdp.horizon is not None else "implicit"
        )
        return soft_value_iteration(
            self.mdp,
            self.reward(theta),
            temperature=cfg.temperature,
            tol=cfg.planner_tol,
            max_iters=cfg.planner_max_iters,
            values=self._values,
            solver=cfg.solver,
            gradient=gradient,
        )

    def log_likelihood(self, theta: torch.Tensor) -> float:
        """L(θ) (no gradient)."""
        with torch.no_grad():
            return float(
                choice_log_likelihood(self._plan(theta, twice=False).log_policy, self.choices)
            )

    def _value_and_grad(
        self, theta: torch.Tensor, *, hessian: bool
    ) -> tuple[float, torch.Tensor, torch.Tensor | None, Any]:
        """(L, ∂L/∂θ, ∂²L/∂θ² or None, the plan) at θ."""
        theta = theta.detach().requires_grad_(True)
        plan = self._plan(theta, twice=hessian)
        value = choice_log_likelihood(plan.log_policy, self.choices)
        (grad,) = torch.autograd.grad(value, theta, create_graph=hessian)
        hess = None
        if hessian:
            rows = [
                torch.autograd.grad(grad[i], theta, retain_graph=i + 1 < len(grad))[0]
                for i in range(len(grad))
            ]
            hess = torch.stack(rows).detach()
            hess = 0.5 * (hess + hess.T)
        return float(value.detach()), grad.detach(), hess, plan

    def _cell_scores(self, theta: torch.Tensor) -> torch.Tensor:
        """(C, P): ∂ log π(a_c|s_c)/∂θ, by forward-mode derivatives of the fixed point (one
        factorisation for all parameters: ``torch_irl.planning.tangents``)."""
        theta = theta.detach()
        with torch.no_grad():
            plan = self._plan(theta, twice=False)
        jacobian = self._reward_jacobian(theta)
        tangents = log_policy_jacobian(
            self.mdp, plan.log_policy, jacobian, temperature=self.config.temperature
        )
        return _cell_log_policy(tangents, self.choices)

    def _reward_jacobian(self, theta: torch.Tensor) -> torch.Tensor:
        """(S, A, P) ∂r/∂θ by the double-backward trick: the vector-Jacobian product
        g(w) = (∂r/∂θ)ᵀw is linear in w, and the gradient in w of its k-th entry is the k-th
        column (``torch.autograd.functional.jvp`` does the same, but its first call imports
        sympy: a third of a second)."""
        leaf = theta.detach().requires_grad_(True)
        with torch.enable_grad():
            reward = self.reward(leaf)
            w = torch.zeros_like(reward, requires_grad=True)
            (vjp,) = torch.autograd.grad(reward, leaf, w, create_graph=True)
            columns = [
                torch.autograd.grad(vjp[k], w, retain_graph=k + 1 < len(vjp))[0]
                if vjp[k].requires_grad
                else torch.zeros_like(reward)  # a parameter the reward does not use
                for k in range(len(vjp))
            ]
        return torch.stack(columns, dim=-1).detach()

    def _bhhh(self, scores: torch.Tensor) -> torch.Tensor:
        """Σ_i s_i s_iᵀ from the cell scores."""
        counts = self.choices.counts.to(scores.dtype)
        return (scores * counts[:, None]).T @ scores

    # ----------------------------------------------------------------------- loop
    def _direction(
        self, theta: torch.Tensor, grad: torch.Tensor, hess: torch.Tensor | None
    ) -> tuple[torch.Tensor, str]:
        """The ascent direction and which curvature gave it."""
        if self.config.optimizer == "newton" and hess is not None:
            chol, info = torch.linalg.cholesky_ex(-hess)
            if int(info) == 0:  # else not negative definite here: the outer product instead
                return torch.cholesky_solve(grad[:, None], chol)[:, 0], "newton"
        outer = self._bhhh(self._cell_scores(theta))
        scale = float(outer.diagonal().max()) if outer.numel() else 1.0
        eye = torch.eye(len(grad), dtype=grad.dtype)
        direction = torch.linalg.solve(outer + 1e-12 * max(scale, 1e-300) * eye, grad)
        return direction, "bhhh"

    def _step(self) -> dict[str, float]:
        """One Newton (or BHHH) step with a line search, or one L-BFGS call; ``fit``
        iterates until the predicted gain ≤ ``tol`` or ``max_steps`` steps in all."""
        if self.config.optimizer == "lbfgs":
            return self._lbfgs_step()
        return self._newton_step()

    def _newton_step(self) -> dict[str, float]:
        cfg = self.config
        value, grad, hess, plan = self._value_and_grad(
            self.theta, hessian=cfg.optimizer == "newton"
        )
        direction, used = self._direction(self.theta, grad, hess)
        gain = 0.5 * float(grad @ direction)
        metrics = {
            "train/log_likelihood": value,
            "train/loss": -value / self.choices.n_observations,
            "train/grad_norm": float(grad.norm()),
            "train/predicted_gain": gain,
            "train/newton_step": float(used == "newton"),
            "planner/n_iters": float(plan.n_iters),
            "planner/converged": float(plan.converged),
        }
        self._values = plan.values.detach() if plan.values.ndim == 1 else None
        # Within tol the last (full) step is still taken: near the maximum Newton's step is
        # quadratically accurate, and it costs one more solve.
        final = gain <= cfg.tol
        step, new = 1.0, value
        slope = float(grad @ direction)
        for _ in range(40):  # backtracking (Armijo) on L
            candidate = self.theta + step * direction
            new = self.log_likelihood(candidate)
            if math.isfinite(new) and new >= value + 1e-4 * step * slope:
                break
            if final:  # at rounding level: no step can be verified, θ_k is the estimate
                break
            step *= 0.5
        else:
            self.converged = True  # no ascent in floating point: θ_k is as good as it gets
            return {**metrics, "train/step_size": 0.0}
        if math.isfinite(new) and new >= value:
            self.theta = candidate.detach()
        else:
            step = 0.0
        self.step += 1
        self.converged = final
        return {**metrics, "train/step_size": step}

    def _lbfgs_step(self) -> dict[str, float]:
        theta = self.theta.clone().requires_grad_(True)
        n = self.choices.n_observations
        optimizer = torch.optim.LBFGS(  # on −L/n: its gradient tolerance is ours over n
            [theta],
            lr=1.0,
            max_iter=20,
            tolerance_grad=self.config.tol / n,
            tolerance_change=1e-15,
            line_search_fn="strong_wolfe",
        )
        first: dict[str, float] = {}

        def closure() -> float:
            optimizer.zero_grad()
            plan = self._plan(theta, twice=False)
            value = choice_log_likelihood(plan.log_policy, self.choices)
            loss = -value / self.choices.n_observations
            loss.backward()
            if not first:
                assert theta.grad is not None
                first.update(
                    {
                        "train/log_likelihood": float(value.detach()),
                        "train/loss": float(loss.detach()),
                        "train/grad_norm": float(theta.grad.norm()) * self.choices.n_observations,
                        "planner/n_iters": float(plan.n_iters),
                        "planner/converged": float(plan.converged),
                    }
                )
            return float(loss.detach())

        value, grad, _, _ = self._value_and_grad(self.theta, hessian=False)
        # The stopping rule of the others, with the outer product of the scores as the
        # curvature: an absolute gradient tolerance would meet the inner solve's noise.
        direction, _ = self._direction(self.theta, grad, None)
        gain = 0.5 * float(grad @ direction)
        if gain <= self.config.tol:
            self.converged = True
            return {
                "train/log_likelihood": value,
                "train/grad_norm": float(grad.norm()),
                "train/predicted_gain": gain,
            }
        optimizer.step(closure)
        self.theta = theta.detach()
        self.step += 1
        return {**first, "train/predicted_gain": gain}

    # --------------------------------------------------------------------- results
    def _status(self) -> str:
        last = self.history[-1] if self.history else {}
        gain = last.get("train/predicted_gain", math.nan)
        what = "predicted gain"
        if self.converged:
            return f"converged at step {self.step}: {what} {gain:.2e} ≤ tol {self.config.tol:g}"
        if self.step >= self.config.max_steps:
            return f"step budget reached ({self.config.max_steps} steps): {what} {gain:.2e}"
        return f"step {self.step} of {self.config.max_steps}: {what} {gain:.2e}"

    def result(self) -> MLEResult:
        """The estimate so far, with the Hessian and scores at it."""
        if self._final is not None and self._final.n_steps == self.step and self.done:
            return self._final
        value, _, hess, plan = self._value_and_grad(self.theta, hessian=True)
        assert hess is not None
        scores = self._cell_scores(self.theta)
        warnings = []
        if not self.converged:
            warnings.append(
                f"the estimate did not converge ({self._status()}): its standard errors "
                "describe a point that is not the maximum"
            )
        if not bool(plan.converged):
            warnings.append("the inner fixed point did not meet its tolerance at the estimate")
        with torch.no_grad():
            reward = self.reward(self.theta)
        metrics = {
            "train/log_likelihood": value,
            "mle/log_likelihood_per_observation": value / self.choices.n_observations,
            "mle/n_observations": float(self.choices.n_observations),
            "mle/n_units": float(self.choices.n_units),
            **{
                f"estimate/{n}": float(v)
                for n, v in zip(self.parameter_names, self.theta, strict=True)
            },
        }
        result = MLEResult(
            reward=reward,
            policy=plan.policy.detach(),
            history=list(self.history),
            converged=self.converged,
            n_steps=self.step,
            metrics=metrics,
            status=self._status(),
            warnings=tuple(warnings),
            theta=self.theta.clone(),
            parameter_names=self.parameter_names,
            log_likelihood=value,
            hessian=hess,
            cell_scores=scores.detach(),
            choices=self.choices,
        )
        if self.done:
            self._final = result
        return result

    def named_parameters(self) -> Iterator[tuple[str, torch.Tensor]]:
        """θ̂ by name (one scalar per parameter), for histograms and ``parameters.pt``."""
        yield "theta", self.theta.clone()

    def figures(self) -> dict[str, np.ndarray]:
        """None: the estimates are tables (``torch_irl.inference``)."""
        return {}

    # --------------------------------------------------------------------- resume
    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        """Restore :meth:`state_dict` output (from a trainer built with the same arguments).

        Raises:
            ValueError: a θ of another size, or a key missing or foreign.
        """
        theta = state.get("theta")
        if isinstance(theta, torch.Tensor) and tuple(theta.shape) != tuple(self.theta.shape):
            raise ValueError(
                f"the saved θ has shape {tuple(theta.shape)}, this model {tuple(self.theta.shape)}"
            )
        super().load_state_dict(state)
        self._final = None
