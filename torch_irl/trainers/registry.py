"""The trainer registry: a config dataclass and a builder per trainer name.

A new trainer plugs in with one entry: ``TRAINERS["name"] = TrainerEntry(ConfigClass,
build)``. The experiment reads the section ``trainer`` against ``ConfigClass`` and calls
``build(inputs, config)``; the trainer it returns follows :class:`Trainer`, and ``fit``
returns a :class:`TrainerResult`. Nothing else in the package knows a trainer's name.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import torch
from torch import nn

from torch_irl.data import Demonstrations, Panel
from torch_irl.mdp import TabularMDP
from torch_irl.trainers.abbeel_ng import AbbeelNgConfig, AbbeelNgProjection
from torch_irl.trainers.apprenticeship import ApprenticeshipConfig, RBFLogisticApprenticeship
from torch_irl.trainers.lp_irl import LinearProgrammingIRL, LPIRLConfig
from torch_irl.trainers.maxent import MaxEntConfig, MaxEntIRL
from torch_irl.trainers.mle import MaximumLikelihoodIRL, MLEConfig
from torch_irl.trainers.model_free import SARSA, QLearning, TDConfig
from torch_irl.trainers.protocol import Logger, Trainer, TrainerResult

__all__ = ["TRAINERS", "Trainer", "TrainerEntry", "TrainerInputs", "TrainerResult"]


@dataclass(frozen=True)
class TrainerInputs:
    """Everything a trainer may be built from.

    Attributes:
        mdp: the learner's MDP.
        features: (S, F) or (S, A, F) features.
        reward_model: the reward model (trainers without one ignore it).
        demos: the training demonstrations.
        reward: the world's true reward, for trainers that learn from observed rewards (the
            model-free baselines); IRL trainers never read it.
        expert_policy: the expert's policy, for trainers given the policy itself rather than
            its demonstrations (LP IRL's finite form, as in Ng & Russell 2000).
        logger: ``logger(step, metrics)``.
        generator: seeded random source for trainers that sample.
        panel: the behaviour data when the run's data are a panel (the ``mle`` trainer fits
            its every row); ``demos`` are then its segments.
        parameter_names: the world's names of the features (a linear reward's parameters),
            where it has them.
    """

    mdp: TabularMDP
    features: torch.Tensor
    reward_model: nn.Module
    demos: Demonstrations
    reward: torch.Tensor
    expert_policy: torch.Tensor
    logger: Logger | None
    generator: torch.Generator
    panel: Panel | None = None
    parameter_names: tuple[str, ...] | None = None


@dataclass(frozen=True)
class TrainerEntry:
    """A registered trainer: its config dataclass and how to build it."""

    config: type
    build: Callable[[TrainerInputs, Any], Trainer]


def _build_maxent(inputs: TrainerInputs, config: MaxEntConfig) -> Trainer:
    return MaxEntIRL(
        inputs.mdp,
        inputs.features,
        inputs.reward_model,
        inputs.demos,
        config=config,
        logger=inputs.logger,
    )


def _build_apprenticeship(inputs: TrainerInputs, config: ApprenticeshipConfig) -> Trainer:
    return RBFLogisticApprenticeship(
        inputs.mdp,
        inputs.features,
        inputs.demos,
        config=config,
        logger=inputs.logger,
        generator=inputs.generator,
    )


def _build_abbeel_ng(inputs: TrainerInputs, config: AbbeelNgConfig) -> Trainer:
    return AbbeelNgProjection(
        inputs.mdp, inputs.features, inputs.demos, config=config, logger=inputs.logger
    )


def _build_lp_irl(inputs: TrainerInputs, config: LPIRLConfig) -> Trainer:
    expert = inputs.expert_policy if config.policy == "expert" else inputs.demos
    return LinearProgrammingIRL(inputs.mdp, expert, config=config, logger=inputs.logger)


def _build_mle(inputs: TrainerInputs, config: MLEConfig) -> Trainer:
    names = inputs.parameter_names
    n_parameters = sum(p.numel() for p in inputs.reward_model.parameters())
    return MaximumLikelihoodIRL(
        inputs.mdp,
        inputs.features,
        inputs.reward_model,
        inputs.panel if inputs.panel is not None else inputs.demos,
        parameter_names=names if names is not None and len(names) == n_parameters else None,
        config=config,
        logger=inputs.logger,
    )


def _model_free(cls: type[SARSA] | type[QLearning]) -> Callable[[TrainerInputs, Any], Trainer]:
    def build(inputs: TrainerInputs, config: TDConfig) -> Trainer:
        return cls(
            inputs.mdp,
            inputs.reward.to(device=inputs.mdp.device, dtype=inputs.mdp.dtype),
            config=config,
            demos=inputs.demos,
            logger=inputs.logger,
            generator=inputs.generator,
        )

    return build


TRAINERS: dict[str, TrainerEntry] = {
    "maxent": TrainerEntry(MaxEntConfig, _build_maxent),
    "apprenticeship": TrainerEntry(ApprenticeshipConfig, _build_apprenticeship),
    "lp_irl": TrainerEntry(LPIRLConfig, _build_lp_irl),
    "abbeel_ng": TrainerEntry(AbbeelNgConfig, _build_abbeel_ng),
    "mle": TrainerEntry(MLEConfig, _build_mle),
    "sarsa": TrainerEntry(TDConfig, _model_free(SARSA)),
    "q_learning": TrainerEntry(TDConfig, _model_free(QLearning)),
}
