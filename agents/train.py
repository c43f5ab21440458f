"""Training the RLTS (Algorithm 1) on the batched vector env — the loop in one place.

``hmrcs train --scenario paper_sim --human scripted --out runs/NAME`` runs :func:`train`:
B worlds step together; every robot of every world adds its transition to its own agent's
prioritized replay; one gradient step for all agents per vector step; ε decays per step; the
target network is copied every N_C gradient steps. It writes into ``out``:

* ``checkpoint.pt`` — every ``checkpoint_every`` steps, at the end, and on Ctrl-C (atomic);
* ``best.pt`` — the best of the greedy evaluations on the full scenario (every
  ``eval_every`` steps), by collisions, extra interventions, switches and tracking error;
* ``tb/`` — TensorBoard scalars (TD loss, ε, return, switches, interventions);
* ``td_loss.csv`` — the TD loss of every gradient step, the data of the paper's Fig. 12.
  Training draws no figure (a figure belongs to :mod:`hmrcs_marl.eval.figures`, a layer above):
  ``hmrcs train`` then writes ``td_loss.png`` from it with
  :func:`hmrcs_marl.eval.figures.loss.write_run_td_loss`, so a stale ``td_loss.png`` of an
  earlier run is removed whenever the CSV is written.

``--resume`` continues from ``out/checkpoint.pt`` (weights, normaliser, ε, step counters; the
replay buffer starts empty again). A folder that already holds a checkpoint is refused unless
``resume`` or ``force`` (train again from scratch, replacing the run's files). Every file is
written atomically (temp file in the same folder, then rename).

The ``hmrcs train`` flags are this module's :class:`TrainConfig` and :class:`DQNConfig` fields
(each documented by ``documented(default, "…")``, which is also the flag's help), so a default
lives in one place.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from hmrcs_marl.agents.dqn import DQNAgents, DQNConfig
from hmrcs_marl.agents.fsa import FSASupervisor
from hmrcs_marl.config import Reward
from hmrcs_marl.envs.vector import HMRCSVectorEnv
from hmrcs_marl.fileio import OutputError, atomic_write
from hmrcs_marl.human_models.base import HUMAN
from hmrcs_marl.validation import check_keys, doc, documented, is_int, is_number

__all__ = ["TrainConfig", "train", "run_label"]


@dataclass(frozen=True)
class TrainConfig:
    """How to train; ``dqn`` holds the agent's hyperparameters (Table 1 defaults)."""

    scenario: str = documented("paper_sim",
        "Scenario name or path (evaluation is always on the full scenario).")
    human: str = documented("scripted", "Human model during training.")
    num_worlds: int = documented(16, "Worlds stepped together.", aliases=("--worlds",))
    total_steps: int = documented(30_000,
        "Vector-env steps (each adds num_worlds transitions per agent).", aliases=("--steps",))
    max_cycles: int | None = documented(None,
        "Episode length in steps (None: the scenario's horizon).")
    switch_penalty: float = documented(1.0,
        "reward.switch_penalty during training (an extension; 0 = the paper's reward).")
    intervention_penalty: float = documented(0.0,
        "reward.intervention_penalty during training (an extension; 0 = the paper's reward).")
    safety_penalty: float | None = documented(None,
        "reward.safety_penalty (eq 26) during training only; None = the scenario's (12).")
    collision_penalty: float = documented(0.0,
        "reward.collision_penalty during training (an extension, charged on the step a robot "
        "collides; 0 = the paper's reward).")
    safety_depth_penalty: float = documented(0.0,
        "reward.safety_depth_penalty during training (an extension: per step and per metre "
        "inside d_safe while the supervisor's order drives the robot, so a slight brush costs "
        "little and squeezing through a gap much; 0 = the paper's reward).")
    help_penalty: float = documented(0.0,
        "reward.help_penalty during training (an extension: per step the supervisor's order "
        "requests help, so asking where the robot is not stuck costs; 0 = the paper's reward).")
    tracking_penalty: float = documented(0.0,
        "reward.tracking_penalty during training (an extension: per step and per metre of "
        "tracking error while the supervisor's order drives the robot; eq 25's tanh hardly tells "
        "0.5 m from 1.5 m; 0 = the paper's reward).")
    stagger_starts: bool = documented(False,
        "Cut world w's first episode after (w+1)/B of its length, so that the B worlds run at "
        "spread-out times of the episode afterwards (else they all meet the same obstacle at the "
        "same step and a small replay buffer holds one stretch of the episode only).")
    fsa_guidance: float = documented(0.0,
        "Guided exploration: on a step where an agent explores (probability ε) it takes the FSA "
        "baseline's order with this probability instead of a uniformly random one, so the replay "
        "holds the rule supervisor's way around obstacles as well; 0 = plain ε-greedy (Algorithm "
        "1). Evaluation and the trained policy are greedy in the agents' Q-values only.")
    skip_operator_steps: bool = documented(False,
        "Leave the steps an operator drove (HT/KT: the order was ignored, infos' intervention 2 "
        "or 3) out of the TD loss; off = Algorithm 1, where every step counts.")
    checkpoint_every: int = documented(5_000, "Steps between checkpoints.")
    eval_every: int = documented(5_000,
        "Steps between greedy evaluations on the full scenario (0: never); the best one so far "
        "is kept as ``best.pt``.")
    eval_seeds: tuple[int, ...] = documented((0,), "Seeds of those evaluations.")
    seed: int = documented(0, "Seeds the worlds, the human model and the agents.")
    dqn: DQNConfig = field(default_factory=DQNConfig, metadata=doc("Agent hyperparameters."))

    def __post_init__(self) -> None:
        """Reject values no training run can use, naming the field."""
        def fail(name: str, want: str) -> None:
            raise ValueError(f"TrainConfig: {name}: expected {want}, got "
                             f"{getattr(self, name)!r}")

        def is_num(v: Any) -> bool:
            return is_number(v) and math.isfinite(v)

        for name in ("num_worlds", "total_steps", "checkpoint_every"):
            if not is_int(getattr(self, name)) or getattr(self, name) < 1:
                fail(name, "a positive integer")
        for name in ("eval_every", "seed"):
            if not is_int(getattr(self, name)) or getattr(self, name) < 0:
                fail(name, "a non-negative integer")
        if self.max_cycles is not None and (not is_int(self.max_cycles) or self.max_cycles < 1):
            fail("max_cycles", "a positive integer or None")
        for f in dataclasses.fields(Reward):
            if hasattr(self, f.name):
                v = getattr(self, f.name)
                if not (v is None and f.name == "safety_penalty") and (not is_num(v) or v < 0):
                    fail(f.name, "a finite number >= 0")
        if not is_num(self.fsa_guidance) or not 0 <= self.fsa_guidance <= 1:
            fail("fsa_guidance", "a probability in [0, 1]")
        if (not isinstance(self.eval_seeds, (tuple, list)) or not self.eval_seeds
                or any(not is_int(s) or s < 0 for s in self.eval_seeds)):
            fail("eval_seeds", "a non-empty list of non-negative integers")
        if not isinstance(self.dqn, DQNConfig):
            fail("dqn", "a DQNConfig")

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> TrainConfig:
        """Build from a dict (a run's ``train_config.json``), rejecting unknown keys by name;
        a ``dqn`` table becomes a :class:`DQNConfig`."""
        check_keys(data, sorted(f.name for f in dataclasses.fields(cls)), "TrainConfig")
        data = dict(data)
        if "dqn" in data and isinstance(data["dqn"], dict):
            data["dqn"] = DQNConfig.from_dict(data["dqn"])
        return cls(**data)

    def reward_overrides(self) -> dict[str, float]:
        """The training reward as env overrides: every field named like a ``[reward]`` field
        of the scenario, as ``reward__NAME`` (a ``None`` keeps the scenario's value)."""
        names = {f.name for f in dataclasses.fields(Reward)}
        return {f"reward__{f.name}": getattr(self, f.name) for f in dataclasses.fields(self)
                if f.name in names and getattr(self, f.name) is not None}


def _prepare_run_folder(out: Path, resume: bool, force: bool) -> None:
    """Make the run folder; refuse one that holds a checkpoint unless ``resume`` or ``force``
    (which starts from scratch: the old ``best.pt`` goes, so it cannot pass for this run's)."""
    if out.exists() and not out.is_dir():
        raise OutputError(f"{out}: is a file, expected a run folder")
    ckpt = out / "checkpoint.pt"
    if resume and not ckpt.is_file():
        raise OutputError(f"{out}: no checkpoint.pt to resume from")
    if not resume and ckpt.exists():
        if not force:
            raise OutputError(f"{out}: holds a training run (checkpoint.pt); pass --resume to "
                              "continue it or --force to train again from scratch")
        (out / "best.pt").unlink(missing_ok=True)
    out.mkdir(parents=True, exist_ok=True)


def run_label(config: dict[str, Any]) -> str:
    """``paper_sim, RLTS + scripted, seed 2``: the scenario, the supervisor trained, the human
    and the seed of a training run, from its ``train_config.json`` (or
    ``dataclasses.asdict(TrainConfig)``)."""
    scenario = str(config.get("scenario", "?"))
    if scenario.endswith(".toml"):
        scenario = Path(scenario).stem
    return f"{scenario}, RLTS + {config.get('human', '?')}, seed {config.get('seed', '?')}"


def _save_loss_curve(out: Path, losses: list[float]) -> None:
    """``td_loss.csv`` (``grad_step,td_loss``); the ``td_loss.png`` drawn from an older one
    goes (``hmrcs train`` draws this run's, from eval/, once training returns)."""
    text = io.StringIO()
    w = csv.writer(text)
    w.writerow(["grad_step", "td_loss"])
    w.writerows(enumerate(losses, start=1))
    atomic_write(out / "td_loss.csv", text.getvalue())
    (out / "td_loss.png").unlink(missing_ok=True)


def evaluate_greedy(agents: DQNAgents, cfg: TrainConfig) -> dict[str, float]:
    """Greedy episodes on the full scenario (paper reward, no extensions), one per eval seed,
    all at once; returns mean totals and a selection ``score`` (lower is better)."""
    venv = HMRCSVectorEnv(len(cfg.eval_seeds), scenario=cfg.scenario, human=cfg.human,
                          auto_reset=False)
    obs, infos = venv.reset(seed=list(cfg.eval_seeds))
    explore, agents.explore = agents.explore, False
    try:
        while True:
            obs, _, term, trunc, infos = venv.step(agents.act_batch(obs))
            if (term | trunc).all():
                break
    finally:
        agents.explore = explore
    c = venv.engine.counters
    res = {"switches": float(c.switches.sum(1).mean()),
           "interventions": float(c.interventions.sum(1).mean()),
           "collisions": float(c.collisions.sum(1).mean()),
           "mean_tracking_error": float((c.tracking_error_sum / np.maximum(c.steps, 1)).mean())}
    # collisions first, then extra interventions, then switches and tracking error
    res["score"] = (1000 * res["collisions"] + 50 * max(0.0, res["interventions"] - 2)
                    + res["switches"] + 20 * res["mean_tracking_error"])
    return res


def train(cfg: TrainConfig, out: str | Path, resume: bool = False, progress: bool = True,
          log_every: int = 100, *, force: bool = False) -> DQNAgents:
    """Train RLTS agents (see the module docstring); returns the trained agents.

    Raises:
        OutputError: ``out`` holds a checkpoint and neither ``resume`` nor ``force`` is given;
            ``resume`` without a checkpoint; ``out`` is a file.
    """
    out = Path(out)
    # the env first: a bad scenario or human model fails before the run folder is made
    venv = HMRCSVectorEnv(cfg.num_worlds, scenario=cfg.scenario, human=cfg.human,
                          max_cycles=cfg.max_cycles, **cfg.reward_overrides())
    _prepare_run_folder(out, resume, force)
    atomic_write(out / "train_config.json", json.dumps(
        {**dataclasses.asdict(cfg), "dqn": cfg.dqn.to_dict()}, indent=2, allow_nan=False))
    obs_dim, n_act = venv.single_observation_space.shape[0], venv.single_action_space.n
    ckpt = out / "checkpoint.pt"
    if resume:
        agents = DQNAgents.load(ckpt, obs_dim, n_act, venv.num_robots)
    else:
        agents = DQNAgents(int(obs_dim), int(n_act), venv.num_robots, cfg.dqn, seed=cfg.seed,
                           scenario=venv.scenario.name)
    start = agents.stats.env_steps
    from torch.utils.tensorboard import SummaryWriter  # the rl extra's tensorboard

    writer = SummaryWriter(str(out / "tb"))
    obs, infos = venv.reset(seed=[cfg.seed * 10_007 + start + w for w in range(cfg.num_worlds)])
    fsa = FSASupervisor(venv.scenario) if cfg.fsa_guidance else None
    guide_rng = np.random.default_rng([cfg.seed, start, 0x65A])
    full_length = venv.engine.max_cycles
    if cfg.stagger_starts:  # per-world episode lengths until each world's first reset
        venv.engine.max_cycles = np.array([max(1, (w + 1) * full_length // cfg.num_worlds)
                                           for w in range(cfg.num_worlds)])
    log = _EpisodeLog(cfg.num_worlds)
    bar = tqdm(total=cfg.total_steps, initial=start, disable=not progress, unit="step")
    best = float("inf")
    t0, steps_done = time.perf_counter(), 0
    try:
        for step in range(start, cfg.total_steps):
            # collect: every robot of every world acts
            actions = agents.act_batch(obs)  # [B, K], ε-greedy
            if fsa is not None:  # guided exploration: the FSA's order with probability g·ε
                guided = fsa.act_batch(infos["estimated_position"],
                                       infos["nearest_detected_obstacle"],
                                       infos["decision_information"])
                take = guide_rng.random(actions.shape) < cfg.fsa_guidance * agents.epsilon
                actions = np.where(take, guided, actions)
            next_obs, rewards, terminated, truncated, infos = venv.step(actions)
            final = infos["_final"]
            stored_next = np.where(final[:, None, None], infos.get("final_observation", next_obs),
                                   next_obs)
            # store: transitions of every world for every agent, [K, B, ...]; truncation
            # bootstraps
            driven = infos["intervention"] >= HUMAN if cfg.skip_operator_steps else None
            agents.observe(obs.transpose(1, 0, 2), actions.T, rewards.T,
                           stored_next.transpose(1, 0, 2), terminated.T.astype(np.float32),
                           None if driven is None else ~driven.T)
            # learn: one gradient step for all agents
            agents.decay_epsilon()
            loss = agents.learn()
            log.add(rewards, final, infos)
            if final.any():
                if cfg.stagger_starts:
                    venv.engine.max_cycles[final] = full_length
                if fsa is not None:
                    fsa.reset_worlds(np.flatnonzero(final))
            obs = next_obs
            steps_done += 1
            bar.update(1)
            if step % log_every == 0:
                log.write(writer, bar, agents, loss, step,
                          steps_done / max(time.perf_counter() - t0, 1e-9))
            if (step + 1) % cfg.checkpoint_every == 0:
                agents.save(ckpt)
            # evaluate: greedy, on the full scenario; the best so far is kept as best.pt
            if cfg.eval_every and (step + 1) % cfg.eval_every == 0:
                best = _evaluate_and_keep_best(agents, cfg, out, writer, bar, step, best)
    except KeyboardInterrupt:  # Ctrl-C: keep what was learned
        bar.write(f"interrupted at step {agents.stats.env_steps}: saving {ckpt}")
    finally:
        bar.close()
        agents.save(ckpt)
        _save_loss_curve(out, agents.stats.losses)
        writer.close()
    return agents


class _EpisodeLog:
    """Returns, switches and take-overs of the training episodes that ended, for the progress
    bar and TensorBoard (means over the last 20)."""

    def __init__(self, num_worlds: int):
        self.ep_return = np.zeros(num_worlds)  # [B]
        self.returns: list[float] = []
        self.switches: list[int] = []
        self.interventions: list[int] = []

    def add(self, rewards: np.ndarray, final: np.ndarray, infos: dict[str, Any]) -> None:
        self.ep_return += rewards.sum(axis=1)
        for w in np.flatnonzero(final):
            self.returns.append(float(self.ep_return[w]))
            self.switches.append(int(infos["switches"][w].sum()))
            self.interventions.append(int(infos["interventions"][w].sum()))
            self.ep_return[w] = 0.0

    def write(self, writer: Any, bar: Any, agents: DQNAgents, loss: float | None, step: int,
              steps_per_s: float) -> None:
        ret = float(np.mean(self.returns[-20:])) if self.returns else float("nan")
        sw = float(np.mean(self.switches[-20:])) if self.switches else float("nan")
        bar.set_postfix(steps_s=f"{steps_per_s:.0f}", eps=f"{agents.epsilon.mean():.3f}",
                        ret=f"{ret:.0f}", switches=f"{sw:.0f}")
        writer.add_scalar("train/epsilon", float(agents.epsilon.mean()), step)
        if loss is not None:
            writer.add_scalar("train/td_loss", loss, step)
        if self.returns:
            writer.add_scalar("episode/return", ret, step)
            writer.add_scalar("episode/switches", sw, step)
            writer.add_scalar("episode/interventions", float(np.mean(self.interventions[-20:])),
                              step)


def _evaluate_and_keep_best(agents: DQNAgents, cfg: TrainConfig, out: Path, writer: Any,
                            bar: Any, step: int, best: float) -> float:
    """A greedy evaluation, logged; saves ``best.pt`` when its score beats ``best``. Returns
    the best score so far."""
    res = evaluate_greedy(agents, cfg)
    for key, val in res.items():
        writer.add_scalar(f"eval/{key}", val, step)
    bar.write(f"step {step + 1}: greedy eval " + ", ".join(
        f"{k} {v:.2f}" for k, v in res.items()))
    if res["score"] < best:
        agents.save(out / "best.pt")
        return res["score"]
    return best
