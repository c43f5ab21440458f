"""Evaluation: Table 2 metrics, the experiment runner and benchmarks."""

from hmrcs_marl.eval.metrics import PAPER_TABLE2, episode_total, summarize
from hmrcs_marl.eval.runner import evaluate, run_episode

__all__ = ["PAPER_TABLE2", "episode_total", "summarize", "evaluate", "run_episode"]
