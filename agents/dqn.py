"""RLTS: independent dueling DQNs, one per robot, trained as one batched computation.

The paper's Algorithm 1, for every robot i, and the :class:`DQNAgents` method of each step:

* ε-greedy act — a random order with probability ε, else ``argmax_b q(s, b)``
  (:meth:`~DQNAgents.act_batch`); ε ← max(ε_min, γ_ε ε) per env step
  (:meth:`~DQNAgents.decay_epsilon`);
* store transition — ``(s, b, r, s', done)`` into the prioritized replay of capacity N_D
  (:meth:`~DQNAgents.observe`);
* sample minibatch — n_m transitions, ``P(j) ∝ p_j^α``, weighted ``w_j ∝ (N P(j))^−β``;
* TD target (line 12) — ``y = r + γ (1 − done) max_b' q̂(s', b')`` with the target network q̂;
* loss (eq 3) — ``L = mean_j w_j (y_j − q(s_j, b_j))²``;
* step — one Adam step on ``∇L``, each agent's gradient norm clipped to ``grad_clip``;
* target copy (line 15) — ``q̂ ← q`` every N_C gradient steps (:meth:`~DQNAgents.sync_target`).

Sampling to the target copy is one gradient step, :meth:`DQNAgents.learn`, each equation beside
its line. The episode loop that calls these methods is :func:`hmrcs_marl.agents.train.train`
(the paper's env) or :func:`hmrcs_marl.agents.learn.learn` (any env).

Dueling head. The paper writes ``q = V + A``. That sum is not identifiable (adding a constant to
V and subtracting it from A gives the same q), so, as Wang et al. 2016 do, we subtract the mean
advantage: ``q(s, b) = V(s) + A(s, b) − mean_b' A(s, b')``. With ``double_dqn=True`` the
online network picks b' of the TD target and q̂ evaluates it. The loss is averaged per agent
and summed over agents (which keeps the agents' gradients separate).

Batched. The K agents are independent — own weights, own replay, own ε — but their forward
and backward passes run as one computation: each agent's network is built (and initialised) as
a :class:`DuelingQNetwork` on an rsl_rl ``MLP`` trunk, the K networks' parameters are stacked
(``torch.func.stack_module_state``: one ``[K, ...]`` tensor per parameter) and every layer of
all K networks is one batched matmul (``torch.bmm``). These are the same kernels
``torch.vmap(functional_call)`` dispatches to — bit for bit the same numbers — without its
per-call pytree and module-swapping overhead. One Adam (elementwise, so it is K independent
Adams) updates the stacked tensors; gradients are clipped per agent.

Fast paths. For these small networks a gradient step is mostly per-operation overhead, not
arithmetic, so the learner trims overhead without touching a number
(:mod:`hmrcs_marl.agents.dqn_fast`): the backward pass of a ReLU network is written out
(:class:`~hmrcs_marl.agents.dqn_fast.ExplicitBackward`: autograd's gradients bit for bit, no
graph recorded; other activations use autograd), Adam is ``torch.optim.Adam``'s arithmetic
without its bookkeeping (:class:`~hmrcs_marl.agents.dqn_fast.Adam`), the layers' transposed
views and the normaliser's scale are made once, not per call, and acting skips the forward pass
when every agent explores. Tests pin each against the plain form, and the shipped checkpoint
regenerates bit for bit. The checkpoint file and its checks are
:mod:`hmrcs_marl.agents.checkpoint`'s.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from gymnasium import spaces
from rsl_rl.modules import MLP, EmpiricalNormalization
from torch import nn

from hmrcs_marl import __version__
from hmrcs_marl.agents.checkpoint import (
    CHECKPOINT_FORMAT,
    CHECKPOINT_VERSION,
    CheckpointError,
    check_fields,
    check_normalizer,
    check_tensor,
    check_tensors,
    read_checkpoint,
    write_torch_file,
)
from hmrcs_marl.agents.dqn_fast import (
    Adam,
    ExplicitBackward,
    clip_per_agent,
    trunk_plan,
    update_normalizer,
    with_threads,
)
from hmrcs_marl.agents.replay import PrioritizedReplay
from hmrcs_marl.validation import check_keys, documented, is_int, is_number

__all__ = ["DQNConfig", "DuelingQNetwork", "DQNAgents"]

#: DQNConfig integers that must be >= 1 (the others must be >= 0).
_POSITIVE_INTEGERS = ("buffer_capacity", "target_update_interval", "batch_size")
#: (field, low, high, low excluded): the values a DQNConfig accepts
_RANGES = (
    ("buffer_capacity", 1, math.inf, False), ("target_update_interval", 1, math.inf, False),
    ("batch_size", 1, math.inf, False), ("per_beta_steps", 0, math.inf, False),
    ("learning_starts", 0, math.inf, False),
    ("epsilon_start", 0.0, 1.0, False), ("epsilon_decay", 0.0, 1.0, True),
    ("epsilon_min", 0.0, 1.0, False), ("gamma", 0.0, 1.0, False),
    ("learning_rate", 0.0, math.inf, True), ("per_alpha", 0.0, math.inf, False),
    ("per_beta_start", 0.0, 1.0, False), ("per_eps", 0.0, math.inf, True),
    ("grad_clip", 0.0, math.inf, True),
)


@dataclass(frozen=True)
class DQNConfig:
    """Every RLTS hyperparameter; defaults are the paper's Table 1 where it gives one."""

    hidden_dims: tuple[int, ...] = documented((128, 128),
        "Table 1: hidden layers h1, h2 = 128, 128.")
    buffer_capacity: int = documented(5000, "Table 1: replay capacity N_D.")
    target_update_interval: int = documented(50,
        "Table 1: N_C, gradient steps between hard target copies.")
    epsilon_start: float = documented(0.8, "Table 1: ε0.")
    epsilon_decay: float = documented(0.99985, "Table 1: γ_ε, per environment step.")
    epsilon_min: float = documented(0.01, "Floor of ε (not in the paper).")
    gamma: float = documented(0.99, "Discount factor (not in the paper).")
    learning_rate: float = documented(1e-3, "Adam learning rate (not in the paper).")
    batch_size: int = documented(64, "Mini-batch n_m per agent (not in the paper).")
    per_alpha: float = documented(0.6, "PER priority exponent α (Schaul et al. 2016).")
    per_beta_start: float = documented(0.4,
        "PER importance exponent β at the start, annealed linearly to 1.")
    per_beta_steps: int = documented(100_000, "Gradient steps over which β reaches 1.")
    per_eps: float = documented(1e-6, "Added to |δ| so every transition keeps a non-zero priority.")
    double_dqn: bool = documented(False, "Double-DQN target (off, to match the paper).")
    activation: str = documented("relu", "Activation of the hidden layers.")
    learning_starts: int = documented(256, "Transitions per agent before the first gradient step.")
    grad_clip: float = documented(10.0, "Per-agent gradient-norm clip.")

    def __post_init__(self) -> None:
        """Reject values no agent can train with, naming the field (``from_dict`` checks the
        types first; this also guards the CLI and direct construction)."""
        if (not isinstance(self.hidden_dims, (tuple, list)) or not self.hidden_dims
                or any(not is_int(h) or h < 1 for h in self.hidden_dims)):
            raise ValueError(f"DQNConfig: hidden_dims: expected a non-empty list of positive "
                             f"integers, got {self.hidden_dims!r}")
        for name, lo, hi, lo_open in _RANGES:
            v = getattr(self, name)
            if not is_number(v):
                continue  # a type error: from_dict names it
            if not math.isfinite(v) or v < lo or v > hi or (lo_open and v == lo):
                interval = f"{'(' if lo_open else '['}{lo}, {hi}]"
                raise ValueError(f"DQNConfig: {name}: expected a number in {interval}, "
                                 f"got {v!r}")

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> DQNConfig:
        """Build from a dict, rejecting unknown keys (names them) and wrong types."""
        names = {f.name: f for f in dataclasses.fields(cls)}
        check_keys(data, names, "DQNConfig")
        kwargs = {}
        for key, value in data.items():
            default = names[key].default
            if isinstance(default, tuple):
                if (not isinstance(value, (list, tuple)) or not value
                        or any(not is_int(v) or v < 1 for v in value)):
                    raise ValueError(f"DQNConfig: {key}: expected a non-empty list of positive "
                                     f"integers, got {value!r}")
                value = tuple(int(v) for v in value)
            elif isinstance(default, str):
                if not isinstance(value, str):
                    raise ValueError(f"DQNConfig: {key}: expected a string, got {value!r}")
            elif isinstance(default, bool):
                if not isinstance(value, bool):
                    raise ValueError(f"DQNConfig: {key} must be true/false, got {value!r}")
            elif isinstance(default, int):
                if not is_int(value):
                    raise ValueError(f"DQNConfig: {key} must be an integer, got {value!r}")
                value = int(value)
                minimum = 1 if key in _POSITIVE_INTEGERS else 0
                if value < minimum:
                    raise ValueError(f"DQNConfig: {key} must be >= {minimum}, got {value!r}")
            elif isinstance(default, float):
                if not is_number(value):
                    raise ValueError(f"DQNConfig: {key} must be a number, got {value!r}")
                value = float(value)
                if not math.isfinite(value):
                    raise ValueError(f"DQNConfig: {key} must be a finite number, got {value!r}")
            kwargs[key] = value
        return cls(**kwargs)

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["hidden_dims"] = list(self.hidden_dims)
        return d


class DuelingQNetwork(nn.Module):
    """``q = V + (A − mean A)`` on an rsl_rl MLP trunk."""

    def __init__(self, obs_dim: int, num_actions: int, hidden_dims: tuple[int, ...],
                 activation: str = "relu"):
        super().__init__()
        *trunk_hidden, width = hidden_dims
        self.trunk = MLP(obs_dim, width, list(trunk_hidden), activation, last_activation=activation)
        self.value = nn.Linear(width, 1)  # V(s; W_q, W_β)
        self.advantage = nn.Linear(width, num_actions)  # A(s, b; W_q, W_α)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        h = self.trunk(obs)
        a = self.advantage(h)
        return self.value(h) + a - a.mean(dim=-1, keepdim=True)


@dataclass
class _Stats:
    """The agents' counters: environment steps, gradient steps, the loss of each step."""

    env_steps: int = 0
    grad_steps: int = 0
    losses: list[float] = field(default_factory=list)


class DQNAgents:
    """K independent dueling DQN agents (one per robot), batched.

    Implements the supervisor protocol (``reset()``, ``act(observations, infos)``) for dict
    observations, and ``act_batch(obs [W, K, D])`` for vector envs.

    Args:
        obs_dim: observation size D (a Box observation).
        num_actions: number of priority orders (a Discrete action).
        num_agents: K (robots).
        config: hyperparameters.
        seed: seeds weight init (in a forked torch RNG), exploration and replay sampling.
        scenario: scenario name stored in checkpoints.

    ``num_threads`` (default 1): torch intra-op threads while acting and learning (the
    caller's setting is restored afterwards; None leaves it alone). These networks are far too
    small for intra-op parallelism to pay, and on a busy machine every parallel kernel waits for
    a descheduled thread — milliseconds for a microsecond operation. The results do not depend
    on it (tested).
    """

    num_threads: int | None = 1

    def __init__(self, obs_dim: int, num_actions: int, num_agents: int,
                 config: DQNConfig | None = None, seed: int = 0, scenario: str = ""):
        self.config = cfg = config or DQNConfig()
        self.obs_dim, self.num_actions = int(obs_dim), int(num_actions)
        self.num_agents = int(num_agents)
        self.scenario = scenario
        self.seed = seed
        root = np.random.SeedSequence(seed)
        init_seq, act_seq, replay_seq = root.spawn(3)
        self.rng = np.random.default_rng(act_seq)
        self.replay_rng = np.random.default_rng(replay_seq)
        with torch.random.fork_rng(devices=[]):  # weight init without touching global RNG
            torch.manual_seed(int(init_seq.generate_state(1)[0]))
            nets = [DuelingQNetwork(obs_dim, num_actions, cfg.hidden_dims, cfg.activation)
                    for _ in range(num_agents)]
        # a ReLU as torch.relu (the kernel nn.ReLU calls, without a module call per layer)
        self._trunk_plan = [(w, b, torch.relu if isinstance(a, nn.ReLU) else a)
                            for w, b, a in trunk_plan(nets[0])]
        params, _ = torch.func.stack_module_state(nets)
        self.params = {k: v.detach().clone().requires_grad_(True) for k, v in params.items()}
        self.target = {k: v.detach().clone() for k, v in self.params.items()}
        self.normalizer = EmpiricalNormalization((num_agents, obs_dim))
        self.optimizer = Adam(list(self.params.values()), lr=cfg.learning_rate)
        with torch.no_grad():  # views made once: the tensors are only ever updated in place
            self._online_layers = self._layers(self.params)
            self._target_layers = self._layers(self.target)
        self._normalizer_cache: tuple[Any, ...] = (None,)  # see _normalizer_stats
        #: gradients by the written-out backward (ReLU trunks) rather than autograd: the same
        #: numbers (:class:`~hmrcs_marl.agents.dqn_fast.ExplicitBackward`); None: other
        #: activations, which use :meth:`_autograd_loss_and_gradients`
        self._explicit_backward = (
            ExplicitBackward(self.params, self._online_layers, self._trunk_plan)
            if all(a is None or a is torch.relu for *_, a in self._trunk_plan) else None)
        self.replay = PrioritizedReplay(num_agents, cfg.buffer_capacity, obs_dim, cfg.per_alpha,
                                        cfg.per_eps)
        self.epsilon = np.full(num_agents, cfg.epsilon_start)
        self.stats = _Stats()
        self.explore = True
        #: PettingZoo agent names in agent order (set by :meth:`for_env`); None: "<name>_<i>"
        self.agent_names: list[str] | None = None

    @classmethod
    def for_env(cls, env: Any, config: DQNConfig | None = None, seed: int = 0,
                scenario: str = "") -> DQNAgents:
        """Agents sized for an env with a flat Box observation and a Discrete action: a
        ``HMRCSVectorEnv`` (one agent per robot), a PettingZoo parallel env (one per
        ``possible_agents``, in that order: :meth:`act` maps names to agents through it), a
        gymnasium vector env or a gymnasium env (one agent)."""
        names = None
        if hasattr(env, "num_robots") and hasattr(env, "single_observation_space"):  # ours
            obs_space, act_space, k = (env.single_observation_space, env.single_action_space,
                                       env.num_robots)
        elif callable(getattr(env, "observation_space", None)):  # PettingZoo
            names = list(env.possible_agents)
            obs_space, act_space = env.observation_space(names[0]), env.action_space(names[0])
            k = len(names)
        elif hasattr(env, "single_observation_space"):  # a gymnasium vector env
            obs_space, act_space, k = env.single_observation_space, env.single_action_space, 1
        else:  # gymnasium
            obs_space, act_space, k = env.observation_space, env.action_space, 1
        if not isinstance(obs_space, spaces.Box) or len(obs_space.shape) != 1:
            raise TypeError(f"DQNAgents: needs a flat Box observation, got {obs_space}")
        if not isinstance(act_space, spaces.Discrete):
            raise TypeError(f"DQNAgents: needs a Discrete action, got {act_space}")
        agents = cls(obs_space.shape[0], int(act_space.n), k, config, seed, scenario)
        agents.agent_names = names
        return agents

    # ------------------------------------------------------------------ networks
    def _layers(self, params: dict[str, torch.Tensor]) -> list[tuple[Any, ...]]:
        """``(Wᵀ [K, in, out], b [K, 1, out], activation or None)`` of every trunk layer, then
        ``(Wᵀ, b)`` of the value and of the advantage head: the views :meth:`_q` multiplies
        with (made once per network for acting and targets, fresh under autograd)."""
        layers: list[tuple[Any, ...]] = [(params[w].mT, params[b][:, None], act)
                                         for w, b, act in self._trunk_plan]
        for head in ("value", "advantage"):
            layers.append((params[f"{head}.weight"].mT, params[f"{head}.bias"][:, None]))
        return layers

    def _q(self, layers: list[tuple[Any, ...]], obs: torch.Tensor) -> torch.Tensor:
        """Q values of every agent: ``obs [K, n, D]`` → ``[K, n, A]`` (``layers`` from
        :meth:`_layers`).

        Layer by layer ``x W_kᵀ + b_k`` for all K agents in one ``bmm`` — the same operations,
        in the same order, as ``vmap(functional_call(DuelingQNetwork))``."""
        *trunk, (value_w, value_b), (adv_w, adv_b) = layers
        x = obs
        for weight, bias, act in trunk:
            x = torch.bmm(x, weight) + bias
            if act is not None:
                x = act(x)
        v = torch.bmm(x, value_w) + value_b
        a = torch.bmm(x, adv_w) + adv_b
        return v + a - a.mean(dim=-1, keepdim=True)

    def _normalizer_stats(self, per_agent: bool = False) -> tuple[torch.Tensor, torch.Tensor]:
        """``mean [1, K, D]`` and ``std + eps [1, K, D]`` of the normaliser (``per_agent``:
        ``[K, 1, D]`` views, for per-agent batches ``[K, n, D]``): ``(x − mean) / that`` is
        ``EmpiricalNormalization.forward``. Kept until the statistics change (an update or a
        load bumps the std's version): acting and learning between two updates share it."""
        nz = self.normalizer
        key = (id(nz._mean), id(nz._std), nz._std._version)  # (the mean is the live buffer)
        if self._normalizer_cache[0] != key:
            scale = nz._std + nz.eps
            # and their [K, 1, D] views for per-agent batches [K, n, D]
            k, d = self.num_agents, self.obs_dim
            self._normalizer_cache = (key, nz._mean, scale, nz._mean.view(k, 1, d),
                                      scale.view(k, 1, d))
        return self._normalizer_cache[3:5] if per_agent else self._normalizer_cache[1:3]

    def q_values(self, obs: np.ndarray) -> np.ndarray:
        """Greedy Q values ``[W, K, A]`` for normalized-on-the-fly observations ``[W, K, D]``."""
        x = torch.as_tensor(np.asarray(obs, dtype=np.float32))
        return with_threads(self.num_threads, self._greedy_q, x, *self._normalizer_stats())

    @torch.inference_mode()
    def _greedy_q(self, x: torch.Tensor, mean: torch.Tensor, scale: torch.Tensor) -> np.ndarray:
        x = (x - mean) / scale  # EmpiricalNormalization.forward, [W, K, D]
        return self._q(self._online_layers, x.transpose(0, 1)).transpose(0, 1).numpy()

    # ------------------------------------------------------------------ acting
    def reset(self) -> None:
        """Supervisor protocol: nothing to clear between episodes."""

    def reset_worlds(self, worlds: np.ndarray | None) -> None:
        """The batched protocol (:mod:`hmrcs_marl.agents.base`): nothing to clear."""

    def act_worlds(self, observations: np.ndarray, infos: Any = None) -> np.ndarray:
        """The batched protocol: :meth:`act_batch` (the infos are not read)."""
        return self.act_batch(observations)

    def act_batch(self, obs: np.ndarray) -> np.ndarray:
        """Orders ``[W, K]``; ε-greedy per agent while ``explore`` is set, greedy otherwise."""
        obs = np.asarray(obs, dtype=np.float32)
        if obs.ndim != 3 or obs.shape[1:] != (self.num_agents, self.obs_dim):
            raise ValueError(f"DQNAgents: observations must be [worlds, {self.num_agents}, "
                             f"{self.obs_dim}], got {obs.shape}")
        if not self.explore:
            return self.q_values(obs).argmax(axis=-1)
        w = obs.shape[0]
        random = self.rng.integers(0, self.num_actions, (w, self.num_agents))
        explore = self.rng.random((w, self.num_agents)) < self.epsilon
        if explore.all():  # no order is greedy: no forward pass (the draws are the same)
            return random
        return np.where(explore, random, self.q_values(obs).argmax(axis=-1))

    def act(self, observations: Any, infos: Any = None) -> Any:
        """Orders for one step of a PettingZoo env (``{agent: obs}`` → ``{agent: order}``) or
        of a gymnasium env: an array ``[D]`` → an ``int`` (one agent), ``[K, D]`` → ``[K]``
        (one row per agent; with one agent, ``[N, D]`` rows of a gymnasium vector env →
        ``[N]``), ``[W, K, D]`` → ``[W, K]`` (:meth:`act_batch`).

        Dict keys map to agents through ``agent_names`` (:meth:`for_env` sets it from
        ``possible_agents``), else through their ``_<index>`` suffix (``robot_2`` → agent 2)."""
        if not isinstance(observations, dict):
            return self._act_array(observations)
        index = self._agent_index(observations)
        obs = np.zeros((1, self.num_agents, self.obs_dim), dtype=np.float32)
        for a, i in index.items():
            obs[0, i] = observations[a]
        out = self.act_batch(obs)[0]
        return {a: int(out[i]) for a, i in index.items()}

    def _act_array(self, observations: Any) -> Any:
        x = np.asarray(observations, dtype=np.float32)
        k, d = self.num_agents, self.obs_dim
        if x.ndim == 1 and x.shape == (d,) and k == 1:
            return int(self.act_batch(x[None, None])[0, 0])
        if x.ndim == 2 and x.shape[1] == d and k == 1:  # N gymnasium worlds, one agent
            return self.act_batch(x[:, None])[:, 0]
        if x.ndim == 2 and x.shape == (k, d):
            return self.act_batch(x[None])[0]
        if x.ndim == 3:
            return self.act_batch(x)
        raise ValueError(f"DQNAgents: observation array of shape {x.shape} does not fit "
                         f"{k} agent(s) of observation size {d} (expected "
                         f"{'[D], [N, D]' if k == 1 else f'[{k}, D]'} or [worlds, {k}, {d}])")

    def _agent_index(self, observations: dict[str, Any]) -> dict[str, int]:
        """``{name: agent index}`` for the names of one step's observations."""
        if self.agent_names is not None:
            known = {a: i for i, a in enumerate(self.agent_names)}
            unknown = [a for a in observations if a not in known]
            if unknown:
                raise ValueError(f"DQNAgents: unknown agent {unknown[0]!r} (agents: "
                                 f"{', '.join(self.agent_names)})")
            return {a: known[a] for a in observations}
        index = {}
        for a in observations:
            head, _, tail = str(a).rpartition("_")
            if not head or not tail.isdigit() or int(tail) >= self.num_agents:
                raise ValueError(f"DQNAgents: agent {a!r}: expected a name ending in _<index> "
                                 f"below {self.num_agents} (e.g. robot_0), or build the agents "
                                 "with DQNAgents.for_env(env) to map the env's agent names")
            index[a] = int(tail)
        return index

    # ------------------------------------------------------------------ learning
    def decay_epsilon(self) -> None:
        """One environment step of ε = max(ε_min, ε · γ_ε), per agent."""
        cfg = self.config
        self.epsilon = np.maximum(cfg.epsilon_min, self.epsilon * cfg.epsilon_decay)
        self.stats.env_steps += 1

    def observe(self, obs: np.ndarray, action: np.ndarray, reward: np.ndarray,
                next_obs: np.ndarray, done: np.ndarray, valid: np.ndarray | None = None
                ) -> None:
        """Store transitions — one per agent (``obs [K, D]``, ``action [K]``, …) or n per agent
        (``obs [K, n, D]``, …) — and update the observation normaliser. ``valid`` (like
        ``action``; default all true): false where the transition must not count in the TD
        loss, e.g. a step an operator drove the robot (its order was ignored). Such a
        transition, once sampled, adds nothing to the loss and gets the smallest priority."""
        self.replay.add(obs, action, reward, next_obs, done, valid)
        x = np.asarray(obs, dtype=np.float32)
        update_normalizer(self.normalizer, x[:, None] if x.ndim == 2 else x)

    def beta(self) -> float:
        cfg = self.config
        frac = min(1.0, self.stats.grad_steps / max(1, cfg.per_beta_steps))
        return cfg.per_beta_start + frac * (1.0 - cfg.per_beta_start)

    def learn(self) -> float | None:
        """One gradient step for every agent, Algorithm 1's learning steps (None until
        ``learning_starts`` transitions): sample a minibatch, TD target, loss, Adam step,
        new priorities, and the target copy every N_C steps. Returns the loss, averaged
        over the agents."""
        if len(self.replay) < max(self.config.learning_starts, 1):
            return None
        return with_threads(self.num_threads, self._learn)

    def _learn(self) -> float:
        cfg = self.config
        # sample a minibatch: n_m transitions per agent, P(j) = p_j^α / Σ_i p_i^α, weighted
        # w_j = (N P(j))^−β / max_i w_i, β annealed to 1 (:meth:`beta`)
        slots, weights, (o, a, r, o2, d) = self.replay.sample(cfg.batch_size, self.beta(),
                                                              self.replay_rng)
        mean, scale = self._normalizer_stats(per_agent=True)  # [K, 1, D]
        with torch.no_grad():
            obs = (torch.from_numpy(o) - mean) / scale  # [K, n, D], normalised
            nxt = (torch.from_numpy(o2) - mean) / scale
            # TD target (line 12): y = r + γ (1 − done) max_b' q̂(s', b'), q̂ the target net
            q_next_target = self._q(self._target_layers, nxt)  # q̂(s', ·), [K, n, A]
            if cfg.double_dqn:  # b' = argmax_b' q(s', b') by the online net, valued by q̂
                pick = self._q(self._online_layers, nxt).argmax(-1, keepdim=True)
                best = q_next_target.gather(-1, pick)[..., 0]
            else:
                best = q_next_target.max(-1).values
            y = torch.from_numpy(r) + cfg.gamma * (1.0 - torch.from_numpy(d)) * best  # TD goal
        # transitions that do not count: no loss, least priority
        valid = (torch.from_numpy(self.replay.valid_of(slots)) if self.replay.has_invalid
                 else None)
        # loss (eq 3): L_k = mean_j w_j δ_j², δ_j = y_j − q(s_j, b_j), per agent k, and ∇L
        # (a ReLU trunk's backward written out: the same numbers as autograd's)
        explicit = self._explicit_backward
        loss_and_gradients = (explicit if explicit is not None
                              else self._autograd_loss_and_gradients)
        td, loss_per_agent, grads = loss_and_gradients(obs, torch.from_numpy(a), y,
                                                       torch.from_numpy(weights), valid)
        # step: each agent's gradient clipped to norm ≤ grad_clip, then one Adam step
        clip_per_agent(grads, cfg.grad_clip, explicit.flat if explicit is not None else None)
        self.optimizer.step(grads)
        # new priorities p_j = |δ_j| + per_eps
        self.replay.update_priorities(slots, td.numpy())
        self.stats.grad_steps += 1
        # target copy (line 15): q̂ ← q every N_C gradient steps
        if self.stats.grad_steps % cfg.target_update_interval == 0:
            self.sync_target()
        loss = float(loss_per_agent.mean())
        self.stats.losses.append(loss)
        return loss

    def _autograd_loss_and_gradients(self, obs: torch.Tensor, act: torch.Tensor,
                                     y: torch.Tensor, weights: torch.Tensor,
                                     valid: torch.Tensor | None
                                     ) -> tuple[torch.Tensor, torch.Tensor, list[torch.Tensor]]:
        """TD errors ``δ = y − q(s, b)`` ``[K, n]`` (× ``valid`` where given), the per-agent
        loss ``mean_n w δ²`` (eq 3) ``[K]`` and its gradient (one tensor per parameter, in
        ``params`` order), by autograd."""
        q = self._q(self._layers(self.params), obs).gather(-1, act[..., None])[..., 0]
        td = y - q
        if valid is not None:
            td = td * valid
        loss_per_agent = (weights * td.pow(2)).mean(dim=1)
        for p in self.params.values():
            p.grad = None
        loss_per_agent.sum().backward()
        return td.detach(), loss_per_agent.detach(), [p.grad for p in self.params.values()]

    def sync_target(self) -> None:
        """Hard copy q̂ ← q (Algorithm 1 line 15)."""
        for k, v in self.params.items():
            self.target[k].copy_(v.detach())

    # ------------------------------------------------------------------ checkpoints
    def state_dict(self) -> dict[str, Any]:
        return {
            "format": CHECKPOINT_FORMAT, "version": CHECKPOINT_VERSION,
            "package_version": __version__, "scenario": self.scenario,
            "obs_dim": self.obs_dim, "num_actions": self.num_actions,
            "num_agents": self.num_agents, "seed": int(self.seed),
            "config": self.config.to_dict(),
            "params": {k: v.detach().clone() for k, v in self.params.items()},
            "target": {k: v.clone() for k, v in self.target.items()},
            "normalizer": self.normalizer.state_dict(),
            "epsilon": torch.as_tensor(self.epsilon),
            "env_steps": self.stats.env_steps, "grad_steps": self.stats.grad_steps,
        }

    def save(self, path: str | Path) -> None:
        """Write a checkpoint atomically (temp file in the same folder, then rename)."""
        write_torch_file(path, self.state_dict())

    @classmethod
    def load(cls, path: str | Path, obs_dim: int | None = None,
             num_actions: int | None = None, num_agents: int | None = None) -> DQNAgents:
        """Load a checkpoint (``weights_only``); check it fits the given env layout.

        Every field and tensor the model needs is checked before it is used: present, of the
        right type, each tensor floating, of the shape that ``obs_dim``, ``num_actions``,
        ``hidden_dims`` and ``num_agents`` give, and finite in float32. A :class:`CheckpointError`
        names the file, the field or tensor and what was expected."""
        p = str(path)
        state = read_checkpoint(p)
        check_fields(p, state)
        for key, want in (("obs_dim", obs_dim), ("num_actions", num_actions),
                          ("num_agents", num_agents)):
            if want is not None and state[key] != want:
                raise CheckpointError(f"{p}: {key}: the checkpoint was made for {state[key]}, "
                                      f"the env has {want} (another observation layout, order "
                                      "set or robot count)")
        try:
            config = DQNConfig.from_dict(state["config"])
        except ValueError as err:
            raise CheckpointError(f"{p}: config: {err}") from None
        k, d = state["num_agents"], state["obs_dim"]
        shapes = _parameter_shapes(p, d, state["num_actions"], k, config)
        for group in ("params", "target"):
            check_tensors(p, group, state[group], shapes)
        check_normalizer(p, state["normalizer"], k, d)
        check_tensor(p, "epsilon", state["epsilon"], (k,), unit_interval=True)
        agent = cls(d, state["num_actions"], k, config, seed=state["seed"],
                    scenario=state["scenario"])
        with torch.no_grad():
            for name in shapes:
                agent.params[name].copy_(state["params"][name])
                agent.target[name].copy_(state["target"][name])
        agent.normalizer.load_state_dict(state["normalizer"])
        agent.epsilon = state["epsilon"].double().numpy().copy()
        agent.stats.env_steps, agent.stats.grad_steps = state["env_steps"], state["grad_steps"]
        return agent


def _parameter_shapes(p: str, obs_dim: int, num_actions: int, num_agents: int,
                      config: DQNConfig) -> dict[str, tuple[int, ...]]:
    """``name → [K, ...]`` of every stacked parameter (the network built on the meta device:
    shapes only, no memory)."""
    try:
        with torch.device("meta"):
            net = DuelingQNetwork(obs_dim, num_actions, config.hidden_dims, config.activation)
    except (ValueError, TypeError, KeyError) as err:  # rsl_rl: an unknown activation
        raise CheckpointError(f"{p}: config: activation: cannot build the network with "
                              f"{config.activation!r} ({err})") from None
    return {name: (num_agents, *param.shape) for name, param in net.named_parameters()}

