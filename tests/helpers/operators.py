"""The operator configurations the info-key tests run (``tests/envs/test_info_keys.py``, and
TorchRL's ``check_env_specs`` on each in ``tests/envs/test_torchrl.py``): every human model,
the per-robot and shared operators, the operator pool and the knowledge base."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from hmrcs_marl.envs import hmrcs_v0
from hmrcs_marl.human_models import (
    ComposedHuman,
    DDMTrigger,
    DetourControl,
    PerRobotOperators,
    SharedOperator,
    make_human,
)
from hmrcs_marl.human_models.pool import OperatorPool

#: The operator configurations: ``name → (human factory (tmp_path → human), env overrides)``.
CONFIGS = ("scripted", "ddm", "recorded", "composed", "per_robot", "shared", "pool", "kb",
           "kb_pool", "pool_hard_reset")


def recording(tmp_path: Path) -> Path:
    """A recording of the scripted human over paper_sim (seed 0, whole episode)."""
    path = tmp_path / "humans.jsonl"
    env = hmrcs_v0.parallel_env(human="scripted", record_humans=path, max_cycles=600)
    env.reset(seed=0)
    while env.agents:
        env.step(dict.fromkeys(env.agents, 0))
    env.close()
    return path


def make_config(name: str, tmp_path: Path) -> tuple[Any, dict[str, Any]]:
    """``(human, env overrides)`` of one configuration."""
    # the knowledge base needs torch (the [rl] extra)
    from hmrcs_marl.agents.knowledge_base.agent import KnowledgeBaseAgent

    if name in ("scripted", "ddm"):
        return name, {}
    if name == "recorded":
        return f"recorded:{recording(tmp_path)}", {}
    if name == "composed":
        return ComposedHuman(DDMTrigger(noise=0.5), DetourControl(speed=0.8), name="mine"), {}
    if name == "per_robot":
        return PerRobotOperators(["ddm", "scripted", "ddm"]), {}
    if name == "shared":
        return SharedOperator("ddm"), {}
    if name == "pool":
        return "ddm", {"operators__count": 2}
    # (learn=False: no LSTM training after the take-overs, ~10 s; the keys are the same)
    if name == "kb":
        return KnowledgeBaseAgent(make_human("ddm"), learn=False), {}
    if name == "kb_pool":
        return KnowledgeBaseAgent(OperatorPool(1, "ddm"), learn=False), {}
    if name == "pool_hard_reset":
        return "ddm", {"operators__count": 1, "episode__hard_reset_time": 1.0}
    raise ValueError(name)


def assert_operator_keys(name: str, keys: set) -> None:
    """The info keys configuration ``name``'s operators add are in ``keys`` (a TorchRL info
    spec's, which must hold them from the reset on)."""
    if name in ("ddm", "composed", "per_robot", "shared", "pool", "kb", "kb_pool"):
        assert "ddm_evidence" in keys
    if name in ("shared", "pool", "kb_pool", "pool_hard_reset"):
        assert "queued" in keys
    if name.startswith("kb"):
        assert {"kb_match_distance", "kb_confidence", "kb_memory", "failed_reload"} <= keys
    if name == "recorded":
        assert "recording_exhausted" in keys
