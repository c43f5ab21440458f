"""Prioritized experience replay (proportional, sum tree), one buffer per agent, batched.

Schaul et al. 2016: transition i is sampled with probability ``P(i) = p_i^α / Σ_k p_k^α`` and
weighted by ``w_i = (N · P(i))^(−β) / max_j w_j`` (β annealed to 1). New transitions get the
largest priority seen so far. K agents' buffers live in one set of arrays ``[K, capacity, ...]``
and one sum tree ``[K, 2 · capacity]``.

The tree's walks are compiled (numba): setting leaves and re-summing the nodes above them, and
descending from the root to the leaf that holds a prefix-sum position, over every agent's whole
batch in one call. In numpy each level of the tree costs a few array operations over the
batch, ~14 levels deep for Table 1's capacity — most of a CPU step's replay time for one agent.
The compiled walks do the same float64 additions and comparisons, so the tree and the sampled
slots are the same bit for bit; the powers (``p^α``, ``(N P)^−β``) stay numpy's.
"""

from __future__ import annotations

import numba
import numpy as np

__all__ = ["PrioritizedReplay"]

_jit = numba.njit(cache=True, nogil=True)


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
        agents = np.arange(num_agents)[:, None]  # [K, 1]
        # flat (1-D) indexing is much cheaper than [K, n] fancy indexing of a 2-D array
        self._flat_tree = self.tree.reshape(-1)  # a view
        self._tree_offset = agents * (2 * self.leaves)  # [K, 1]
        self._row_offset = agents * capacity  # [K, 1]

    def __len__(self) -> int:
        return self.size

    # ------------------------------------------------------------------ tree
    def _set(self, slots: np.ndarray, priority: np.ndarray) -> None:
        """Set leaf priorities ``[K, n]`` (already raised to α) and refresh the sums above."""
        _set_leaves(self.tree, np.ascontiguousarray(slots, dtype=np.int64),
                    np.ascontiguousarray(priority, dtype=np.float64), self.leaves)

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
        slots = (self.cursor + np.arange(n)) % self.capacity  # [n]
        self.obs[:, slots], self.next_obs[:, slots] = obs, next_obs
        self.action[:, slots], self.reward[:, slots], self.done[:, slots] = action, reward, done
        if valid is None:
            if self.has_invalid:
                self.valid[:, slots] = 1.0
        else:
            self.valid[:, slots] = valid
            self.has_invalid = self.has_invalid or not np.all(valid)
        self._set(np.broadcast_to(slots, (self.k, n)),
                  np.full((self.k, n), self.max_priority ** self.alpha))
        self.cursor = int((self.cursor + n) % self.capacity)
        self.size = min(self.size + n, self.capacity)

    def sample(self, batch_size: int, beta: float, rng: np.random.Generator):
        """Stratified proportional sample of ``batch_size`` per agent.

        Returns ``(slots [K, n], weights [K, n], batch)`` with ``batch`` the arrays
        ``obs [K, n, D], action [K, n], reward, next_obs, done``.
        """
        if self.size == 0:
            raise RuntimeError("PrioritizedReplay: sample() from an empty buffer")
        total = self.tree[:, 1:2]  # [K, 1]
        edges = (np.arange(batch_size) + rng.random((self.k, batch_size))) / batch_size
        slots = _find_leaves(self.tree, edges * total, self.leaves, self.size)
        prob = self._flat_tree[slots + self.leaves + self._tree_offset] / total  # P(i)
        weights = (self.size * prob) ** (-beta)
        weights /= weights.max(axis=1, keepdims=True)
        rows = slots + self._row_offset  # [K, n] into the [K · capacity] flattened buffers
        k, cap = self.k, self.capacity
        batch = (self.obs.reshape(k * cap, -1)[rows], self.action.reshape(-1)[rows],
                 self.reward.reshape(-1)[rows], self.next_obs.reshape(k * cap, -1)[rows],
                 self.done.reshape(-1)[rows])
        return slots, weights.astype(np.float32), batch

    def valid_of(self, slots: np.ndarray) -> np.ndarray:
        """``[K, n]`` float32: 1 where the sampled transitions count in the loss, else 0."""
        return self.valid.reshape(-1)[slots + self._row_offset]

    def update_priorities(self, slots: np.ndarray, td_error: np.ndarray) -> None:
        """New priorities ``|δ| + eps`` for sampled slots ``[K, n]``."""
        p = np.abs(td_error) + self.eps
        self.max_priority = max(self.max_priority, float(p.max()))
        self._set(slots, p ** self.alpha)

    def probabilities(self) -> np.ndarray:
        """``[K, size]`` the current sampling probabilities (for tests and diagnostics)."""
        leaves = self.tree[:, self.leaves:self.leaves + self.size]
        return leaves / leaves.sum(axis=1, keepdims=True)
