"""BenchMARL on hmrcs_v0: a task per shipped scenario, so BenchMARL's algorithms (IPPO, MAPPO,
IQL, QMIX, VDN, ...) train task supervisors on paper_sim.

Follows BenchMARL's custom-task path: :class:`HMRCSClass` (a ``benchmarl.environments.TaskClass``)
builds the TorchRL env and says what is in it; :data:`HMRCSTask` (a ``Task`` enum, one member per
shipped scenario: ``PAPER_SIM``, ``PAPER_EXPERIMENT``) gives a task with
``HMRCSTask.PAPER_SIM.get_task(config)``. ``make_experiment`` puts one together with BenchMARL's
page's defaults (:mod:`hmrcs_marl.agents.benchmarl`, the experiment factory)::

    from hmrcs_marl.agents.benchmarl import make_experiment

    experiment = make_experiment("mappo", save_folder="runs/benchmarl", max_n_iters=100)
    experiment.run()      # BenchMARL's loop: collect, train, evaluate, log (CSV), checkpoint

The env
-------
``get_env_fun`` returns one :class:`~hmrcs_marl.envs.torchrl.HMRCSTorchRLEnv` of ``num_envs``
worlds: a native batched TorchRL env (``batch_size = [num_envs]``) over
:class:`~hmrcs_marl.envs.vector.HMRCSVectorEnv`, every world stepped in one numpy call (the
``SerialEnv`` of ``PettingZooWrapper`` copies it replaces collected ~180x fewer frames per
second at 64 copies: ``hmrcs bench torchrl``). One agent group ``"robot"`` of the scenario's
robots (``robot_0`` …): ``("robot", "observation")`` (the robot's observation), ``"state"``
(the global state: MAPPO's critic and QMIX's mixer read it), ``("robot", "info", KEY)`` (every
info, float32), ``("robot", "mask")`` (False once a robot has collided and left the episode,
which goes on for the others until every robot is done), ``("robot", "operator_driven")`` (an
operator or the knowledge base drove the robot on that step), done/terminated/truncated per
robot and per world. The discrete action is the priority order's index (categorical).

Seeds: world k starts from child k of ``np.random.SeedSequence(seed)``, and each later episode
of a world (TorchRL resets only the worlds that are done) from the next child of that world's
own sequence: the same seed gives the same episodes, and no two worlds share one. BenchMARL
sees a vectorized env, so its ``parallel_collection`` does not apply. TorchRL fixes its info
spec once; the infos have the same keys at the reset and at every step, the operator's own (the
DDM human's ``ddm_evidence``, a pool's ``queued``, ...) included.

Task config
-----------
:class:`HMRCSTaskConfig` (a dict to BenchMARL, checked by name): ``human`` (a human model name;
None: the scenario's own, ``scripted`` for paper_sim) and ``max_cycles`` (None: the scenario's
horizon, 2000 steps = 100 s at 20 Hz for paper_sim; it is also BenchMARL's evaluation rollout
length). The same keys can come from a YAML file: ``HMRCSTask.PAPER_SIM.get_from_yaml(path)``.

:func:`HMRCSClass.log_info` adds ``collection/operator_driven`` to BenchMARL's logs: the
fraction of robot-steps an operator (HT) or the knowledge base (KT) drove, on which the
supervisor's order was ignored (``("robot", "operator_driven")``). BenchMARL's losses have no
per-sample mask, so those steps stay in them.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from enum import Enum
from pathlib import Path
from typing import Any

from hmrcs_marl.extras import require_extra

require_extra("the BenchMARL task (hmrcs_marl.envs.benchmarl)", "benchmarl",
              ["torch", "torchrl", "benchmarl"])

import yaml  # noqa: E402  (hydra-core's dependency, so BenchMARL's)
from benchmarl.environments import Task, TaskClass  # noqa: E402
from tensordict import TensorDictBase  # noqa: E402
from torchrl.data import Composite  # noqa: E402
from torchrl.envs import EnvBase  # noqa: E402

from hmrcs_marl.config import available_scenarios  # noqa: E402
from hmrcs_marl.envs import hmrcs_v0  # noqa: E402
from hmrcs_marl.envs._arguments import check_max_cycles  # noqa: E402
from hmrcs_marl.envs.torchrl import GROUP, HMRCSTorchRLEnv  # noqa: E402
from hmrcs_marl.validation import check_keys, documented  # noqa: E402

__all__ = ["GROUP", "HMRCSTaskConfig", "HMRCSClass", "HMRCSTask"]


@dataclass(frozen=True)
class HMRCSTaskConfig:
    """The task's config; BenchMARL holds it as a dict (``TaskClass.config``)."""

    human: str | None = documented(None,
        "A human model name (``scripted``, ``ddm``, ``recorded:FILE``); None: the scenario's.")
    max_cycles: int | None = documented(None,
        "Steps per episode; None: the scenario's horizon · F (2000 for paper_sim).")

    @classmethod
    def from_dict(cls, data: Mapping[str, Any] | None, source: str) -> HMRCSTaskConfig:
        """From BenchMARL's config dict, rejecting unknown keys and wrong types by name."""
        if data is None:
            return cls()
        if not isinstance(data, Mapping):
            raise ValueError(f"{source}: expected a table of {', '.join(_FIELDS)}, got "
                             f"{type(data).__name__}")
        check_keys(data, _FIELDS, source)
        human = data.get("human")
        if human is not None and not isinstance(human, str):
            raise ValueError(f"{source}: human: expected a human model name or null, got "
                             f"{human!r}")
        try:
            max_cycles = check_max_cycles(data.get("max_cycles"))
        except ValueError as err:
            raise ValueError(f"{source}: {err}") from None
        return cls(human=human, max_cycles=max_cycles)


_FIELDS = tuple(f.name for f in dataclasses.fields(HMRCSTaskConfig))


def _hmrcs_env(scenario: str, config: HMRCSTaskConfig) -> hmrcs_v0.HMRCSParallelEnv:
    return hmrcs_v0.parallel_env(scenario=scenario, human=config.human,
                                 max_cycles=config.max_cycles)


def _make_env(scenario: str, config: HMRCSTaskConfig, num_envs: int, seed: int | None,
              device: Any) -> HMRCSTorchRLEnv:
    """The task's env: ``num_envs`` worlds in one batched TorchRL env (a module function, so
    that it pickles)."""
    return HMRCSTorchRLEnv(num_envs, scenario=scenario, human=config.human,
                           max_cycles=config.max_cycles, seed=seed, device=device)


def _only(env: EnvBase, key: str) -> Composite:
    """The unbatched observation spec with only ``(GROUP, key)``."""
    spec = env.full_observation_spec_unbatched
    return Composite({GROUP: Composite({key: spec[GROUP, key].clone()},
                                       shape=spec[GROUP].shape)})


class HMRCSClass(TaskClass):
    """A BenchMARL task on one shipped scenario (``name``: its upper-case name)."""

    def __init__(self, name: str, config: Mapping[str, Any] | None):
        self.scenario = name.lower()
        source = f"BenchMARL task hmrcs/{self.scenario}"
        checked = HMRCSTaskConfig.from_dict(config, source)
        try:
            _hmrcs_env(self.scenario, checked)  # e.g. an unknown human model, named here
        except ValueError as err:
            raise ValueError(f"{source}: {err}") from None
        super().__init__(name, dataclasses.asdict(checked))

    @property
    def task_config(self) -> HMRCSTaskConfig:
        """The config as a dataclass (``self.config`` is BenchMARL's dict)."""
        return HMRCSTaskConfig.from_dict(self.config, f"BenchMARL task hmrcs/{self.scenario}")

    def get_env_fun(self, num_envs: int, continuous_actions: bool, seed: int | None,
                    device: Any) -> Callable[[], EnvBase]:
        if continuous_actions:
            raise ValueError("hmrcs_v0: the priority order is a discrete action; "
                             "continuous_actions must be False")
        return functools.partial(_make_env, self.scenario, self.task_config, num_envs, seed,
                                 device)

    def supports_continuous_actions(self) -> bool:
        return False

    def supports_discrete_actions(self) -> bool:
        return True

    def max_steps(self, env: EnvBase) -> int:
        return _hmrcs_env(self.scenario, self.task_config).engine.max_cycles

    def has_render(self, env: EnvBase) -> bool:
        return False

    def group_map(self, env: EnvBase) -> dict[str, list[str]]:
        return {GROUP: list(_hmrcs_env(self.scenario, self.task_config).possible_agents)}

    def observation_spec(self, env: EnvBase) -> Composite:
        return _only(env, "observation")

    def info_spec(self, env: EnvBase) -> Composite:
        return _only(env, "info")

    def state_spec(self, env: EnvBase) -> Composite:
        return Composite({"state": env.full_observation_spec_unbatched["state"].clone()})

    def action_mask_spec(self, env: EnvBase) -> Composite | None:
        if (GROUP, "action_mask") in env.full_observation_spec_unbatched.keys(True):
            return _only(env, "action_mask")
        return None  # every order is allowed in every state

    def action_spec(self, env: EnvBase) -> Composite:
        return env.full_action_spec_unbatched

    @staticmethod
    def env_name() -> str:
        return "hmrcs"

    @staticmethod
    def log_info(batch: TensorDictBase) -> dict[str, float]:
        driven = batch.get(("next", GROUP, "operator_driven"))
        return {"collection/operator_driven": driven.float().mean().item()}


class _HMRCSTaskBase(Task):
    """The members' behaviour: their default config is :class:`HMRCSTaskConfig`'s, not a YAML
    file inside BenchMARL's package."""

    @staticmethod
    def associated_class() -> type[TaskClass]:
        return HMRCSClass

    def get_task(self, config: Mapping[str, Any] | None = None) -> HMRCSClass:
        """The task with ``config`` (a dict of :class:`HMRCSTaskConfig`'s keys; None: its
        defaults)."""
        return HMRCSClass(name=self.name, config=config)

    def get_from_yaml(self, path: str | Path | None = None) -> HMRCSClass:
        """The task with the config in the YAML file ``path`` (None: the defaults)."""
        if path is None:
            return self.get_task()
        try:
            data = yaml.safe_load(Path(path).read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, yaml.YAMLError) as err:
            raise ValueError(f"{path}: cannot read the task config: {err}") from None
        return self.get_task(dataclasses.asdict(HMRCSTaskConfig.from_dict(data, str(path))))


#: One member per shipped scenario (``HMRCSTask.PAPER_SIM``, ...).
HMRCSTask: type[Enum] = _HMRCSTaskBase(
    "HMRCSTask", [(name.upper(), None) for name in available_scenarios()], module=__name__)
