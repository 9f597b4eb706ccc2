"""Representation objectives, one module each; `build_objective` picks one by method name."""
from __future__ import annotations

from dreaming_cli.agent.objectives.base import Objective
from dreaming_cli.agent.objectives.dreaming import DreamingObjective
from dreaming_cli.agent.objectives.reconstruction import ReconstructionObjective
from dreaming_cli.agent.objectives.state_nce import StateNCEObjective

__all__ = ["Objective", "DreamingObjective", "ReconstructionObjective", "StateNCEObjective"]
