"""Linear-programming IRL (Ng & Russell 2000, Section 3: finite state spaces).

Given a deterministic expert policy π, find the state reward R under which π is optimal and
as far from ambiguous as possible:

    maximise   Σ_s min_{a ≠ π(s)} (P_π(s) − P_a(s)) (I − γP_π)⁻¹ R  −  λ‖R‖₁
    subject to (P_π(s) − P_a(s)) (I − γP_π)⁻¹ R ≥ 0   for every s and allowed a ≠ π(s),
               |R_s| ≤ R_max.

The peers write (I − γP_π)⁻¹ out, a dense S × S matrix that makes every constraint row dense
(S²·(A − 1) entries). Here the values are variables instead, V = (I − γP_π)⁻¹R written as the
sparse equalities V − γP_πV − R = 0, so that each constraint row holds the 2K successors of
two actions and the whole program has O(S·A·K) entries; the optimum is the same. SciPy's
HiGHS solves it.

The program is homogeneous in R_max (every constraint is linear with a zero right-hand side,
the bounds are ±R_max, the objective is linear), so its solution for R_max is R_max times
its solution for 1. It is solved for 1 and scaled: HiGHS's tolerances are absolute (10⁻⁷)
and it takes bounds of 10²⁰ for infinite, so solving at R_max = 10⁻⁹ gave a reward five
times off its optimum silently, and at 10²⁰ an "unbounded" program.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Literal

import numpy as np
import torch

from torch_irl.data import Demonstrations
from torch_irl.fieldtypes import check_field_types, require
from torch_irl.mdp import TabularMDP
from torch_irl.planning import value_iteration
from torch_irl.trainers.loop import TrainingLoop
from torch_irl.trainers.protocol import Logger, RewardResult, check_arguments

__all__ = [
    "LP_MAX_STATES",
    "LPIRLConfig",
    "LPIRLResult",
    "LPSolution",
    "LinearProgrammingIRL",
    "deterministic_actions",
    "lp_irl",
    "policy_from_demonstrations",
]

#: The default limit on S: HiGHS's time grows like S^2.3 on grid worlds (24-32 s at 4,096
#: states, 275-311 s at 10,000 on a 2-core machine; docs/algorithms/lp_irl.md#scale).
LP_MAX_STATES = 5_000

#: The largest R_max of a config: a run squares rewards (their correlation with the true
#: reward, TensorBoard's histograms), which overflows float64 past about 1e154.
_R_MAX_LIMIT = 1e100

#: How far from one-hot a row of a "deterministic" policy may be.
_ONE_HOT_ATOL = 1e-9


@dataclass(frozen=True)
class LPSolution:
    """What :func:`lp_irl` returns.

    Attributes:
        reward: (S,) the recovered state reward (0 on terminal states).
        values: (S,) its values under the expert policy, (I − γP_π)⁻¹R.
        objective: the program's optimum, margin − λ‖R‖₁.
        margin: Σ_s min_{a ≠ π(s)} (P_π(s) − P_a(s))V, the first term.
        n_variables, n_constraints: the size of the program.
        seconds: time HiGHS took.
    """

    reward: torch.Tensor
    values: torch.Tensor
    objective: float
    margin: float
    n_variables: int
    n_constraints: int
    seconds: float


def deterministic_actions(mdp: TabularMDP, policy: torch.Tensor) -> torch.Tensor:
    """The (S,) actions of a deterministic policy, given as (S,) indices or a one-hot (S, A).

    Raises:
        ValueError: a time-indexed or wrongly shaped policy, a row that is not one-hot on a
            state that decides (the state and its probabilities are named), or an action
            that is not allowed.
    """
    if not isinstance(policy, torch.Tensor):
        raise TypeError(f"policy must be a torch.Tensor, got {type(policy).__name__}")
    decides = mdp.decides.cpu()
    policy = policy.detach().cpu()
    if policy.ndim == 1 and not policy.dtype.is_floating_point:
        if tuple(policy.shape) != (mdp.n_states,):
            raise ValueError(f"policy must have {mdp.n_states} actions, got {policy.shape[0]}")
        actions = policy.to(torch.int64)
        if bool(((actions < 0) | (actions >= mdp.n_actions)).any()):
            raise ValueError(f"policy actions must lie in [0, {mdp.n_actions})")
    elif policy.ndim == 2 and tuple(policy.shape) == (mdp.n_states, mdp.n_actions):
        actions = policy.argmax(-1)
        one_hot = torch.nn.functional.one_hot(actions, mdp.n_actions).to(policy.dtype)
        # (written so that NaN counts as off: a comparison with NaN is False)
        close = ((policy - one_hot).abs() <= _ONE_HOT_ATOL).all(-1)
        off = ~close & decides.any(-1)
        if bool(off.any()):
            s = int(off.nonzero()[0])
            probs = [round(float(p), 4) for p in policy[s]]
            raise ValueError(
                f"LP IRL needs a deterministic expert policy, but state {s} has π = {probs} "
                f"({int(off.sum())} such states); use an optimal (not soft) expert"
            )
    else:
        raise ValueError(
            "policy must be (S,) actions or a stationary (S, A) policy with S = "
            f"{mdp.n_states}, A = {mdp.n_actions}; got {tuple(policy.shape)}"
        )
    bad = decides.any(-1) & ~decides.gather(1, actions[:, None]).squeeze(1)
    if bool(bad.any()):
        s = int(bad.nonzero()[0])
        raise ValueError(f"policy takes action {int(actions[s])} in state {s}, not allowed there")
    return actions


def policy_from_demonstrations(mdp: TabularMDP, demos: Demonstrations) -> torch.Tensor:
    """The (S,) most frequent demonstrated action of every state (ties: the lowest index).

    Raises:
        ValueError: demonstrations outside the MDP, or a state that decides but was never
            visited (the LP needs the policy everywhere; the states are named).
    """
    demos.validate(mdp)
    states, actions = demos.pairs()
    counts = torch.zeros(mdp.n_states, mdp.n_actions, dtype=torch.int64)
    counts.index_put_((states, actions), torch.ones_like(states), accumulate=True)
    unseen = mdp.decides.cpu().any(-1) & (counts.sum(-1) == 0)
    if bool(unseen.any()):
        first = [int(s) for s in unseen.nonzero().flatten()[:5]]
        raise ValueError(
            f"the demonstrations never visit {int(unseen.sum())} state(s) where the agent "
            f"decides (e.g. {first}); LP IRL needs the expert's action in every state: give "
            "more demonstrations or use the expert's policy (trainer.policy: expert)"
        )
    return counts.argmax(-1)


def _check_r_max(r_max: float, discount: float) -> None:
    """R_max must be positive, and the values it allows, up to R_max/(1 − γ), finite."""
    if not (np.isfinite(r_max) and r_max > 0):
        raise ValueError(f"r_max must be positive, got {r_max}")
    if not np.isfinite(r_max / (1.0 - discount)):
        raise ValueError(
            f"r_max = {r_max:g} is too large: the values reach r_max/(1 − γ) = "
            f"{r_max:g}/{1.0 - discount:g}, beyond float64"
        )


def _check_mdp(mdp: TabularMDP, max_states: int) -> None:
    mdp.check_discounted("LP IRL (Ng & Russell's finite form)")
    if mdp.n_states > max_states:
        raise ValueError(
            f"LP IRL is limited to {max_states} states (max_states) and this MDP has "
            f"{mdp.n_states}: the program has S·(A − 1) = {mdp.n_states * (mdp.n_actions - 1)} "
            "constraints; raise max_states knowingly, or use MaxEnt IRL"
        )


def lp_irl(
    mdp: TabularMDP,
    policy: torch.Tensor,
    *,
    r_max: float = 1.0,
    l1: float = 0.0,
    max_states: int = LP_MAX_STATES,
) -> LPSolution:
    """Solve Ng & Russell's finite-state linear program for a state reward.

    Args:
        mdp: a discounted MDP (γ < 1, no horizon).
        policy: the deterministic expert policy, (S,) actions or one-hot (S, A).
        r_max: the bound |R_s| ≤ R_max, positive.
        l1: λ ≥ 0, the weight of the ‖R‖₁ penalty.
        max_states: refuse larger MDPs.

    Returns:
        The :class:`LPSolution`.

    Raises:
        ValueError: an MDP with a horizon, γ = 1 or more than ``max_states`` states, a policy
            that is not deterministic, R_max ≤ 0 or so large that the values overflow, or
            λ < 0.
        RuntimeError: HiGHS did not find the optimum (its message is included).
    """
    from scipy.optimize import linprog
    from scipy.sparse import coo_array

    if not (np.isfinite(l1) and l1 >= 0):
        raise ValueError(f"l1 (λ) must be >= 0, got {l1}")
    _check_mdp(mdp, max_states)
    _check_r_max(r_max, mdp.discount)
    actions = deterministic_actions(mdp, policy).numpy()
    n, n_act = mdp.n_states, mdp.n_actions
    nxt = mdp.next_state.cpu().numpy()
    prob = mdp.prob.cpu().to(torch.float64).numpy()
    decides = mdp.decides.cpu().numpy()
    terminal = mdp.terminal.cpu().numpy()
    states = np.arange(n)
    # States with a choice get a margin variable t_s; the others only their equality row.
    choice = decides.sum(-1) >= 2
    margin_of = np.full(n, -1)
    margin_of[choice] = np.arange(int(choice.sum()))
    m = int(choice.sum())
    R, V, T, U = 0, n, 2 * n, 2 * n + m  # offsets of the variable blocks
    n_var = 3 * n + m

    # Equalities V_s − γ Σ_k P(k|s,π(s)) V_{s'_k} − R_s = 0 (terminal rows: V_s = R_s = 0).
    live = ~terminal
    k = nxt.shape[-1]
    pi_next = nxt[states, actions]  # (S, K)
    pi_prob = prob[states, actions]
    rows = [states, states, np.repeat(states[live], k)]
    cols = [V + states, R + states, V + pi_next[live].ravel()]
    vals = [np.ones(n), -np.ones(n), -mdp.discount * pi_prob[live].ravel()]
    a_eq = coo_array(
        (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(n, n_var)
    ).tocsr()

    # Margins: t_s − (P_π(s) − P_a(s))·V ≤ 0 for every allowed a ≠ π(s); t_s ≥ 0 makes each
    # difference ≥ 0, which is the optimality of π.
    pair_s, pair_a = np.nonzero(decides & choice[:, None] & (np.arange(n_act) != actions[:, None]))
    n_pairs = pair_s.size
    pair_rows = np.arange(n_pairs)
    rows = [pair_rows, np.repeat(pair_rows, k), np.repeat(pair_rows, k)]
    cols = [T + margin_of[pair_s], V + pi_next[pair_s].ravel(), V + nxt[pair_s, pair_a].ravel()]
    vals = [np.ones(n_pairs), -pi_prob[pair_s].ravel(), prob[pair_s, pair_a].ravel()]
    # |R_s| ≤ u_s as R_s − u_s ≤ 0 and −R_s − u_s ≤ 0.
    abs_rows = n_pairs + np.arange(2 * n)
    rows.append(np.concatenate([abs_rows, abs_rows]))
    cols.append(np.concatenate([R + states, R + states, U + states, U + states]))
    vals.append(np.concatenate([np.ones(n), -np.ones(n), -np.ones(2 * n)]))
    a_ub = coo_array(
        (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
        shape=(n_pairs + 2 * n, n_var),
    ).tocsr()

    cost = np.zeros(n_var)
    cost[T : T + m] = -1.0
    cost[U:] = l1
    bound = np.where(terminal, 0.0, 1.0)  # R_max = 1, scaled below
    lower = np.concatenate([-bound, np.where(terminal, 0.0, -np.inf), np.zeros(m), np.zeros(n)])
    upper = np.concatenate([bound, np.where(terminal, 0.0, np.inf), np.full(m, np.inf), bound])
    start = time.perf_counter()
    res = linprog(
        cost,
        A_ub=a_ub,
        b_ub=np.zeros(a_ub.shape[0]),
        A_eq=a_eq,
        b_eq=np.zeros(n),
        bounds=np.stack([lower, upper], axis=1),
        method="highs",
    )
    seconds = time.perf_counter() - start
    if res.status != 0:
        raise RuntimeError(f"HiGHS did not solve the LP IRL program: {res.message}")
    x = res.x * r_max
    reward = torch.as_tensor(x[R : R + n], dtype=mdp.dtype)
    return LPSolution(
        reward=torch.where(mdp.terminal.cpu(), torch.zeros_like(reward), reward).to(mdp.device),
        values=torch.as_tensor(x[V : V + n], dtype=mdp.dtype, device=mdp.device),
        objective=float(-res.fun) * r_max,
        margin=float(x[T : T + m].sum()),
        n_variables=n_var,
        n_constraints=n + a_ub.shape[0],
        seconds=seconds,
    )


@dataclass(frozen=True)
class LPIRLConfig:
    """Hyper-parameters of :class:`LinearProgrammingIRL` (documented in
    docs/algorithms/lp_irl.md).

    Attributes:
        r_max: the reward bound |R_s| ≤ R_max, in (0, 1e100]; the solution scales
            with it exactly.
        l1: λ, the weight of the ‖R‖₁ penalty (Ng & Russell's Figure 1 uses 0 and 1.05).
        policy: read the expert's policy from the ``"expert"`` itself (the paper's setting:
            the policy is known) or estimate it from the ``"demonstrations"`` (the most
            frequent action of each state; every state must be visited).
        max_states: refuse MDPs with more states.
    """

    r_max: float = 1.0
    l1: float = 0.0
    policy: Literal["expert", "demonstrations"] = "expert"
    max_states: int = LP_MAX_STATES

    def __post_init__(self) -> None:
        check_field_types(self)
        require(
            bool(np.isfinite(self.r_max)) and 0 < self.r_max <= _R_MAX_LIMIT,
            "r_max",
            f"must be positive and at most {_R_MAX_LIMIT:g} (a run squares rewards, which "
            f"overflows float64 past about 1e154), got {self.r_max}",
        )
        require(bool(np.isfinite(self.l1)) and self.l1 >= 0, "l1", f"must be >= 0, got {self.l1}")
        require(
            self.policy in ("expert", "demonstrations"),
            "policy",
            f"must be 'expert' or 'demonstrations', got {self.policy!r}",
        )
        require(self.max_states >= 1, "max_states", f"must be >= 1, got {self.max_states}")


class LPIRLResult(RewardResult):
    """What :meth:`LinearProgrammingIRL.fit` returns: ``reward`` (S,) the recovered reward,
    ``policy`` its greedy optimal policy (value iteration; ties to the lowest action index),
    what a user planning with the reward gets; ``history`` (the one step), ``converged``
    (HiGHS found the optimum), ``n_steps`` (1 once solved), ``metrics``, ``status``."""


class LinearProgrammingIRL(TrainingLoop[LPIRLResult]):
    """Ng & Russell's linear-programming IRL as a trainer: one step solves the program.

    Args:
        mdp: a discounted MDP (γ < 1, no horizon) with at most ``max_states`` states.
        expert: the deterministic expert policy ((S,) actions or one-hot (S, A)), or
            demonstrations to estimate it from.
        config: hyper-parameters.
        logger: optional ``logger(step, metrics)``.

    Raises:
        ValueError: see :func:`lp_irl` and :func:`policy_from_demonstrations`; checked here,
            before any solve.
    """

    #: The checkpoint: the recovered reward (besides the loop's step and history).
    state = ("_reward",)

    def __init__(
        self,
        mdp: TabularMDP,
        expert: torch.Tensor | Demonstrations,
        *,
        config: LPIRLConfig | None = None,
        logger: Logger | None = None,
    ) -> None:
        check_arguments(
            "LinearProgrammingIRL",
            mdp=(mdp, TabularMDP),
            expert=(expert, (torch.Tensor, Demonstrations)),
            config=(config, (LPIRLConfig, None)),
            logger=(logger, (Callable, None)),
        )
        self.config = config if config is not None else LPIRLConfig()
        _check_mdp(mdp, self.config.max_states)
        _check_r_max(self.config.r_max, mdp.discount)
        if isinstance(expert, Demonstrations):
            expert = policy_from_demonstrations(mdp, expert)
        self.actions = deterministic_actions(mdp, expert)
        super().__init__(logger=logger)
        self.mdp = mdp
        self._reward: torch.Tensor | None = None
        self._policy: torch.Tensor | None = None  # the reward's greedy policy

    def _step(self) -> dict[str, float]:
        """Solve the program (the one step; ``fit`` then returns the result).

        Raises:
            RuntimeError: HiGHS failed.
        """
        cfg = self.config
        solution = lp_irl(
            self.mdp, self.actions, r_max=cfg.r_max, l1=cfg.l1, max_states=cfg.max_states
        )
        self._reward = solution.reward
        self.step = 1
        return {
            "lp/objective": solution.objective,
            "lp/margin": solution.margin,
            "lp/reward_l1": float(solution.reward.abs().sum()),
            "lp/n_constraints": float(solution.n_constraints),
            "lp/solve_seconds": solution.seconds,
        }

    def result(self) -> LPIRLResult:
        """The recovered reward and its greedy policy (before the solve: zero and uniform)."""
        reward = self.reward()
        if reward is not None and self._policy is None:  # planned once, on the first call
            self._policy = value_iteration(self.mdp, reward).policy
        policy = (
            self._policy
            if self._policy is not None
            else torch.full(
                (self.mdp.n_states, self.mdp.n_actions),
                1.0 / self.mdp.n_actions,
                dtype=self.mdp.dtype,
                device=self.mdp.device,
            )
        )
        zero = torch.zeros(self.mdp.n_states, dtype=self.mdp.dtype, device=self.mdp.device)
        return LPIRLResult(
            reward=zero if reward is None else reward,
            policy=policy,
            history=list(self.history),
            converged=reward is not None,
            n_steps=self.step,
            metrics=dict(self.history[-1]) if self.history else {},
            status=self._status(),
        )

    def reward(self) -> torch.Tensor | None:
        """The recovered reward (None before the solve)."""
        return self._reward

    def _status(self) -> str:
        if not self.history:
            return "not solved yet"
        h = self.history[-1]
        return (
            f"solved: optimum {h['lp/objective']:.6g} (margin {h['lp/margin']:.6g}, "
            f"‖R‖₁ = {h['lp/reward_l1']:.6g}) in {h['lp/solve_seconds']:.2f} s"
        )

    @property
    def total_steps(self) -> int:
        """1: the program is solved in one step."""
        return 1

    def named_parameters(self) -> Iterator[tuple[str, torch.Tensor]]:
        """The recovered reward, once solved."""
        if self._reward is not None:
            yield "reward", self._reward

    def figures(self) -> dict[str, np.ndarray]:
        """None: the runner draws the reward and policy."""
        return {}
