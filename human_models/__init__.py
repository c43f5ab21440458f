"""Pluggable human operators: the protocol, built-in models and ``make_human``.

>>> from hmrcs_marl.human_models import make_human
>>> human = make_human("scripted", reaction_delay=0.5)
"""

from __future__ import annotations

import importlib.metadata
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
    PerWorldCopies,
    Situation,
    with_world_resets,
)
from hmrcs_marl.human_models.composed import ComposedHuman, Control, TrapClearedHandBack, Trigger
from hmrcs_marl.human_models.ddm import DDMHuman, DDMTrigger
from hmrcs_marl.human_models.operators import PerRobotOperators, SharedOperator
from hmrcs_marl.human_models.recorded import (
    InterventionRecorder,
    RecordedHuman,
    RecordingError,
    load_recording,
)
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
    "PerWorldCopies",
    "with_world_resets",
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
    "registered_humans",
    "BUILTIN_HUMANS",
    "ENTRY_POINT_GROUP",
    "RecordedHuman",
    "RecordingError",
    "InterventionRecorder",
    "load_recording",
    "PerRobotOperators",
    "SharedOperator",
]

BUILTIN_HUMANS: dict[str, type] = {"scripted": ScriptedHuman, "ddm": DDMHuman}

#: Entry-point group through which third-party packages register human models.
ENTRY_POINT_GROUP = "hmrcs_marl.human_models"


def registered_humans() -> dict[str, Any]:
    """Built-in models and those registered under the ``hmrcs_marl.human_models`` entry points."""
    found: dict[str, Any] = dict(BUILTIN_HUMANS)
    for ep in importlib.metadata.entry_points(group=ENTRY_POINT_GROUP):
        found.setdefault(ep.name, ep)
    return found


def make_human(spec: str | HumanOperator, **params: Any) -> HumanOperator:
    """A human model from a name or an object implementing the protocol.

    Names: ``"scripted"``, ``"ddm"``, ``"recorded:PATH"``, or any name registered by a package
    under the entry-point group ``hmrcs_marl.human_models`` (the entry point is a class or a
    factory called with ``**params``).
    """
    if not isinstance(spec, str):
        if not isinstance(spec, HumanOperator):
            raise TypeError(
                f"human: expected a model name ({', '.join(registered_humans())}, "
                "recorded:PATH) or an object with name, reset(scenario, num_worlds, num_robots,"
                f" seeds) and step(situation); got {type(spec).__name__}"
            )
        if params:
            raise TypeError("human: parameters can only be given with a model name")
        return spec
    if spec.startswith("recorded:"):
        path = spec.split(":", 1)[1]
        if not path:
            raise ValueError("human: 'recorded:' needs a file, e.g. recorded:run.jsonl")
        return RecordedHuman(path, **params)
    known = registered_humans()
    if spec not in known:
        raise ValueError(
            f"human: unknown model {spec!r} (expected one of {', '.join(known)}, recorded:PATH)"
        )
    factory = known[spec]
    if hasattr(factory, "load") and not isinstance(factory, type):  # an entry point
        factory = factory.load()
    model = factory(**params)
    if not isinstance(model, HumanOperator):
        raise TypeError(f"human: {spec!r} made a {type(model).__name__}, which does not "
                        "implement the operator protocol")
    return model
