"""Exact dynamic programming: value iteration, policy evaluation and policy iteration.

Policy iteration follows Algorithm 1 of the drone-delivery case study (iterative policy
evaluation, Sutton & Barto eq. 3.1, then greedy improvement, eq. 3.2, until the policy is
stable), vectorised over states. For a finite horizon every planner is backward induction
over t = H-1..0.
"""

from __future__ import annotations

from typing import Literal

import torch

from torch_irl.mdp import TabularMDP
from torch_irl.ops import check_policy, q_backup
from torch_irl.planning.bellman import (
    PlanningResult,
    Stopping,
    default_tol,
    greedy_policy,
    hard_values,
    initial_values,
    policy_matrix,
    policy_values,
    use_exact,
)

__all__ = ["policy_evaluation", "policy_iteration", "proper_policy", "value_iteration"]

EvaluationMethod = Literal["auto", "exact", "iterative"]


def _result(
    mdp: TabularMDP,
    values: torch.Tensor,
    q: torch.Tensor,
    policy: torch.Tensor,
    n_iters: int,
    converged: bool,
) -> PlanningResult:
    return PlanningResult(
        values=values,
        q_values=q,
        policy=policy,
        log_policy=policy.log(),
        n_iters=n_iters,
        converged=converged,
    )


#: ``value_iteration`` tries policy iteration from its greedy policy (:func:`_checked_greedy`)
#: after this many sweeps, and again each time the sweeps have doubled, on an MDP of at
#: most ``EXACT_MAX_STATES`` (2048) states with γ < 1, ...
CHECK_FIRST_SWEEP = 256
#: ... for at most this many rounds (dense solves) each time.
CHECK_ROUNDS = 4


@torch.no_grad()
def value_iteration(
    mdp: TabularMDP,
    reward: torch.Tensor,
    *,
    tol: float | None = None,
    max_iters: int = 10_000,
    values: torch.Tensor | None = None,
) -> PlanningResult:
    """Optimal values and a greedy optimal policy by value iteration.

    Discounted and shortest-path problems iterate V ← max_a Q(V) from ``values`` (default 0)
    until max|ΔV| ≤ tol·max(1, max|V|); a finite horizon runs H steps of backward induction.

    At a discount near 1 the sweeps converge as γ^n (23,000 sweeps for γ = 0.999, 230,000
    for γ = 0.9999), but their greedy policy is near the optimal one long before. So on an
    MDP of at most ``EXACT_MAX_STATES`` states with γ < 1, after ``CHECK_FIRST_SWEEP`` (256)
    sweeps and each time their number has doubled, up to ``CHECK_ROUNDS`` (4) rounds of
    policy iteration start from the greedy policy, each policy evaluated exactly (a dense
    solve) and one backup of its values tested by the same stopping rule, all in float64
    whatever the MDP's dtype: where it holds, those values are returned (``converged``
    True), optimal to ``tol``; where not, the sweeps go on. At γ = 1 the sweeps' rate is
    an estimate, which a slowly terminating state can fool: where they stop on such an MDP,
    the same rounds check them with the rate of each policy's expected numbers of decisions
    (``_checked_shortest_path``: the rate of each candidate policy, an estimate as
    Newton's method's is), and the values that pass are returned. Sweeps that end
    at ``max_iters`` short of the rule warn.

    Args:
        mdp: the MDP.
        reward: (S,) or (S, A) reward.
        tol: stopping tolerance (default 1e-10 in float64, 1e-5 in float32).
        max_iters: most sweeps for an infinite horizon.
        values: optional (S,) warm start for an infinite horizon.

    Returns:
        A :class:`PlanningResult` with a one-hot greedy policy: ties to the lowest action,
        two actions tying when their values differ by at most tol·(1 − γ)·max(1, |Q|), but
        at least 8 ε·max(1, |Q|) (tol·max(1, |Q|) for γ = 1 and finite horizons);
        ``n_iters`` counts the sweeps.

    Raises:
        TypeError, ValueError: for a reward or warm start of the wrong shape, dtype or values.
    """
    r = mdp.check_reward(reward)
    tol = default_tol(mdp.dtype) if tol is None else tol
    if mdp.horizon is not None:
        v = torch.zeros(mdp.n_states, dtype=mdp.dtype, device=mdp.device)
        qs = []
        for _ in range(mdp.horizon):
            q = q_backup(mdp, r, v)
            v = hard_values(mdp, q)
            qs.append(q)
        q_all = torch.stack(qs[::-1])
        v_all = hard_values(mdp, q_all)
        return _result(mdp, v_all, q_all, greedy_policy(q_all, tie_tol=tol), mdp.horizon, True)

    v = initial_values(mdp, values)
    rule = Stopping(mdp, tol, what="value iteration")
    # The check's values are rounded to the MDP's dtype: they meet tol less that rounding
    # (a float32 MDP's tol below its ε is left to the sweeps, which say where they stop).
    check_tol = tol if mdp.dtype == torch.float64 else tol - torch.finfo(mdp.dtype).eps
    small = use_exact(mdp, "auto") and check_tol > 0
    check = mdp.discount < 1 and small
    next_check = CHECK_FIRST_SWEEP
    n = 0
    for n in range(1, max_iters + 1):
        q = q_backup(mdp, r, v)
        v_new = hard_values(mdp, q)
        stop = rule.done(v_new, v)
        v = v_new
        if stop:
            if rule.converged and mdp.discount == 1 and small:
                shortest = _checked_shortest_path(mdp, r, q, check_tol)
                if shortest is not None:
                    v, decisions = shortest
                    eps = torch.finfo(torch.float64).eps
                    if (decisions - 1) * eps > check_tol:
                        # (the values are the exact solve's, but float64 cannot resolve tol at
                        # this rate: the resolution's warning, as Stopping gives for Newton)
                        scale = max(1.0, float(v.abs().max()))
                        rule.warn_resolution(eps * scale, scale, 1 - 1 / decisions)
            break
        if check and n == next_check:
            next_check *= 2
            checked = _checked_greedy(mdp, r, q, check_tol)
            if checked is not None:
                v, rule.converged = checked, True
                break
    else:
        rule.warn_out_of_iters(
            max_iters, "raise max_iters, or use policy_iteration(..., evaluation='exact')"
        )
    converged = rule.converged
    q = q_backup(mdp, r, v)
    return _result(
        mdp, hard_values(mdp, q), q, greedy_policy(q, tie_tol=_ties(mdp, tol)), n, converged
    )


def _ties(mdp: TabularMDP, tol: float) -> float:
    """The relative window of a tie between two actions' values: tol·(1 − γ) for γ < 1, as an
    action worse by δ at every step loses δ/(1 − γ) of value (a window of tol would lose up
    to tol/(1 − γ), relative), but no finer than 8 ε, rounding's reach (float32 at
    γ ≥ 0.99: exact ties must stay ties); tol for γ = 1."""
    if mdp.discount == 1:
        return tol
    return max(tol * (1 - mdp.discount), 8 * torch.finfo(mdp.dtype).eps)


def _checked_greedy(
    mdp: TabularMDP, r: torch.Tensor, q: torch.Tensor, tol: float
) -> torch.Tensor | None:
    """Up to ``CHECK_ROUNDS`` rounds of policy iteration from the greedy policy of ``q``,
    each policy's values solved exactly: the first values whose backup meets the stopping
    rule (they are then optimal to ``tol``: the rule's bound holds for any iterate), in the
    MDP's dtype, or None (also where a system cannot be solved accurately). The rounds run
    in float64 whatever the MDP's dtype: in float32 one backup's rounding, about ε·|V|,
    exceeds the rule's steps of tol·(1 − γ)/γ·|V| from γ ≈ 0.99 on, so a float32 check could
    not meet the rule that its values meet."""
    # (Strictly greedy: an improvement ignored within a tie window would be left undone,
    # and the rule, which asks for steps below tol·(1 − γ)/γ, never met.)
    wide = _wide(mdp)
    r = r.to(torch.float64)
    policy = greedy_policy(q.to(torch.float64))
    for _ in range(CHECK_ROUNDS):
        try:
            v_pi = _solve_values(wide, r, policy)
        except ValueError:
            return None
        q_pi = q_backup(wide, r, v_pi)
        v_next = hard_values(wide, q_pi)
        if Stopping(wide, tol).done(v_next, v_pi):
            return v_next.to(mdp.dtype)
        policy = greedy_policy(q_pi)
    return None


def _checked_shortest_path(
    mdp: TabularMDP, r: torch.Tensor, q: torch.Tensor, tol: float
) -> tuple[torch.Tensor, float] | None:
    """At γ = 1 the sweeps stop by a rate estimated from their last steps, which a state
    that terminates slowly hides behind faster ones (a step of 1e-11 a sweep for a million
    sweeps reads as converged): up to ``CHECK_ROUNDS`` rounds of policy iteration from the
    greedy policy of ``q``, each policy's values and expected numbers of decisions
    N = (I − P_π)⁻¹1 solved exactly; the first values whose backup moves them by δ with
    (max N − 1)·δ ≤ tol·max(1, ‖V‖) (the bound of ``Stopping`` at the policy's rate, as
    Newton's method takes it), in the MDP's dtype, with that policy's max N, or None (the
    sweeps' values then stand:
    an improper greedy policy, as ties on a cycle of zero reward can give, or a system that
    cannot be solved accurately)."""
    wide = _wide(mdp)
    r = r.to(torch.float64)
    ones = torch.ones(mdp.n_states, mdp.n_actions, dtype=torch.float64, device=mdp.device)
    policy = greedy_policy(q.to(torch.float64))
    for _ in range(CHECK_ROUNDS):
        try:
            v_pi = _solve_values(wide, r, policy)
            decisions = float(_solve_values(wide, ones, policy).max())
        except ValueError:
            return None
        q_pi = q_backup(wide, r, v_pi)
        v_next = hard_values(wide, q_pi)
        delta = float((v_next - v_pi).abs().max())
        if max(0.0, decisions - 1) * delta <= tol * max(1.0, float(v_next.abs().max())):
            return v_next.to(mdp.dtype), decisions
        policy = greedy_policy(q_pi)
    return None


@torch.no_grad()
def policy_evaluation(
    mdp: TabularMDP,
    reward: torch.Tensor,
    policy: torch.Tensor,
    *,
    method: EvaluationMethod = "auto",
    tol: float | None = None,
    max_iters: int = 100_000,
    values: torch.Tensor | None = None,
) -> PlanningResult:
    """The value of a fixed stochastic policy, V_π = r_π + γ P_π V_π.

    Args:
        mdp: the MDP.
        reward: (S,) or (S, A) reward.
        policy: (S, A) policy, or (H, S, A) for a finite horizon.
        method: ``"exact"`` solves (I − γ P_π) V = r_π densely, ``"iterative"`` sweeps
            V ← r_π + γ P_π V until max|ΔV| ≤ tol·max(1, max|V|); ``"auto"`` solves exactly
            when S ≤ 2048. A finite horizon is always exact backward induction.
        tol: stopping tolerance of the iterative method (default by dtype).
        max_iters: most sweeps of the iterative method.
        values: optional (S,) warm start of the iterative method.

    Returns:
        A :class:`PlanningResult` whose ``policy`` is the one given.

    Raises:
        ValueError: invalid inputs, or (``"exact"``, γ = 1) a policy that does not reach a
            terminal state with probability 1, whose value is unbounded.
    """
    r = mdp.check_reward(reward)
    policy = check_policy(mdp, policy)
    exact = use_exact(mdp, method)  # validates method
    tol = default_tol(mdp.dtype) if tol is None else tol
    if mdp.horizon is not None:
        steps = policy if policy.ndim == 3 else policy.expand(mdp.horizon, -1, -1)
        v = torch.zeros(mdp.n_states, dtype=mdp.dtype, device=mdp.device)
        vs, qs = [], []
        for t in reversed(range(mdp.horizon)):
            q = q_backup(mdp, r, v)
            v = policy_values(mdp, steps[t], q)
            vs.append(v)
            qs.append(q)
        return _result(mdp, torch.stack(vs[::-1]), torch.stack(qs[::-1]), policy, mdp.horizon, True)
    if policy.ndim == 3:
        raise ValueError("a time-indexed policy needs a finite horizon")

    if exact:
        v = _solve_values(mdp, r, policy)
        n, converged = 1, True
    else:
        v = initial_values(mdp, values)
        rule = Stopping(mdp, tol, what="policy evaluation")
        n = 0
        for n in range(1, max_iters + 1):  # noqa: B007 (n is reported)
            v_new = policy_values(mdp, policy, q_backup(mdp, r, v))
            stop = rule.done(v_new, v)
            v = v_new
            if stop:
                break
        else:
            rule.warn_out_of_iters(max_iters, "raise max_iters, or use method='exact'")
        converged = rule.converged
    q = q_backup(mdp, r, v)
    return _result(mdp, policy_values(mdp, policy, q), q, policy, n, converged)


def _solve_values(mdp: TabularMDP, r: torch.Tensor, policy: torch.Tensor) -> torch.Tensor:
    """Solve (I − γ P_π) V = r_π with V = 0 on terminal states, in float64 whatever the
    MDP's dtype (a float32 table is exact in float64; a float32 solve at γ = 0.99 is only
    accurate to about 1e-5, relative), the values returned in the MDP's dtype.

    One step of iterative refinement estimates the solution's error; a value that is not
    accurate to 1e-6 (relative) is refused rather than returned: the system is singular or
    nearly so, which for a shortest path means a policy that (almost) never terminates.
    """
    dtype, mdp = mdp.dtype, _wide(mdp)
    r, policy = r.to(torch.float64), policy.to(torch.float64)
    zeros = torch.zeros(mdp.n_states, dtype=torch.float64, device=mdp.device)
    r_pi = policy_values(mdp, policy, q_backup(mdp, r, zeros))
    eye = torch.eye(mdp.n_states, dtype=torch.float64, device=mdp.device)
    system = eye - mdp.discount * policy_matrix(mdp, policy)
    improper = ValueError(
        "the policy does not reach a terminal state with probability 1 (an improper policy "
        "of a shortest-path problem), or reaches it so slowly from some state that its "
        "value cannot be computed accurately: the value is unbounded or numerically so"
    )
    lu, pivots, info = torch.linalg.lu_factor_ex(system)
    if int(info) != 0:  # an exactly singular system
        raise improper
    v = torch.linalg.lu_solve(lu, pivots, r_pi[:, None])[:, 0]
    if not bool(torch.isfinite(v).all()):
        raise improper
    correction = torch.linalg.lu_solve(lu, pivots, (r_pi - system @ v)[:, None])[:, 0]
    scale = max(1.0, float(v.abs().max()))
    if not bool(torch.isfinite(correction).all()) or float(correction.abs().max()) > 1e-6 * scale:
        raise improper
    return v.to(dtype)


def _wide(mdp: TabularMDP) -> TabularMDP:
    """The MDP in float64 (itself if it is)."""
    return mdp if mdp.dtype == torch.float64 else mdp.to(dtype=torch.float64)


@torch.no_grad()
def proper_policy(mdp: TabularMDP) -> torch.Tensor:
    """A deterministic policy that reaches a terminal state with probability 1.

    States are layered by backward reachability from the terminal states; each state picks
    its lowest allowed action with positive probability of reaching a lower layer, so every
    state has a positive probability of terminating within (number of layers) steps.

    Returns:
        (S, A) one-hot policy (terminal rows, which are never used, pick action 0).

    Raises:
        ValueError: a state cannot reach a terminal state under any policy (the message
            names it).
    """
    reached = mdp.terminal.clone()
    action = torch.zeros(mdp.n_states, dtype=torch.int64, device=mdp.device)
    while True:
        hits = mdp.decides & ((mdp.prob > 0) & reached[mdp.next_state]).any(-1)
        new = ~reached & hits.any(-1)
        if not bool(new.any()):
            break
        action = torch.where(new, hits.to(torch.int8).argmax(-1), action)
        reached |= new
    if not bool(reached.all()):
        s = int((~reached).nonzero()[0])
        raise ValueError(f"state {s} cannot reach a terminal state under any policy")
    return torch.nn.functional.one_hot(action, mdp.n_actions).to(mdp.dtype)


@torch.no_grad()
def policy_iteration(
    mdp: TabularMDP,
    reward: torch.Tensor,
    *,
    policy: torch.Tensor | None = None,
    evaluation: EvaluationMethod = "iterative",
    tol: float | None = None,
    max_iters: int = 1_000,
    eval_max_iters: int = 100_000,
) -> PlanningResult:
    """Optimal values and policy by policy iteration (evaluation + greedy improvement).

    Each round evaluates the current policy (warm-started from the previous values when
    iterative) and replaces it by the greedy policy of its Q, until the policy is stable. An
    action is only changed when another is better by more than a window, so the loop cannot
    cycle between equally good actions. With exact evaluation the window is that of
    :func:`value_iteration`'s ties, tol·(1 − γ)·max(1, |Q|) but at least 8 ε·max(1, |Q|),
    since an action worse by δ at every step loses δ/(1 − γ) of value; the rounds run in
    float64 whatever the MDP's dtype (values returned in it), and they also stop where a
    change raised no value by more than max(window, 8 ε/(1 − γ))·max(1, |V|), the solves'
    rounding (tied actions swapped by it for hundreds of rounds near γ = 1). The stable
    policy is then optimal to tol (to about 8 ε/(1 − γ) of float64 where that is larger).
    With iterative evaluation, whose values are accurate to tol·max(1, |V|), the window is
    tol·max(1, |Q|), under which the stable policy can be up to about tol·max(1, |V|)/(1 − γ)
    short of optimal (use ``evaluation="exact"`` near γ = 1). For γ = 1 and finite
    horizons the window is tol·max(1, |Q|).

    Args:
        mdp: the MDP.
        reward: (S,) or (S, A) reward.
        policy: initial (S, A) policy; by default the greedy policy of the immediate reward,
            or :func:`proper_policy` for a shortest-path problem (γ = 1, no horizon).
        evaluation: how each policy is evaluated (see :func:`policy_evaluation`).
        tol: tolerance of evaluation and of the improvement test (default by dtype).
        max_iters: most improvement rounds.
        eval_max_iters: most sweeps of one iterative evaluation.

    Returns:
        A :class:`PlanningResult`; ``n_iters`` counts improvement rounds.
    """
    r = mdp.check_reward(reward)
    tol = default_tol(mdp.dtype) if tol is None else tol
    exact = mdp.horizon is None and use_exact(mdp, evaluation)
    if exact and mdp.dtype != torch.float64:  # (the rounds in float64: see the docstring)
        wide = policy_iteration(
            _wide(mdp),
            reward.to(torch.float64),
            policy=None if policy is None else policy.to(torch.float64),
            evaluation="exact",
            tol=tol,
            max_iters=max_iters,
        )
        return _result(
            mdp,
            wide.values.to(mdp.dtype),
            wide.q_values.to(mdp.dtype),
            wide.policy.to(mdp.dtype),
            wide.n_iters,
            wide.converged,
        )
    if policy is None:
        if mdp.horizon is None and mdp.discount == 1.0:
            policy = proper_policy(mdp)
        else:
            zeros = torch.zeros(mdp.n_states, dtype=mdp.dtype, device=mdp.device)
            policy = greedy_policy(q_backup(mdp, r, zeros))
    policy = check_policy(mdp, policy)
    if mdp.horizon is not None and policy.ndim == 2:
        policy = policy.expand(mdp.horizon, -1, -1)
    actions = policy.argmax(-1)
    window = _ties(mdp, tol) if exact else tol
    # A change that raised no value beyond the solve's rounding, about ε/(1 − γ) of the
    # values, swapped actions tied to rounding (near γ = 1 such swaps went on for hundreds
    # of rounds): the policy is then as good as the solves can tell, and the loop stops.
    settled = (
        max(window, 8 * torch.finfo(mdp.dtype).eps / (1 - mdp.discount))
        if (exact and mdp.discount < 1)
        else None
    )
    values = None
    converged = False
    n = 0
    for n in range(1, max_iters + 1):  # noqa: B007 (n is reported)
        evaluated = policy_evaluation(
            mdp, r, policy, method=evaluation, tol=tol, max_iters=eval_max_iters, values=values
        )
        if settled is not None and values is not None:
            gain = float((evaluated.values - values).max())
            if gain <= settled * max(1.0, float(values.abs().max())):
                converged = evaluated.converged
                break
        values = evaluated.values if mdp.horizon is None else None
        improved = greedy_policy(evaluated.q_values, tie_tol=window, current=actions)
        new_actions = improved.argmax(-1)
        if bool((new_actions == actions).all()):
            converged = evaluated.converged
            break
        policy, actions = improved, new_actions
    else:  # out of rounds: the last improvement is still to be evaluated
        evaluated = policy_evaluation(
            mdp, r, policy, method=evaluation, tol=tol, max_iters=eval_max_iters, values=values
        )
    policy = torch.nn.functional.one_hot(actions, mdp.n_actions).to(mdp.dtype)
    return _result(mdp, evaluated.values, evaluated.q_values, policy, n, converged)
