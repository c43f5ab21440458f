"""A PPO task supervisor over priority orders, trained by rsl_rl's own PPO and runner.

rsl_rl (≥ 6) samples actions from a :class:`rsl_rl.modules.Distribution`; its distributions are
continuous. The priority order is discrete, so :class:`CategoricalDistribution` follows that
interface for a categorical over the K orders: the actor MLP outputs K logits, the action is the
order's index (a ``[N, 1]`` float tensor, as rsl_rl stores actions),

    π(b | s) = softmax(logits(s))_b,   H = −Σ_b π_b log π_b,
    KL(old ‖ new) = Σ_b π_old,b (log π_old,b − log π_new,b),

and the deterministic output is ``argmax_b logits``. It is used through rsl_rl's model
configuration (``actor.distribution_cfg``), not a fork of PPO.

:func:`train_ppo` runs ``rsl_rl.runners.OnPolicyRunner`` on
:class:`~hmrcs_marl.envs.rsl_rl.RslRlVecEnv` (one rsl_rl env per (world, robot), shared
parameters; the critic sees the robot's observation and the global state) with
:class:`PPOConfig`'s settings, validated before rsl_rl gets a copy (rsl_rl mutates the dict it is
given and ignores misspelt keys). It writes rsl_rl's ``model_N.pt`` checkpoints and TensorBoard
logs into the run folder, and ``supervisor.pt``: the actor alone, which
:class:`PPOSupervisor` loads — a supervisor like the FSA and the RLTS (``reset``, ``act``,
``act_batch``).
"""

from __future__ import annotations

import contextlib
import copy
import dataclasses
import inspect
import io
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from rsl_rl.algorithms import PPO
from rsl_rl.models import MLPModel
from rsl_rl.modules.distribution import Distribution
from tensordict import TensorDict
from torch import nn
from torch.distributions import Categorical

from hmrcs_marl import __version__
from hmrcs_marl.agents.checkpoint import read_torch_file
from hmrcs_marl.agents.dqn_fast import intra_op_threads
from hmrcs_marl.config import OBSERVATION_LAYOUTS, Observation, Reward
from hmrcs_marl.envs.rsl_rl import RslRlVecEnv
from hmrcs_marl.fileio import OutputError, atomic_write
from hmrcs_marl.validation import check_keys, doc, documented, is_int, is_number

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python < 3.11
    import tomli as tomllib

__all__ = ["CategoricalDistribution", "OperatorMaskedPPO", "PPOConfig", "PPOSupervisor",
           "train_ppo", "SUPERVISOR_FORMAT"]

SUPERVISOR_FORMAT = "hmrcs-ppo-supervisor"


class CategoricalDistribution(Distribution):
    """A categorical over ``num_categories`` choices for each of ``output_dim`` actions (here
    one: the priority order), in rsl_rl's :class:`~rsl_rl.modules.Distribution` interface.

    Args:
        output_dim: actions per step (the env's ``num_actions``; 1 for one order).
        num_categories: choices per action (the number of priority orders).
    """

    def __init__(self, output_dim: int, num_categories: int) -> None:
        super().__init__(output_dim)
        if not is_int(num_categories) or num_categories < 2:
            raise ValueError(f"CategoricalDistribution: num_categories: expected an integer "
                             f">= 2, got {num_categories!r}")
        self.num_categories = int(num_categories)
        self._distribution: Categorical | None = None
        Categorical.set_default_validate_args(False)

    def _logits(self, mlp_output: torch.Tensor) -> torch.Tensor:
        """``[..., output_dim · K]`` → ``[..., output_dim, K]``."""
        return mlp_output.unflatten(-1, (self.output_dim, self.num_categories))

    def update(self, mlp_output: torch.Tensor) -> None:
        self._distribution = Categorical(logits=self._logits(mlp_output))

    def sample(self) -> torch.Tensor:
        return self._distribution.sample().to(torch.float32)  # [N, output_dim] indices

    def deterministic_output(self, mlp_output: torch.Tensor) -> torch.Tensor:
        return self._logits(mlp_output).argmax(-1).to(torch.float32)

    def as_deterministic_output_module(self) -> nn.Module:
        return _ArgmaxOutput(self.output_dim, self.num_categories)

    @property
    def input_dim(self) -> int:
        return self.output_dim * self.num_categories

    @property
    def mean(self) -> torch.Tensor:
        """The expected index (for logging only; the mode is ``deterministic_output``)."""
        p = self._distribution.probs
        return (p * torch.arange(self.num_categories, dtype=p.dtype, device=p.device)).sum(-1)

    @property
    def std(self) -> torch.Tensor:
        """The index's standard deviation (rsl_rl logs its mean as the policy's spread)."""
        p = self._distribution.probs
        k = torch.arange(self.num_categories, dtype=p.dtype, device=p.device)
        return ((p * k.pow(2)).sum(-1) - self.mean.pow(2)).clamp_min(0).sqrt()

    @property
    def entropy(self) -> torch.Tensor:
        return self._distribution.entropy().sum(dim=-1)

    @property
    def params(self) -> tuple[torch.Tensor, ...]:
        return (self._distribution.logits,)  # normalised log-probabilities [N, output_dim, K]

    def log_prob(self, outputs: torch.Tensor) -> torch.Tensor:
        return self._distribution.log_prob(outputs.round().long()).sum(dim=-1)

    def kl_divergence(self, old_params: tuple[torch.Tensor, ...],
                      new_params: tuple[torch.Tensor, ...]) -> torch.Tensor:
        old, new = old_params[0], new_params[0]  # log-probabilities
        return (old.exp() * (old - new)).sum(-1).sum(-1)


class _ArgmaxOutput(nn.Module):
    """Export form of :meth:`CategoricalDistribution.deterministic_output`."""

    def __init__(self, output_dim: int, num_categories: int):
        super().__init__()
        self.output_dim, self.num_categories = output_dim, num_categories

    def forward(self, mlp_output: torch.Tensor) -> torch.Tensor:
        logits = mlp_output.unflatten(-1, (self.output_dim, self.num_categories))
        return logits.argmax(-1).to(torch.float32)


# ---------------------------------------------------------------------- configuration


@dataclass(frozen=True)
class PPOConfig:
    """How to train the PPO supervisor (rsl_rl's PPO and runner settings)."""

    scenario: str = documented("paper_sim", "Scenario name or path.")
    human: str = documented("scripted", "Human model during training.")
    num_worlds: int = documented(32,
        "Worlds stepped together (each adds one rsl_rl env per robot).")
    max_cycles: int | None = documented(None,
        "Episode length in steps (None: the scenario's horizon).")
    iterations: int = documented(100,
        "rsl_rl learning iterations (each collects num_steps_per_env steps of every env).")
    num_steps_per_env: int = documented(64, "Rollout length per iteration (in decisions).")
    decision_interval: int = documented(1,
        "Env steps each sampled order holds (1: a decision every step, 20 Hz); the supervisor "
        "holds its orders as long.")
    hidden_dims: tuple[int, ...] = documented((64, 64), "Actor and critic MLP hidden layers.")
    learning_rate: float = documented(3e-4,
        "Adam learning rate (adapted to desired_kl by rsl_rl's adaptive schedule).")
    entropy_coef: float = documented(0.01, "Entropy bonus.")
    gamma: float = documented(0.99, "Discount factor.")
    lam: float = documented(0.95, "GAE λ.")
    num_learning_epochs: int = documented(4, "PPO epochs per iteration.")
    num_mini_batches: int = documented(4, "Mini-batches per epoch.")
    desired_kl: float = documented(0.01, "Target KL of the adaptive learning-rate schedule.")
    reward: dict[str, float] = field(default_factory=lambda: {
        "switch_penalty": 1.0, "intervention_penalty": 20.0}, metadata=doc(
        "Overrides of the scenario's ``[reward]`` fields during training (extensions such as "
        "``switch_penalty``, ``intervention_penalty``, ``help_penalty``; empty = the paper's "
        "reward). Evaluation always uses the scenario's own reward."))
    save_interval: int = documented(50, "Iterations between rsl_rl checkpoints.")
    skip_operator_steps: bool = documented(False,
        "Leave the steps an operator drove (HT/KT: the sampled order was ignored) out of the "
        "policy loss (:class:`OperatorMaskedPPO`); the critic still learns their values.")
    seed: int = documented(0, "Seeds the worlds and torch (weights, sampling).")
    extra: dict[str, Any] = field(default_factory=dict, metadata=doc(
        "Further rsl_rl ``algorithm`` keys (checked against PPO's arguments)."))

    def __post_init__(self) -> None:
        def fail(name: str, want: str) -> None:
            raise ValueError(f"PPOConfig: {name}: expected {want}, got {getattr(self, name)!r}")

        for name in ("num_worlds", "iterations", "num_steps_per_env", "num_learning_epochs",
                     "num_mini_batches", "save_interval", "decision_interval"):
            if not is_int(getattr(self, name)) or getattr(self, name) < 1:
                fail(name, "a positive integer")
        if not is_int(self.seed) or self.seed < 0:
            fail("seed", "a non-negative integer")
        if not isinstance(self.skip_operator_steps, bool):
            fail("skip_operator_steps", "true or false")
        if self.max_cycles is not None and (not is_int(self.max_cycles) or self.max_cycles < 1):
            fail("max_cycles", "a positive integer or None")
        if (not isinstance(self.hidden_dims, (tuple, list)) or not self.hidden_dims
                or any(not is_int(h) or h < 1 for h in self.hidden_dims)):
            fail("hidden_dims", "a non-empty list of positive integers")
        for name, lo, hi in (("learning_rate", 0, math.inf), ("entropy_coef", 0, math.inf),
                             ("gamma", 0, 1), ("lam", 0, 1), ("desired_kl", 0, math.inf)):
            v = getattr(self, name)
            if (not is_number(v) or not math.isfinite(v) or not lo <= v <= hi
                    or (name in ("learning_rate", "desired_kl") and v == 0)):
                fail(name, f"a number in [{lo}, {hi}]")
        rewards = {f.name for f in dataclasses.fields(Reward)}
        if not isinstance(self.reward, dict):
            fail("reward", "a table of [reward] fields")
        check_keys(self.reward, sorted(rewards), "PPOConfig: reward")
        for key, v in self.reward.items():
            if not is_number(v) or not math.isfinite(v) or v < 0:
                raise ValueError(f"PPOConfig: reward.{key}: expected a number >= 0, got {v!r}")
        known = {p for p in _ppo_arguments()} - set(_ALGORITHM_KEYS)
        check_keys(self.extra, sorted(known), "PPOConfig: extra", noun="rsl_rl PPO key")

    @classmethod
    def from_dict(cls, data: dict[str, Any], source: str = "<dict>") -> PPOConfig:
        """From a table (e.g. a ``ppo.toml``), rejecting unknown keys by name."""
        check_keys(data, sorted(f.name for f in dataclasses.fields(cls)), source)
        data = dict(data)
        if "hidden_dims" in data and isinstance(data["hidden_dims"], list):
            data["hidden_dims"] = tuple(data["hidden_dims"])
        try:
            return cls(**data)
        except ValueError as err:
            raise ValueError(f"{source}: {err}") from None

    @classmethod
    def from_toml(cls, path: str | Path) -> PPOConfig:
        """From a TOML file of PPOConfig fields (e.g. ``ppo_paper_sim.toml``); an error names
        the file."""
        try:
            data = tomllib.loads(Path(path).read_text(encoding="utf-8"))
        except UnicodeDecodeError:
            raise ValueError(f"{path}: not UTF-8 text") from None
        except tomllib.TOMLDecodeError as err:
            raise ValueError(f"{path}: not valid TOML: {err}") from None
        return cls.from_dict(data, source=str(path))

    def rsl_rl_config(self, num_orders: int) -> dict[str, Any]:
        """A fresh rsl_rl train config (a new dict each call: rsl_rl mutates it)."""
        model = {"hidden_dims": list(self.hidden_dims), "activation": "elu",
                 "obs_normalization": True}
        return copy.deepcopy({
            "num_steps_per_env": self.num_steps_per_env, "save_interval": self.save_interval,
            "obs_groups": {"actor": ["policy"], "critic": ["critic"]},
            "run_name": "", "logger": "tensorboard", "multi_gpu": None,
            "algorithm": {"class_name": ("hmrcs_marl.agents.ppo:OperatorMaskedPPO"
                                         if self.skip_operator_steps else "PPO"),
                          "learning_rate": self.learning_rate,
                          "entropy_coef": self.entropy_coef, "gamma": self.gamma,
                          "lam": self.lam, "num_learning_epochs": self.num_learning_epochs,
                          "num_mini_batches": self.num_mini_batches,
                          "desired_kl": self.desired_kl, "schedule": "adaptive",
                          **self.extra},
            "actor": {"class_name": "MLPModel", **model,
                      "distribution_cfg": {
                          "class_name": "hmrcs_marl.agents.ppo:CategoricalDistribution",
                          "num_categories": num_orders}},
            "critic": {"class_name": "MLPModel", **model},
        })


class OperatorMaskedPPO(PPO):
    """rsl_rl's PPO, leaving out of the policy loss the steps an operator drove.

    While the operator (HT) or the knowledge base (KT) drives a robot, the order the policy
    sampled is ignored: the env says so in ``extras["operator_driven"]`` (:class:`~hmrcs_marl.
    envs.rsl_rl.RslRlVecEnv`). Those transitions get a zero advantage, so the clipped surrogate
    ``−Â_t · min(ρ_t, clip(ρ_t))`` adds nothing for them; the advantages are normalised over
    the other steps only, and the critic still regresses ``V(s_t)`` on every step's return (the
    state's value is real whoever drove). Used through rsl_rl's own configuration
    (``algorithm.class_name``) when ``PPOConfig.skip_operator_steps`` is set.
    """

    _driven: torch.Tensor | None = None  # [T, N, 1] bool: the operator drove step t of env n

    def process_env_step(self, obs, rewards, dones, extras):
        st = self.storage
        if self._driven is None:
            self._driven = torch.zeros(st.num_transitions_per_env, st.num_envs, 1,
                                       dtype=torch.bool, device=self.device)
        self._driven[st.step] = extras["operator_driven"].view(-1, 1).to(self.device)
        return super().process_env_step(obs, rewards, dones, extras)

    def compute_returns(self, obs) -> None:
        super().compute_returns(obs)
        st, valid = self.storage, ~self._driven
        advantages = st.returns - st.values  # before rsl_rl's normalisation over every step
        if not self.normalize_advantage_per_mini_batch and int(valid.sum()) > 1:
            kept = advantages[valid]
            advantages = (advantages - kept.mean()) / (kept.std() + 1e-8)
        st.advantages = torch.where(valid, advantages, torch.zeros_like(advantages))


#: PPOConfig fields that fill rsl_rl's ``algorithm`` table (``extra`` may not repeat them).
_ALGORITHM_KEYS = ("learning_rate", "entropy_coef", "gamma", "lam", "num_learning_epochs",
                   "num_mini_batches", "desired_kl", "schedule")


def _ppo_arguments() -> list[str]:
    skip = {"self", "actor", "critic", "storage", "device", "multi_gpu_cfg"}
    return [p for p in inspect.signature(PPO.__init__).parameters if p not in skip]


# ---------------------------------------------------------------------- training


def train_ppo(cfg: PPOConfig, out: str | Path, *, force: bool = False,
              progress: bool = False) -> Path:
    """Train the PPO supervisor with rsl_rl's ``OnPolicyRunner`` (module docstring); returns
    the path of ``out/supervisor.pt``.

    Raises:
        OutputError: ``out`` already holds a supervisor and ``force`` is not given, or is a
            file.
    """
    from rsl_rl.runners import OnPolicyRunner  # imports GitPython: only when training

    out = Path(out)
    if out.exists() and not out.is_dir():
        raise OutputError(f"{out}: is a file, expected a run folder")
    if (out / "supervisor.pt").exists() and not force:
        raise OutputError(f"{out}: holds a PPO run (supervisor.pt); pass --force to train "
                          "again from scratch")
    env = RslRlVecEnv(cfg.num_worlds, cfg.scenario, cfg.human, cfg.max_cycles, seed=cfg.seed,
                      decision_interval=int(cfg.decision_interval),
                      **{f"reward__{k}": v for k, v in cfg.reward.items()})
    out.mkdir(parents=True, exist_ok=True)
    # one intra-op thread: these networks are far too small for parallel kernels to pay, and
    # on a busy machine each waits for a descheduled thread (measured: 0.75 s against 10.7 s
    # an iteration of 32 worlds on 2 loaded cores)
    # rsl_rl draws weights and samples from torch's global generator: seed a fork of it, so
    # the caller's generator is left as it was
    with torch.random.fork_rng(devices=[]), intra_op_threads(1), contextlib.redirect_stdout(
            sys.stdout if progress else io.StringIO()):  # rsl_rl prints every iteration
        torch.manual_seed(cfg.seed)
        runner = OnPolicyRunner(env, cfg.rsl_rl_config(env.num_orders), log_dir=str(out),
                                device="cpu")
        runner.learn(cfg.iterations)
        runner.save(str(out / f"model_{cfg.iterations}.pt"))
    return save_supervisor(runner.alg.actor, env, cfg, out / "supervisor.pt")


def save_supervisor(actor: nn.Module, env: Any, cfg: PPOConfig, path: Path) -> Path:
    """``supervisor.pt``: the actor's weights and what rebuilds it, written atomically."""
    state = {"format": SUPERVISOR_FORMAT, "version": 1, "package_version": __version__,
             "scenario": env.scenario.name,
             "obs_dim": int(env.get_observations()["policy"].shape[1]),
             "num_orders": env.num_orders, "hidden_dims": list(cfg.hidden_dims),
             "decision_interval": int(cfg.decision_interval),
             "observation": dataclasses.asdict(env.scenario.observation),
             "config": {k: (list(v) if isinstance(v, tuple) else v)
                        for k, v in dataclasses.asdict(cfg).items()},
             "actor": {k: v.detach().clone() for k, v in actor.state_dict().items()}}
    buffer = io.BytesIO()
    torch.save(state, buffer)
    atomic_write(path, buffer.getvalue())
    return path


# ---------------------------------------------------------------------- the supervisor


def _check_supervisor_fields(p: str, state: dict[str, Any]) -> None:
    """A PPO supervisor file's fields are present and of their types (one line naming the
    file and the field otherwise)."""
    def positive(v: Any) -> bool:
        return is_int(v) and v >= 1

    fields = {"obs_dim": (positive, "a positive integer"),
              "num_orders": (positive, "a positive integer"),
              "hidden_dims": (lambda v: isinstance(v, (list, tuple)) and all(map(positive, v)),
                              "a list of positive integers"),
              "actor": (lambda v: isinstance(v, dict), "a table (dict) of tensors"),
              "decision_interval": (positive, "a positive integer")}
    fields["observation"] = (_is_observation, "a table of [observation] fields ("
                             + ", ".join(f.name for f in dataclasses.fields(Observation)) + ")")
    for name, (ok, expected) in fields.items():
        if name not in state:
            if name in ("decision_interval", "observation"):  # (optional: 1, the scenario's)
                continue
            raise ValueError(f"{p}: missing field {name!r}")
        if not ok(state[name]):
            value = state[name]
            shown = repr(value) if len(repr(value)) <= 40 else type(value).__name__
            raise ValueError(f"{p}: {name}: expected {expected}, got {shown}")


def _is_observation(v: Any) -> bool:
    """An [observation] section as plain data (what :func:`save_supervisor` writes)."""
    if not isinstance(v, dict) or set(v) != {f.name for f in dataclasses.fields(Observation)}:
        return False
    try:
        Observation(**v)
    except (TypeError, ValueError):
        return False
    return v["layout"] in OBSERVATION_LAYOUTS and all(
        is_int(v[k]) and v[k] >= 0 for k in ("nearest_obstacles", "nearest_robots"))


def supervisor_observation(path: str | Path) -> dict[str, Any] | None:
    """The ``[observation]`` section the PPO supervisor file ``path`` was trained with (None:
    a file from before it was recorded, which runs with the scenario's own)."""
    p = str(path)
    state = read_torch_file(p, "PPO supervisor")
    if not isinstance(state, dict) or state.get("format") != SUPERVISOR_FORMAT:
        raise ValueError(f"{p}: format: not an {SUPERVISOR_FORMAT} file")
    _check_supervisor_fields(p, state)
    return state.get("observation")


class PPOSupervisor:
    """The trained PPO actor as a task supervisor: greedy (argmax) orders for every robot.

    ``act(observations, infos)`` (PettingZoo dicts ``robot_i`` → obs) and ``act_batch(obs
    [W, R, D]) -> [W, R]``. Load one with :meth:`load`. With a ``decision_interval`` of k it
    decides at an episode's steps 0, k, 2k, … and holds those orders in between, as in
    training (``reset()`` at every episode start restarts the count).
    """

    def __init__(self, actor: nn.Module, obs_dim: int, num_orders: int,
                 decision_interval: int = 1):
        self.actor, self.obs_dim, self.num_orders = actor.eval(), obs_dim, num_orders
        self.decision_interval = decision_interval
        #: the [observation] section it was trained with (None: the scenario's); the runners
        #: build its env with it (:func:`hmrcs_marl.agents.registry.scenario_for`)
        self.observation: dict[str, Any] | None = None
        self._step = 0
        self._held: np.ndarray | None = None

    @classmethod
    def load(cls, path: str | Path, obs_dim: int | None = None) -> PPOSupervisor:
        """Load ``supervisor.pt``; ``obs_dim``: check it fits the env's observation.

        Raises:
            ValueError: not a PPO supervisor file, or made for another observation layout.
        """
        p = str(path)
        state = read_torch_file(p, "PPO supervisor")
        if not isinstance(state, dict) or state.get("format") != SUPERVISOR_FORMAT:
            raise ValueError(f"{p}: format: not an {SUPERVISOR_FORMAT} file")
        _check_supervisor_fields(p, state)
        d, k = state["obs_dim"], state["num_orders"]
        if obs_dim is not None and obs_dim != d:
            raise ValueError(f"{p}: obs_dim: the supervisor was made for {d}, the env has "
                             f"{obs_dim}")
        def build() -> nn.Module:
            obs = TensorDict({"policy": torch.zeros(1, d)}, batch_size=[1])
            return MLPModel(obs, {"actor": ["policy"]}, "actor", 1,
                            hidden_dims=list(state["hidden_dims"]), activation="elu",
                            obs_normalization=True,
                            distribution_cfg={"class_name": CategoricalDistribution,
                                              "num_categories": k})

        with torch.device("meta"):  # shapes only, no memory: checked before the real one
            shapes = {name: tuple(t.shape) for name, t in build().state_dict().items()}
        weights = state["actor"]
        for name, shape in shapes.items():
            w = weights.get(name)
            if not isinstance(w, torch.Tensor) or tuple(w.shape) != shape:
                got = (f"shape {list(w.shape)}" if isinstance(w, torch.Tensor)
                       else "nothing" if w is None else type(w).__name__)
                raise ValueError(f"{p}: actor.{name}: expected a tensor of shape "
                                 f"{list(shape)} (obs_dim {d}, hidden_dims "
                                 f"{list(state['hidden_dims'])}, {k} orders), got {got}")
        extra = sorted(set(weights) - set(shapes))
        if extra:
            raise ValueError(f"{p}: actor: unknown tensor(s) {', '.join(map(str, extra[:3]))}")
        actor = build()
        actor.load_state_dict(weights)
        sup = cls(actor, d, k, state.get("decision_interval", 1))
        sup.observation = state.get("observation")
        return sup

    def reset(self) -> None:
        """Supervisor protocol: a new episode (the decision count starts again)."""
        self._step, self._held = 0, None

    def reset_worlds(self, worlds: np.ndarray | None) -> None:
        """The batched protocol (:mod:`hmrcs_marl.agents.base`): ``None`` starts the decision
        count again; the count is shared by the worlds, so a world's own reset keeps it."""
        if worlds is None:
            self.reset()

    def act_worlds(self, observations: np.ndarray, infos: Any = None) -> np.ndarray:
        """The batched protocol: :meth:`act_batch` (the infos are not read)."""
        return self.act_batch(observations)

    def act_batch(self, obs: np.ndarray) -> np.ndarray:
        """Orders ``[W, R]`` for observations ``[W, R, D]`` (held between decisions)."""
        decide = self._held is None or self._step % self.decision_interval == 0
        self._step += 1
        if decide or self._held.shape != np.shape(obs)[:2]:
            self._held = self._decide(obs)
        return self._held.copy()

    def _decide(self, obs: np.ndarray) -> np.ndarray:
        x = torch.as_tensor(np.asarray(obs, dtype=np.float32))
        W, R, D = x.shape
        with torch.inference_mode():
            out = self.actor(TensorDict({"policy": x.reshape(W * R, D)}, batch_size=[W * R]))
        return out.reshape(W, R).long().numpy()

    def act(self, observations: dict[str, Any], infos: Any = None) -> dict[str, int]:
        names = sorted(observations, key=lambda a: int(str(a).rpartition("_")[2]))
        obs = np.stack([observations[a] for a in names])[None]
        orders = self.act_batch(obs)[0]
        return {a: int(o) for a, o in zip(names, orders)}
