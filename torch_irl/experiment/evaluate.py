"""Evaluate any trainer's result on the world: the ``eval/`` metrics and the pictures.

Every trainer yields a policy, evaluated by itself (success rate, expected return, agreement
with the expert, held-out NLL); trainers that learn a reward also get the reward metrics
(expected value difference, reward correlation, EPIC distance) and the identifiability
check of Kim et al. (2021) on the world's transitions. A metric that does not apply is skipped
with its reason, which the run logs (docs/logging.md).
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass, field

import numpy as np
import torch

import torch_irl.experiment.layout as layout
from torch_irl.data import rollout
from torch_irl.envs.render import render_world
from torch_irl.experiment.build import Setup, seeded
from torch_irl.experiment.transfer import transfer_figure, transfer_scores
from torch_irl.identifiability import reward_identifiable
from torch_irl.mdp import TabularMDP
from torch_irl.metrics import (
    epic_distance,
    expected_return,
    expected_value_difference,
    negative_log_likelihood,
    policy_agreement,
    reach_probability,
    reward_correlation,
    success_rate,
)
from torch_irl.planning import state_visitation, value_iteration
from torch_irl.planning.bellman import planning_warnings
from torch_irl.trainers.mle import ChoiceData, choice_log_likelihood
from torch_irl.trainers.protocol import TrainerResult

__all__ = ["FROM_FILE", "TRUTH_METRICS", "Evaluation", "acting_policy", "evaluate", "pictures"]

#: Why the reward metrics are skipped for a trainer that learns only a policy.
NO_REWARD = "the trainer learns a policy, not a reward"
#: The metrics of a learned reward.
REWARD_METRICS = (
    "eval/evd",
    "eval/evd_soft",
    "eval/reward_correlation",
    "eval/epic",
    "eval/epic_expert",
    "eval/identifiable",
)


@dataclass(frozen=True)
class Evaluation:
    """The ``eval/`` metrics of a result.

    Attributes:
        metrics: tag → value.
        skipped: tag → why it was not computed.
        trap_states: the non-terminal states from which the learned policy reaches a
            terminal state (the goal) with probability below ``evaluation.reach_threshold``
            within ``evaluation.max_length`` steps, one record each (``state``, its
            ``reach_probability``, and its ``coords`` in a grid world), for
            ``trap_states.json``.
        warnings: what the metrics show to be wrong, one line each.
    """

    metrics: dict[str, float]
    skipped: dict[str, str] = field(default_factory=dict)
    trap_states: list[dict[str, object]] = field(default_factory=list)
    warnings: tuple[str, ...] = ()


def acting_policy(setup: Setup, result: TrainerResult) -> torch.Tensor:
    """The learned policy on the world's own MDP: the trainer's policy, except for a reward
    learned on another MDP (a learner discount or horizon), which is planned greedily on the
    world."""
    reward = result.reward
    if reward is None or setup.learner_mdp is setup.world.mdp:
        return result.policy.detach().cpu()
    return value_iteration(setup.world.mdp, reward.detach().cpu()).policy


def _episode_limit(setup: Setup, policy: torch.Tensor) -> int:
    """The evaluation step limit, capped by a time-indexed policy's horizon."""
    limit = setup.config.evaluation.max_length
    return min(limit, policy.shape[0]) if policy.ndim == 3 else limit


#: Why the metrics against the world's truth are skipped for data read from a file.
FROM_FILE = (
    "the data come from a file: the world is the model's structure, not the truth that "
    "generated them"
)
#: The metrics that compare with the world's true reward or expert.
TRUTH_METRICS = (
    "eval/evd",
    "eval/evd_soft",
    "eval/reward_correlation",
    "eval/epic",
    "eval/epic_expert",
    "eval/policy_agreement",
    "eval/policy_agreement_weighted",
    "eval/expected_return",
    "eval/expert_return",
)


def evaluate(setup: Setup, result: TrainerResult, *, collect: bool = True) -> Evaluation:
    """The ``eval/`` metrics of a trainer's result (docs/logging.md).

    With a panel (``data``), the fit to its choices (``eval/choice_agreement``,
    ``eval/log_likelihood_per_choice``); for a panel read from a file, only those: the
    world's reward and expert are then a model, not the truth. With ``collect`` the
    planners' warnings are among the evaluation's ``warnings``; without (an evaluation
    during training, whose warnings the run does not list), they are warned as they come.
    """
    fit = {} if setup.panel is None else _choice_fit(setup, result)
    if setup.config.data.path is not None:
        return Evaluation(fit, dict.fromkeys(TRUTH_METRICS, FROM_FILE))
    # The planners' warnings (a solve short of its tol, e.g. a learned reward planned on a
    # γ = 1 world that pays for never terminating) become the run's, as every doubt about
    # its metrics is (docs/logging.md#warnings), each distinct message once.
    collecting: contextlib.AbstractContextManager[list[str]] = (
        planning_warnings() if collect else contextlib.nullcontext([])
    )
    with collecting as planners:
        evaluation = _against_the_world(setup, result)
    return Evaluation(
        {**fit, **evaluation.metrics},
        evaluation.skipped,
        evaluation.trap_states,
        (*evaluation.warnings, *(f"evaluation: {line}" for line in planners)),
    )


def _choice_fit(setup: Setup, result: TrainerResult) -> dict[str, float]:
    """How the trainer's policy fits the panel's every choice."""
    assert setup.panel is not None
    choices = ChoiceData.from_panel(setup.panel, horizon=setup.learner_mdp.horizon)
    policy = result.policy.detach().cpu()
    log_policy = policy.clamp_min(1e-300).log()
    cells = tuple(choices.cells.T)
    best = policy.argmax(-1)[cells[:-1]]
    hits = float((choices.counts * (best == cells[-1])).sum())
    n = choices.n_observations
    return {
        "eval/choice_agreement": hits / n,
        "eval/log_likelihood_per_choice": float(choice_log_likelihood(log_policy, choices)) / n,
    }


def _against_the_world(setup: Setup, result: TrainerResult) -> Evaluation:
    """The metrics against the world's true reward, expert and goal."""
    world, cfg = setup.world, setup.config.evaluation
    mdp, true, expert = world.mdp, world.true_reward, setup.expert_policy
    acting = acting_policy(setup, result)
    out: dict[str, float] = {}
    skipped: dict[str, str] = {}
    reward = None if result.reward is None else result.reward.detach().cpu()
    warned: list[str] = []
    expert_visits = state_visitation(mdp, expert)
    if reward is None:
        for key in REWARD_METRICS:
            skipped[key] = NO_REWARD
    else:
        out["eval/epic"] = float(epic_distance(mdp, true, reward))
        out["eval/epic_expert"] = float(epic_distance(mdp, true, reward, coverage=expert_visits))
        _identifiability(mdp, reward, out, skipped, warned)
        try:
            out["eval/evd"] = expected_value_difference(mdp, true, reward)
        except ValueError as err:  # the learned reward's greedy policy is improper
            skipped["eval/evd"] = f"the learned reward's optimal policy cannot be evaluated: {err}"
        out["eval/reward_correlation"] = reward_correlation(true, reward, mdp=mdp)
        if mdp.horizon is None and mdp.discount == 1.0:
            skipped["eval/evd_soft"] = (
                "a shortest path (γ = 1, no horizon): soft values may diverge"
            )
        else:
            try:
                out["eval/evd_soft"] = expected_value_difference(
                    mdp, true, reward, soft=True, temperature=cfg.temperature
                )
            except ValueError as err:
                skipped["eval/evd_soft"] = (
                    f"the learned reward's soft-optimal policy cannot be evaluated: {err}"
                )
    out["eval/policy_agreement"] = policy_agreement(acting, expert, mdp=mdp)
    out["eval/policy_agreement_weighted"] = policy_agreement(
        acting, expert, mdp=mdp, weights=expert_visits
    )
    for key, policy in (("eval/expected_return", acting), ("eval/expert_return", expert)):
        try:
            out[key] = expected_return(mdp, true, policy)
        except ValueError as err:  # an improper policy of a shortest path
            skipped[key] = str(err)
    if setup.validation_demos is not None:
        log_policy = result.policy.detach().cpu().clamp_min(1e-12).log()
        out["eval/nll_validation"] = negative_log_likelihood(log_policy, setup.validation_demos)
    traps: list[dict[str, object]] = []
    if bool(mdp.terminal.any()):
        failure = world.info.get("failure")
        for prefix, pol in (("eval/", acting), ("eval/expert_", expert)):
            limit = _episode_limit(setup, pol)
            reach = reach_probability(mdp, pol, max_length=limit)
            live = ~mdp.terminal
            trapped = live & (reach < cfg.reach_threshold)
            out[f"{prefix}reach_share"] = 1.0 - float(trapped.sum()) / float(live.sum())
            out[f"{prefix}success_probability"] = float(mdp.initial @ reach)
            if failure is not None:
                clean = reach_probability(
                    mdp,
                    pol,
                    max_length=limit,
                    failure=failure,
                    failure_state=world.info["failure_state"],
                )
                out[f"{prefix}crash_free_rate"] = float(mdp.initial @ clean)
            if prefix == "eval/":
                out["eval/trap_states"] = float(trapped.sum())
                traps = _trap_records(setup, trapped, reach)
                if traps:
                    warned.append(
                        f"the learned policy reaches a terminal state with probability < "
                        f"{cfg.reach_threshold:g} within {limit} steps from {len(traps)} of "
                        f"{int(live.sum())} non-terminal states ({layout.TRAP_STATES})"
                    )
            stats = success_rate(
                mdp,
                pol,
                n_episodes=cfg.n_episodes,
                max_length=_episode_limit(setup, pol),
                generator=seeded(setup.config, 6),
                failure=failure,
            )
            out[f"{prefix}success_rate"] = stats.success_rate
            out[f"{prefix}episode_length"] = stats.mean_length
            if stats.mean_failures is not None:
                out[f"{prefix}failures"] = stats.mean_failures
            if mdp.horizon is None and pol.ndim == 2:  # exact, and finite for any policy
                capped = mdp.replace(horizon=cfg.max_length)
                out[f"{prefix}return_within_limit"] = expected_return(capped, true, pol)
    else:
        for key in ("eval/reach_share", "eval/trap_states", "eval/success_probability"):
            skipped[key] = "the world has no terminal states to reach"
    moved, unmoved = transfer_scores(setup, result)  # evaluation.transfer
    return Evaluation({**out, **moved}, {**skipped, **unmoved}, traps, tuple(warned))


def _identifiability(
    mdp: TabularMDP,
    reward: torch.Tensor,
    out: dict[str, float],
    skipped: dict[str, str],
    warned: list[str],
) -> None:
    """``eval/identifiable`` (1 or 0) where Kim et al.'s theorem covers the world, a warning
    naming the obstruction where it fails, and the reason where it does not apply."""
    answer = reward_identifiable(mdp, kind="state" if reward.ndim == 1 else "state_action")
    if not answer.covered:
        skipped["eval/identifiable"] = answer.obstruction
        return
    out["eval/identifiable"] = float(answer.identifiable)
    if not answer.identifiable:
        warned.append(
            "the reward is not identifiable from the expert's behaviour up to a constant: "
            + answer.obstruction
        )


def _trap_records(
    setup: Setup, trapped: torch.Tensor, reach: torch.Tensor
) -> list[dict[str, object]]:
    """One record per trapped state, least likely to arrive first."""
    states = trapped.nonzero().flatten()
    states = states[reach[states].argsort(stable=True)]
    coords = setup.world.coords
    records: list[dict[str, object]] = []
    for s in states.tolist():
        record: dict[str, object] = {"state": s, "reach_probability": float(reach[s])}
        if coords is not None:
            record["coords"] = [int(c) for c in coords[s]]
        records.append(record)
    return records


def pictures(setup: Setup, result: TrainerResult) -> dict[str, np.ndarray]:
    """The reward and policy pictures of a grid world by name (docs/logging.md#images);
    none for a world without a grid; and the transfer figure of ``evaluation.transfer``."""
    world = setup.world
    drawn: dict[str, np.ndarray] = transfer_figure(setup, result)  # evaluation.transfer
    if world.coords is None or world.layout is None:
        return drawn
    acting = acting_policy(setup, result)
    layers = [0, 1] if world.coords.shape[1] == 3 else [0]

    def per_state(r: torch.Tensor) -> torch.Tensor:
        if r.ndim == 1:
            return r
        return r.masked_fill(~world.mdp.allowed, float("-inf")).amax(-1)

    demos = rollout(
        world.mdp,
        acting,
        10,
        max_length=_episode_limit(setup, acting),
        generator=seeded(setup.config, 7),
    )
    rewards = [("true_reward", world.true_reward)]
    if result.reward is not None:
        rewards.append(("learned_reward", result.reward.detach().cpu()))
    for layer in layers:
        suffix = f"_carrying{layer}" if len(layers) > 1 else ""
        for tag, r in rewards:
            drawn[f"{tag}{suffix}"] = render_world(
                world,
                values=per_state(r),
                policy=acting,
                carrying=layer,
                title=tag.replace("_", " "),
            )
        drawn[f"trajectories{suffix}"] = render_world(
            world,
            policy=acting,
            trajectories=demos,
            carrying=layer,
            title="learned policy: 10 rollouts",
        )
    return drawn
