"""Checks of the env constructors' and ``reset``'s arguments, shared by ``hmrcs_v0`` and the
vector env: each bad argument gets an error that names it and says what was expected."""

from __future__ import annotations

import os
from typing import Any

import numpy as np

from hmrcs_marl.config import Scenario, load_scenario
from hmrcs_marl.validation import is_int

__all__ = ["load_env_scenario", "check_max_cycles", "world_roots"]


def load_env_scenario(scenario: Any, overrides: dict[str, Any]) -> Scenario:
    """The env's scenario: a name, a path or a :class:`Scenario`, with ``section__field``
    overrides (numpy numbers and 1-D arrays are numbers to the scenario's validation)."""
    if not isinstance(scenario, (str, os.PathLike, Scenario)):
        raise TypeError(f"scenario: expected a scenario name, a path or a Scenario, got "
                        f"{scenario!r}")
    sc = load_scenario(scenario)
    if overrides:
        sc = sc.replace(**overrides)
    return sc


def check_max_cycles(max_cycles: Any) -> int | None:
    """``max_cycles``: None or a positive integer (not a bool)."""
    if max_cycles is not None and (not is_int(max_cycles) or max_cycles < 1):
        raise ValueError(f"max_cycles: expected a positive integer, got {max_cycles!r}")
    return None if max_cycles is None else int(max_cycles)


def _root(seed: Any, where: str, expected: str) -> np.random.SeedSequence:
    if isinstance(seed, np.random.SeedSequence):
        return seed
    if not is_int(seed):
        raise TypeError(f"{where}: expected {expected}, got {seed!r}")
    if seed < 0:
        raise ValueError(f"{where}: expected {expected}, got {seed!r}")
    return np.random.SeedSequence(int(seed))


def world_roots(seed: Any, num_worlds: int) -> list[np.random.SeedSequence]:
    """One root SeedSequence per world from ``reset``'s ``seed``: None, a non-negative
    integer or a SeedSequence (one world: that seed; many: its spawned children), or a list
    (tuple, 1-D array) of ``num_worlds`` of them, one per world."""
    expected = (f"None, a non-negative integer, a list of {num_worlds} of them or "
                "np.random.SeedSequence(s)")
    if not isinstance(seed, (list, tuple, np.ndarray)):
        root = np.random.SeedSequence() if seed is None else _root(seed, "seed", expected)
        return [root] if num_worlds == 1 else root.spawn(num_worlds)
    if isinstance(seed, np.ndarray) and seed.ndim != 1:
        raise TypeError(f"seed: expected {expected}, got an array of shape {seed.shape}")
    if len(seed) != num_worlds:
        raise ValueError(f"seed: expected {num_worlds} per-world seeds, got {len(seed)}")
    return [_root(s, f"seed[{i}]", "a non-negative integer or a np.random.SeedSequence")
            for i, s in enumerate(seed)]
