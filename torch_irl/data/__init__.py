"""Demonstrations, rollouts and panel data."""

from torch_irl.data.demonstrations import FORMAT_VERSION, Demonstrations
from torch_irl.data.panel import PARQUET_MISSING, Panel, PanelTransitions, read_panel
from torch_irl.data.rollout import rollout

__all__ = [
    "FORMAT_VERSION",
    "PARQUET_MISSING",
    "Demonstrations",
    "Panel",
    "PanelTransitions",
    "read_panel",
    "rollout",
]
