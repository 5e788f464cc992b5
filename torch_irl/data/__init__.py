"""Demonstrations, rollouts, panel data and transition estimates."""

from torch_irl.data.demonstrations import FORMAT_VERSION, Demonstrations
from torch_irl.data.panel import PARQUET_MISSING, Panel, PanelTransitions, read_panel
from torch_irl.data.rollout import rollout
from torch_irl.data.simulate import simulate_panel
from torch_irl.data.transitions import TransitionEstimate, estimate_transitions

__all__ = [
    "FORMAT_VERSION",
    "PARQUET_MISSING",
    "Demonstrations",
    "Panel",
    "PanelTransitions",
    "TransitionEstimate",
    "estimate_transitions",
    "read_panel",
    "rollout",
    "simulate_panel",
]
