"""Task supervisors: the FSA baseline (later: dueling DQN, knowledge base)."""

from hmrcs_marl.agents.base import Supervisor
from hmrcs_marl.agents.fsa import FSASupervisor

__all__ = ["Supervisor", "FSASupervisor"]
