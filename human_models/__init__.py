"""Pluggable human operators: the protocol, built-in models and ``make_human``.

>>> from hmrcs_marl.human_models import make_human
>>> human = make_human("scripted", reaction_delay=0.5)
"""

from __future__ import annotations

from typing import Any

from hmrcs_marl.human_models.base import (
    DECIDING,
    HUMAN,
    IDLE,
    MEMORY,
    STATUS_NAMES,
    HumanModel,
    HumanOperator,
    OperatorCommand,
    Situation,
)
from hmrcs_marl.human_models.composed import ComposedHuman, Control, TrapClearedHandBack, Trigger
from hmrcs_marl.human_models.ddm import DDMHuman, DDMTrigger
from hmrcs_marl.human_models.scripted import DetourControl, ReactionDelayTrigger, ScriptedHuman

__all__ = [
    "IDLE",
    "DECIDING",
    "HUMAN",
    "MEMORY",
    "STATUS_NAMES",
    "Situation",
    "OperatorCommand",
    "HumanOperator",
    "HumanModel",
    "ScriptedHuman",
    "DetourControl",
    "ReactionDelayTrigger",
    "DDMHuman",
    "DDMTrigger",
    "ComposedHuman",
    "Trigger",
    "Control",
    "TrapClearedHandBack",
    "make_human",
    "BUILTIN_HUMANS",
]

BUILTIN_HUMANS: dict[str, type] = {"scripted": ScriptedHuman, "ddm": DDMHuman}


def make_human(spec: str | HumanOperator, **params: Any) -> HumanOperator:
    """A human model from a built-in name (``"scripted"``) or an object with the protocol."""
    if not isinstance(spec, str):
        if not isinstance(spec, HumanOperator):
            raise TypeError(
                f"human: expected a model name ({', '.join(BUILTIN_HUMANS)}) or an object with "
                f"name, reset(scenario, num_worlds, num_robots, seed) and step(situation); "
                f"got {type(spec).__name__}"
            )
        if params:
            raise TypeError("human: parameters can only be given with a model name")
        return spec
    if spec not in BUILTIN_HUMANS:
        raise ValueError(
            f"human: unknown model {spec!r} (expected one of {', '.join(BUILTIN_HUMANS)})"
        )
    return BUILTIN_HUMANS[spec](**params)
