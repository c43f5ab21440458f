"""The knowledge base (paper sec 3.1, 3.3.2, eq 11-16): memorize human interventions, reload them.

:class:`KnowledgeBaseAgent` wraps any human model and implements the same operator protocol
(:mod:`hmrcs_marl.human_models.base`), so the env does not change::

    from hmrcs_marl.agents.knowledge_base.agent import KnowledgeBaseAgent
    from hmrcs_marl.human_models import make_human
    human = KnowledgeBaseAgent(make_human("ddm"), store="kb.sqlite")
    env = hmrcs_v0.parallel_env(scenario="paper_sim", human=human)

(``hmrcs eval --kb kb.sqlite`` does the same.) Per robot, every step:

Recognise
    Every step a robot is in distress and nobody drives it, from its distress onset on, the
    knowledge base takes the robot's situation frame and key
    (:mod:`~hmrcs_marl.agents.knowledge_base.situation`, whose docstring says what the key
    holds and why) and looks for the stored memory nearest it
    (:meth:`MemoryIndex.match <hmrcs_marl.agents.knowledge_base.situation.MemoryIndex.match>`):
    a memory matches when the key distance is ``D ≤ 1`` and the LSTM's confidence on it is at
    least ``min_confidence``.

Memorize
    While the wrapped human drives (HT), the data vector Γ = (P_x, P_y, V_x, V_y, U) (eq 16) is
    kept every step in the situation frame, with the l_s − 1 samples before the take-over as
    context, together with the human's control velocity ``v_h = ρ̇_hd + Λ_h (ρ_hd − p̂)``
    (eq 22) in the same frame. At hand-back the intervention is labelled with its *situation*
    ("the knowledge base needs to label processing history data according to different
    situations", sec 3.3.2): that of the nearest stored memory whose key matches it (D ≤ 1),
    or a new one. It is written to the store (one transaction), and that situation's LSTM
    (:mod:`~hmrcs_marl.agents.knowledge_base.lstm`; one per situation, new ones from seeded
    initial weights) is fine-tuned on the situation's memories (200 epochs), its loss per
    epoch kept (the paper's Fig. 11). One LSTM per situation keeps what it learned of one trap
    from being pulled towards another (with one LSTM for all, a robot's replay of its own trap
    drifted towards the gaps other robots had passed, and came too close to an obstacle).
    Memorizing is idempotent (:meth:`KnowledgeBaseAgent.remember`): the same intervention of
    the same episode — a rerun after a crash — is the stored memory, not a second one, and is
    trained on only if its LSTM never was (the crashed run's training did not finish).

Reload (KT)
    When a robot in distress matches, the knowledge base answers at once (MEMORY, no waiting for
    the human). The reload's frame is the robot's, moved by Δcentroid so that the trap lies
    where it lay in the memory (the robot then starts where it is relative to the trap). Each
    step the LSTM, fed the robot's last l_s actual samples in the situation frame,
    gives the control (clipped to the memory's largest speed), driven as the memory task's
    reference (ρ_kd = p̂, ρ̇_kd = control). The reload keeps the motion task's pace: along
    the path its control is no faster than the motion task's own CLIK velocity
    ρ̇_md + Λ_m (ρ_md − p̂) (eq 18), and never backwards. (The human aims at ρ_md, which the
    LSTM does not see: a memory recorded after the human's decision wait starts with a
    catch-up at the human's speed, and replayed from the onset, with no lag to make up, it
    would run ahead of the motion task, out of the formation, and at hand-back the motion
    task would pull the robot back into the trap.) A reload replays its memory's situation's
    LSTM. It hands back on the human's condition (the trap — the obstacles visible at the
    match — is behind the robot and beyond the activation radius,
    :class:`~hmrcs_marl.human_models.TrapClearedHandBack`). It aborts and forwards the robot
    to the human — a *failed reload*, counted, then normally an HT — when the robot leaves the
    memory's envelope: an obstacle the memory never saw comes within the obstacle task's
    activation radius, not behind the robot (one farther off cannot act on the robot yet, one
    it has passed does not block the way), the robot strays more
    than ``path_tolerance`` from the memorized path, the tracking error exceeds the memory's
    largest by ``error_margin``, an obstacle comes closer than the collision distance plus
    ``collision_margin``, or the reload lasts longer than ``duration_factor`` × the stored
    decision wait and duration (a reload starts at the onset, where the human started to
    decide). After a failed reload the robot is not reloaded again before the human has
    handed it back or it has been out of distress for ``retry_after`` seconds.

The wrapped human keeps running every step (its random streams stay aligned) but does not see
the robots the knowledge base drives. ``infos`` carry ``kb_match_distance``,
``kb_confidence`` (of the nearest memory at the last look-up; NaN if none), ``kb_memory`` (id of
the memory replayed, −1) and ``failed_reload`` (this step); :meth:`episode_events` lists the
episode's matches, reloads, failures and memorizations (``hmrcs eval --json`` reports them).

One store is shared by all worlds of a vector env: a memory made in one world is used in the
others from the next step on.
"""

from __future__ import annotations

import dataclasses
import io
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from hmrcs_marl import __version__
from hmrcs_marl.agents.knowledge_base.lstm import (
    NumpyBiLSTM,
    PeepholeBiLSTM,
    single_thread,
    train_lstm,
)
from hmrcs_marl.agents.knowledge_base.situation import (
    MemoryIndex,
    from_frame,
    situation_frame,
    situation_key,
    to_frame,
)
from hmrcs_marl.agents.knowledge_base.store import (
    KnowledgeBaseError,
    KnowledgeBaseStore,
    Memory,
    fingerprint,
)
from hmrcs_marl.human_models.base import (
    HUMAN,
    MEMORY,
    HumanOperator,
    OperatorCommand,
    Situation,
    initial_info,
    with_world_resets,
)
from hmrcs_marl.human_models.composed import TrapClearedHandBack
from hmrcs_marl.validation import documented, from_mapping, is_int, is_number

__all__ = ["KnowledgeBaseConfig", "KnowledgeBaseAgent"]

LSTM_STATE_FORMAT = "hmrcs-kb-lstm"


@dataclass(frozen=True)
class KnowledgeBaseConfig:
    """Every knowledge-base parameter; the LSTM's defaults are the paper's Table 1."""

    window: int = documented(6, "Table 1: sequence input of the LSTM, l_s = 6 samples of Γ.")
    hidden_units: int = documented(100,
        "Table 1: hidden units of the bidirectional LSTM, h_b = 100 (per direction).")
    learning_rate: float = documented(1e-3, "Table 1: LSTM learning rate Ω = 0.001 (Adam).")
    drop_period: int = documented(125, "Table 1: learning-rate drop period T_dp = 125 epochs.")
    drop_factor: float = documented(0.2, "Table 1: learning-rate drop factor F_dr = 0.2.")
    epochs: int = documented(200,
        "Sec 4.3.2 / Fig. 11: 200 training epochs after each human intervention.")
    batch_size: int = documented(128, "Minibatch size (windows).")
    max_training_windows: int = documented(20_000,
        "Cap on windows per training run: the newest memory's all, the rest sampled.")
    behind: float = documented(0.5,
        "Key: obstacles more than this far behind the robot do not count (m).")
    corridor_margin: float = documented(0.0,
        "Key: only obstacles within d_safe + this of the motion task's path count (m, ≥ 0).")
    shape_tolerance: float = documented(0.25,
        "Key match: largest Hausdorff distance between the obstacle sets, each centred on its "
        "centroid — the trap's shape (m).")
    offset_tolerance: float = documented(0.8,
        "Key match: largest distance between the two sets' centroids — where the trap lies "
        "relative to the robot (m).")
    obstacle_tolerance: float = documented(0.4,
        "Envelope: an obstacle farther than this from every obstacle the memory saw is new (m).")
    potential_tolerance: float = documented(0.02,
        "Key match: largest difference of the potential values (eq 10 units).")
    min_confidence: float = documented(0.6,
        "Key match: smallest LSTM confidence on the memory (1 − RMSE / RMS control).")
    path_tolerance: float = documented(1.0,
        "Envelope: largest distance from the memorized path (m).")
    error_margin: float = documented(1.0,
        "Envelope: allowed tracking error above the memory's largest (m).")
    collision_margin: float = documented(0.2,
        "Envelope: abort when an obstacle is closer than the collision distance + this (m).")
    duration_factor: float = documented(1.5,
        "Envelope: abort a reload lasting longer than this × the stored decision wait + "
        "duration.")
    retry_after: float = documented(5.0,
        "After a failed reload: seconds out of distress before the robot may be reloaded again "
        "(or the human's hand-back).")
    path_spacing: float = documented(0.1,
        "Memorized path (envelope) points are kept at least this far apart (m).")

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if not is_number(v) or not math.isfinite(v):
                raise ValueError(f"KnowledgeBaseConfig: {f.name} must be a finite number, "
                                 f"got {v!r}")
            if isinstance(f.default, int) and not is_int(v):
                raise ValueError(f"KnowledgeBaseConfig: {f.name} must be an integer, got {v!r}")
            if f.name in ("min_confidence", "corridor_margin"):
                if v < 0:
                    raise ValueError(f"KnowledgeBaseConfig: {f.name} must be >= 0, got {v!r}")
            elif v <= 0:
                raise ValueError(f"KnowledgeBaseConfig: {f.name} must be > 0, got {v!r}")
        if self.window < 2:
            raise ValueError("KnowledgeBaseConfig: window must be >= 2")
        if not 0 <= self.min_confidence <= 1:
            raise ValueError("KnowledgeBaseConfig: min_confidence must be in [0, 1]")

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> KnowledgeBaseConfig:
        """Build from a dict, rejecting unknown keys (names them)."""
        return from_mapping(cls, data)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def _seed_key(seq: Any) -> str:
    """A world's seed identity, for the fingerprint of the interventions it records."""
    if isinstance(seq, np.random.SeedSequence):
        return f"{seq.entropy}/{list(seq.spawn_key)}/{seq.pool_size}"
    return repr(seq)


def _windows(memory: Memory, window: int) -> tuple[np.ndarray, np.ndarray]:
    """Training pairs of one memory: ``Γ[j : j + l_s] → control[j]``."""
    n = memory.steps
    idx = np.arange(n)[:, None] + np.arange(window)[None, :]  # [n, l_s]
    return memory.gamma[idx], memory.control


# ---------------------------------------------------------------------- the agent
class KnowledgeBaseAgent:
    """A knowledge base wrapped around a human model (see the module docstring).

    Args:
        human: the wrapped human model (any operator).
        store: the knowledge-base file (created if missing), an open
            :class:`~hmrcs_marl.agents.knowledge_base.store.KnowledgeBaseStore`, or None for a
            knowledge base kept in memory only.
        config: :class:`KnowledgeBaseConfig` (or a dict of its fields).
        seed: seeds the LSTM's initial weights and its minibatch order.
        learn: memorize new interventions and train (False: only reload what is stored).
    """

    def __init__(self, human: HumanOperator, store: str | Path | KnowledgeBaseStore | None = None,
                 config: KnowledgeBaseConfig | dict | None = None, seed: int = 0,
                 learn: bool = True):
        if not isinstance(human, HumanOperator):
            raise TypeError(f"KnowledgeBaseAgent: {type(human).__name__} does not implement "
                            "the operator protocol")
        if isinstance(config, dict):
            config = KnowledgeBaseConfig.from_dict(config)
        self.config = config or KnowledgeBaseConfig()
        # a model with only the documented reset/step gets per-world resets (one copy per
        # world in a vector env): the knowledge base resets worlds one by one on auto-reset
        self.human = with_world_resets(human)
        self.name = f"kb+{getattr(human, 'name', type(human).__name__)}"
        self.seed = int(seed)
        self.learn = learn
        if isinstance(store, KnowledgeBaseStore):
            self.store, self._owns_store = store, False
        else:
            self.store = KnowledgeBaseStore(":memory:" if store is None else store)
            self._owns_store = True
        # one LSTM per situation (its numpy copy for control() built on first use)
        self.models: dict[int, PeepholeBiLSTM] = {}
        self._numpy_lstms: dict[int, NumpyBiLSTM] = {}
        self.training_runs = 0
        for situation, (blob, _) in self.store.load_lstms().items():
            self._load_lstm_state(situation, blob)
        self.index = MemoryIndex(self.store.memories())
        self.events: list[dict[str, Any]] = []
        self.episode = -1

    # ------------------------------------------------------------------ LSTM state
    def _generator(self, run: int, situation: int = 0) -> torch.Generator:
        entropy = [self.seed, run] if situation == 0 else [self.seed, run, situation]
        seed = int(np.random.SeedSequence(entropy).generate_state(1, np.uint64)[0])
        return torch.Generator().manual_seed(seed)

    def model(self, situation: int) -> PeepholeBiLSTM:
        """The LSTM of one situation (new, with seeded initial weights, if untrained)."""
        if situation not in self.models:
            model = PeepholeBiLSTM(self.config.hidden_units,
                                   generator=self._generator(0, situation))
            self.models[situation] = model.eval()
        return self.models[situation]

    def _lstm_state(self, situation: int, optimizer_state: dict | None) -> bytes:
        buf = io.BytesIO()
        torch.save({"format": LSTM_STATE_FORMAT, "package_version": __version__,
                    "config": self.config.to_dict(), "runs": self.training_runs,
                    "situation": situation, "model": self.model(situation).state_dict(),
                    "optimizer": optimizer_state}, buf)
        return buf.getvalue()

    def _load_lstm_state(self, situation: int, blob: bytes) -> None:
        path = f"{self.store.path}: lstm.state of situation {situation}"
        try:
            state = torch.load(io.BytesIO(blob), map_location="cpu", weights_only=True)
        except Exception as err:  # noqa: BLE001 - a corrupt blob
            raise KnowledgeBaseError(f"{path}: not a stored LSTM ({err})") from None
        if not isinstance(state, dict) or state.get("format") != LSTM_STATE_FORMAT:
            raise KnowledgeBaseError(f"{path}: expected format {LSTM_STATE_FORMAT!r}")
        hidden = state.get("config", {}).get("hidden_units")
        if hidden != self.config.hidden_units:
            raise KnowledgeBaseError(f"{path}: the stored LSTM has {hidden} hidden units, this "
                                     f"config {self.config.hidden_units}")
        self._numpy_lstms.pop(situation, None)
        try:
            self.model(situation).load_state_dict(state["model"])
        except (RuntimeError, KeyError) as err:
            raise KnowledgeBaseError(f"{path}: weights do not fit: {err}") from None
        self.training_runs = max(self.training_runs, int(state.get("runs", 0)))

    # ------------------------------------------------------------------ training
    def train(self, situation: int) -> list[float]:
        """Fine-tune one situation's LSTM on its memories (the newest in full, the others
        sampled up to ``max_training_windows``), store it with its loss curve and the
        memories' confidences (one transaction). Returns the loss per epoch."""
        cfg = self.config
        rows = np.flatnonzero(self.index.situation == situation)
        mems = [self.index.memories[i] for i in rows]
        if not mems:
            raise ValueError(f"KnowledgeBaseAgent.train: no memories of situation {situation}")
        pairs = [_windows(m, cfg.window) for m in mems]
        newest_x, newest_y = pairs[-1]
        rest_x = [p[0] for p in pairs[:-1]]
        rest_y = [p[1] for p in pairs[:-1]]
        x, y = newest_x, newest_y
        if rest_x:
            rx, ry = np.concatenate(rest_x), np.concatenate(rest_y)
            room = max(cfg.max_training_windows - len(x), 0)
            if len(rx) > room:
                rng = np.random.default_rng(np.random.SeedSequence([self.seed, len(mems)]))
                keep = np.sort(rng.choice(len(rx), room, replace=False))
                rx, ry = rx[keep], ry[keep]
            x, y = np.concatenate([rx, x]), np.concatenate([ry, y])
        self.training_runs += 1
        gen = self._generator(self.training_runs)
        xt = torch.as_tensor(x, dtype=torch.float32)
        yt = torch.as_tensor(y, dtype=torch.float32)
        optimizer_state: dict = {}
        self._numpy_lstms.pop(situation, None)
        model = self.model(situation)
        losses, rates = train_lstm(model, xt, yt, gen, epochs=cfg.epochs,
                                   learning_rate=cfg.learning_rate,
                                   drop_period=cfg.drop_period, drop_factor=cfg.drop_factor,
                                   batch_size=cfg.batch_size, optimizer_state=optimizer_state)
        confidences = {}
        for m, (mx, my) in zip(mems, pairs):
            m.confidence = self.confidence_on(model, mx, my)
            confidences[m.id] = m.confidence
        self.store.save_lstm(situation, self._lstm_state(situation, optimizer_state), len(mems),
                             losses, rates, confidences)
        self.index.confidence[rows] = [m.confidence for m in mems]
        return losses

    @staticmethod
    def confidence_on(model: PeepholeBiLSTM, windows: np.ndarray, targets: np.ndarray
                      ) -> float:
        """``1 − RMSE / RMS(target)`` of an LSTM's controls on a stored sequence, in [0, 1]."""
        with torch.inference_mode(), single_thread():
            pred = model(torch.as_tensor(windows, dtype=torch.float32)).double().numpy()
        rmse = np.sqrt(((pred - targets) ** 2).sum(-1).mean())
        rms = np.sqrt((targets ** 2).sum(-1).mean())
        return float(np.clip(1.0 - rmse / max(rms, 1e-9), 0.0, 1.0))

    def control(self, windows: np.ndarray, situation: int) -> np.ndarray:
        """One situation's LSTM controls ``[n, 2]`` (situation frame) for Γ windows
        ``[n, l_s, 5]`` (:class:`NumpyBiLSTM`, the compiled forward of the same weights: per
        step, torch's dispatch would dominate)."""
        lstm = self._numpy_lstms.get(situation)
        if lstm is None:
            lstm = self._numpy_lstms[situation] = NumpyBiLSTM(
                self.model(situation).numpy_weights())
        return lstm(windows)

    # ------------------------------------------------------------------ protocol
    def reset(self, scenario: Any, num_worlds: int, num_robots: int,
              seeds: list[np.random.SeedSequence]) -> None:
        self.human.reset(scenario, num_worlds, num_robots, seeds)
        self.scenario = scenario
        self.seed_keys = [_seed_key(seq) for seq in seeds]  # each world's episode identity
        self.num_worlds, self.num_robots = num_worlds, num_robots
        self.episode += 1
        self.num_obstacles = O = len(scenario.obstacles)
        self.collision_distance = scenario.safety.robot_radius + scenario.safety.obstacle_radius
        self.human_gain = scenario.gains.human
        self.motion_gain = scenario.gains.motion
        self.corridor = scenario.safety.d_safe + self.config.corridor_margin
        self.activation_radius = scenario.safety.activation_radius
        W, R, L = num_worlds, num_robots, self.config.window
        self.history = np.zeros((W, R, L, 5))  # last l_s raw samples (p̂, v̂, U), world frame
        self.history_filled = np.zeros((W, R), dtype=bool)
        self.prev_distress = np.zeros((W, R), dtype=bool)
        self.onset_time = np.full((W, R), np.nan)
        self.origin = np.zeros((W, R, 2))  # situation frame of the reload / recording
        self.heading = np.tile([1.0, 0.0], (W, R, 1))
        # since onset: path (spaced points, world frame), obstacles seen, largest error
        self.path_cap = 512
        self.path = np.zeros((W, R, self.path_cap, 2))
        self.path_len = np.zeros((W, R), dtype=np.int64)
        self.seen = np.zeros((W, R, O), dtype=bool)
        self.max_error = np.zeros((W, R))
        # reloads in progress; a failed one blocks reloading until the distress ends
        self.reloading = np.zeros((W, R), dtype=bool)
        self.blocked = np.zeros((W, R), dtype=bool)
        self.calm_steps = np.zeros((W, R), dtype=np.int64)  # steps out of distress
        self.reload_row = np.full((W, R), -1, dtype=np.int64)
        self.reload_steps = np.zeros((W, R), dtype=np.int64)
        # fixed at a reload's match: raw sample → Γ map, and its envelope (world frame)
        self.reload_gamma_map = np.zeros((W, R, 5, 5))
        self.reload_gamma_origin = np.zeros((W, R, 5))
        self.reload_path = np.full((W, R, 1, 2), np.inf)
        self.reload_unknown = np.zeros((W, R, O), dtype=bool)
        self.release = TrapClearedHandBack()
        self.release._reset_hand_back(scenario, W, R)
        # human interventions being recorded: (w, r) → dict of lists
        self.human_driving = np.zeros((W, R), dtype=bool)
        self.recordings: dict[tuple[int, int], dict[str, Any]] = {}
        self.match_distance = np.full((W, R), np.nan)
        self.match_confidence = np.full((W, R), np.nan)

    def reset_worlds(self, worlds: np.ndarray, seeds: list[np.random.SeedSequence]) -> None:
        worlds = np.asarray(worlds)
        self.human.reset_worlds(worlds, seeds)
        for w, seq in zip(np.atleast_1d(worlds), seeds):
            self.seed_keys[int(w)] = _seed_key(seq)
        for arr in (self.history_filled, self.prev_distress, self.reloading, self.blocked,
                    self.seen, self.human_driving):
            arr[worlds] = False
        self.onset_time[worlds] = np.nan
        self.path_len[worlds] = 0
        self.max_error[worlds] = 0.0
        self.reload_row[worlds] = -1
        self.reload_steps[worlds] = 0
        self.calm_steps[worlds] = 0
        self.match_distance[worlds] = np.nan
        self.match_confidence[worlds] = np.nan
        self.release._reset_hand_back_worlds(worlds)
        gone = set(int(w) for w in np.atleast_1d(worlds))
        self.recordings = {k: v for k, v in self.recordings.items() if k[0] not in gone}

    def close(self) -> None:
        if self._owns_store:
            self.store.close()

    def episode_events(self, world: int = 0) -> list[dict[str, Any]]:
        """The current episode's events of one world (matches, reloads, failures, memories)."""
        return [e for e in self.events if e["episode"] == self.episode and e["world"] == world]

    # ------------------------------------------------------------------ step
    def _frame_samples(self, history: np.ndarray, origin: np.ndarray,
                       heading: np.ndarray) -> np.ndarray:
        """Raw samples ``[..., L, 5]`` → Γ in the situation frame ``[..., L, 5]``."""
        h = heading[..., None, :]
        pos = to_frame(history[..., 0:2] - origin[..., None, :], h)
        vel = to_frame(history[..., 2:4], h)
        return np.concatenate([pos, vel, history[..., 4:5]], axis=-1)

    def _event(self, kind: str, w: int, r: int, t: float, **data: Any) -> None:
        self.events.append({"episode": self.episode, "world": int(w), "robot": f"robot_{r}",
                            "time_s": round(float(t), 10), "event": kind, **data})

    def step(self, s: Situation) -> OperatorCommand:
        """One step of the knowledge base (the module docstring; the paper's Sec. 4.3): keep
        the robots' samples, recognise the situations of those in distress, drive the reloads,
        pass the rest to the wrapped human, memorize what the human does."""
        onset = self._keep_samples(s)
        self._recognise(s, onset)
        ref_pos, ref_vel, failed = self._drive_reloads(s)
        cmd, h_status = self._pass_to_human(s)
        self._memorize_human(s, cmd, h_status)
        return self._answer(cmd, h_status, ref_pos, ref_vel, failed)

    def _keep_samples(self, s: Situation) -> np.ndarray:
        """The bookkeeping of every step: the newest raw sample of Γ (eq 16) into each robot's
        history window and, from each distress onset on, what a memory of it would hold.
        Returns the ``[W, R]`` mask of distress onsets."""
        sample = np.concatenate([s.position, s.velocity, s.potential[..., None]], axis=-1)
        fresh = ~self.history_filled
        if fresh.any():
            self.history[fresh] = sample[fresh][:, None, :]  # first sample fills the window
            self.history_filled[:] = True
        self.history[:, :, :-1] = self.history[:, :, 1:]  # [W, R, L, 5]
        self.history[:, :, -1] = sample
        onset = self._mark_onsets(s)
        self._track_since_onset(s)
        return onset

    def _mark_onsets(self, s: Situation) -> np.ndarray:
        """Distress onsets start the bookkeeping of a possible intervention (its onset time,
        path, obstacles seen and largest error). Returns the ``[W, R]`` onset mask."""
        onset = s.in_distress & ~self.prev_distress & ~s.under_control & s.alive
        self.prev_distress = s.in_distress.copy()
        if onset.any():
            self.onset_time = np.where(onset, s.time[:, None], self.onset_time)
            self.path_len[onset] = 0
            self.seen[onset] = False
            self.max_error[onset] = 0.0
        return onset

    def _track_since_onset(self, s: Situation) -> None:
        """Since the onset, per robot in distress: its path (points at least
        ``path_spacing`` apart), the obstacles it has seen and its largest tracking error
        (the memory's envelope)."""
        tracking = s.in_distress & s.alive
        if not tracking.any():
            return
        w_i, r_i = np.nonzero(tracking)  # [n]
        n_pts = self.path_len[w_i, r_i]
        last = self.path[w_i, r_i, np.maximum(n_pts - 1, 0)]  # [n, 2]
        step_away = np.sqrt(((s.position[w_i, r_i] - last) ** 2).sum(-1))
        add = ((n_pts == 0) | (step_away >= self.config.path_spacing)) & (n_pts < self.path_cap)
        w_a, r_a = w_i[add], r_i[add]
        self.path[w_a, r_a, n_pts[add]] = s.position[w_a, r_a]
        self.path_len[w_a, r_a] += 1
        self.seen[w_i, r_i] |= s.obstacle_visible[w_i, r_i]
        self.max_error[w_i, r_i] = np.maximum(self.max_error[w_i, r_i],
                                              s.decision_information[w_i, r_i])

    def _recognise(self, s: Situation, onset: np.ndarray) -> None:
        """Recognise (the paper's Sec. 4.3): match the situation of every robot in distress
        that nobody drives to the stored memories; the matched ones start their reload."""
        ask = self._robots_to_recognise(s)
        if not ask.any():
            return
        heading = situation_frame(s)  # [W, R, 2]
        started, shift = self._match_memories(s, ask, onset, heading)
        if started.any():
            self._start_reloads(s, started, shift, heading)

    def _robots_to_recognise(self, s: Situation) -> np.ndarray:
        """The ``[W, R]`` mask of robots to look up: in distress, alive, driven by nobody,
        not waiting for a hard reset (a person's job) and not blocked by a failed reload
        (``retry_after`` seconds out of distress, or the human's hand-back, unblock it)."""
        self.calm_steps = np.where(s.in_distress, 0, self.calm_steps + 1)
        self.blocked &= self.calm_steps * s.dt < self.config.retry_after
        ask = (s.in_distress & s.alive & ~self.reloading & ~self.human_driving
               & ~s.under_control & ~self.blocked)
        if s.awaiting_reset is not None:  # a robot waiting for its hard reset: a person's job
            ask &= ~s.awaiting_reset
        return ask

    def _match_memories(self, s: Situation, ask: np.ndarray, onset: np.ndarray,
                        heading: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Each asked robot's situation key against the stored memories (D ≤ 1 and the LSTM's
        confidence at least ``min_confidence``; events: rare). Returns the ``[W, R]`` mask of
        matches and the ``[W, R, 2]`` shift of the trap from the memory's (situation frame)."""
        cfg, W, R = self.config, self.num_worlds, self.num_robots
        # [W, R, O, 2], [W, R, O]
        obstacles, ahead = situation_key(s, heading, cfg.behind, self.corridor)
        started = np.zeros((W, R), dtype=bool)
        shift = np.zeros((W, R, 2))
        for w, r in zip(*np.nonzero(ask)):
            row, dist, conf = self.index.match(obstacles[w, r][ahead[w, r]],
                                               float(s.potential[w, r]), cfg)
            if row >= 0:
                shift[w, r] = self.index.offset(row, obstacles[w, r][ahead[w, r]])
            self.match_distance[w, r], self.match_confidence[w, r] = dist, conf
            if row < 0 and not onset[w, r]:
                continue  # one no_match event per distress onset
            self._event("reload" if row >= 0 else "no_match", w, r, s.time[w],
                        distance=None if math.isnan(dist) else dist,
                        confidence=None if math.isnan(conf) else conf,
                        memory=int(self.index.ids[row]) if row >= 0 else None)
            if row >= 0:
                started[w, r] = True
                self.reload_row[w, r] = row
                self.reload_steps[w, r] = 0
        return started, shift

    def _start_reloads(self, s: Situation, started: np.ndarray, shift: np.ndarray,
                       heading: np.ndarray) -> None:
        """Start the matched reloads (KT): their situation frame is here and now, its origin
        moved by Δcentroid so that the trap sits where it sat in the memory."""
        m = started[..., None]
        self.origin = np.where(m, s.position + from_frame(shift, heading), self.origin)
        self.heading = np.where(m, heading, self.heading)
        self.reloading |= started
        self.release.remember_trap(s, started)
        self._fix_reload_frame(s, started)

    def _drive_reloads(self, s: Situation) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Reload (KT, the paper's Sec. 4.3): hand back the reloads in progress, or abort
        them on leaving their envelope (a failed reload blocks the robot), and give the others
        the memory task's reference. Returns ``ref_pos``, ``ref_vel`` ``[W, R, 2]`` and the
        ``[W, R]`` mask of failed reloads."""
        W, R = self.num_worlds, self.num_robots
        failed = np.zeros((W, R), dtype=bool)
        ref_pos = np.zeros((W, R, 2))
        ref_vel = np.zeros((W, R, 2))
        if self.reloading.any():
            failed = self._reload_control(s, ref_pos, ref_vel)
            self.blocked |= failed
        return ref_pos, ref_vel, failed

    def _pass_to_human(self, s: Situation) -> tuple[OperatorCommand, np.ndarray]:
        """The wrapped human's step, blind to the robots the knowledge base drives (it runs
        every step: its random streams stay aligned). Returns its command and its status,
        0 where the knowledge base drives."""
        human_view = dataclasses.replace(
            s, in_distress=s.in_distress & ~self.reloading,
            under_control=s.under_control & self.human_driving)
        cmd = self.human.step(human_view)
        h_status = np.asarray(cmd.status)
        h_status = np.where(self.reloading, 0, h_status)
        return cmd, h_status

    def _memorize_human(self, s: Situation, cmd: OperatorCommand, h_status: np.ndarray
                        ) -> None:
        """Memorize (the paper's sec 3.3.2) what the human does, when learning, and note who
        the human drives: a hand-back unblocks a robot whose reload failed."""
        if self.learn:
            self._record(s, h_status, np.asarray(cmd.reference_position, dtype=float),
                         np.asarray(cmd.reference_velocity, dtype=float))
        self.blocked &= ~(self.human_driving & (h_status != HUMAN))  # the human handed back
        self.human_driving = h_status == HUMAN

    def _answer(self, cmd: OperatorCommand, h_status: np.ndarray, ref_pos: np.ndarray,
                ref_vel: np.ndarray, failed: np.ndarray) -> OperatorCommand:
        """The step's command: MEMORY and the memory task's reference where the knowledge
        base drives, the human's command elsewhere; its info with the knowledge base's keys."""
        status = np.where(self.reloading, MEMORY, h_status).astype(np.int8)
        m = self.reloading[..., None]
        info = dict(cmd.info)
        info.update({
            "kb_match_distance": self.match_distance.copy(),
            "kb_confidence": self.match_confidence.copy(),
            "kb_memory": np.where(self.reloading, self.index.ids[np.maximum(self.reload_row, 0)]
                                  if len(self.index) else -1, -1),
            "failed_reload": failed,
        })
        return OperatorCommand(
            status=status,
            reference_position=np.where(m, ref_pos, cmd.reference_position),
            reference_velocity=np.where(m, ref_vel, cmd.reference_velocity),
            info=info)

    def initial_info(self) -> dict[str, np.ndarray]:
        """The human's info before the first step and the knowledge base's: no match yet
        (``kb_match_distance``, ``kb_confidence`` NaN), no memory reloaded (``kb_memory``
        −1), no failed reload (the same keys and dtypes as :meth:`step`'s)."""
        W, R = self.num_worlds, self.num_robots
        info = initial_info(self.human)
        info.update({"kb_match_distance": self.match_distance.copy(),
                     "kb_confidence": self.match_confidence.copy(),
                     "kb_memory": np.full((W, R), -1, dtype=np.int64),
                     "failed_reload": np.zeros((W, R), dtype=bool)})
        return info

    def _fix_reload_frame(self, s: Situation, started: np.ndarray) -> None:
        """What the reloads that start need per step, fixed at their match: the map of raw
        samples to Γ in their situation frame, Γ = (sample − origin) · M with
        M = diag(T, T, 1) and T the world → frame rotation; and their envelope in the world
        frame — the memorized path (∞ padded) and which obstacles the memory never saw
        (obstacles are static) — so the per-step checks need no frame change."""
        ix, cfg = self.index, self.config
        rows = self.reload_row[started]
        hx, hy = self.heading[started, 0], self.heading[started, 1]  # [n]
        gamma_map = np.zeros((len(rows), 5, 5))
        gamma_map[:, [0, 2], [0, 2]] = hx[:, None]  # to_frame: (x·h, −x_0 h_y + x_1 h_x)
        gamma_map[:, [1, 3], [1, 3]] = hx[:, None]
        gamma_map[:, [1, 3], [0, 2]] = hy[:, None]
        gamma_map[:, [0, 2], [1, 3]] = -hy[:, None]
        gamma_map[:, 4, 4] = 1.0
        self.reload_gamma_map[started] = gamma_map
        self.reload_gamma_origin[started] = 0.0
        self.reload_gamma_origin[started, :2] = self.origin[started]
        heading, origin = self.heading[started][:, None, :], self.origin[started][:, None, :]
        path = from_frame(ix.path[rows], heading) + origin  # [n, P, 2], NaN padded
        P = path.shape[1]
        if self.reload_path.shape[2] < P:  # the index grew: room for longer paths
            grown = np.full((*self.reload_path.shape[:2], P, 2), np.inf)
            grown[:, :, :self.reload_path.shape[2]] = self.reload_path
            self.reload_path = grown
        self.reload_path[started] = np.inf
        self.reload_path[started, :P] = np.where(np.isnan(path), np.inf, path)
        envelope = from_frame(ix.envelope[rows], heading) + origin  # [n, E, 2], NaN padded
        de = s.obstacle_positions[None, :, None, :] - envelope[:, None, :, :]  # [n, O, E, 2]
        d_known = np.sqrt((de * de).sum(-1))
        nearest_known = np.where(np.isnan(d_known), np.inf, d_known).min(2)  # [n, O]
        self.reload_unknown[started] = nearest_known > cfg.obstacle_tolerance

    def _reload_control(self, s: Situation, ref_pos: np.ndarray, ref_vel: np.ndarray
                        ) -> np.ndarray:
        """One step of the reloads in progress: hand back or abort them
        (:meth:`_reload_checks`), and write the memory task's reference of the others into
        ``ref_pos``/``ref_vel`` ``[W, R, 2]``: ρ_kd = p̂, ρ̇_kd = the control of the memory's
        situation's LSTM, clipped to the memory's largest speed and, along the path, to the
        motion task's pace. Returns the ``[W, R]`` mask of failed reloads."""
        failed = self._reload_checks(s)
        idx = np.nonzero(self.reloading)
        if idx[0].size:
            rows = self.reload_row[idx]
            gamma_map = self.reload_gamma_map[idx]  # [n, 5, 5]
            windows = (self.history[idx] - self.reload_gamma_origin[idx][:, None, :]
                       ) @ gamma_map  # [n, L, 5]: Γ in the situation frame
            situations = self.index.situation[rows]
            if (situations == situations[0]).all():  # the usual case: one situation replayed
                v = self.control(windows, int(situations[0]))  # [n, 2] situation frame
            else:  # one batched forward per situation replayed
                v = np.empty((len(rows), 2))
                for situation in np.unique(situations):
                    of = situations == situation
                    v[of] = self.control(windows[of], int(situation))
            speed = np.sqrt((v * v).sum(-1))
            limit = self.index.max_speed[rows]
            v = v * np.minimum(1.0, limit / np.maximum(speed, 1e-12))[:, None]
            # keep the motion task's pace: along the path no faster than the motion task's
            # own CLIK velocity ρ̇_md + Λ_m (ρ_md − p̂) (eq 18) would drive, never backwards
            h = self.heading[idx]  # [n, 2] the reload frame's x-axis
            e = s.desired_position[idx] - s.position[idx]
            pace = ((s.desired_velocity[idx] + self.motion_gain * e) * h).sum(-1)  # [n]
            v[:, 0] = np.minimum(v[:, 0], np.maximum(pace, 0.0))
            ref_pos[idx] = s.position[idx]
            ref_vel[idx] = (v[:, None, :] @ np.swapaxes(gamma_map[:, :2, :2], 1, 2))[:, 0]
            self.reload_steps[idx] += 1
        return failed

    def _reload_checks(self, s: Situation) -> np.ndarray:
        """Hand back finished reloads; abort (→ the human) those out of their envelope.
        Returns the ``[W, R]`` mask of aborted (failed) reloads."""
        cfg, ix = self.config, self.index
        W, R = self.num_worlds, self.num_robots
        failed = np.zeros((W, R), dtype=bool)
        first = self.reloading & (self.reload_steps == 0)
        # the human's hand-back condition (not on the step the reload starts)
        done = self.release.hand_back(s, self.reloading) & ~first
        idx = np.nonzero(self.reloading & ~done)
        if idx[0].size:
            rows = self.reload_row[idx]
            # strays from the memorized path (world frame, fixed at the match; ∞ padded)
            dp = self.reload_path[idx] - s.position[idx][:, None, :]  # [n, P, 2]
            off_path = (dp * dp).sum(-1).min(1) > cfg.path_tolerance ** 2
            # an obstacle the memory never saw (obstacles are static: decided at the match),
            # near enough to act on the robot, and not behind it
            vis = s.obstacle_visible[idx]  # [n, O]
            acting = s.obstacle_distance[idx] < self.activation_radius
            rel = s.obstacle_positions[None] - s.position[idx][:, None, :]  # [n, O, 2]
            h = self.heading[idx]  # [n, 2] the reload's frame
            ahead = rel[..., 0] * h[:, :1] + rel[..., 1] * h[:, 1:] >= -cfg.behind  # [n, O]
            new_obstacle = (vis & acting & ahead & self.reload_unknown[idx]).any(-1)
            # growing error, a collision about to happen, too long
            error = s.decision_information[idx] > ix.max_error[rows] + cfg.error_margin
            d_obs = np.where(vis, s.obstacle_distance[idx], np.inf).min(-1, initial=np.inf)
            close = d_obs < self.collision_distance + cfg.collision_margin
            too_long = self.reload_steps[idx] > cfg.duration_factor * ix.onset_steps[rows]
            abort = (off_path | new_obstacle | error | close | too_long) & ~first[idx]
            abort |= ~s.alive[idx]
            failed[idx] = abort & s.alive[idx]
            for j in np.flatnonzero(failed[idx]):  # events: rare
                w, r = idx[0][j], idx[1][j]
                why = [n for n, f in (("off_path", off_path), ("new_obstacle", new_obstacle),
                                      ("error", error), ("too_close", close),
                                      ("too_long", too_long)) if f[j]]
                self._event("failed_reload", w, r, s.time[w], reasons=why,
                            memory=int(ix.ids[rows[j]]))
            self.reloading[idx] &= ~abort
        for w, r in zip(*np.nonzero(done)):
            self._event("handed_back", w, r, s.time[w], memory=int(ix.ids[self.reload_row[w, r]]),
                        steps=int(self.reload_steps[w, r]))
        self.reloading &= ~done
        return failed

    def _record(self, s: Situation, h_status: np.ndarray, ref_pos: np.ndarray,
                ref_vel: np.ndarray) -> None:
        """Keep Γ and the control of every human intervention; store it at hand-back (a hard
        reset, where the person holds a robot that collided, is none)."""
        driving = (h_status == HUMAN) & s.alive
        if s.awaiting_reset is not None:
            driving &= ~s.awaiting_reset
        started = driving & ~self.human_driving
        ended = self.human_driving & ~driving
        if not (driving.any() or ended.any()):
            return
        # the human's control velocity v_h = ρ̇_hd + Λ_h (ρ_hd − p̂) (eq 22)
        v_h = ref_vel + self.human_gain * (ref_pos - s.position)
        if started.any():  # the memory's situation frame and key: at the take-over
            heading = situation_frame(s)
            obstacles, in_key = situation_key(s, heading, self.config.behind, self.corridor)
        for w, r in zip(*np.nonzero(started)):
            if np.isnan(self.onset_time[w, r]):  # taken over without an onset seen
                self.onset_time[w, r] = s.time[w]
            self.origin[w, r], self.heading[w, r] = s.position[w, r], heading[w, r]
            context = self._frame_samples(self.history[w, r], self.origin[w, r],
                                          self.heading[w, r])  # [L, 5], ends with Γ now
            self.recordings[(w, r)] = {
                "gamma": list(context), "control": [], "ref_pos": [], "ref_vel": [],
                "time": float(s.time[w]), "key_obstacles": obstacles[w, r][in_key[w, r]],
                "key_error": to_frame(s.desired_position[w, r] - s.position[w, r],
                                      heading[w, r]),
                "key_potential": float(s.potential[w, r])}
        for w, r in zip(*np.nonzero(driving)):
            rec = self.recordings.get((w, r))
            if rec is None:
                continue
            if not started[w, r]:
                rec["gamma"].append(self._frame_samples(
                    self.history[w, r, -1:], self.origin[w, r], self.heading[w, r])[0])
            rec["control"].append(to_frame(v_h[w, r], self.heading[w, r]))
            rec["ref_pos"].append(ref_pos[w, r].copy())
            rec["ref_vel"].append(ref_vel[w, r].copy())
        for w, r in zip(*np.nonzero(ended)):
            rec = self.recordings.pop((w, r), None)
            if rec is not None and s.alive[w, r] and rec["control"]:
                self._memorize(s, w, r, rec)

    def situation_of(self, memory: Memory) -> int:
        """The situation a new memory is an instance of: that of the nearest stored memory
        whose key matches its key (D ≤ 1, whatever the LSTM's confidence), else a new one."""
        row, _, _ = self.index.match(memory.key_obstacles, memory.key_potential, self.config,
                                     need_confidence=False)
        return int(self.index.situation[row]) if row >= 0 else self.store.new_situation()

    def remember(self, memory: Memory) -> list[float]:
        """Store one intervention and train its situation's LSTM on it; returns the loss per
        epoch (empty when nothing was left to learn).

        Idempotent: an intervention already stored (the same
        :func:`~hmrcs_marl.agents.knowledge_base.store.fingerprint`: a rerun of the same
        episode) is not
        stored again. It is trained on only if its LSTM never was — a run killed during that
        training left it stored but untrained. ``memory.id``, ``memory.situation`` and
        ``memory.confidence`` are set to the stored one's."""
        memory.fingerprint = memory.fingerprint or fingerprint(memory)
        row = self.index.row_of.get(memory.fingerprint)
        if row is not None:
            stored = self.index.memories[row]
            memory.id, memory.situation = stored.id, stored.situation
            memory.confidence = float(self.index.confidence[row])
            if not math.isnan(memory.confidence):
                return []  # stored and trained on: nothing to do
            losses = self.train(stored.situation)
            memory.confidence = float(self.index.confidence[row])
            return losses
        memory.situation = self.situation_of(memory)
        self.store.add(memory)  # another process may have stored it: its row is returned
        self.index = MemoryIndex([*self.index.memories, memory])
        return self.train(memory.situation)

    def _memorize(self, s: Situation, w: int, r: int, rec: dict[str, Any]) -> None:
        origin, heading = self.origin[w, r].copy(), self.heading[w, r].copy()
        path_world = self.path[w, r, :max(int(self.path_len[w, r]), 1)]
        seen = self.seen[w, r] | s.obstacle_visible[w, r]
        envelope = to_frame(s.obstacle_positions[seen] - origin, heading)
        memory = Memory(
            robot=f"robot_{r}", scenario=self.scenario.name, episode=self.episode,
            time_s=rec["time"], onset_to_takeover_s=rec["time"] - float(self.onset_time[w, r]),
            duration_s=len(rec["control"]) * s.dt, dt=s.dt, handback="trap_cleared",
            origin=origin, heading=heading, key_obstacles=rec["key_obstacles"],
            key_error=rec["key_error"], key_potential=rec["key_potential"],
            gamma=np.array(rec["gamma"]), control=np.array(rec["control"]),
            reference_position=np.array(rec["ref_pos"]),
            reference_velocity=np.array(rec["ref_vel"]),
            path=to_frame(path_world - origin, heading).reshape(-1, 2),
            envelope_obstacles=envelope.reshape(-1, 2),
            max_tracking_error=float(max(self.max_error[w, r], s.decision_information[w, r])),
        )
        memory.fingerprint = fingerprint(memory, seed=self.seed_keys[w])
        known = memory.fingerprint in self.index.row_of
        losses = self.remember(memory)
        self._event("memorized", w, r, s.time[w], memory=memory.id, steps=memory.steps,
                    situation=memory.situation, final_loss=losses[-1] if losses else None,
                    confidence=memory.confidence, already_stored=known)
