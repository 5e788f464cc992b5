"""Demonstrations: padded trajectories, their empirical visitation, and the ``.npz`` format.

A trajectory of length L has decisions (s_0, a_0), ..., (s_{L-1}, a_{L-1}) and a final state
s_L, which is terminal or where the length limit cut it. Empirical visitation counts decisions
with the same discounting as :func:`torch_irl.state_visitation`, so demonstrations sampled from
a policy converge to its visitation:

    μ̃(s) = (1/N) Σ_i Σ_{t < L_i} γ^t 1[s_t^i = s].
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from torch_irl.files import atomic_write, read_npz
from torch_irl.mdp import TabularMDP

__all__ = ["FORMAT_VERSION", "Demonstrations"]

#: Version written to and expected in demonstration files.
FORMAT_VERSION = 1


@dataclass(frozen=True)
class Demonstrations:
    """N variable-length trajectories, padded.

    Attributes:
        states: (N, T + 1) int64; ``states[i, :lengths[i] + 1]`` is trajectory i's states.
        actions: (N, T) int64; ``actions[i, :lengths[i]]`` its actions.
        lengths: (N,) int64 numbers of decisions L_i ≤ T.

    Entries past a trajectory's length are 0 and carry no meaning.
    """

    states: torch.Tensor
    actions: torch.Tensor
    lengths: torch.Tensor

    def __post_init__(self) -> None:
        for name in ("states", "actions", "lengths"):
            value = getattr(self, name)
            if not isinstance(value, torch.Tensor):
                raise TypeError(f"{name} must be a torch.Tensor, got {type(value).__name__}")
            if value.dtype != torch.int64:
                raise TypeError(f"{name} must be int64, got {value.dtype}")
        if self.states.ndim != 2 or self.actions.ndim != 2 or self.lengths.ndim != 1:
            raise ValueError(
                "states must be (N, T + 1), actions (N, T) and lengths (N,); got "
                f"{tuple(self.states.shape)}, {tuple(self.actions.shape)}, "
                f"{tuple(self.lengths.shape)}"
            )
        n, t = self.actions.shape
        if tuple(self.states.shape) != (n, t + 1) or tuple(self.lengths.shape) != (n,):
            raise ValueError(
                f"with actions of shape (N, T) = ({n}, {t}), states must be ({n}, {t + 1}) and "
                f"lengths ({n},); got {tuple(self.states.shape)} and {tuple(self.lengths.shape)}"
            )
        bad = (self.lengths < 0) | (self.lengths > t)
        if bool(bad.any()):
            i = int(bad.nonzero()[0])
            raise ValueError(f"trajectory {i} has length {int(self.lengths[i])}, not in [0, {t}]")

    # ------------------------------------------------------------------- construction
    @classmethod
    def from_lists(cls, states: list[list[int]], actions: list[list[int]]) -> Demonstrations:
        """From Python lists: trajectory i has ``len(actions[i]) + 1`` states.

        Raises:
            ValueError: the lists differ in number, or a trajectory's states are not one
                more than its actions (the trajectory is named).
        """
        if len(states) != len(actions):
            raise ValueError(f"{len(states)} state lists but {len(actions)} action lists")
        for i, (s, a) in enumerate(zip(states, actions, strict=True)):
            if len(s) != len(a) + 1:
                raise ValueError(
                    f"trajectory {i} has {len(s)} states and {len(a)} actions; it needs one "
                    "state more than actions (the final state)"
                )
        t = max((len(a) for a in actions), default=0)
        st = torch.zeros(len(states), t + 1, dtype=torch.int64)
        ac = torch.zeros(len(states), t, dtype=torch.int64)
        for i, (s, a) in enumerate(zip(states, actions, strict=True)):
            st[i, : len(s)] = torch.tensor(s, dtype=torch.int64)
            ac[i, : len(a)] = torch.tensor(a, dtype=torch.int64)
        lengths = torch.tensor([len(a) for a in actions], dtype=torch.int64)
        return cls(st, ac, lengths)

    # ------------------------------------------------------------------------ views
    @property
    def n_trajectories(self) -> int:
        """N."""
        return int(self.lengths.shape[0])

    @property
    def max_length(self) -> int:
        """T, the padded number of decisions."""
        return int(self.actions.shape[1])

    @property
    def mask(self) -> torch.Tensor:
        """(N, T) bool: which (trajectory, step) entries are decisions."""
        return torch.arange(self.max_length) < self.lengths[:, None]

    def pairs(self) -> tuple[torch.Tensor, torch.Tensor]:
        """All decisions as flat (states, actions), trajectory by trajectory."""
        m = self.mask
        return self.states[:, :-1][m], self.actions[m]

    def final_states(self) -> torch.Tensor:
        """(N,) the state each trajectory ends in."""
        return self.states.gather(1, self.lengths[:, None]).squeeze(1)

    def subset(self, index: torch.Tensor) -> Demonstrations:
        """The trajectories at ``index`` (trimmed to their longest)."""
        lengths = self.lengths[index]
        t = int(lengths.max()) if lengths.numel() else 0
        return Demonstrations(self.states[index, : t + 1], self.actions[index, :t], lengths)

    def split(
        self, validation_fraction: float, *, generator: torch.Generator
    ) -> tuple[Demonstrations, Demonstrations]:
        """A seeded random (train, validation) split of the trajectories.

        Raises:
            ValueError: the fraction is outside (0, 1) or leaves a side empty.
        """
        if not 0.0 < validation_fraction < 1.0:
            raise ValueError(f"validation_fraction must lie in (0, 1), got {validation_fraction}")
        n_val = round(validation_fraction * self.n_trajectories)
        if n_val == 0 or n_val == self.n_trajectories:
            raise ValueError(
                f"a validation fraction of {validation_fraction} of {self.n_trajectories} "
                "trajectories leaves one side empty"
            )
        order = torch.randperm(self.n_trajectories, generator=generator)
        return self.subset(order[n_val:].sort().values), self.subset(order[:n_val].sort().values)

    # ------------------------------------------------------------------- validation
    def check_indices(self, n_states: int, n_actions: int | None = None) -> Demonstrations:
        """Check that every state (and action) of the trajectories is an index of the MDP.

        Raises:
            ValueError: an index out of range, naming the trajectory and step.
        """
        m = self.mask
        full = torch.cat([torch.ones_like(m[:, :1]), m], dim=1)  # states valid up to L
        bad = full & ((self.states < 0) | (self.states >= n_states))
        if bool(bad.any()):
            i, t = (int(x) for x in bad.nonzero()[0])
            raise ValueError(
                f"trajectory {i}, step {t}: state {int(self.states[i, t])} is out of range "
                f"[0, {n_states})"
            )
        if n_actions is not None:
            bad = m & ((self.actions < 0) | (self.actions >= n_actions))
            if bool(bad.any()):
                i, t = (int(x) for x in bad.nonzero()[0])
                raise ValueError(
                    f"trajectory {i}, step {t}: action {int(self.actions[i, t])} is out of "
                    f"range [0, {n_actions})"
                )
        return self

    def validate(self, mdp: TabularMDP) -> Demonstrations:
        """Check the demonstrations against an MDP; return them unchanged.

        Raises:
            ValueError: a state or action outside the MDP, a disallowed action, a decision
                taken in a terminal state, or a transition with probability 0 (each names the
                trajectory and step).
        """
        if self.n_trajectories == 0:
            raise ValueError("the demonstrations are empty")
        self.check_indices(mdp.n_states, mdp.n_actions)
        m = self.mask
        n_states, n_actions = mdp.n_states, mdp.n_actions
        s, a = self.states[:, :-1].clamp(0, n_states - 1), self.actions.clamp(0, n_actions - 1)
        checks = (
            (mdp.terminal.cpu()[s], "is a decision in terminal state"),
            (~mdp.allowed.cpu()[s, a], "uses a disallowed action in state"),
        )
        for flags, what in checks:
            bad = m & flags
            if bool(bad.any()):
                i, t = (int(x) for x in bad.nonzero()[0])
                raise ValueError(f"trajectory {i}, step {t} {what} {int(self.states[i, t])}")
        nxt = self.states[:, 1:].clamp(0, n_states - 1)
        reach = ((mdp.next_state.cpu()[s, a] == nxt[..., None]) & (mdp.prob.cpu()[s, a] > 0)).any(
            -1
        )
        bad = m & ~reach
        if bool(bad.any()):
            i, t = (int(x) for x in bad.nonzero()[0])
            raise ValueError(
                f"trajectory {i}, step {t}: the transition {int(self.states[i, t])} -> "
                f"{int(self.states[i, t + 1])} under action {int(self.actions[i, t])} has "
                "probability 0"
            )
        return self

    # ------------------------------------------------------------------ statistics
    def _weights(self, discount: float, dtype: torch.dtype) -> torch.Tensor:
        """(N, T) γ^t on decisions, 0 on padding, divided by N."""
        t = torch.arange(self.max_length, dtype=dtype)
        return torch.where(self.mask, discount**t, 0.0) / max(self.n_trajectories, 1)

    def visitation(self, mdp: TabularMDP, *, state_action: bool = False) -> torch.Tensor:
        """Empirical (discounted) visitation μ̃, (S,) or (S, A), in the MDP's convention.

        Raises:
            ValueError: a state or action outside the MDP.
        """
        self.check_indices(mdp.n_states, mdp.n_actions)
        w = self._weights(mdp.discount, mdp.dtype)
        s = self.states[:, :-1].clamp(0, mdp.n_states - 1)
        if state_action:
            a = self.actions.clamp(0, mdp.n_actions - 1)
            out = torch.zeros(mdp.n_states * mdp.n_actions, dtype=mdp.dtype)
            out.index_add_(0, (s * mdp.n_actions + a).reshape(-1), w.reshape(-1))
            return out.reshape(mdp.n_states, mdp.n_actions).to(mdp.device)
        out = torch.zeros(mdp.n_states, dtype=mdp.dtype)
        return out.index_add_(0, s.reshape(-1), w.reshape(-1)).to(mdp.device)

    def feature_expectations(self, mdp: TabularMDP, features: torch.Tensor) -> torch.Tensor:
        """f̃ = Σ_s μ̃(s) φ(s) for (S, F) features, or Σ_{s,a} μ̃(s, a) φ(s, a) for (S, A, F).

        Raises:
            ValueError: the features have neither shape.
        """
        if features.ndim == 2 and features.shape[0] == mdp.n_states:
            return self.visitation(mdp).to(features.dtype) @ features
        if features.ndim == 3 and tuple(features.shape[:2]) == (mdp.n_states, mdp.n_actions):
            mu = self.visitation(mdp, state_action=True).to(features.dtype)
            return torch.einsum("sa,saf->f", mu, features)
        raise ValueError(
            f"features must be (S, F) or (S, A, F) with S = {mdp.n_states}, A = "
            f"{mdp.n_actions}; got {tuple(features.shape)}"
        )

    def start_distribution(
        self, n_states: int, *, dtype: torch.dtype = torch.float64
    ) -> torch.Tensor:
        """The empirical distribution of the first states, (S,).

        Raises:
            ValueError: a state outside [0, n_states), or no trajectories.
        """
        if self.n_trajectories == 0:
            raise ValueError("the demonstrations are empty")
        self.check_indices(n_states)
        counts = torch.bincount(self.states[:, 0], minlength=n_states).to(dtype)
        return counts / counts.sum()

    # --------------------------------------------------------------------- files
    def save(self, path: str | os.PathLike[str]) -> None:
        """Write the documented ``.npz`` format, atomically (temp file + rename)."""
        atomic_write(
            path,
            lambda f: np.savez(
                f,
                format_version=np.int64(FORMAT_VERSION),
                states=self.states.numpy(),
                actions=self.actions.numpy(),
                lengths=self.lengths.numpy(),
            ),
        )

    @classmethod
    def load(cls, path: str | os.PathLike[str], *, mdp: TabularMDP | None = None) -> Demonstrations:
        """Read a ``.npz`` demonstration file, checking it against ``mdp`` if given.

        Raises:
            FileNotFoundError: no such file.
            ValueError: not a demonstration file, a missing key, a wrong version or shape, or
                (with ``mdp``) invalid contents; the message names the file.
        """
        path = Path(path)
        arrays = read_npz(path, "demonstration")
        missing = {"format_version", "states", "actions", "lengths"} - arrays.keys()
        if missing:
            raise ValueError(f"{path}: missing key(s) {', '.join(sorted(missing))}")
        version = np.asarray(arrays["format_version"])
        if version.ndim != 0 or not np.issubdtype(version.dtype, np.integer):
            raise ValueError(f"{path}: format_version must be an integer, got {version!r}")
        if int(version) != FORMAT_VERSION:
            raise ValueError(f"{path}: format_version {int(version)}, expected {FORMAT_VERSION}")
        try:
            tensors = {
                k: _int64(k, np.asarray(arrays[k])) for k in ("states", "actions", "lengths")
            }
            demos = cls(**tensors)
            if mdp is not None:
                demos.validate(mdp)
        except (TypeError, ValueError) as err:
            raise ValueError(f"{path}: {err}") from err
        return demos


def _int64(key: str, array: np.ndarray) -> torch.Tensor:
    """An integer array of a demonstration file as int64, checked before the cast (which
    would wrap an unsigned value above 2⁶³ − 1 to a negative one); any byte order."""
    if not np.issubdtype(array.dtype, np.integer):
        raise TypeError(f"{key} must be integers, got {array.dtype}")
    if array.dtype.kind == "u" and array.size and int(array.max()) > np.iinfo(np.int64).max:
        index = tuple(int(i) for i in np.unravel_index(int(array.argmax()), array.shape))
        raise ValueError(f"{key}{list(index)} is {int(array.max())}, beyond int64")
    return torch.from_numpy(array.astype(np.int64, copy=False))
