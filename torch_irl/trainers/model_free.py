"""Model-free baselines: SARSA and Q-learning (Sutton & Barto 2018, sections 6.4-6.5), the
drone study's Algorithm 2, run on many episodes in parallel.

The learner sees sampled transitions and the world's reward r(s, a) of each step taken,
never the transition model: the MDP serves only as the simulator that draws s' ~ P(·|s, a).
With ε-greedy behaviour (ties broken uniformly at random),

    SARSA:       Q(s, a) ← Q(s, a) + α [r + γ Q(s', a') − Q(s, a)],  a' the action taken next,
    Q-learning:  Q(s, a) ← Q(s, a) + α [r + γ max_b Q(s', b) − Q(s, a)],

with Q(s', ·) = 0 when s' is terminal. ``n_parallel`` lanes each run an episode at a time
and share one Q; at every batched step the TD errors of lanes that update the same (s, a)
are averaged, so one step changes an entry by α times their mean error. With
``n_parallel=1`` this is exactly the sequential algorithm.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import torch

from torch_irl.data import Demonstrations
from torch_irl.fieldtypes import check_field_types, require
from torch_irl.mdp import TabularMDP
from torch_irl.planning.bellman import greedy_policy
from torch_irl.trainers.loop import TrainingLoop
from torch_irl.trainers.protocol import Logger, PolicyOnly, check_arguments

__all__ = [
    "SARSA",
    "QLearning",
    "TDConfig",
    "TDResult",
    "TemporalDifference",
    "epsilon_greedy",
    "expert_initial_q",
]


@dataclass(frozen=True)
class TDConfig:
    """Hyper-parameters of :class:`SARSA` and :class:`QLearning` (documented in
    docs/algorithms/model_free.md). The discount γ is the MDP's (``learner.discount`` in a
    config).

    Attributes:
        epsilon: ε of ε-greedy exploration, in [0, 1].
        alpha: step size α, in (0, 1].
        n_episodes: episodes in all.
        max_episode_steps: an episode ends after this many steps if it has not reached a
            terminal state (a truncation: its last update still bootstraps).
        n_parallel: episodes run side by side (lanes sharing Q).
        episodes_per_step: completed episodes per trainer step (the unit of logging and
            checkpoints; None: ``n_parallel``).
        q_init: the initial Q of every allowed (s, a).
        expert_q: "from expert" initialisation: the initial Q of every (s, a) taken in the
            demonstrations (None: plain initialisation).
    """

    epsilon: float = 0.1
    alpha: float = 0.25
    n_episodes: int = 10_000
    max_episode_steps: int = 1_000
    n_parallel: int = 64
    episodes_per_step: int | None = None
    q_init: float = 0.0
    expert_q: float | None = None

    def __post_init__(self) -> None:
        check_field_types(self)
        require(
            math.isfinite(self.epsilon) and 0.0 <= self.epsilon <= 1.0,
            "epsilon",
            f"must lie in [0, 1], got {self.epsilon}",
        )
        require(
            math.isfinite(self.alpha) and 0.0 < self.alpha <= 1.0,
            "alpha",
            f"must lie in (0, 1], got {self.alpha}",
        )
        for name in ("n_episodes", "max_episode_steps", "n_parallel"):
            require(getattr(self, name) >= 1, name, f"must be >= 1, got {getattr(self, name)}")
        require(
            self.episodes_per_step is None or self.episodes_per_step >= 1,
            "episodes_per_step",
            f"must be >= 1, got {self.episodes_per_step}",
        )
        require(math.isfinite(self.q_init), "q_init", f"must be finite, got {self.q_init}")
        require(
            self.expert_q is None or math.isfinite(self.expert_q),
            "expert_q",
            f"must be finite or None, got {self.expert_q}",
        )


# -------------------------------------------------------------------------- the maths
def epsilon_greedy(
    q: torch.Tensor, allowed: torch.Tensor, epsilon: float, generator: torch.Generator
) -> torch.Tensor:
    """ε-greedy actions for a batch of states.

    With probability ε an allowed action uniformly at random, otherwise a greedy one (ties
    broken uniformly at random).

    Args:
        q: (B, A) action values of the states (any value on disallowed actions).
        allowed: (B, A) the allowed actions (at least one per row).
        epsilon: ε.
        generator: random source.

    Returns:
        (B,) int64 actions.
    """
    q = q.masked_fill(~allowed, float("-inf"))
    best = q == q.max(-1, keepdim=True).values
    noise = torch.rand(q.shape, generator=generator, dtype=torch.float64).to(q.device)
    greedy = torch.where(best, noise, -1.0).argmax(-1)
    if epsilon == 0:
        return greedy
    noise = torch.rand(q.shape, generator=generator, dtype=torch.float64).to(q.device)
    uniform = torch.where(allowed, noise, -1.0).argmax(-1)
    explore = torch.rand(q.shape[0], generator=generator, dtype=torch.float64).to(q.device)
    return torch.where(explore < epsilon, uniform, greedy)


def expert_initial_q(
    mdp: TabularMDP, demos: Demonstrations, *, q_init: float, expert_q: float
) -> torch.Tensor:
    """The "from expert" initial Q (the drone study's SARSA from expert): ``expert_q`` on
    every (s, a) the demonstrations take, ``q_init`` elsewhere, −inf on disallowed actions.
    """
    demos.validate(mdp)
    q = torch.full((mdp.n_states, mdp.n_actions), q_init, dtype=mdp.dtype)
    states, actions = demos.pairs()
    q[states, actions] = expert_q
    return q.to(mdp.device).masked_fill(~mdp.allowed, float("-inf"))


def _sample_next(
    cdf: torch.Tensor,
    next_state: torch.Tensor,
    s: torch.Tensor,
    a: torch.Tensor,
    gen: torch.Generator,
) -> torch.Tensor:
    """s' ~ P(·|s, a) by inverting the (S, A, K) cumulative probabilities."""
    u = torch.rand(s.shape[0], generator=gen, dtype=cdf.dtype).to(cdf.device)
    k = (cdf[s, a] <= u[:, None]).sum(-1).clamp(max=cdf.shape[-1] - 1)
    return next_state[s, a, k]


@dataclass(frozen=True)
class TDResult(PolicyOnly):
    """What :meth:`TemporalDifference.fit` returns.

    Attributes:
        q_values: (S, A) the learned Q (−inf on disallowed actions).
        policy: (S, A) its greedy policy (one-hot, lowest action among ties).
        episode_returns: (E,) undiscounted return of each completed episode, in order.
        episode_success: (E,) 1 where the episode reached a terminal state.
        episode_lengths: (E,) steps of each episode.
        env_steps: environment steps taken in all.
        history: the logged metrics per step.
        converged: True once every episode has run (there is no other stopping rule).
        n_steps: trainer steps taken.
        metrics: totals for metrics.json.
        status: where training stands, in one line.
        warnings: what makes the result doubtful, one line each (none yet).
    """

    q_values: torch.Tensor
    policy: torch.Tensor
    episode_returns: torch.Tensor = field(repr=False)
    episode_success: torch.Tensor = field(repr=False)
    episode_lengths: torch.Tensor = field(repr=False)
    env_steps: int
    history: list[dict[str, float]] = field(repr=False)
    converged: bool
    n_steps: int
    metrics: dict[str, float] = field(repr=False)
    status: str = ""
    warnings: tuple[str, ...] = ()


class TemporalDifference(TrainingLoop[TDResult]):
    """Tabular TD control from sampled experience (base of :class:`SARSA` and
    :class:`QLearning`).

    Args:
        mdp: the world, used only to sample transitions and start states; its discount is γ.
        reward: (S,) or (S, A) reward observed for each step taken.
        config: hyper-parameters.
        demos: expert demonstrations, required when ``config.expert_q`` is set.
        logger: optional ``logger(step, metrics)`` called after every step.
        generator: the random source of exploration and sampling (default seed 0).

    Raises:
        ValueError: ``expert_q`` without demonstrations, or an invalid reward.
        TypeError: an argument of the wrong type.
    """

    #: "sarsa" bootstraps on the next action taken, "q_learning" on the best one.
    target: Literal["sarsa", "q_learning"] = "sarsa"
    #: The checkpoint: Q, the lanes mid-episode, the episodes so far and the generator's
    #: state (besides the loop's step and history).
    state = (
        "q",
        "lane_state",
        "lane_action",
        "lane_steps",
        "lane_return",
        "lane_active",
        "started",
        "env_steps",
        "returns",
        "success",
        "lengths",
        "generator",
    )

    def __init__(
        self,
        mdp: TabularMDP,
        reward: torch.Tensor,
        *,
        config: TDConfig | None = None,
        demos: Demonstrations | None = None,
        logger: Logger | None = None,
        generator: torch.Generator | None = None,
    ) -> None:
        check_arguments(
            type(self).__name__,
            mdp=(mdp, TabularMDP),
            reward=(reward, torch.Tensor),
            config=(config, (TDConfig, None)),
            demos=(demos, (Demonstrations, None)),
            logger=(logger, (Callable, None)),
            generator=(generator, (torch.Generator, None)),
        )
        super().__init__(logger=logger)
        self.config = cfg = config if config is not None else TDConfig()
        self.mdp = mdp
        self.reward = mdp.check_reward(reward).detach()
        self.generator = generator if generator is not None else torch.Generator().manual_seed(0)
        if cfg.expert_q is not None:
            if demos is None:
                raise ValueError("expert_q needs the expert's demonstrations (demos=...)")
            self.q = expert_initial_q(mdp, demos, q_init=cfg.q_init, expert_q=cfg.expert_q)
        else:
            q = torch.full((mdp.n_states, mdp.n_actions), cfg.q_init, dtype=mdp.dtype)
            self.q = q.to(mdp.device).masked_fill(~mdp.allowed, float("-inf"))
        # Inverse-CDF sampling of successors and starts: O(log) per draw, not O(S).
        cdf = mdp.prob.cumsum(-1)
        self._cdf = cdf / cdf[..., -1:].clamp(min=torch.finfo(mdp.dtype).tiny)
        start = mdp.initial.double().cumsum(0)
        self._start_cdf = start / start[-1]
        self._per_step = cfg.episodes_per_step or cfg.n_parallel
        lanes = cfg.n_parallel
        device = mdp.device
        self.lane_state = torch.zeros(lanes, dtype=torch.int64, device=device)
        self.lane_action = torch.zeros(lanes, dtype=torch.int64, device=device)
        self.lane_steps = torch.zeros(lanes, dtype=torch.int64, device=device)
        self.lane_return = torch.zeros(lanes, dtype=mdp.dtype, device=device)
        self.lane_active = torch.zeros(lanes, dtype=torch.bool, device=device)
        self.started = 0
        self.env_steps = 0
        self.returns: list[float] = []
        self.success: list[bool] = []
        self.lengths: list[int] = []

    # ---------------------------------------------------------------------- pieces
    def _start(self, lanes: torch.Tensor) -> None:
        """Begin new episodes on idle ``lanes`` (as many as the episode budget allows)."""
        lanes = lanes[: max(0, self.config.n_episodes - self.started)]
        if lanes.numel() == 0:
            return
        u = torch.rand(lanes.numel(), generator=self.generator, dtype=torch.float64)
        s = torch.searchsorted(self._start_cdf, u.to(self._start_cdf.device), right=True)
        s = s.clamp(max=self.mdp.n_states - 1)
        self.lane_state[lanes] = s
        self.lane_action[lanes] = self._act(s)
        self.lane_steps[lanes] = 0
        self.lane_return[lanes] = 0.0
        self.lane_active[lanes] = True
        self.started += lanes.numel()
        at_goal = self.mdp.terminal[s]  # a start in a terminal state is a finished episode
        self._finish(lanes[at_goal], success=at_goal[at_goal])

    def _act(self, s: torch.Tensor) -> torch.Tensor:
        return epsilon_greedy(self.q[s], self.mdp.allowed[s], self.config.epsilon, self.generator)

    def _finish(self, lanes: torch.Tensor, *, success: torch.Tensor) -> None:
        """Record the episodes that end on ``lanes``; the lanes go idle."""
        if lanes.numel() == 0:
            return
        self.returns.extend(self.lane_return[lanes].tolist())
        self.success.extend(success.tolist())
        self.lengths.extend(self.lane_steps[lanes].tolist())
        self.lane_active[lanes] = False

    def _batched_step(self) -> None:
        """One environment step on every running lane, then the averaged TD update."""
        mdp, cfg = self.mdp, self.config
        if not bool(self.lane_active.any()):
            self._start((~self.lane_active).nonzero().squeeze(1))
            return
        idx = self.lane_active.nonzero().squeeze(1)
        s = self.lane_state[idx]
        # Q-learning acts on the current Q; SARSA's action was chosen with the last update.
        a = self._act(s) if self.target == "q_learning" else self.lane_action[idx]
        r = self.reward[s, a]
        s2 = _sample_next(self._cdf, mdp.next_state, s, a, self.generator)
        done = mdp.terminal[s2]
        if self.target == "sarsa":
            a2 = self._act(s2)
            boot = self.q[s2, a2]
            self.lane_action[idx] = a2
        else:
            boot = self.q[s2].max(-1).values
        delta = r + mdp.discount * torch.where(done, torch.zeros_like(boot), boot) - self.q[s, a]
        # Lanes on the same (s, a) move it by α times their mean TD error.
        flat = s * mdp.n_actions + a
        _, inverse, counts = torch.unique(flat, return_inverse=True, return_counts=True)
        self.q.view(-1).index_add_(0, flat, cfg.alpha * delta / counts[inverse].to(delta.dtype))
        self.env_steps += int(idx.numel())
        self.lane_return[idx] += r
        self.lane_steps[idx] += 1
        self.lane_state[idx] = s2
        ended = done | (self.lane_steps[idx] >= cfg.max_episode_steps)
        if bool(ended.any()):
            self._finish(idx[ended], success=done[ended])
            self._start(idx[ended])

    # ------------------------------------------------------------------------ loop
    @property
    def total_steps(self) -> int:
        """Trainer steps in all, at most: ⌈n_episodes / episodes_per_step⌉ (fewer where
        batched steps complete more than a step's episodes)."""
        return -(-self.config.n_episodes // self._per_step)

    @property
    def done(self) -> bool:
        """Every episode has run."""
        return len(self.returns) >= self.config.n_episodes

    def _step(self) -> dict[str, float]:
        """Run lanes until ``episodes_per_step`` more episodes have completed; ``fit``
        steps until every episode has run. Where one batched step of the lanes completes
        more (many lanes ending at once, or episodes that start in a terminal state), they
        all belong to this step, and the next one waits for ``episodes_per_step`` more: no
        step is left without episodes, and a run may take fewer steps than
        ``total_steps``."""
        start = time.perf_counter()
        first, env_before = len(self.returns), self.env_steps
        goal = min(self.config.n_episodes, first + self._per_step)
        while len(self.returns) < goal:
            self._batched_step()
        seconds = time.perf_counter() - start
        self.step += 1
        returns = self.returns[first:]
        return {
            "train/episode_return": float(np.mean(returns)),
            "train/success_rate": float(np.mean(self.success[first:])),
            "train/episode_length": float(np.mean(self.lengths[first:])),
            "train/episodes": float(len(self.returns)),
            "train/env_steps": float(self.env_steps),
            "time/env_steps_per_second": (self.env_steps - env_before) / max(seconds, 1e-9),
        }

    def result(self) -> TDResult:
        """The current Q, its greedy policy and the episodes so far."""
        n = len(self.returns)
        last = self.returns[-max(1, n // 10) :] if n else [math.nan]
        metrics = {
            "train/episodes": float(n),
            "train/env_steps": float(self.env_steps),
            "train/final_return": float(np.mean(last)),
            "train/final_success_rate": float(np.mean(self.success[-max(1, n // 10) :]))
            if n
            else math.nan,
        }
        done = "all" if self.done else f"{n} of"
        status = (
            f"{done} {self.config.n_episodes} episodes run ({self.env_steps:,} steps); the last "
            f"tenth delivered {100 * metrics['train/final_success_rate']:.0f}% of the time"
            if n
            else "no episode run yet"
        )
        return TDResult(
            q_values=self.q.clone(),
            policy=greedy_policy(self.q),
            episode_returns=torch.tensor(self.returns, dtype=torch.float64),
            episode_success=torch.tensor(self.success, dtype=torch.bool),
            episode_lengths=torch.tensor(self.lengths, dtype=torch.int64),
            env_steps=self.env_steps,
            history=list(self.history),
            converged=self.done,
            n_steps=self.step,
            metrics=metrics,
            status=status,
        )

    def named_parameters(self) -> Iterator[tuple[str, torch.Tensor]]:
        """The Q-values of allowed actions, for histograms."""
        yield "q_values", self.q[self.mdp.allowed]

    def figures(self) -> dict[str, np.ndarray]:
        """The learning curve (return and success per episode), once an episode has run."""
        if not self.returns:
            return {}
        from torch_irl.plots import learning_curve

        name = "SARSA" if self.target == "sarsa" else "Q-learning"
        return {
            "learning_curve": learning_curve(
                np.array(self.returns), np.array(self.success), title=f"{name}: learning curve"
            )
        }


class SARSA(TemporalDifference):
    """On-policy TD control: bootstraps on the action the ε-greedy policy takes next."""

    target = "sarsa"


class QLearning(TemporalDifference):
    """Off-policy TD control: bootstraps on the greedy action."""

    target = "q_learning"
