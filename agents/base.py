"""The task supervisors' protocol, and the check for the ``[rl]`` extra.

A task supervisor picks every robot's priority order (the env's action: an index into
``scenario.mode_names``' orders, ``env.action_space(agent).n`` of them). Two forms, one
contract:

**Per step** (:class:`Supervisor`, what ``hmrcs eval``, :func:`~hmrcs_marl.eval.runner.evaluate`,
sweeps, ``hmrcs operate`` and ``hmrcs reproduce`` call, through ``hmrcs_v0``'s parallel API)::

    supervisor.reset()                             # at every episode start
    actions = supervisor.act(observations, infos)  # {agent: obs [D]}, {agent: info}
                                                   # -> {agent: int}

``observations`` and ``infos`` hold the robots still in the episode (a robot that collided
and was terminated drops out); ``act`` returns an order for each of them.

**Batched over worlds** (:class:`BatchedSupervisor`, for the vector env and its wrappers)::

    supervisor.reset_worlds(worlds)                      # worlds [n] int: new episodes there
    actions = supervisor.act_worlds(observations, infos) # obs [W, R, D] float32,
                                                         # infos {key: [W, R, ...]} -> [W, R] int

``infos`` are the vector env's (:class:`~hmrcs_marl.envs.vector.HMRCSVectorEnv`): the same keys
as ``hmrcs_v0``'s per-robot infos, each an array with the world and robot axes first. Rows of
terminated robots hold their last values; their orders are ignored.

:class:`ArraySupervisor` turns the batched form into the per-step one: a policy written over
arrays (every adapter of :mod:`hmrcs_marl.agents.adapters` is one) implements
``act_worlds`` (and ``reset_worlds`` if it keeps state) and gets ``act``/``reset``, robots placed by
their ``robot_<i>`` index, a terminated robot's row zero. Supervisors are found by name in
:mod:`hmrcs_marl.agents.registry` (``--supervisor NAME``, ``module:factory`` and the
``hmrcs_marl.supervisors`` entry points).

The core install (numpy, numba, gymnasium, pettingzoo, …) runs the envs, the human models and
the FSA. The RLTS, its training and the knowledge base's LSTMs need the ``[rl]`` extra (torch,
rsl-rl-lib, tensorboard); :func:`require_rl` says so in one line where one of them is missing.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Any, Protocol, runtime_checkable

import numpy as np

from hmrcs_marl.extras import MissingExtraError, install_line, require_extra

__all__ = ["Supervisor", "BatchedSupervisor", "ArraySupervisor", "robot_index",
           "MissingExtraError", "require_rl", "RL_INSTALL"]

#: The command that installs the learning extra.
RL_INSTALL = install_line("rl")


@runtime_checkable
class Supervisor(Protocol):
    """Anything with ``reset()`` and ``act(observations, infos) -> actions``."""

    def reset(self) -> None: ...

    def act(self, observations: dict[str, Any], infos: dict[str, dict]) -> dict[str, int]: ...


@runtime_checkable
class BatchedSupervisor(Protocol):
    """Anything with ``reset_worlds(worlds)`` and ``act_worlds(observations [W, R, D], infos)
    -> [W, R]`` (see the module docstring)."""

    def reset_worlds(self, worlds: np.ndarray) -> None: ...

    def act_worlds(self, observations: np.ndarray,
                   infos: Mapping[str, np.ndarray]) -> np.ndarray: ...


def robot_index(agent: str) -> int:
    """``robot_<i>`` → ``i`` (the env's agent names; anything else is a ValueError)."""
    prefix, _, index = str(agent).rpartition("_")
    if prefix != "robot" or not index.isdigit():
        raise ValueError(f"supervisor: agent {agent!r}: expected a name robot_<index>")
    return int(index)


class ArraySupervisor:
    """A supervisor written over arrays (:meth:`act_worlds`), with the per-step protocol
    (:meth:`act`, :meth:`reset`) derived from it: one world, the robots at their ``robot_<i>``
    rows, a row of zeros for a robot no longer in the episode.

    Subclasses implement :meth:`act_worlds`, and :meth:`reset_worlds` if they keep state
    between steps (``None``: every world)."""

    _robots = 0  # rows of the per-step path: the most robots one reset's step saw
    #: The infos :meth:`act_worlds` reads (``None``: every numeric one); the per-step path
    #: stacks only these, so a policy of observations alone pays nothing for the infos.
    info_keys: tuple[str, ...] | None = None

    def reset(self) -> None:
        """A new episode (every world)."""
        self._robots = 0
        self.reset_worlds(None)

    def reset_worlds(self, worlds: np.ndarray | None) -> None:
        """New episodes in ``worlds`` (``None``: all); nothing to forget by default."""

    def act_worlds(self, observations: np.ndarray,
                   infos: Mapping[str, np.ndarray]) -> np.ndarray:
        """Orders ``[W, R]`` int for ``observations [W, R, D]`` and ``infos`` ``{key: [W, R,
        ...]}``."""
        raise NotImplementedError

    def act(self, observations: dict[str, Any], infos: dict[str, dict]) -> dict[str, int]:
        """The per-step protocol: ``{agent: obs}``, ``{agent: info}`` → ``{agent: order}``."""
        rows = {a: robot_index(a) for a in observations}
        if not rows:
            return {}
        self._robots = n = max(self._robots, max(rows.values()) + 1)
        first = next(iter(observations))
        obs = np.zeros((1, n, *np.shape(observations[first])), dtype=np.float32)
        for a, i in rows.items():
            obs[0, i] = observations[a]
        batched: dict[str, np.ndarray] = {}
        own = infos.get(first) or {}
        for key in own if self.info_keys is None else self.info_keys:
            value = np.asarray(own[key])
            if value.dtype.kind not in "biuf":  # (numbers only: the vector env's infos)
                continue
            arr = np.zeros((1, n, *value.shape), dtype=value.dtype)
            for a, i in rows.items():
                arr[0, i] = infos[a][key]
            batched[key] = arr
        orders = np.asarray(self.act_worlds(obs, batched))
        if orders.shape != (1, n):
            raise ValueError(f"{type(self).__name__}.act_worlds: expected orders of shape "
                             f"(1, {n}), got {orders.shape}")
        return {a: int(orders[0, i]) for a, i in rows.items()}


def require_rl(what: str, modules: Iterable[str] = ("torch", "rsl_rl")) -> None:
    """Import the ``[rl]`` modules that ``what`` needs.

    Raises:
        MissingExtraError: one of them is not installed, e.g. "the RLTS supervisor needs
            PyTorch: pip install 'hmrcs-marl[rl]'". A module that is installed but fails to
            import raises its own error.
    """
    require_extra(what, "rl", modules)
