"""``RslRlVecEnv``: :class:`~hmrcs_marl.envs.vector.HMRCSVectorEnv` as an ``rsl_rl.env.VecEnv``.

One rsl_rl environment per (world, robot) — ``num_envs = worlds · robots``, row ``w · R + r`` —
so one policy with shared parameters drives every robot (the robot's own observation tells them
apart: its position, its obstacles, its mode). The action is one number per row: the index of a
priority order (sampled by :class:`~hmrcs_marl.agents.ppo.CategoricalDistribution`), ``[N, 1]``.

Observation groups (a ``TensorDict`` of ``[N, ·]`` float32 tensors on ``device``):

* ``policy`` — the robot's observation (``hmrcs_v0``'s layout);
* ``critic`` — the robot's observation followed by its world's global state
  (:mod:`hmrcs_marl.envs._state`: every robot's true position, velocity, tracking error, mode,
  operator state, obstacle distances), for a centralized critic (MAPPO-style).

``step`` returns ``rewards [N]``, ``dones [N]`` (a robot's episode ended: its world ended, or the
robot terminated on this step) and ``extras``: ``time_outs [N]`` (truncated, not terminated: PPO
bootstraps these), ``operator_driven [N]`` (the operator (HT) or the knowledge base (KT) drove
the robot on this step, so the policy's order was ignored — a trainer may leave these steps out
of its loss), and ``log`` (means over the worlds that ended on this step: ``/episode/return``,
``/episode/switches``, ``/episode/interventions``, ``/episode/collided_robots``).

With ``decision_interval = k`` one rsl_rl step is k env steps under the same orders: the
rewards are summed, ``dones``/``time_outs``/``operator_driven`` hold if they held on any of
the k steps, and ``max_episode_length`` counts decisions. A policy sampled every step switches
orders whenever its samples differ, so a switch penalty also punishes exploration; holding an
order for k steps makes the sampled switches k times rarer. An episode ends at a multiple of k
when ``max_cycles`` is one (a world whose robots all terminate mid-interval is reset there and
runs the rest of the interval in its next episode).

A robot that terminates (a collision, where the scenario ends a robot's episode on one) stays in
its world until the world ends, as an obstacle with its order ignored: its row reports done on
every step until the world's reset, with reward 0 — one-step episodes with nothing to learn.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from rsl_rl.env import VecEnv
from tensordict import TensorDict

from hmrcs_marl.envs._state import global_state, state_bounds
from hmrcs_marl.envs.vector import HMRCSVectorEnv
from hmrcs_marl.human_models.base import STATUS_NAMES
from hmrcs_marl.validation import is_int

__all__ = ["RslRlVecEnv"]

_DRIVEN = np.array([name in ("human", "memory") for name in STATUS_NAMES])  # by status code


class RslRlVecEnv(VecEnv):
    """rsl_rl's vector-env interface over ``num_worlds`` HMRCS worlds (module docstring).

    Args:
        num_worlds: worlds stepped together (each adds ``robots`` rsl_rl environments).
        scenario: as :class:`HMRCSVectorEnv`.
        human: likewise.
        max_cycles: likewise.
        **overrides: likewise.
        seed: the worlds' root seed (world w's episodes come from its children).
        device: where the tensors live (``"cpu"``; nothing here assumes CUDA).
        decision_interval: env steps one order holds (1: every step, the paper's 20 Hz; k:
            one decision per k steps, rewards summed over them — see the module docstring).
    """

    def __init__(self, num_worlds: int, scenario: Any = "paper_sim", human: Any = None,
                 max_cycles: int | None = None, seed: int = 0, device: str = "cpu",
                 decision_interval: int = 1, **overrides: Any):
        if not is_int(decision_interval) or decision_interval < 1:
            raise ValueError(f"RslRlVecEnv: decision_interval: expected a positive integer, "
                             f"got {decision_interval!r}")
        self.decision_interval = int(decision_interval)
        self.venv = HMRCSVectorEnv(num_worlds, scenario=scenario, human=human,
                                   max_cycles=max_cycles, **overrides)
        self.scenario = self.venv.scenario
        self.num_worlds, self.num_robots = self.venv.num_worlds, self.venv.num_robots
        self.num_envs = self.num_worlds * self.num_robots
        self.num_actions = 1
        self.num_orders = int(self.venv.single_action_space.n)
        self.device = device
        self.max_episode_length = -(-int(self.venv.engine.max_cycles) // decision_interval)
        self.episode_length_buf = torch.zeros(self.num_envs, dtype=torch.long, device=device)
        self.cfg = {"scenario": self.scenario.name, "num_worlds": self.num_worlds,
                    "human": str(human), "max_cycles": self.max_episode_length, "seed": seed}
        self._state_low, self._state_high = state_bounds(self.scenario, max_cycles)
        self._return = np.zeros((self.num_worlds, self.num_robots))
        obs, _ = self.venv.reset(seed=seed)
        self._obs = self._groups(obs)

    # ------------------------------------------------------------------ VecEnv
    def get_observations(self) -> TensorDict:
        return self._obs

    def step(self, actions: torch.Tensor) -> tuple[TensorDict, torch.Tensor, torch.Tensor,
                                                   dict]:
        W, R = self.num_worlds, self.num_robots
        orders = actions.detach().reshape(W, R).to("cpu").round().long().numpy()
        if orders.min() < 0 or orders.max() >= self.num_orders:
            raise ValueError(f"RslRlVecEnv: actions must be order indices in [0, "
                             f"{self.num_orders}), got {orders.min()}..{orders.max()}")
        rewards = np.zeros((W, R))
        dones = np.zeros((W, R), dtype=bool)
        time_outs = np.zeros((W, R), dtype=bool)
        driven = np.zeros((W, R), dtype=bool)
        log: dict[str, float] = {}
        for _ in range(self.decision_interval):  # the order holds for the interval
            obs, r, terminated, truncated, infos = self.venv.step(orders)
            driven |= _DRIVEN[infos["intervention"]]  # who drove on this step (before resets)
            final = infos["_final"]  # [W] worlds that ended (and were reset)
            rewards += r
            dones |= terminated | final[:, None]
            time_outs |= truncated & ~terminated
            self._return += r
            if final.any():
                ended = np.flatnonzero(final)
                log = {"/episode/return": float(self._return[ended].sum(1).mean()),
                       "/episode/switches": float(infos["switches"][ended].sum(1).mean()),
                       "/episode/interventions":
                           float(infos["interventions"][ended].sum(1).mean()),
                       "/episode/collided_robots":
                           float(infos["collided"][ended].sum(1).mean())}
                self._return[ended] = 0.0
        self.episode_length_buf += 1
        done_t = torch.as_tensor(dones.reshape(-1), device=self.device)
        self.episode_length_buf[done_t] = 0
        self._obs = self._groups(obs)
        extras = {"time_outs": torch.as_tensor(time_outs.reshape(-1), device=self.device),
                  "operator_driven": torch.as_tensor(driven.reshape(-1), device=self.device),
                  "log": log}
        rew = torch.as_tensor(rewards.reshape(-1), dtype=torch.float32, device=self.device)
        return self._obs, rew, done_t, extras

    # ------------------------------------------------------------------ helpers
    def _groups(self, obs: np.ndarray) -> TensorDict:
        """The observation groups of ``obs [W, R, D]`` (see the module docstring)."""
        W, R, D = obs.shape
        state = global_state(self.venv.engine, self._state_low, self._state_high)  # [W, S]
        critic = np.concatenate([obs, np.broadcast_to(state[:, None], (W, R, state.shape[1]))],
                                axis=-1)
        return TensorDict({"policy": torch.as_tensor(obs.reshape(W * R, D)),
                           "critic": torch.as_tensor(critic.reshape(W * R, -1))},
                          batch_size=[W * R], device=self.device)
