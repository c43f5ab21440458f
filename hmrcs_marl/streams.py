"""Per-world random streams.

Each world draws from its own ``np.random.Generator`` (spawned from one root
``np.random.SeedSequence``), in blocks, so world i's stream never depends on how many worlds
there are, while every step reads all worlds at once without a Python loop (the refill loop runs
once per block).
"""

from __future__ import annotations

import numpy as np

__all__ = ["WorldStreams"]


class WorldStreams:
    """Per-world random variates drawn in blocks, so world i's stream never depends on how many
    worlds there are, while each step reads all worlds at once.

    Each draw gives ``(normal [W, R, n], uniform [W, R, u])``.
    """

    def __init__(self, num_worlds: int, robots: int, n_normal: int, n_uniform: int,
                 block: int = 200):
        self.block, self.n_normal = block, n_normal
        self.rngs: list[np.random.Generator | None] = [None] * num_worlds
        self.buf = np.zeros((num_worlds, block, robots, n_normal + n_uniform))
        self.cursor = np.full(num_worlds, block)

    def reset(self, worlds: np.ndarray, rngs: list[np.random.Generator]) -> None:
        for w, g in zip(worlds, rngs):
            self.rngs[w] = g
            self.cursor[w] = self.block

    def next(self) -> tuple[np.ndarray, np.ndarray]:
        n = self.n_normal
        for w in np.flatnonzero(self.cursor >= self.block):  # refill once per block
            g, shape = self.rngs[w], self.buf.shape[1:3]
            self.buf[w, ..., :n] = g.standard_normal((*shape, n))
            self.buf[w, ..., n:] = g.random((*shape, self.buf.shape[-1] - n))
            self.cursor[w] = 0
        out = self.buf[np.arange(len(self.cursor)), self.cursor]
        self.cursor += 1
        return out[..., :n], out[..., n:]
