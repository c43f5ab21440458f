"""The situation a robot is in — the frame its data vector Γ (eq 16) is expressed in, and its
key — and the index that matches it against the stored memories.

:func:`situation_frame` and :func:`to_frame` / :func:`from_frame` give the frame every memory
is stored in (Γ = (P_x, P_y, V_x, V_y, U) and the controls); :func:`situation_key` the
obstacles that make a situation's key; :class:`MemoryIndex` the stored memories as arrays, and
:meth:`MemoryIndex.match` the memory whose key is nearest a robot's. The agent
(:class:`~hmrcs_marl.agents.knowledge_base.agent.KnowledgeBaseAgent`) recognises, memorizes
and reloads with them; its config
(:class:`~hmrcs_marl.agents.knowledge_base.agent.KnowledgeBaseConfig`) holds the tolerances.

Situation frame
    Origin at the robot's estimated position, x-axis along the desired motion direction ρ̇_md
    (or towards ρ_md when the motion task stands still). A memory's frame is fixed where the
    human took the robot over (after its distress onset: in the paper's traps the robot has
    stopped there and asked for help); a reload's frame where the match is made. Everything
    stored is expressed in it, so the same geometry met at another place or heading is the
    same memory.

The situation key
    The key is the set of obstacles the robot detects within sensor range *in its way* —
    within d_safe + ``corridor_margin`` (1.8 m) of the motion task's path (the line through
    ρ_md along the desired motion direction: what the robot is trying to follow, wherever
    the trap has pushed it), from ``behind`` (0.5 m) behind the robot on — in the situation
    frame, and the potential value U (eq 10). It is invariant to translating and rotating the
    whole scene. The distance between two keys is ::

        D = max( H(shape) / shape_tolerance, ‖Δcentroid‖ / offset_tolerance,
                 |ΔU| / potential_tolerance )

    with H(shape) the Hausdorff distance between the two obstacle sets, each centred on its
    centroid (the trap's shape: tight, 0.25 m), Δcentroid where the trap lies relative to the
    robot (loose, 0.8 m: two robots rarely stop at the same spot before a trap), ∞ when the
    sets' sizes differ; keys without obstacles never match. A memory matches when ``D ≤ 1``
    *and* the LSTM's confidence on it — ``1 − RMSE / RMS`` of its predicted controls over the
    stored sequence — is at least ``min_confidence``. A single obstacle, three obstacles
    instead of two, or a gap widened by more than ``2 · shape_tolerance`` (3 m → more than
    3.5 m; at 3.6 m = 2 d_safe it is passable) therefore never reloads a two-obstacle trap.
    The tracking error is deliberately not in the key: it grows while a robot waits for its
    human, so a key holding it would make the reload wait as long as the human did (it is
    stored, and bounds the reload's envelope). Obstacles behind
    the robot, or farther than d_safe from its path (the path passes them safely), are left
    out for the same reason the paper's second trap is "the same situation": what blocks the
    robot lies on its way ahead. (In paper_experiment the first trap has o1 and o5 2 m beside
    robot_1's path, its second trap nothing there: by this rule both are the pair across the
    path.)
"""

from __future__ import annotations

import math
from typing import Protocol

import numpy as np

from hmrcs_marl.agents.knowledge_base.store import Memory
from hmrcs_marl.human_models.base import Situation
from hmrcs_marl.human_models.composed import motion_direction

__all__ = ["situation_frame", "situation_key", "to_frame", "from_frame", "MatchTolerances",
           "MemoryIndex"]


class MatchTolerances(Protocol):
    """What a key match reads of its config (a
    :class:`~hmrcs_marl.agents.knowledge_base.agent.KnowledgeBaseConfig`)."""

    @property
    def shape_tolerance(self) -> float: ...

    @property
    def offset_tolerance(self) -> float: ...

    @property
    def potential_tolerance(self) -> float: ...

    @property
    def min_confidence(self) -> float: ...


# ---------------------------------------------------------------------- the situation frame
def situation_frame(s: Situation) -> np.ndarray:
    """Unit x-axis ``[W, R, 2]`` of every robot's situation frame: the desired motion
    direction (the world's x-axis where there is none)."""
    d = motion_direction(s)
    return np.where((d == 0.0).all(-1, keepdims=True), np.array([1.0, 0.0]), d)


def situation_key(s: Situation, heading: np.ndarray, behind: float, half_width: float
                  ) -> tuple[np.ndarray, np.ndarray]:
    """The key's obstacles in the frames with x-axis ``heading`` ``[W, R, 2]`` and origin at
    each robot: ``(positions [W, R, O, 2], in_key [W, R, O])`` — in the key are the obstacles
    the robot detects within sensor range in its way: within ``half_width`` of the motion
    task's path (the line through ρ_md along the frame's x-axis), from ``behind`` metres
    behind the robot on."""
    rel = s.obstacle_positions[None, None] - s.position[:, :, None, :]  # [W, R, O, 2]
    obstacles = to_frame(rel, heading[:, :, None, :])
    path_y = to_frame(s.desired_position - s.position, heading)[..., 1]  # [W, R]
    in_way = ((obstacles[..., 0] >= -behind)
              & (np.abs(obstacles[..., 1] - path_y[..., None]) <= half_width))
    return obstacles, s.obstacle_visible & in_way


def to_frame(vec: np.ndarray, heading: np.ndarray) -> np.ndarray:
    """World vectors ``[..., 2]`` into the frame with x-axis ``heading`` ``[..., 2]``."""
    hx, hy = heading[..., 0], heading[..., 1]
    return np.stack([vec[..., 0] * hx + vec[..., 1] * hy,
                     -vec[..., 0] * hy + vec[..., 1] * hx], axis=-1)


def from_frame(vec: np.ndarray, heading: np.ndarray) -> np.ndarray:
    """Frame vectors ``[..., 2]`` back into the world frame."""
    hx, hy = heading[..., 0], heading[..., 1]
    return np.stack([vec[..., 0] * hx - vec[..., 1] * hy,
                     vec[..., 0] * hy + vec[..., 1] * hx], axis=-1)


# ---------------------------------------------------------------------- the memory index
class MemoryIndex:
    """The stored memories as padded arrays, for vectorized matching and envelope checks."""

    def __init__(self, memories: list[Memory]):
        self.memories = list(memories)
        self.ids = np.array([m.id if m.id is not None else -1 for m in self.memories],
                            dtype=np.int64)
        self.count = np.array([len(m.key_obstacles) for m in self.memories], dtype=np.int64)
        self.key_potential = np.array([m.key_potential for m in self.memories], dtype=float)
        self.confidence = np.array([m.confidence for m in self.memories], dtype=float)
        self.situation = np.array([m.situation for m in self.memories], dtype=np.int64)
        #: row of each stored fingerprint (the same intervention is one memory)
        self.row_of = {m.fingerprint: i for i, m in enumerate(self.memories) if m.fingerprint}
        # a reload starts at the distress onset, where the human started deciding: its time
        # bound counts the human's decision wait and take-over, in steps
        self.onset_steps = np.array([m.steps + m.onset_to_takeover_s / m.dt
                                     for m in self.memories], dtype=float)
        self.max_error = np.array([m.max_tracking_error for m in self.memories], dtype=float)
        self.max_speed = np.array([np.sqrt((m.control ** 2).sum(-1)).max(initial=0.0)
                                   for m in self.memories], dtype=float)
        self.path = self._pad([m.path for m in self.memories])  # [N, P, 2] NaN padded
        self.envelope = self._pad([m.envelope_obstacles for m in self.memories])  # [N, E, 2]
        # obstacle sets grouped by size k, memories on the last axis (so the reductions of a
        # match run over short leading axes, vectorized along the memories): rows [N_k],
        # each set's centroid [2, N_k], the set about its centroid [2, k, N_k] (the trap's
        # shape), the key potential [N_k]
        self.by_count: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = {}
        self.centroid = np.zeros((len(self.memories), 2))  # [N, 2] of each key's obstacles
        for k in np.unique(self.count[self.count > 0]):  # keys without obstacles never match
            rows = np.flatnonzero(self.count == k)
            pts = np.array([self.memories[i].key_obstacles for i in rows]).reshape(-1, k, 2)
            centre = pts.mean(axis=1)  # [N_k, 2]
            self.centroid[rows] = centre
            shape = np.ascontiguousarray((pts - centre[:, None, :]).transpose(2, 1, 0))
            self.by_count[int(k)] = (rows, np.ascontiguousarray(centre.T), shape,
                                     self.key_potential[rows])

    @staticmethod
    def _pad(arrays: list[np.ndarray]) -> np.ndarray:
        n = max((len(a) for a in arrays), default=0)
        out = np.full((len(arrays), max(n, 1), 2), np.nan)
        for i, a in enumerate(arrays):
            out[i, :len(a)] = a
        return out

    def __len__(self) -> int:
        return len(self.memories)

    def distances(self, obstacles: np.ndarray, potential: float, config: MatchTolerances,
                  rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Key distance D of one query (``obstacles [k, 2]`` in its frame, ``potential``) to
        the memories ``rows`` (positions within the group of memories with k obstacles).
        Returns ``(index rows [n], D [n])``."""
        group, centre, shapes, potentials = self.by_count[len(obstacles)]
        centroid = obstacles.mean(axis=0)
        q = (obstacles - centroid).T  # [2, k] the query's shape
        m = shapes[:, :, rows]  # [2, k, n]
        # squared distances query point i → memory point j: [k, k, n]
        dx = q[0][:, None, None] - m[0][None]
        dy = q[1][:, None, None] - m[1][None]
        d2 = dx * dx + dy * dy
        shape = np.sqrt(np.maximum(d2.min(axis=1).max(axis=0), d2.min(axis=0).max(axis=0)))
        ox, oy = centroid[0] - centre[0, rows], centroid[1] - centre[1, rows]  # [n]
        where = np.sqrt(ox * ox + oy * oy)
        return group[rows], np.maximum(
            np.maximum(shape / config.shape_tolerance, where / config.offset_tolerance),
            np.abs(potentials[rows] - potential) / config.potential_tolerance)

    def offset(self, row: int, obstacles: np.ndarray) -> np.ndarray:
        """Centroid of ``obstacles`` minus that of memory ``row``'s key (frame, m)."""
        return obstacles.mean(axis=0) - self.centroid[row]

    def match(self, obstacles: np.ndarray, potential: float, config: MatchTolerances,
              need_confidence: bool = True) -> tuple[int, float, float]:
        """Best memory for one key: ``(row or −1, distance D, confidence)``; when nothing
        matches, D/confidence of the nearest candidate (NaN if no memory has as many
        obstacles). ``need_confidence=False``: the key alone decides (D ≤ 1), the LSTM's
        confidence is not asked for (the situation a new memory belongs to).

        The centroid and potential parts of D are cheap: the shapes are compared only for
        the memories within tolerance on those (a match must be); when there is none, the
        nearest by those parts is reported."""
        k = len(obstacles)
        if k == 0 or k not in self.by_count:
            return -1, math.nan, math.nan
        _, centre, _, potentials = self.by_count[k]
        cx, cy = obstacles.mean(axis=0)
        ox, oy = cx - centre[0], cy - centre[1]  # [N_k]
        du = potentials - potential
        cheap = np.maximum((ox * ox + oy * oy) * (1.0 / config.offset_tolerance ** 2),
                           du * du * (1.0 / config.potential_tolerance ** 2))
        near = np.flatnonzero(cheap <= 1.0)  # D² ≤ 1 on these parts
        rows, D = self.distances(obstacles, potential, config, near)
        conf = np.nan_to_num(self.confidence[rows], nan=-1.0)
        ok = (D <= 1.0) & ((conf >= config.min_confidence) | (not need_confidence))
        if ok.any():
            i = int(np.flatnonzero(ok)[np.argmin(D[ok])])
            return int(rows[i]), float(D[i]), float(self.confidence[rows[i]])
        if rows.size == 0:  # report the memory nearest by centroid and potential
            rows, D = self.distances(obstacles, potential, config, np.array([np.argmin(cheap)]))
        i = int(np.argmin(D))
        return -1, float(D[i]), float(self.confidence[rows[i]])

