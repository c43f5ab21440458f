"""TorchRL policy modules, and BenchMARL experiments, as task supervisors.

A TorchRL policy reads a tensordict and writes the action into it. :class:`TorchRLSupervisor`
gives it the layout of the package's TorchRL env and BenchMARL task (one agent group
``"robot"``, batch ``[W]``, the group ``[W, R]``): ``("robot", "observation") [W, R, D]``
float32, and ``("robot", "mask") [W, R]`` bool (the robots still in the episode) when the
policy asks for it; it reads ``("robot", "action")``: the order's index ``[W, R]`` (a
categorical action), or a one-hot ``[W, R, K]``. It runs under TorchRL's deterministic
exploration (greedy: the mode of a stochastic actor, no ε of a Q-value policy) without
gradients::

    import torch
    from hmrcs_marl.agents.adapters.torchrl import TorchRLSupervisor

    torch.save(policy, "policy.pt")                 # a TensorDictModule (TensorDictSequential)
    # hmrcs eval --supervisor torchrl:policy.pt --seeds 0-9
    supervisor = TorchRLSupervisor(policy)          # or in Python

A BenchMARL experiment (``benchmarl:PATH``: its folder, whose newest
``checkpoints/checkpoint_<frames>.pt`` is taken, or one such file) is reloaded by BenchMARL's
own ``Experiment.reload_from_file``, from a temporary copy of the checkpoint and its
``config.pkl`` with the loggers off (BenchMARL's reload writes ``config.pkl`` again: the
experiment's own folder is never written); its collection policy is the supervisor.

Both formats are pickles (``torch.save`` of a module; BenchMARL's ``config.pkl``): load only
files you trust.
"""

from __future__ import annotations

import contextlib
import re
import shutil
import sys
import tempfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.envs.utils import ExplorationType, set_exploration_type

from hmrcs_marl.agents.base import ArraySupervisor

__all__ = ["TorchRLSupervisor", "load_torchrl", "load_benchmarl", "GROUP"]

#: The agent group of the package's TorchRL env and BenchMARL task.
GROUP = "robot"


class TorchRLSupervisor(ArraySupervisor):
    """A TorchRL policy module as a supervisor (see the module docstring).

    Args:
        policy: a ``tensordict.nn`` module (``TensorDictModule``, ``TensorDictSequential``,
            ``ProbabilisticActor``, ...) reading ``(group, "observation")``.
        num_actions: the number of priority orders (to check the orders; a one-hot action's
            last axis).
        group: the agent group's key.
        name: the label traces and results give the supervisor.
    """

    def __init__(self, policy: TensorDictModuleBase, num_actions: int, group: str = GROUP,
                 name: str = "torchrl"):
        if not isinstance(policy, TensorDictModuleBase):
            raise TypeError(f"{name}: expected a tensordict.nn module (a TorchRL policy), got "
                            f"{type(policy).__name__}")
        self.policy = policy
        self.num_actions = int(num_actions)
        self.group = group
        self.name = name
        wanted = {k if isinstance(k, tuple) else (k,) for k in policy.in_keys}
        known = {(group, "observation"), (group, "mask")}
        unknown = sorted(str(k) for k in wanted - known)
        if unknown:
            raise ValueError(f"{name}: the policy reads {', '.join(unknown)}; a supervisor "
                             f"gives it {', '.join(map(str, sorted(known)))}")
        self._wants_mask = (group, "mask") in wanted
        self.info_keys = ("collided",) if self._wants_mask else ()  # (what the mask needs)

    def act_worlds(self, observations: np.ndarray,
                   infos: Mapping[str, np.ndarray]) -> np.ndarray:
        """Greedy orders ``[W, R]`` for ``observations [W, R, D]``."""
        obs = torch.from_numpy(np.ascontiguousarray(observations, dtype=np.float32))
        w, r = obs.shape[:2]
        group = {"observation": obs}
        if self._wants_mask:
            collided = np.asarray(infos.get("collided", np.zeros((w, r), dtype=bool)))
            group["mask"] = torch.from_numpy(~collided.astype(bool))
        td = TensorDict({self.group: TensorDict(group, batch_size=[w, r])}, batch_size=[w])
        with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
            out = self.policy(td)
        return self._orders(out, (w, r))

    def _orders(self, out: TensorDictBase, shape: tuple[int, int]) -> np.ndarray:
        key = (self.group, "action")
        if key not in out.keys(True):
            raise ValueError(f"{self.name}: the policy wrote no {key} (it wrote "
                             f"{sorted(map(str, out.keys(True, True)))})")
        a = out.get(key).detach().cpu()
        if a.shape == (*shape, self.num_actions):  # one-hot
            a = a.argmax(-1)
        elif a.shape == (*shape, 1):
            a = a[..., 0]
        if tuple(a.shape) != shape or a.is_floating_point():
            raise ValueError(f"{self.name}: expected integer orders {list(shape)} (or one-hot "
                             f"{[*shape, self.num_actions]}), got {a.dtype} {list(a.shape)}")
        orders = a.numpy().astype(np.int64)
        if orders.min() < 0 or orders.max() >= self.num_actions:
            raise ValueError(f"{self.name}: orders must be in [0, {self.num_actions}), got "
                             f"{orders.min()} … {orders.max()}")
        return orders


def _check_fits(sup: TorchRLSupervisor, env: Any, where: str) -> TorchRLSupervisor:
    """One greedy order for the env's first observation: a policy made for another layout
    (another observation size) fails here, named, not in the first episode."""
    agents = env.possible_agents
    dim = env.observation_space(agents[0]).shape[0]
    try:
        sup.act_worlds(np.zeros((1, len(agents), dim), dtype=np.float32), {})
    except (RuntimeError, ValueError) as err:
        raise ValueError(f"{where}: the policy does not fit the scenario's {len(agents)} "
                         f"robots × {dim} observations: {err}") from None
    return sup


def load_torchrl(file: str | Path, env: Any) -> TorchRLSupervisor:
    """The policy module ``torch.save`` wrote to ``file``, for ``env``'s robots (a pickle:
    only a file you trust)."""
    path = Path(file)
    if not path.is_file():
        raise ValueError(f"torchrl:{file}: no such file (expected a torch.save(policy) file)")
    policy = torch.load(path, map_location="cpu", weights_only=False)
    n = env.action_space(env.possible_agents[0]).n
    return _check_fits(TorchRLSupervisor(policy, n, name=f"torchrl:{path.name}"), env,
                       f"torchrl:{file}")


_CHECKPOINT = re.compile(r"checkpoint_(\d+)\.pt")


def benchmarl_checkpoint(path: str | Path) -> Path:
    """The checkpoint file of ``path``: itself, or an experiment folder's newest
    ``checkpoints/checkpoint_<frames>.pt`` (most frames)."""
    path = Path(path)
    if path.is_file():
        return path
    found = sorted(((int(m.group(1)), p) for p in (path / "checkpoints").glob("checkpoint_*.pt")
                    if (m := _CHECKPOINT.fullmatch(p.name))), key=lambda t: t[0])
    if not path.is_dir() or not found:
        raise ValueError(f"benchmarl:{path}: expected a BenchMARL experiment folder (with "
                         "checkpoints/checkpoint_<frames>.pt) or a checkpoint file")
    return found[-1][1]


def load_benchmarl(path: str | Path, env: Any) -> TorchRLSupervisor:
    """The collection policy of the BenchMARL experiment at ``path`` (see the module
    docstring), for ``env``'s robots."""
    from benchmarl.experiment import Experiment  # lazy: BenchMARL is the [benchmarl] extra

    checkpoint = benchmarl_checkpoint(path)
    if not (checkpoint.parent.parent / "config.pkl").is_file():
        raise ValueError(f"benchmarl:{path}: no config.pkl beside {checkpoint.parent} (expected "
                         "the folder layout BenchMARL writes: EXPERIMENT/checkpoints/*.pt)")
    # BenchMARL's reload writes config.pkl again, into the experiment's save_folder: it
    # reloads a copy, saving into the copy's folder, so that the user's experiment (an input)
    # is never written
    with tempfile.TemporaryDirectory(prefix="hmrcs-benchmarl-") as tmp:
        patch = {"loggers": [], "create_json": False, "checkpoint_at_end": False,
                 "checkpoint_interval": 0, "render": False, "save_folder": tmp}
        copy = Path(tmp) / checkpoint.parent.parent.name
        (copy / "checkpoints").mkdir(parents=True)
        shutil.copy2(checkpoint.parent.parent / "config.pkl", copy / "config.pkl")
        shutil.copy2(checkpoint, copy / "checkpoints" / checkpoint.name)
        with contextlib.redirect_stdout(sys.stderr):  # ("Reloaded experiment ...")
            experiment = Experiment.reload_from_file(str(copy / "checkpoints" / checkpoint.name),
                                                     experiment_patch=patch)
    name = f"benchmarl:{experiment.algorithm_name}"
    n = env.action_space(env.possible_agents[0]).n
    return _check_fits(TorchRLSupervisor(experiment.policy, n, name=name), env,
                       f"benchmarl:{path}")
