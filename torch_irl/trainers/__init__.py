"""Trainers: MaxEnt IRL, maximum-likelihood IRL (NFXP), linear-programming IRL, Abbeel &
Ng's projection method, the RBF-kernel logistic apprenticeship learner, SARSA and
Q-learning; ``registry`` maps their names to configs and builders."""

from torch_irl.trainers.abbeel_ng import AbbeelNgConfig, AbbeelNgProjection, AbbeelNgResult
from torch_irl.trainers.apprenticeship import (
    ApprenticeshipConfig,
    ApprenticeshipResult,
    RBFLogisticApprenticeship,
)
from torch_irl.trainers.lp_irl import LinearProgrammingIRL, LPIRLConfig, LPIRLResult
from torch_irl.trainers.maxent import (
    ExpertVisitation,
    MaxEntConfig,
    MaxEntIRL,
    MaxEntResult,
    TrainingDiverged,
    optimizer_class,
)
from torch_irl.trainers.mle import MaximumLikelihoodIRL, MLEConfig, MLEResult
from torch_irl.trainers.model_free import SARSA, QLearning, TDConfig, TDResult

__all__ = [
    "SARSA",
    "AbbeelNgConfig",
    "AbbeelNgProjection",
    "AbbeelNgResult",
    "ApprenticeshipConfig",
    "ApprenticeshipResult",
    "ExpertVisitation",
    "LPIRLConfig",
    "LPIRLResult",
    "LinearProgrammingIRL",
    "MLEConfig",
    "MLEResult",
    "MaxEntConfig",
    "MaxEntIRL",
    "MaxEntResult",
    "MaximumLikelihoodIRL",
    "QLearning",
    "RBFLogisticApprenticeship",
    "TDConfig",
    "TDResult",
    "TrainingDiverged",
    "optimizer_class",
]
