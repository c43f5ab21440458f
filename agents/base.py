"""The task supervisors' common interface, and the check for the ``[rl]`` extra.

A supervisor picks every robot's priority order (the env's action) from the observations and
infos of one step::

    actions = supervisor.act(observations, infos)   # {agent: int}
    supervisor.reset()                                # at every episode start

The core install (numpy, numba, gymnasium, pettingzoo, …) runs the envs, the human models and
the FSA. The RLTS, its training and the knowledge base's LSTMs need the ``[rl]`` extra (torch,
rsl-rl-lib, tensorboard); :func:`require_rl` says so in one line where one of them is missing.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any, Protocol, runtime_checkable

from hmrcs_marl.extras import MissingExtraError, install_line, require_extra

__all__ = ["Supervisor", "MissingExtraError", "require_rl", "RL_INSTALL"]

#: The command that installs the learning extra.
RL_INSTALL = install_line("rl")


@runtime_checkable
class Supervisor(Protocol):
    """Anything with ``reset()`` and ``act(observations, infos) -> actions``."""

    def reset(self) -> None: ...

    def act(self, observations: dict[str, Any], infos: dict[str, dict]) -> dict[str, int]: ...


def require_rl(what: str, modules: Iterable[str] = ("torch", "rsl_rl")) -> None:
    """Import the ``[rl]`` modules that ``what`` needs.

    Raises:
        MissingExtraError: one of them is not installed, e.g. "the RLTS supervisor needs
            PyTorch: pip install 'hmrcs-marl[rl]'". A module that is installed but fails to
            import raises its own error.
    """
    require_extra(what, "rl", modules)
