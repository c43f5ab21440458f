"""The task supervisors' common interface.

A supervisor picks every robot's priority order (the env's action) from the observations and
infos of one step::

    actions = supervisor.act(observations, infos)   # {agent: int}
    supervisor.reset()                                # at every episode start
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

__all__ = ["Supervisor"]


@runtime_checkable
class Supervisor(Protocol):
    """Anything with ``reset()`` and ``act(observations, infos) -> actions``."""

    def reset(self) -> None: ...

    def act(self, observations: dict[str, Any], infos: dict[str, dict]) -> dict[str, int]: ...
