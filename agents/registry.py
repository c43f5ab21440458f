"""Supervisors by name: ``--supervisor NAME[:ARGUMENT]``, ``module:factory`` and entry points.

Every command and function that takes a supervisor (``hmrcs eval``, ``hmrcs operate``, sweeps,
:func:`~hmrcs_marl.eval.runner.evaluate`, :func:`~hmrcs_marl.eval.runner.run_episode`) resolves
it here, with :func:`make_supervisor`:

* ``fsa``: the paper's rule baseline (:class:`~hmrcs_marl.agents.fsa.FSASupervisor`);
* ``rlts[:CHECKPOINT]``: the RLTS (one dueling DQN per robot); plain: the shipped checkpoint;
* ``ppo[:SUPERVISOR]``: the PPO supervisor (``hmrcs train --algo ppo``); plain: the shipped one;
* ``ppo_any``: the shipped any-scene PPO supervisor (the ``nearest`` layout: any scene);
* ``benchmarl:PATH``: a BenchMARL experiment, its folder (the newest checkpoint) or a
  ``checkpoints/checkpoint_*.pt`` file in it;
* ``torchrl:FILE``: a TorchRL policy module saved whole with ``torch.save``;
* ``sb3:FILE``: a Stable-Baselines3 model's ``.zip`` (one policy shared by the robots, e.g.
  trained through SuperSuit);
* ``rllib:CHECKPOINT``: an RLlib algorithm checkpoint folder (a module per robot, or one
  shared);
* ``MODULE:FACTORY[:ARGUMENT]``: ``FACTORY(scenario, env, ARGUMENT)`` from an importable module;
* a registered name: a package's entry point in the group ``hmrcs_marl.supervisors``.

A factory (entry point or ``MODULE:FACTORY``) is called as ``factory(scenario, env,
argument)``: the :class:`~hmrcs_marl.config.Scenario`, the ``hmrcs_v0`` parallel env the
supervisor will run in (its spaces; do not step it), and the text after the name's colon
(``None`` without one). It returns a :class:`~hmrcs_marl.agents.base.Supervisor` (an
:class:`~hmrcs_marl.agents.base.ArraySupervisor` gives one from ``act_worlds``). A package
registers one in its ``pyproject.toml``::

    [project.entry-points."hmrcs_marl.supervisors"]
    mine = "my_package.policies:make_supervisor"

The trainers' formats (``benchmarl``, ``torchrl``, ``sb3``, ``rllib``) are loaded by the
trainer's own loader, which unpickles: load only files you trust, as you would run their code.
Every file a supervisor reads is an input a run never overwrites (:func:`supervisor_inputs`).
"""

from __future__ import annotations

import dataclasses
import importlib
import importlib.metadata
import re
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hmrcs_marl.agents.base import Supervisor, require_rl
from hmrcs_marl.agents.fsa import FSASupervisor
from hmrcs_marl.checkpoints import (
    PPO_ANY_SCENE,
    PPO_PAPER_SIM,
    RLTS_PAPER_SIM,
    shipped_checkpoint,
)
from hmrcs_marl.config import Scenario
from hmrcs_marl.envs import hmrcs_v0
from hmrcs_marl.extras import require_extra

__all__ = ["SupervisorKind", "BUILTIN_SUPERVISORS", "SUPERVISOR_FORMS", "ENTRY_POINT_GROUP",
           "make_supervisor",
           "supervisor_kind", "supervisor_inputs", "supervisor_usage", "needs_torch",
           "scenario_for"]

#: Entry-point group through which third-party packages register supervisors.
ENTRY_POINT_GROUP = "hmrcs_marl.supervisors"

Factory = Callable[[Scenario, Any, "str | None"], Supervisor]


@dataclass(frozen=True)
class SupervisorKind:
    """One way to name a supervisor.

    Args:
        name: the text before the colon.
        load: ``load(scenario, env, argument)`` → the supervisor.
        argument: what follows the colon (``CHECKPOINT``, ``FILE``, ...); "" for none.
        required: the argument must be given (else: optional, or none when ``argument`` is "").
        torch: the supervisor is a torch network (a sweep runs it on one torch thread).
        doc: one line for ``--help``.
        what: what the argument is, for an error ("a checkpoint file").
        example: an example of the whole name, for an error.
    """

    name: str
    load: Factory
    argument: str = ""
    required: bool = False
    torch: bool = True
    doc: str = ""
    what: str = ""
    example: str = ""

    @property
    def usage(self) -> str:
        """``name``, ``name:ARG`` or ``name[:ARG]``."""
        if not self.argument:
            return self.name
        return f"{self.name}:{self.argument}" if self.required else f"{self.name}[:{self.argument}]"


# --------------------------------------------------------------------------- built-ins


def _env_for(scenario: Scenario, env: Any) -> Any:
    """The env whose spaces a learned supervisor is checked against (made if not given)."""
    return hmrcs_v0.parallel_env(scenario=scenario) if env is None else env


def _fsa(scenario: Scenario, env: Any, argument: str | None) -> Supervisor:
    return FSASupervisor(scenario)


def _rlts(scenario: Scenario, env: Any, argument: str | None) -> Supervisor:
    require_rl("the RLTS supervisor")
    from hmrcs_marl.agents.dqn import DQNAgents  # lazy: torch is the [rl] extra

    env = _env_for(scenario, env)
    agent = env.possible_agents[0]
    agents = DQNAgents.load(argument or shipped_checkpoint(RLTS_PAPER_SIM),
                            env.observation_space(agent).shape[0], env.action_space(agent).n,
                            len(env.possible_agents))
    agents.explore = False
    return agents


def _ppo(scenario: Scenario, env: Any, argument: str | None) -> Supervisor:
    require_rl("the PPO supervisor")
    from hmrcs_marl.agents.ppo import PPOSupervisor, supervisor_observation  # lazy: torch

    file = argument or shipped_checkpoint(PPO_PAPER_SIM)
    own = _with_observation(scenario, supervisor_observation(file))
    env = _env_for(own, env if own is scenario else None)  # (its spaces in its layout)
    obs_dim = env.observation_space(env.possible_agents[0]).shape[0]
    return PPOSupervisor.load(file, obs_dim)


def _ppo_any(scenario: Scenario, env: Any, argument: str | None) -> Supervisor:
    return _ppo(scenario, env, str(shipped_checkpoint(PPO_ANY_SCENE)))


def _with_observation(scenario: Scenario, observation: dict[str, Any] | None) -> Scenario:
    """``scenario`` with the ``[observation]`` section ``observation`` (itself if None or the
    same)."""
    if observation is None or dataclasses.asdict(scenario.observation) == observation:
        return scenario
    return scenario.replace(observation=dict(observation))


def scenario_for(supervisor: Any, scenario: Scenario) -> Scenario:
    """The scenario a supervisor object runs on: ``scenario`` with the ``[observation]``
    section it was trained with, where it carries one (``supervisor.observation``: a PPO
    supervisor trained on the fixed-size ``nearest`` layout runs on any scene in it)."""
    return _with_observation(scenario, getattr(supervisor, "observation", None))


def _benchmarl(scenario: Scenario, env: Any, argument: str | None) -> Supervisor:
    require_extra("the BenchMARL supervisor", "benchmarl", ["torch", "torchrl", "benchmarl"])
    from hmrcs_marl.agents.adapters.torchrl import load_benchmarl  # lazy: the extra

    return load_benchmarl(argument, _env_for(scenario, env))


def _torchrl(scenario: Scenario, env: Any, argument: str | None) -> Supervisor:
    require_extra("the TorchRL supervisor", "torchrl", ["torch", "torchrl", "tensordict"])
    from hmrcs_marl.agents.adapters.torchrl import load_torchrl  # lazy: the extra

    return load_torchrl(argument, _env_for(scenario, env))


def _sb3(scenario: Scenario, env: Any, argument: str | None) -> Supervisor:
    require_extra("the Stable-Baselines3 supervisor", "sb3", ["torch", "stable_baselines3"])
    from hmrcs_marl.agents.adapters.sb3 import load_sb3  # lazy: the extra

    return load_sb3(argument, _env_for(scenario, env))


def _rllib(scenario: Scenario, env: Any, argument: str | None) -> Supervisor:
    require_extra("the RLlib supervisor", "rllib", ["torch", "ray"])
    from hmrcs_marl.agents.adapters.rllib import load_rllib  # lazy: the extra

    return load_rllib(argument, _env_for(scenario, env))


#: The supervisors this package ships, by name.
BUILTIN_SUPERVISORS: dict[str, SupervisorKind] = {k.name: k for k in (
    SupervisorKind("fsa", _fsa, torch=False, doc="the paper's rule baseline"),
    SupervisorKind("rlts", _rlts, "CHECKPOINT", doc="the RLTS (plain: the shipped checkpoint)",
                   what="a checkpoint file", example="rlts:runs/NAME/checkpoint.pt"),
    SupervisorKind("ppo", _ppo, "SUPERVISOR",
                   doc="the PPO supervisor (plain: the shipped one; else hmrcs train --algo ppo's "
                       "supervisor.pt)",
                   what="a supervisor file", example="ppo:runs/NAME/supervisor.pt"),
    SupervisorKind("ppo_any", _ppo_any,
                   doc="the shipped any-scene PPO supervisor (the nearest layout, trained on a "
                       "generated scene)"),
    SupervisorKind("benchmarl", _benchmarl, "PATH", required=True,
                   doc="a BenchMARL experiment folder or checkpoint .pt",
                   what="an experiment folder or its checkpoints/checkpoint_<frames>.pt",
                   example="benchmarl:runs/benchmarl/<experiment>"),
    SupervisorKind("torchrl", _torchrl, "FILE", required=True,
                   doc="a TorchRL policy module saved with torch.save",
                   what="a file of torch.save(policy)", example="torchrl:policy.pt"),
    SupervisorKind("sb3", _sb3, "FILE", required=True,
                   doc="a Stable-Baselines3 model .zip (one policy shared by the robots)",
                   what="a model's .zip", example="sb3:runs/ppo_hmrcs.zip"),
    SupervisorKind("rllib", _rllib, "CHECKPOINT", required=True,
                   doc="an RLlib algorithm checkpoint folder",
                   what="the folder algo.save() wrote", example="rllib:runs/rllib/checkpoint"),
)}

#: Every form ``--supervisor`` takes, besides the names packages register (for help texts).
SUPERVISOR_FORMS = " | ".join([*(k.usage for k in BUILTIN_SUPERVISORS.values()),
                               "MODULE:FACTORY[:ARGUMENT]"])

_MODULE = re.compile(r"[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z_][A-Za-z0-9_]*)*")


def _entry_points() -> dict[str, Any]:
    return {ep.name: ep for ep in importlib.metadata.entry_points(group=ENTRY_POINT_GROUP)}


def _from_factory(factory: Any, where: str) -> Factory:
    if not callable(factory):
        raise ValueError(f"supervisor {where!r}: {type(factory).__name__} is not callable "
                         "(expected a factory(scenario, env, argument))")

    def load(scenario: Scenario, env: Any, argument: str | None) -> Supervisor:
        sup = factory(scenario, _env_for(scenario, env), argument)
        if not isinstance(sup, Supervisor):
            raise TypeError(f"supervisor {where!r}: the factory returned a "
                            f"{type(sup).__name__}, which has no reset() and act(observations,"
                            " infos) (the protocol of hmrcs_marl.agents.base)")
        return sup

    return load


def supervisor_usage() -> str:
    """Every form ``--supervisor`` takes, for a help text or an error."""
    registered = sorted(n for n in _entry_points() if n not in BUILTIN_SUPERVISORS)
    return " | ".join([SUPERVISOR_FORMS, *registered])


def supervisor_kind(spec: str) -> tuple[SupervisorKind, str | None]:
    """The kind ``spec`` names and its argument (``None``: none given).

    Raises:
        ValueError: an unknown name, a missing or unwanted argument, or a ``MODULE:FACTORY``
            whose module or attribute cannot be found (the message lists every form).
    """
    if not isinstance(spec, str) or not spec:
        raise ValueError(f"supervisor: expected a name ({supervisor_usage()}), got {spec!r}")
    name, colon, argument = spec.partition(":")
    kind = BUILTIN_SUPERVISORS.get(name)
    if kind is None and name in (eps := _entry_points()):
        kind = SupervisorKind(name, _from_factory(eps[name].load(), name), "ARGUMENT")
    if kind is None and colon and _MODULE.fullmatch(name):
        attr, _, argument = argument.partition(":")
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as err:
            raise ValueError(f"supervisor {spec!r}: no module {err.name!r} (expected one of "
                             f"{supervisor_usage()})") from None
        if not attr.isidentifier() or not hasattr(module, attr):
            raise ValueError(f"supervisor {spec!r}: module {name!r} has no factory "
                             f"{attr!r}") from None
        return (SupervisorKind(f"{name}:{attr}", _from_factory(getattr(module, attr), spec),
                               "ARGUMENT"), argument or None)
    if kind is None:
        raise ValueError(f"supervisor: unknown {spec!r} (expected one of {supervisor_usage()})")
    if colon and not kind.argument:
        raise ValueError(f"supervisor {spec!r}: {name!r} takes no argument")
    what = f"expected {kind.what or kind.argument} after '{name}:'" + (
        f" ({kind.example})" if kind.example else "")
    if kind.required and not argument:
        raise ValueError(f"supervisor {spec!r}: {what}")
    if colon and not argument:
        raise ValueError(f"supervisor {spec!r}: {what}, or plain '{name}'")
    return kind, (argument or None)


def make_supervisor(spec: str | Supervisor, scenario: Scenario, env: Any = None) -> Supervisor:
    """The supervisor ``spec`` names (see the module docstring), or ``spec`` itself if it is
    one already (an object with ``reset()`` and ``act(observations, infos)``).

    Args:
        spec: a name, or a supervisor object.
        scenario: the scenario it will run on.
        env: the ``hmrcs_v0`` parallel env it will run in (made from ``scenario`` when a
            learned supervisor needs its spaces and none is given).
    """
    if not isinstance(spec, str):
        if not isinstance(spec, Supervisor):
            raise TypeError(f"supervisor: expected a name ({supervisor_usage()}) or an object "
                            f"with reset() and act(observations, infos), got "
                            f"{type(spec).__name__}")
        return spec
    kind, argument = supervisor_kind(spec)
    return kind.load(scenario, env, argument)


def supervisor_inputs(spec: Any) -> list[Path]:
    """The files the supervisor ``spec`` reads (which no output of a run may replace)."""
    if not isinstance(spec, str):
        return []
    name, colon, argument = spec.partition(":")
    if colon and argument and name in BUILTIN_SUPERVISORS and BUILTIN_SUPERVISORS[name].argument:
        return [Path(argument)]
    return []


def needs_torch(spec: Any) -> bool:
    """The supervisor runs a torch network (every one but the FSA, or an object's own)."""
    if not isinstance(spec, str):
        return False
    kind = BUILTIN_SUPERVISORS.get(spec.partition(":")[0])
    return kind is None or kind.torch
