"""RLTS: independent dueling DQNs, one per robot, trained as one batched computation.

The paper's Algorithm 1 for every robot i: a dueling Q-network over the priority orders,
ε-greedy exploration decaying by γ_ε per step, prioritized replay of capacity N_D, and a target
network hard-copied every N_C gradient steps. The K agents are independent — own weights, own
replay, own ε — but their forward and backward passes run as one computation: each agent's
network is built (and initialised) as a :class:`DuelingQNetwork` on an rsl_rl ``MLP`` trunk, the
K networks' parameters are stacked (``torch.func.stack_module_state``: one ``[K, ...]`` tensor per
parameter) and every layer of all K networks is one batched matmul (``torch.bmm``). These are the
same kernels ``torch.vmap(functional_call)`` dispatches to — bit for bit the same numbers — without
its per-call pytree and module-swapping overhead. One Adam (elementwise, so it is K independent
Adams) updates the stacked tensors; gradients are clipped per agent.

For these small networks a gradient step is mostly per-operation overhead, not arithmetic, so
the learner trims overhead without touching a number: the backward pass of a ReLU network is
written out (the formulas of the autograd nodes it replaces, on the same tensors in the same
order: autograd's gradients bit for bit, no graph recorded; other activations use autograd),
Adam is ``torch.optim.Adam``'s arithmetic without its bookkeeping (:class:`_Adam`), the layers'
transposed views and the normaliser's scale are made once, not per call, and acting skips the
forward pass when every agent explores. Tests pin each against the plain form, and the shipped
checkpoint regenerates bit for bit.

Dueling head. The paper writes ``q = V + A``. That sum is not identifiable (adding a constant to
V and subtracting it from A gives the same q), so, as Wang et al. 2016 do, we subtract the mean
advantage: ``q(s, b) = V(s) + A(s, b) − mean_b' A(s, b')``.

TD target (Algorithm 1 line 12): ``y = r + γ (1 − done) max_b' q̂(s', b')`` with the target
network q̂; with ``double_dqn=True`` the online network picks b' and q̂ evaluates it.
The loss is the importance-weighted squared TD error (eq 3), averaged per agent and summed over
agents (which keeps the agents' gradients separate).
"""

from __future__ import annotations

import dataclasses
import math
import os
import pickle
import tempfile
import zipfile
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numba
import numpy as np
import torch
from rsl_rl.modules import MLP, EmpiricalNormalization
from torch import nn

from hmrcs_marl.agents.replay import PrioritizedReplay

__all__ = ["DQNConfig", "DuelingQNetwork", "DQNAgents", "CheckpointError"]

CHECKPOINT_FORMAT = "hmrcs-rlts-checkpoint"
CHECKPOINT_VERSION = 1


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


@contextmanager
def intra_op_threads(n: int | None) -> Iterator[None]:
    """Run the block with ``n`` torch intra-op threads, then restore the caller's setting."""
    old = torch.get_num_threads()
    if n is None or n == old:
        yield
        return
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(old)


def _with_threads(n: int | None, fn: Any, *args: Any) -> Any:
    """``fn(*args)`` with ``n`` torch intra-op threads (:func:`intra_op_threads` without a
    generator per call: this runs twice per step)."""
    old = torch.get_num_threads()
    if n is None or n == old:
        return fn(*args)
    torch.set_num_threads(n)
    try:
        return fn(*args)
    finally:
        torch.set_num_threads(old)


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


class CheckpointError(ValueError):
    """A checkpoint is invalid or does not fit the env; the message names the file and field."""


@dataclass(frozen=True)
class DQNConfig:
    """Every RLTS hyperparameter; defaults are the paper's Table 1 where it gives one."""

    hidden_dims: tuple[int, ...] = (128, 128)
    """Table 1: hidden layers h1, h2 = 128, 128."""
    buffer_capacity: int = 5000
    """Table 1: replay capacity N_D."""
    target_update_interval: int = 50
    """Table 1: N_C, gradient steps between hard target copies."""
    epsilon_start: float = 0.8
    """Table 1: ε0."""
    epsilon_decay: float = 0.99985
    """Table 1: γ_ε, per environment step."""
    epsilon_min: float = 0.01
    """Floor of ε (not in the paper)."""
    gamma: float = 0.99
    """Discount factor (not in the paper)."""
    learning_rate: float = 1e-3
    """Adam learning rate (not in the paper)."""
    batch_size: int = 64
    """Mini-batch n_m per agent (not in the paper)."""
    per_alpha: float = 0.6
    """PER priority exponent α (Schaul et al. 2016)."""
    per_beta_start: float = 0.4
    """PER importance exponent β at the start, annealed linearly to 1."""
    per_beta_steps: int = 100_000
    """Gradient steps over which β reaches 1."""
    per_eps: float = 1e-6
    """Added to |δ| so every transition keeps a non-zero priority."""
    double_dqn: bool = False
    """Double-DQN target (off, to match the paper)."""
    activation: str = "relu"
    """Activation of the hidden layers."""
    learning_starts: int = 256
    """Transitions per agent before the first gradient step."""
    grad_clip: float = 10.0
    """Per-agent gradient-norm clip."""

    def __post_init__(self) -> None:
        """Reject values no agent can train with, naming the field (``from_dict`` checks the
        types first; this also guards the CLI and direct construction)."""
        if (not isinstance(self.hidden_dims, (tuple, list)) or not self.hidden_dims
                or any(isinstance(h, bool) or not isinstance(h, (int, np.integer)) or h < 1
                       for h in self.hidden_dims)):
            raise ValueError(f"DQNConfig: hidden_dims: expected a non-empty list of positive "
                             f"integers, got {self.hidden_dims!r}")
        for name, lo, hi, lo_open in _RANGES:
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)):
                continue  # a type error: from_dict names it
            if not math.isfinite(v) or v < lo or v > hi or (lo_open and v == lo):
                interval = f"{'(' if lo_open else '['}{lo}, {hi}]"
                raise ValueError(f"DQNConfig: {name}: expected a number in {interval}, "
                                 f"got {v!r}")

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> DQNConfig:
        """Build from a dict, rejecting unknown keys (names them) and wrong types."""
        if not isinstance(data, dict):
            raise ValueError(f"DQNConfig: expected a table (dict), got {type(data).__name__}")
        names = {f.name: f for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - set(names))
        if unknown:
            raise ValueError(f"DQNConfig: unknown key(s) {', '.join(unknown)} "
                             f"(expected: {', '.join(names)})")
        kwargs = {}
        for key, value in data.items():
            default = names[key].default
            if isinstance(default, tuple):
                if (not isinstance(value, (list, tuple)) or not value
                        or any(isinstance(v, bool) or not isinstance(v, (int, np.integer))
                               or v < 1 for v in value)):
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
                if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
                    raise ValueError(f"DQNConfig: {key} must be an integer, got {value!r}")
                value = int(value)
                minimum = 1 if key in _POSITIVE_INTEGERS else 0
                if value < minimum:
                    raise ValueError(f"DQNConfig: {key} must be >= {minimum}, got {value!r}")
            elif isinstance(default, float):
                if isinstance(value, bool) or not isinstance(value, (int, float)):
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


def _trunk_plan(net: DuelingQNetwork) -> list[tuple[str, str, nn.Module | None]]:
    """``(weight name, bias name, activation or None)`` per linear layer of the rsl_rl trunk."""
    plan: list[tuple[str, str, nn.Module | None]] = []
    # every child, not named_children(): that skips a module met before, and rsl_rl's MLP
    # repeats one activation module between its hidden layers (from the third layer on)
    for name, module in net.trunk._modules.items():
        if isinstance(module, nn.Linear):
            plan.append((f"trunk.{name}.weight", f"trunk.{name}.bias", None))
        elif plan and plan[-1][2] is None and not any(True for _ in module.parameters()):
            plan[-1] = (plan[-1][0], plan[-1][1], module)  # elementwise activation
        else:
            raise TypeError(f"DQNAgents: unsupported trunk layer {module!r}")
    return plan


@dataclass
class _Stats:
    env_steps: int = 0
    grad_steps: int = 0
    losses: list[float] = field(default_factory=list)


@numba.njit(cache=True, nogil=True)
def _running_moments(mean_x: np.ndarray, var_x: np.ndarray, n: int, one_row: bool,
                     count: np.ndarray, mean: np.ndarray, var: np.ndarray) -> bool:
    """rsl_rl's ``EmpiricalNormalization.update`` after the batch statistics and before the
    square root, element by element on its flat float32 buffers (``count`` a 1-element int64
    view): the same float32 operations in the same order. ``one_row``: the batch is the
    single row ``mean_x`` and its statistics are torch's for one row (mean ``0 + x``, variance
    ``x − x``). Writes nothing and returns False if any input or buffer is not finite (the
    caller lets rsl_rl do that update)."""
    for i in range(mean.size):
        if not (np.isfinite(mean_x[i]) and np.isfinite(var_x[i]) and np.isfinite(mean[i])
                and np.isfinite(var[i])):
            return False
    count[0] += n
    rate = np.float32(n) / np.float32(count[0])  # count_x / count: int64 → float32
    zero = np.float32(0.0)
    for i in range(mean.size):
        mx = zero + mean_x[i] if one_row else mean_x[i]
        vx = mean_x[i] - mean_x[i] if one_row else var_x[i]
        delta_mean = mx - mean[i]
        mean[i] += rate * delta_mean
        var[i] += rate * (vx - var[i] + delta_mean * (mx - mean[i]))
    return True


def _update_normalizer(nz: EmpiricalNormalization, obs: np.ndarray) -> None:
    """``nz.update`` with per-agent observations ``obs [K, n, D]`` (float32): rsl_rl's running
    mean and variance update compiled over its buffers (:func:`_running_moments`) — the same
    values bit for bit (tested against rsl_rl's), without a dozen torch calls on ``[1, K, D]``
    tensors per step. A batch of more than one row takes its mean and variance from torch's
    reductions over ``torch.as_tensor(obs).transpose(0, 1)``, as rsl_rl got it (the memory
    layout decides their summation order, so it is kept). Anything else — ``until``, eval
    mode, torch.distributed, a value that is not finite — goes to ``nz.update`` itself. The
    square root is torch's, whose float32 result is not always the correctly rounded one numba
    or numpy give."""
    n = obs.shape[1]
    if (nz.training and nz.until is None
            and not (torch.distributed.is_available() and torch.distributed.is_initialized())):
        if n == 1:
            mean_x = var_x = obs[:, 0].reshape(-1)
        else:
            x = torch.as_tensor(obs).transpose(0, 1)  # [n, K, D]
            var_x = torch.var(x, dim=0, unbiased=False, keepdim=True).numpy().reshape(-1)
            mean_x = torch.mean(x, dim=0, keepdim=True).numpy().reshape(-1)
        if _running_moments(mean_x, var_x, n, n == 1, nz.count.numpy().reshape(1),
                            nz._mean.numpy().reshape(-1), nz._var.numpy().reshape(-1)):
            torch.sqrt(nz._var, out=nz._std)  # torch's square root (not IEEE's: MKL's)
            return
    nz.update(torch.as_tensor(obs).transpose(0, 1))


class _Adam:
    """``torch.optim.Adam(params, lr, foreach=True)``'s update, on gradients given to ``step``.

    The same kernels in the same order with the same scalars (the bias corrections from the
    step count), so the parameters come out the same bit for bit (tested against torch's
    Adam). Left out is torch.optim's per-step bookkeeping (grouping tensors by device and
    dtype, reading step tensors, hooks, profiler records), which for these small networks
    costs as much as the arithmetic. The steps of one IEEE operation each (``v ← β₂ v``,
    ``√v``, ``/ √(1 − β₂ᵗ)``, ``+ ε``) run once over all parameters' second moments, kept in one
    flat buffer: the same per-element results in one call instead of one per tensor. The
    fused ones (``lerp``, ``addcmul``, ``addcdiv``) stay per tensor: their vectorised and
    scalar code paths may round differently, and which elements take which depends on the
    tensor's size. Elementwise throughout: the stacked ``[K, ...]`` tensors get K independent
    Adams."""

    def __init__(self, params: list[torch.Tensor], lr: float,
                 betas: tuple[float, float] = (0.9, 0.999), eps: float = 1e-8):
        self.params, self.lr, self.betas, self.eps = params, lr, betas, eps
        self.exp_avgs = [torch.zeros_like(p, memory_format=torch.contiguous_format)
                         for p in params]
        sizes = [p.numel() for p in params]
        self._exp_avg_sq = torch.zeros(sum(sizes))  # flat; exp_avg_sqs are views into it
        self._denominator = torch.zeros(sum(sizes))
        self.exp_avg_sqs = [v.view(p.shape) for v, p in zip(self._exp_avg_sq.split(sizes),
                                                             params)]
        self._denominators = [v.view(p.shape) for v, p in zip(self._denominator.split(sizes),
                                                              params)]
        self.steps = 0

    @torch.no_grad()
    def step(self, grads: list[torch.Tensor]) -> None:
        """One Adam step of every parameter with its gradient (``grads`` in ``params`` order)."""
        beta1, beta2 = self.betas
        self.steps += 1
        torch._foreach_lerp_(self.exp_avgs, grads, 1 - beta1)
        self._exp_avg_sq.mul_(beta2)
        torch._foreach_addcmul_(self.exp_avg_sqs, grads, grads, 1 - beta2)
        bias_correction1 = 1 - beta1 ** float(self.steps)
        bias_correction2 = 1 - beta2 ** float(self.steps)
        torch.sqrt(self._exp_avg_sq, out=self._denominator)
        self._denominator.div_(bias_correction2 ** 0.5)
        self._denominator.add_(self.eps)
        torch._foreach_addcdiv_(self.params, self.exp_avgs, self._denominators,
                                (self.lr / bias_correction1) * -1)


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
                            for w, b, a in _trunk_plan(nets[0])]
        #: gradients by the written-out backward (ReLU trunks) rather than autograd: the same
        #: numbers (see :meth:`_explicit_loss_and_gradients`); other activations use autograd
        self._explicit_backward = all(a is None or a is torch.relu for *_, a in self._trunk_plan)
        params, _ = torch.func.stack_module_state(nets)
        self.params = {k: v.detach().clone().requires_grad_(True) for k, v in params.items()}
        self.target = {k: v.detach().clone() for k, v in self.params.items()}
        self.normalizer = EmpiricalNormalization((num_agents, obs_dim))
        self.optimizer = _Adam(list(self.params.values()), lr=cfg.learning_rate)
        with torch.no_grad():  # views made once: the tensors are only ever updated in place
            self._online_layers = self._layers(self.params)
            self._target_layers = self._layers(self.target)
        self._normalizer_cache: tuple[Any, ...] = (None,)  # see _normalizer_stats
        # the written-out backward's gradients: views into one flat buffer (one norm for the clip)
        sizes = [p.numel() for p in self.params.values()]
        self._grad_flat = torch.zeros(sum(sizes))
        self._grads = {name: g.view(p.shape) for (name, p), g in
                       zip(self.params.items(), self._grad_flat.split(sizes))}
        self._mean_gradient: dict[tuple[int, int], torch.Tensor] = {}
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
        from gymnasium import spaces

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
        return _with_threads(self.num_threads, self._greedy_q, x, *self._normalizer_stats())

    @torch.inference_mode()
    def _greedy_q(self, x: torch.Tensor, mean: torch.Tensor, scale: torch.Tensor) -> np.ndarray:
        x = (x - mean) / scale  # EmpiricalNormalization.forward, [W, K, D]
        return self._q(self._online_layers, x.transpose(0, 1)).transpose(0, 1).numpy()

    # ------------------------------------------------------------------ acting
    def reset(self) -> None:
        """Supervisor protocol: nothing to clear between episodes."""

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
        _update_normalizer(self.normalizer, x[:, None] if x.ndim == 2 else x)

    def beta(self) -> float:
        cfg = self.config
        frac = min(1.0, self.stats.grad_steps / max(1, cfg.per_beta_steps))
        return cfg.per_beta_start + frac * (1.0 - cfg.per_beta_start)

    def learn(self) -> float | None:
        """One gradient step for every agent (None until ``learning_starts`` transitions)."""
        if len(self.replay) < max(self.config.learning_starts, 1):
            return None
        return _with_threads(self.num_threads, self._learn)

    def _learn(self) -> float:
        cfg = self.config
        slots, weights, (o, a, r, o2, d) = self.replay.sample(cfg.batch_size, self.beta(),
                                                              self.replay_rng)
        mean, scale = self._normalizer_stats(per_agent=True)  # [K, 1, D]
        with torch.no_grad():
            obs = (torch.from_numpy(o) - mean) / scale  # [K, n, D], normalised
            nxt = (torch.from_numpy(o2) - mean) / scale
            q_next_target = self._q(self._target_layers, nxt)  # q̂(s', ·), [K, n, A]
            if cfg.double_dqn:
                pick = self._q(self._online_layers, nxt).argmax(-1, keepdim=True)
                best = q_next_target.gather(-1, pick)[..., 0]
            else:
                best = q_next_target.max(-1).values
            y = torch.from_numpy(r) + cfg.gamma * (1.0 - torch.from_numpy(d)) * best  # TD goal
        # transitions that do not count: no loss, least priority
        valid = (torch.from_numpy(self.replay.valid_of(slots)) if self.replay.has_invalid
                 else None)
        loss_and_gradients = (self._explicit_loss_and_gradients if self._explicit_backward
                              else self._autograd_loss_and_gradients)
        td, loss_per_agent, grads = loss_and_gradients(obs, torch.from_numpy(a), y,
                                                       torch.from_numpy(weights), valid)
        self._clip_per_agent(grads, cfg.grad_clip,
                             self._grad_flat if self._explicit_backward else None)
        self.optimizer.step(grads)
        self.replay.update_priorities(slots, td.numpy())
        self.stats.grad_steps += 1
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

    def _explicit_loss_and_gradients(self, obs: torch.Tensor, act: torch.Tensor,
                                     y: torch.Tensor, weights: torch.Tensor,
                                     valid: torch.Tensor | None
                                     ) -> tuple[torch.Tensor, torch.Tensor, list[torch.Tensor]]:
        """:meth:`_autograd_loss_and_gradients` for a ReLU trunk with its backward pass written
        out: each line is the formula of the autograd node it replaces (named in the comment),
        on the same tensors in the same order, so the gradients are autograd's bit for bit
        (tested, and the shipped checkpoint regenerates) — without recording a graph and
        running autograd's engine, which for these small networks cost more than the
        arithmetic. Gradients come out contiguous, as ``.grad`` holds them, in views of one
        buffer overwritten by the next call."""
        p = self.params
        *trunk, (value_w, value_b), (adv_w, adv_b) = self._online_layers
        with torch.no_grad():
            xs = [obs]  # each layer's input, then the trunk's output h
            for weight_t, bias, relu in trunk:
                x = torch.bmm(xs[-1], weight_t) + bias
                xs.append(x if relu is None else torch.relu(x))
            h = xs.pop()
            v = torch.bmm(h, value_w) + value_b
            a = torch.bmm(h, adv_w) + adv_b
            q = v + a - a.mean(dim=-1, keepdim=True)
            index = act[..., None]
            td = y - q.gather(-1, index)[..., 0]
            if valid is not None:
                td = td * valid
            loss_per_agent = (weights * td.pow(2)).mean(dim=1)
            k, n, num_actions = q.shape
            # ∂(Σ_k loss_k) / ∂δ: SumBackward, MeanBackward (1/n), MulBackward (w), PowBackward
            g = self._mean_gradient.get((k, n))
            if g is None:
                g = self._mean_gradient[k, n] = torch.ones(k).unsqueeze(1).expand(k, n) / n
            g = g * weights
            g = g * (2 * td)
            if valid is not None:
                g = g * valid  # MulBackward (valid)
            # SubBackward (y − q: −g), SelectBackward + GatherBackward (into the taken order)
            g_q = torch.zeros_like(q).scatter_add_(-1, index, (-g)[..., None])
            # q = (v + a) − mean_b a: Sub/AddBackward (broadcast dims summed), MeanBackward
            g_v = g_q.sum(-1, keepdim=True)
            g_mean = (-g_q).sum(-1, keepdim=True)
            g_a = g_q + g_mean / num_actions  # (broadcast: the expanded gradient's values)
            grads = self._grads  # written in place, contiguous (as .grad would hold them)
            grads["value.weight"].copy_(torch.bmm(h.mT, g_v).mT)  # BmmBackward
            torch.sum(g_v, 1, out=grads["value.bias"])  # AddBackward (broadcast dims summed)
            grads["advantage.weight"].copy_(torch.bmm(h.mT, g_a).mT)
            torch.sum(g_a, 1, out=grads["advantage.bias"])
            g_x = torch.bmm(g_v, p["value.weight"]) + torch.bmm(g_a, p["advantage.weight"])
            out = h
            for i in range(len(self._trunk_plan) - 1, -1, -1):
                weight, bias, relu = self._trunk_plan[i]
                # ReluBackward: the gradient where the layer's output is > 0
                g_z = g_x if relu is None else torch.ops.aten.threshold_backward(g_x, out, 0)
                grads[weight].copy_(torch.bmm(xs[i].mT, g_z).mT)
                torch.sum(g_z, 1, out=grads[bias])
                if i > 0:  # the observations need no gradient
                    g_x = torch.bmm(g_z, p[weight])
                    out = xs[i]
        return td, loss_per_agent, [grads[name] for name in p]

    def _clip_per_agent(self, grads: list[torch.Tensor], max_norm: float,
                        flat: torch.Tensor | None = None) -> None:
        """Scale each agent's gradient (all its parameters together) to norm ≤ ``max_norm``
        (``flat``: one tensor the ``grads`` are views of, for the norm over all agents)."""
        # Cheap exit: every agent's norm is at most the norm over all agents; below the
        # threshold (with a margin for rounding) every scale below would be exactly 1. That
        # norm only decides whether to look closer, so its rounding changes no result.
        total = float(torch.linalg.vector_norm(flat) if flat is not None else
                      torch.linalg.vector_norm(torch.stack(torch._foreach_norm(grads))))
        if total * (1 + 1e-4) + 1e-6 < max_norm:
            return
        sq = sum(g.reshape(g.shape[0], -1).pow(2).sum(dim=1) for g in grads)  # [K]
        scale = (max_norm / (sq.sqrt() + 1e-6)).clamp(max=1.0)
        if bool((scale < 1.0).any()):  # scaling by exactly 1 would change nothing
            torch._foreach_mul_(grads, [scale.reshape(-1, *([1] * (g.dim() - 1)))
                                        for g in grads])

    def sync_target(self) -> None:
        """Hard copy q̂ ← q (Algorithm 1 line 15)."""
        for k, v in self.params.items():
            self.target[k].copy_(v.detach())

    # ------------------------------------------------------------------ checkpoints
    def state_dict(self) -> dict[str, Any]:
        from hmrcs_marl import __version__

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
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
        os.close(fd)
        try:
            torch.save(self.state_dict(), tmp)
            os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; give the usual mode
            os.replace(tmp, path)
        except BaseException:
            if os.path.exists(tmp):
                os.unlink(tmp)
            raise

    @classmethod
    def load(cls, path: str | Path, obs_dim: int | None = None,
             num_actions: int | None = None, num_agents: int | None = None) -> DQNAgents:
        """Load a checkpoint (``weights_only``); check it fits the given env layout.

        Every field and tensor the model needs is checked before it is used: present, of the
        right type, each tensor floating, of the shape that ``obs_dim``, ``num_actions``,
        ``hidden_dims`` and ``num_agents`` give, and finite in float32. A :class:`CheckpointError`
        names the file, the field or tensor and what was expected."""
        p = str(path)
        state = _read_checkpoint(p)
        _check_fields(p, state)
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
            _check_tensors(p, group, state[group], shapes)
        _check_normalizer(p, state["normalizer"], k, d)
        _check_tensor(p, "epsilon", state["epsilon"], (k,), unit_interval=True)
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


# ---------------------------------------------------------------------- checkpoint validation


def _describe(value: Any) -> str:
    """``type (repr)`` for a short scalar, else the type's name (for error messages)."""
    name = type(value).__name__
    if isinstance(value, (bool, int, float, str)) and len(repr(value)) <= 40:
        return f"{name} ({value!r})"
    return name


def _shape(shape: Any) -> str:
    return f"[{', '.join(str(n) for n in shape)}]"


def _is_int(value: Any, minimum: int) -> bool:
    return isinstance(value, int) and not isinstance(value, bool) and value >= minimum


#: Fields a checkpoint must hold (besides ``format``): a check and what it expects.
_CHECKPOINT_FIELDS: dict[str, tuple[Any, str]] = {
    "version": (lambda v: True, "the version"),
    "scenario": (lambda v: isinstance(v, str), "a string"),
    "obs_dim": (lambda v: _is_int(v, 1), "a positive integer"),
    "num_actions": (lambda v: _is_int(v, 1), "a positive integer"),
    "num_agents": (lambda v: _is_int(v, 1), "a positive integer"),
    "seed": (lambda v: _is_int(v, 0), "an integer >= 0"),
    "config": (lambda v: isinstance(v, dict), "a table (dict)"),
    "params": (lambda v: isinstance(v, dict), "a table (dict) of tensors"),
    "target": (lambda v: isinstance(v, dict), "a table (dict) of tensors"),
    "normalizer": (lambda v: isinstance(v, dict), "a table (dict) of tensors"),
    "epsilon": (lambda v: True, "a tensor"),  # checked with the tensors
    "env_steps": (lambda v: _is_int(v, 0), "an integer >= 0"),
    "grad_steps": (lambda v: _is_int(v, 0), "an integer >= 0"),
}


def read_torch_file(p: str, what: str = "checkpoint") -> Any:
    """What ``torch.save`` wrote to ``p``, loaded safely (tensors and plain data only, no
    code run), or a one-line :class:`CheckpointError` naming the file and why: never torch's
    own message, which suggests loading the file unsafely. ``what`` names the file's kind
    (``checkpoint``, ``PPO supervisor``)."""
    try:
        return torch.load(p, map_location="cpu", weights_only=True)
    except FileNotFoundError:
        raise CheckpointError(f"{p}: no such {what}") from None
    except OSError as err:
        reason = err.strerror or type(err).__name__
        raise CheckpointError(f"{p}: cannot read: {reason[:1].lower()}{reason[1:]}") from None
    except Exception as err:  # torch raises many kinds for a non-checkpoint file
        if isinstance(err, pickle.UnpicklingError) and zipfile.is_zipfile(p):
            why = ("it holds objects other than tensors and plain data, which are never "
                   "loaded: they could run code")
        else:
            why = f"not a torch file, or truncated: {type(err).__name__}"
        raise CheckpointError(f"{p}: not a readable {what} ({why})") from None


def _read_checkpoint(p: str) -> dict[str, Any]:
    """The checkpoint's dict (:func:`read_torch_file`), or a CheckpointError naming the file
    and why."""
    state = read_torch_file(p)
    if not isinstance(state, dict) or state.get("format") != CHECKPOINT_FORMAT:
        raise CheckpointError(f"{p}: format: not an {CHECKPOINT_FORMAT} file")
    return state


def _check_fields(p: str, state: dict[str, Any]) -> None:
    """Every field is present and of its type (tensors are checked by :func:`_check_tensor`)."""
    for name in _CHECKPOINT_FIELDS:
        if name not in state:
            raise CheckpointError(f"{p}: missing field {name!r}")
    if state["version"] != CHECKPOINT_VERSION:
        raise CheckpointError(f"{p}: version: expected {CHECKPOINT_VERSION}, got "
                              f"{state['version']!r}")
    for name, (ok, expected) in _CHECKPOINT_FIELDS.items():
        if not ok(state[name]):
            raise CheckpointError(f"{p}: {name}: expected {expected}, got "
                                  f"{_describe(state[name])}")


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


def _check_tensor(p: str, where: str, value: Any, shape: tuple[int, ...], *,
                  nonneg: bool = False, unit_interval: bool = False) -> None:
    """A dense floating tensor of ``shape``, finite as float32 (what the network computes in)."""
    want = f"a floating tensor of shape {_shape(shape)}"
    if not isinstance(value, torch.Tensor) or value.layout != torch.strided:
        raise CheckpointError(f"{p}: {where}: expected {want}, got {_describe(value)}")
    if not value.is_floating_point():
        raise CheckpointError(f"{p}: {where}: expected a floating tensor, got {value.dtype}")
    if tuple(value.shape) != shape:
        raise CheckpointError(f"{p}: {where}: expected shape {_shape(shape)}, got "
                              f"{_shape(value.shape)}")
    bad = int((~torch.isfinite(value.to(torch.float32))).sum())
    if bad:
        raise CheckpointError(f"{p}: {where}: expected finite values, found {bad} NaN or "
                              f"infinite of {value.numel()} (as float32)")
    if nonneg and bool((value < 0).any()):
        raise CheckpointError(f"{p}: {where}: expected values >= 0 (a variance or a standard "
                              f"deviation), found {int((value < 0).sum())} negative")
    if unit_interval and bool(((value < 0) | (value > 1)).any()):
        raise CheckpointError(f"{p}: {where}: expected values in [0, 1] (a probability per "
                              f"agent), got {value.tolist()}")


def _check_tensors(p: str, group: str, tensors: dict[str, Any],
                   shapes: dict[str, tuple[int, ...]], *, nonneg: tuple[str, ...] = (),
                   other: tuple[str, ...] = ()) -> None:
    """Every tensor of ``shapes`` is in ``tensors`` and valid; no unknown one (``other`` are
    checked by the caller)."""
    for name, shape in shapes.items():
        if name not in tensors:
            raise CheckpointError(f"{p}: {group}: missing tensor {name!r} (expected a floating "
                                  f"tensor of shape {_shape(shape)})")
        _check_tensor(p, f"{group}.{name}", tensors[name], shape, nonneg=name in nonneg)
    unknown = sorted(set(tensors) - set(shapes) - set(other), key=str)
    if unknown:
        raise CheckpointError(f"{p}: {group}.{unknown[0]}: unknown tensor (the network has "
                              f"{', '.join([*shapes, *other])})")


def _check_normalizer(p: str, normalizer: dict[str, Any], num_agents: int, obs_dim: int) -> None:
    """The rsl_rl ``EmpiricalNormalization`` buffers: its floating statistics (``_mean``,
    ``_var``, ``_std`` ``[1, K, D]``; variance and std >= 0) and integer counters (``count``,
    a scalar >= 0), the names and shapes taken from the installed rsl_rl."""
    with torch.device("meta"):
        reference = EmpiricalNormalization((num_agents, obs_dim)).state_dict()
    statistics = {n: tuple(t.shape) for n, t in reference.items() if t.is_floating_point()}
    counters = {n: tuple(t.shape) for n, t in reference.items() if n not in statistics}
    _check_tensors(p, "normalizer", normalizer, statistics, nonneg=("_var", "_std"),
                   other=tuple(counters))
    for name, shape in counters.items():
        count = normalizer.get(name)
        if (not isinstance(count, torch.Tensor) or tuple(count.shape) != shape
                or count.is_floating_point() or count.is_complex() or count.dtype == torch.bool
                or bool((count < 0).any())):
            got = (f"{count.dtype} {count.tolist()}" if isinstance(count, torch.Tensor)
                   else _describe(count))
            raise CheckpointError(f"{p}: normalizer.{name}: expected an integer tensor >= 0 "
                                  f"of shape {_shape(shape)}, got {got}")
