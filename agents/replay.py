"""Prioritized experience replay (proportional, sum tree), one buffer per agent, batched.

Schaul et al. 2016: transition i is sampled with probability ``P(i) = p_i^α / Σ_k p_k^α`` and
weighted by ``w_i = (N · P(i))^(−β) / max_j w_j`` (β annealed to 1). New transitions get the
largest priority seen so far. K agents' buffers live in one set of arrays ``[K, capacity, ...]``
and one sum tree ``[K, 2 · capacity]``.

The per-step work is compiled (numba), over every agent's whole batch in one call: storing
transitions (and setting their leaves), re-summing the tree above changed leaves, descending
from the root to the leaf that holds each prefix-sum position and gathering the sampled rows.
In numpy each level of the tree costs a few array operations over the batch, ~14 levels deep
for Table 1's capacity, and each buffer a fancy-indexing call — most of a CPU step's replay
time for one agent. The compiled code does the same float64 additions, divisions and
comparisons and numpy's casts, so the buffers, the tree and the samples are the same bit for
bit; the powers (``p^α``, ``(N P)^−β``) stay numpy's.
"""

from __future__ import annotations

import numba
import numpy as np

__all__ = ["PrioritizedReplay"]

_jit = numba.njit(cache=True, nogil=True)


@_jit
def _resum(tree: np.ndarray, slots: np.ndarray, leaves: int) -> None:
    """Re-sum every node of ``tree [K, 2L]`` above the leaves ``slots [K, n]`` from its two
    children (``tree[i] = tree[2i] + tree[2i+1]``), or, when that is more node updates than
    the tree has nodes, the whole tree level by level — the same sums."""
    k, n = slots.shape
    depth = 0
    while (1 << depth) < leaves:
        depth += 1
    if n * depth > leaves:
        for a in range(k):
            lo = leaves
            while lo > 1:
                for i in range(lo // 2, lo):
                    tree[a, i] = tree[a, 2 * i] + tree[a, 2 * i + 1]
                lo //= 2
        return
    for a in range(k):
        for j in range(n):
            node = (slots[a, j] + leaves) // 2
            while node >= 1:
                tree[a, node] = tree[a, 2 * node] + tree[a, 2 * node + 1]
                node //= 2


@_jit
def _store(obs_buf: np.ndarray, next_buf: np.ndarray, action_buf: np.ndarray,
           reward_buf: np.ndarray, done_buf: np.ndarray, valid_buf: np.ndarray,
           obs: np.ndarray, next_obs: np.ndarray, action: np.ndarray, reward: np.ndarray,
           done: np.ndarray, valid: np.ndarray, write_valid: bool, cursor: int,
           tree: np.ndarray, leaves: int, priority: float) -> None:
    """Write ``[K, n]`` transitions (already in the buffers' dtypes) at slots ``cursor,
    cursor + 1, …`` (mod capacity), each with leaf priority ``priority``, and re-sum the tree
    above them; ``valid`` only where ``write_valid``."""
    k, n = action.shape
    capacity = action_buf.shape[1]
    slots = np.empty((k, n), dtype=np.int64)
    for a in range(k):
        for j in range(n):
            s = (cursor + j) % capacity
            slots[a, j] = s
            obs_buf[a, s, :] = obs[a, j, :]
            next_buf[a, s, :] = next_obs[a, j, :]
            action_buf[a, s] = action[a, j]
            reward_buf[a, s] = reward[a, j]
            done_buf[a, s] = done[a, j]
            if write_valid:
                valid_buf[a, s] = valid[a, j]
            tree[a, s + leaves] = priority
    _resum(tree, slots, leaves)


@_jit
def _set_leaves(tree: np.ndarray, slots: np.ndarray, priority: np.ndarray, leaves: int) -> None:
    """``tree [K, 2L]``: leaves ``slots [K, n]`` (in order: a repeated slot keeps its last
    value) set to ``priority [K, n]``, then every node above them re-summed from its two
    children (``tree[i] = tree[2i] + tree[2i+1]``). A node's last re-sum comes after every
    changed leaf below it is set, so each node ends as the sum of its final children. Many
    changed leaves (more node updates than the tree has nodes): the whole tree re-summed, level
    by level — the same sums."""
    k, n = slots.shape
    for a in range(k):
        for j in range(n):
            tree[a, slots[a, j] + leaves] = priority[a, j]
    _resum(tree, slots, leaves)


@_jit
def _sample_rows(tree: np.ndarray, u: np.ndarray, leaves: int, size: int, obs: np.ndarray,
                 action: np.ndarray, reward: np.ndarray, next_obs: np.ndarray,
                 done: np.ndarray):
    """The stratified sample of uniform draws ``u [K, n]``: positions ``(j + u) / n`` of each
    agent's total priority, their leaf slots (:func:`_find_leaves`), those leaves' priorities
    and the rows of the five buffers at them."""
    k, n = u.shape
    mass = np.empty((k, n))
    for a in range(k):
        for j in range(n):
            mass[a, j] = (j + u[a, j]) / n * tree[a, 1]
    slots = _find_leaves(tree, mass, leaves, size)
    priority = np.empty((k, n))
    out_obs = np.empty((k, n, obs.shape[2]), dtype=obs.dtype)
    out_next = np.empty((k, n, obs.shape[2]), dtype=obs.dtype)
    out_action = np.empty((k, n), dtype=action.dtype)
    out_reward = np.empty((k, n), dtype=reward.dtype)
    out_done = np.empty((k, n), dtype=done.dtype)
    for a in range(k):
        for j in range(n):
            s = slots[a, j]
            priority[a, j] = tree[a, s + leaves]
            out_obs[a, j, :] = obs[a, s, :]
            out_next[a, j, :] = next_obs[a, s, :]
            out_action[a, j] = action[a, s]
            out_reward[a, j] = reward[a, s]
            out_done[a, j] = done[a, s]
    return slots, priority, (out_obs, out_action, out_reward, out_next, out_done)


@_jit
def _find_leaves(tree: np.ndarray, mass: np.ndarray, leaves: int, size: int) -> np.ndarray:
    """Leaf slots ``[K, n]`` holding the prefix-sum positions ``mass [K, n]`` (each walks down
    from the root: right, less the left child's sum, where the position is past that sum)."""
    k, n = mass.shape
    out = np.empty((k, n), dtype=np.int64)
    for a in range(k):
        for j in range(n):
            m = mass[a, j]
            node = 1
            while node < leaves:
                left = 2 * node
                if m > tree[a, left]:
                    m = m - tree[a, left]
                    node = left + 1
                else:
                    node = left
            out[a, j] = min(node - leaves, size - 1)
    return out


class PrioritizedReplay:
    """K independent proportional prioritized replay buffers.

    Args:
        num_agents: K.
        capacity: N_D transitions per agent (Table 1: 5000); rounded up to a power of two
            internally for the tree, but never more than ``capacity`` transitions are kept.
        obs_dim: observation size.
        alpha: priority exponent α.
        eps: added to |TD error| so no transition has zero priority.
    """

    def __init__(self, num_agents: int, capacity: int, obs_dim: int, alpha: float = 0.6,
                 eps: float = 1e-6):
        if capacity < 1:
            raise ValueError(f"PrioritizedReplay: capacity must be >= 1, got {capacity}")
        self.k, self.capacity, self.alpha, self.eps = num_agents, capacity, alpha, eps
        self.leaves = 1 << max(0, (capacity - 1).bit_length())  # power of two ≥ capacity
        self.tree = np.zeros((num_agents, 2 * self.leaves))  # [K, 2L]; leaves at [L, 2L)
        self.obs = np.zeros((num_agents, capacity, obs_dim), dtype=np.float32)
        self.next_obs = np.zeros((num_agents, capacity, obs_dim), dtype=np.float32)
        self.action = np.zeros((num_agents, capacity), dtype=np.int64)
        self.reward = np.zeros((num_agents, capacity), dtype=np.float32)
        self.done = np.zeros((num_agents, capacity), dtype=np.float32)
        #: 1 where a transition counts in the loss, 0 where it does not (e.g. a step the
        #: operator drove: the agent's order was ignored); see :meth:`valid_of`
        self.valid = np.ones((num_agents, capacity), dtype=np.float32)
        self.has_invalid = False  # any 0 stored so far (else the learner skips the mask)
        self.size = 0
        self.cursor = 0
        self.max_priority = 1.0
        self._row_offset = np.arange(num_agents)[:, None] * capacity  # [K, 1] flat rows

    def __len__(self) -> int:
        return self.size

    # ------------------------------------------------------------------ api
    def add(self, obs: np.ndarray, action: np.ndarray, reward: np.ndarray,
            next_obs: np.ndarray, done: np.ndarray, valid: np.ndarray | None = None) -> None:
        """Add one transition per agent (``obs [K, D]``, ``action [K]``, …) or n per agent
        (``obs [K, n, D]``, ``action [K, n]``, …). ``valid`` (same shape as ``action``;
        default all true): false for a transition that must not count in the loss."""
        obs = np.asarray(obs)
        if obs.ndim == 2:
            obs, next_obs = obs[:, None], np.asarray(next_obs)[:, None]
            action, reward, done = (np.asarray(x)[:, None] for x in (action, reward, done))
            if valid is not None:
                valid = np.asarray(valid)[:, None]
        n = obs.shape[1]
        if n > self.capacity:
            raise ValueError(f"PrioritizedReplay: {n} transitions exceed capacity {self.capacity}")
        k, d = self.k, self.obs.shape[2]

        def cast(x: np.ndarray, buffer: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
            # numpy's cast and broadcast, as assigning into the buffer would do
            x = np.asarray(x, dtype=buffer.dtype)
            return x if x.shape == shape else np.broadcast_to(x, shape)

        write_valid = valid is not None or self.has_invalid
        if valid is not None:
            self.has_invalid = self.has_invalid or not np.all(valid)
        _store(self.obs, self.next_obs, self.action, self.reward, self.done, self.valid,
               cast(obs, self.obs, (k, n, d)), cast(next_obs, self.obs, (k, n, d)),
               cast(action, self.action, (k, n)), cast(reward, self.reward, (k, n)),
               cast(done, self.done, (k, n)),
               cast(1.0 if valid is None else valid, self.valid, (k, n)), write_valid,
               self.cursor, self.tree, self.leaves, float(self.max_priority ** self.alpha))
        self.cursor = int((self.cursor + n) % self.capacity)
        self.size = min(self.size + n, self.capacity)

    def sample(self, batch_size: int, beta: float, rng: np.random.Generator):
        """Stratified proportional sample of ``batch_size`` per agent.

        Returns ``(slots [K, n], weights [K, n], batch)`` with ``batch`` the arrays
        ``obs [K, n, D], action [K, n], reward, next_obs, done``.
        """
        if self.size == 0:
            raise RuntimeError("PrioritizedReplay: sample() from an empty buffer")
        slots, priority, batch = _sample_rows(self.tree, rng.random((self.k, batch_size)),
                                              self.leaves, self.size, self.obs, self.action,
                                              self.reward, self.next_obs, self.done)
        prob = priority / self.tree[:, 1:2]  # P(i)
        weights = (self.size * prob) ** (-beta)
        weights /= weights.max(axis=1, keepdims=True)
        return slots, weights.astype(np.float32), batch

    def valid_of(self, slots: np.ndarray) -> np.ndarray:
        """``[K, n]`` float32: 1 where the sampled transitions count in the loss, else 0."""
        return self.valid.reshape(-1)[slots + self._row_offset]

    def update_priorities(self, slots: np.ndarray, td_error: np.ndarray) -> None:
        """New priorities ``|δ| + eps`` for sampled slots ``[K, n]``."""
        p = np.abs(td_error) + self.eps
        self.max_priority = max(self.max_priority, float(p.max()))
        _set_leaves(self.tree, np.ascontiguousarray(slots, dtype=np.int64),
                    np.ascontiguousarray(p ** self.alpha, dtype=np.float64), self.leaves)

    def probabilities(self) -> np.ndarray:
        """``[K, size]`` the current sampling probabilities (for tests and diagnostics)."""
        leaves = self.tree[:, self.leaves:self.leaves + self.size]
        return leaves / leaves.sum(axis=1, keepdims=True)
