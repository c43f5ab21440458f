"""hmrcs-marl: PettingZoo environments for human-multi-robot coordination under NSBC.

Importing the package registers ``hmrcs_marl/HMRCS-v0`` with PettingZoo's registry::

    import pettingzoo, hmrcs_marl
    env = pettingzoo.make("parallel", "hmrcs_marl/HMRCS-v0", scenario="paper_sim")

The core install (``pip install hmrcs-marl``) steps the envs with the human models and the FSA
supervisor; importing the package, its envs and the FSA never imports torch. The RLTS, its
training and the knowledge base need ``pip install 'hmrcs-marl[rl]'`` (torch, rsl-rl-lib,
tensorboard); without it they say so in one line (:class:`hmrcs_marl.agents.MissingExtraError`).
"""

__version__ = "0.2.0"

from hmrcs_marl.config import Scenario, ScenarioError, load_scenario  # noqa: E402


def _register() -> None:
    try:
        from pettingzoo import register
    except ImportError:  # pragma: no cover - pettingzoo < 1.27 has no registry
        return
    from pettingzoo import aec_registry, parallel_registry

    env_id = "hmrcs_marl/HMRCS-v0"
    if env_id not in parallel_registry:
        register("parallel", env_id, entry_point="hmrcs_marl.envs.hmrcs_v0:parallel_env")
    if env_id not in aec_registry:
        register("aec", env_id, entry_point="hmrcs_marl.envs.hmrcs_v0:env")


_register()

__all__ = ["__version__", "Scenario", "ScenarioError", "load_scenario"]
