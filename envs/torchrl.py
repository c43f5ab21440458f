"""``HMRCSTorchRLEnv``: :class:`~hmrcs_marl.envs.vector.HMRCSVectorEnv` as one batched TorchRL
env (``torchrl.envs.EnvBase``, ``batch_size = [B]``), the multi-agent layout of TorchRL's
PettingZoo wrapper without its per-world Python loops.

Its specs are built once, from the vector env's spaces and the infos of one reset (the same keys
at the reset and at every step, for every human model, the operator pool and the knowledge
base), and every step wraps the vector env's new numpy arrays in tensors
(``torch.from_numpy``, no copy; the infos are cast to float32). One agent group ``"robot"``
(:data:`GROUP`) of the scenario's R robots:

* ``("robot", "observation")`` ``[B, R, D]``: the robot's observation (float32, bounded);
* ``("robot", "action")`` ``[B, R]``: the priority order's index (categorical);
* ``("robot", "reward")`` ``[B, R, 1]``: the robot's reward (0 once it has left);
* ``("robot", "done" | "terminated" | "truncated")`` ``[B, R, 1]``: the robot's episode ended
  (terminated: it collided and left; truncated: ``max_cycles``);
* ``"done" | "terminated" | "truncated"`` ``[B, 1]``: the world's (all of its robots');
* ``("robot", "mask")`` ``[B, R]``: the robot is still in the episode (bool);
* ``("robot", "operator_driven")`` ``[B, R]``: an operator (HT) or the knowledge base (KT)
  drove the robot on this step, so its order was ignored (bool; False at a reset);
* ``("robot", "info", KEY)`` ``[B, R, ...]``: every info of the vector env (float32;
  ``intervention`` is the operator state code);
* ``"state"`` ``[B, S]``: the world's global state (MAPPO's critic, QMIX's mixer).

A world's episode goes on while any of its robots is in it (the world is done when all are);
a robot that has left keeps ``done`` True and ``mask`` False until its world's reset.

Resets: ``reset()`` resets every world, a ``"_reset"`` mask ``[B, 1]`` (what TorchRL's
collectors and ``step_and_maybe_reset`` pass for the worlds that are done; ``("robot",
"_reset")`` is read, all robots of a world, when the root one is absent) only those worlds.
Seeds are the vector env's: ``set_seed(s)`` restarts every world from ``SeedSequence(s)``
(world w's first episode is, bit for bit, that of ``HMRCSVectorEnv.reset(seed=s)``), and each
later episode of a world, whole or partial reset alike, starts from the next child of that
world's last root, as the vector env's auto-reset does: the same seed and actions give the
same rollout bit for bit (obs, rewards, dones), and equal to the vector env's. Without a seed
the worlds draw fresh entropy.

::

    from torchrl.collectors import SyncDataCollector
    from hmrcs_marl.envs.torchrl import HMRCSTorchRLEnv

    env = HMRCSTorchRLEnv(64, scenario="paper_sim", human="ddm", seed=0)
    collector = SyncDataCollector(env, policy=None, frames_per_batch=6400, total_frames=64000)
"""

from __future__ import annotations

from typing import Any

import numpy as np

from hmrcs_marl.extras import require_extra

require_extra("the TorchRL env (hmrcs_marl.envs.torchrl)", "torchrl", ["torch", "torchrl"])

import torch  # noqa: E402
from tensordict import TensorDict, TensorDictBase  # noqa: E402
from torchrl.data import Bounded, Categorical, Composite, Unbounded  # noqa: E402
from torchrl.envs import EnvBase  # noqa: E402

from hmrcs_marl.config import Scenario  # noqa: E402
from hmrcs_marl.envs.vector import HMRCSVectorEnv  # noqa: E402
from hmrcs_marl.human_models.base import STATUS_NAMES, HumanOperator  # noqa: E402

__all__ = ["GROUP", "HMRCSTorchRLEnv"]

#: The one agent group: every robot of the scenario.
GROUP = "robot"

#: By operator state code (``infos["intervention"]``): the supervisor's order was ignored.
_DRIVEN = np.array([name in ("human", "memory") for name in STATUS_NAMES])

_F32 = np.float32


class HMRCSTorchRLEnv(EnvBase):
    """B worlds of one scenario as a batched TorchRL env (see the module docstring).

    Args:
        num_worlds: B (the env's ``batch_size`` is ``[B]``).
        scenario: name, path or Scenario; ``**overrides`` as in ``hmrcs_v0``.
        human: human model (a name or an operator object), as in
            :class:`~hmrcs_marl.envs.vector.HMRCSVectorEnv`; default the scenario's.
        max_cycles: steps per episode (default horizon · F).
        seed: the worlds' seed (None: fresh entropy); ``set_seed`` sets it later.
        device: where the tensors go (the simulation runs on the CPU).
    """

    def __init__(
        self,
        num_worlds: int,
        scenario: str | Scenario = "paper_sim",
        human: str | HumanOperator | None = None,
        max_cycles: int | None = None,
        seed: int | None = None,
        device: Any = "cpu",
        **overrides: Any,
    ):
        vec = HMRCSVectorEnv(num_worlds, scenario=scenario, human=human, max_cycles=max_cycles,
                             auto_reset=False, **overrides)
        super().__init__(batch_size=torch.Size([vec.num_worlds]),
                         device="cpu" if device is None else device)
        self.vec = vec
        self.num_worlds, self.num_robots = vec.num_worlds, vec.num_robots
        self.max_cycles = vec.engine.max_cycles
        self.possible_agents = list(vec.possible_agents)
        self.group_map = {GROUP: self.possible_agents}
        self._shape = (self.num_worlds, self.num_robots)
        # the infos of one reset give the info keys and shapes (the same at every step); the
        # worlds start there (``_fresh``: the next reset does not draw them again)
        _, infos = vec.reset(seed=np.random.SeedSequence() if seed is None else seed)
        self._fresh = True
        self._info_keys = tuple(infos)
        self._make_specs(infos)

    # ------------------------------------------------------------------ specs
    def _make_specs(self, infos: dict[str, np.ndarray]) -> None:
        vec, R, dev = self.vec, self.num_robots, self.device
        obs_space, state_space = vec.single_observation_space, vec.single_state_space
        flag = Categorical(n=2, shape=(R,), dtype=torch.bool, device=dev)
        info = Composite({key: Unbounded(shape=(R, *arr.shape[2:]), dtype=torch.float32,
                                         device=dev)
                          for key, arr in infos.items()}, shape=(R,), device=dev)
        group_obs = Composite({
            "observation": Bounded(
                low=torch.as_tensor(np.tile(obs_space.low, (R, 1))),
                high=torch.as_tensor(np.tile(obs_space.high, (R, 1))),
                shape=(R, *obs_space.shape), dtype=torch.float32, device=dev),
            "mask": flag.clone(),
            "operator_driven": flag.clone(),
            "info": info,
        }, shape=(R,), device=dev)
        self.full_observation_spec_unbatched = Composite({
            GROUP: group_obs,
            "state": Bounded(low=torch.as_tensor(state_space.low),
                             high=torch.as_tensor(state_space.high), shape=state_space.shape,
                             dtype=torch.float32, device=dev),
        }, device=dev)
        self.full_action_spec_unbatched = Composite({GROUP: Composite({
            "action": Categorical(n=int(vec.single_action_space.n), shape=(R,),
                                  dtype=torch.int64, device=dev),
        }, shape=(R,), device=dev)}, device=dev)
        self.full_reward_spec_unbatched = Composite({GROUP: Composite({
            "reward": Unbounded(shape=(R, 1), dtype=torch.float32, device=dev),
        }, shape=(R,), device=dev)}, device=dev)
        bit = Categorical(n=2, shape=(1,), dtype=torch.bool, device=dev)
        robot_bit = Categorical(n=2, shape=(R, 1), dtype=torch.bool, device=dev)
        names = ("done", "terminated", "truncated")
        self.full_done_spec_unbatched = Composite({
            **{name: bit.clone() for name in names},
            GROUP: Composite({name: robot_bit.clone() for name in names}, shape=(R,),
                             device=dev),
        }, device=dev)

    # ------------------------------------------------------------------ seeding
    def _set_seed(self, seed: int | None) -> None:
        """Restart every world from ``seed`` (None: fresh entropy); the next reset keeps them
        there (world w: the vector env's ``reset(seed=seed)``)."""
        self.vec.reset(seed=np.random.SeedSequence() if seed is None else seed)
        self._fresh = True

    # ------------------------------------------------------------------ reset / step
    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs: Any) -> TensorDictBase:
        worlds = None  # every world
        if tensordict is not None:
            mask = tensordict.get("_reset", None)
            if mask is None:
                mask = tensordict.get((GROUP, "_reset"), None)
                if mask is not None:
                    mask = mask.reshape(self.num_worlds, -1).all(-1)
            if mask is not None and not mask.all():
                worlds = np.flatnonzero(mask.reshape(-1).cpu().numpy())
        vec = self.vec
        if self._fresh:  # set_seed or the construction just started every world
            self._fresh = False
        elif worlds is None:
            vec.reset()  # each world from the next child of its last root
        elif len(worlds):  # as the vector env's auto-reset does
            vec.reset_worlds(worlds)
        w = vec.engine.world
        terminated = ~w.alive
        truncated = np.empty(self._shape, dtype=bool)
        truncated[:] = (w.step_count >= self.max_cycles)[:, None]
        return self._output(vec.engine.observations(), None, terminated, truncated,
                            vec.infos())

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get((GROUP, "action")).cpu()  # (a no-op on the CPU)
        obs, rewards, terminated, truncated, infos = self.vec.step(action.numpy())
        self._fresh = False
        return self._output(obs, rewards, terminated, truncated, infos)

    def _output(self, obs: np.ndarray, rewards: np.ndarray | None, terminated: np.ndarray,
                truncated: np.ndarray, infos: dict[str, np.ndarray]) -> TensorDictBase:
        B, shape, dev = self.batch_size, self._shape, self.device
        # (the tensordicts say their device, so TorchRL does not move them again)
        frm = torch.from_numpy if dev.type == "cpu" else self._to_device
        done = terminated | truncated
        info = TensorDict._new_unsafe(
            {key: frm(np.asarray(infos[key], dtype=_F32)) for key in self._info_keys},
            batch_size=shape, device=dev)
        group = {
            "observation": frm(obs),
            "mask": frm(self.vec.engine.world.alive.copy()),
            "operator_driven": frm(_DRIVEN[infos["intervention"]]),
            "info": info,
            "done": frm(done).unsqueeze(-1),
            "terminated": frm(terminated).unsqueeze(-1),
            "truncated": frm(truncated).unsqueeze(-1),
        }
        if rewards is not None:
            group["reward"] = frm(rewards).unsqueeze(-1)
        out = TensorDict._new_unsafe({
            GROUP: TensorDict._new_unsafe(group, batch_size=shape, device=dev),
            "state": frm(self.vec.state()),
            "done": frm(done.all(axis=1, keepdims=True)),
            "terminated": frm(terminated.all(axis=1, keepdims=True)),
            "truncated": frm(truncated.all(axis=1, keepdims=True)),
        }, batch_size=B, device=dev)
        return out

    # ------------------------------------------------------------------ speed
    # TorchRL's generic per-step bookkeeping walks every leaf (~60 here, most of them infos)
    # with checks our output does not need: two exact shortcuts take its cost from ~0.4 to
    # ~0.05 ms a step (tests/envs/test_torchrl_env.py checks both against TorchRL's code).
    def _step_proc_data(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        """Nothing to complete: :meth:`_output` writes every reward and done key in its spec
        shape (TorchRL's version reshapes the rewards and fills in missing dones)."""
        return next_tensordict

    @property
    def _step_mdp(self):
        """TorchRL's ``step_mdp`` (the next step's root: the root's own entries but the dones,
        rewards and resets, then the observations and dones of ``"next"``), on the tensordicts'
        dicts; anything but plain tensordicts of tensors goes TorchRL's way."""
        generic = EnvBase._step_mdp.fget(self)  # (cached by TorchRL while the specs are locked)
        fast = self.__dict__.get("_fast_step_mdp")
        if fast is None or fast.generic is not generic:
            fast = self.__dict__["_fast_step_mdp"] = _FastStepMDP(generic)
        return fast

    def _to_device(self, arr: np.ndarray) -> torch.Tensor:
        return torch.from_numpy(arr).to(self.device, non_blocking=True)

    def close(self, *, raise_if_closed: bool = True) -> None:
        self.vec.close()
        super().close(raise_if_closed=raise_if_closed)


class _Fallback(Exception):
    """Not a plain tensordict of tensors: TorchRL's own step_mdp handles it."""


class _FastStepMDP:
    """TorchRL's ``_StepMDP`` (``exclude_action=False``, its key trees) on plain tensordicts."""

    def __init__(self, generic: Any):
        self.generic = generic
        self.exclude_from_root = generic.exclude_from_root
        self.keys_from_next = generic.keys_from_next

    def __call__(self, tensordict: TensorDictBase) -> TensorDictBase:
        try:
            nxt = tensordict._get_str("next", None) if type(tensordict) is TensorDict else None
            if type(nxt) is not TensorDict:
                raise _Fallback
            out = self._exclude(self.exclude_from_root, tensordict)
            return self._place(self.keys_from_next, nxt, out, tensordict)
        except _Fallback:
            return self.generic(tensordict)

    @staticmethod
    def _plain(td: Any) -> dict:
        if type(td) is not TensorDict or td._td_dim_names is not None:
            raise _Fallback
        return td._tensordict

    @classmethod
    def _exclude(cls, tree: dict, td: TensorDict) -> dict:
        """``td``'s entries as nested dicts, without those ``tree`` names (None: a leaf)."""
        out = {}
        for key, value in cls._plain(td).items():
            sub = tree.get(key, _MISSING)
            if sub is _MISSING:
                out[key] = cls._exclude({}, value) if type(value) is not torch.Tensor else value
            elif sub is not None:
                if type(value) is torch.Tensor:
                    raise _Fallback
                value = cls._exclude(sub, value)
                if value:  # (emptied: dropped, as TorchRL does)
                    out[key] = value
        return out

    @classmethod
    def _place(cls, tree: dict, src: TensorDict, out: dict, like: TensorDictBase) -> TensorDict:
        """``out`` with ``tree``'s entries of ``src`` over it, as a tensordict shaped as
        ``like`` (its sub-tensordicts: as ``src``'s, else as ``like``'s own)."""
        values = cls._plain(src)
        for key, sub in tree.items():
            val = values.get(key, _MISSING)
            if val is _MISSING:
                continue
            if sub is None:
                out[key] = cls._exclude({}, val) if type(val) is not torch.Tensor else val
            else:
                into = out.get(key, {})
                if type(val) is torch.Tensor or type(into) is not dict:
                    raise _Fallback
                out[key] = cls._place(sub, val, into, val)
        return cls._build(out, like)

    @classmethod
    def _build(cls, out: dict, like: TensorDictBase) -> TensorDict:
        entries = {}
        for key, value in out.items():
            if type(value) is dict:
                sub = like._get_str(key, None) if type(like) is TensorDict else None
                if sub is None:
                    raise _Fallback
                value = cls._build(value, sub)
            entries[key] = value
        return TensorDict._new_unsafe(entries, batch_size=like.batch_size, device=like.device)


_MISSING = object()
