"""PettingZoo environments: ``hmrcs_v0`` (parallel and AEC)."""

from hmrcs_marl.envs import hmrcs_v0

__all__ = ["hmrcs_v0"]
