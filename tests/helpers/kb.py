"""A synthetic knowledge-base memory, ``memory(i)`` (an intervention of robot ``i % 3``), and
:data:`MEMORY_SRC`, its source, which the tests' child processes run to build the same one."""

from __future__ import annotations

import textwrap

# A synthetic intervention (the child processes build the same one).
MEMORY_SRC = textwrap.dedent("""
    import numpy as np
    from hmrcs_marl.agents.knowledge_base.store import Memory

    def memory(i, n=40):
        t = np.arange(n + 5) * 0.05
        gamma = np.stack([0.6 * t, 0.1 * np.sin(t + i), np.full_like(t, 0.6),
                          0.1 * np.cos(t + i), np.full_like(t, 0.01)], axis=-1)
        control = gamma[5:, 2:4].copy()
        return Memory(robot=f"robot_{i % 3}", scenario="paper_sim", episode=i, time_s=10.0 + i,
                      onset_to_takeover_s=2.5, duration_s=n * 0.05, dt=0.05,
                      handback="trap_cleared", origin=np.array([7.8, 7.7]),
                      heading=np.array([0.857, 0.514]),
                      key_obstacles=np.array([[0.08, -1.8], [1.63, 0.77 + 0.01 * i]]),
                      key_error=np.array([0.9, -0.53]), key_potential=0.01, gamma=gamma,
                      control=control, reference_position=gamma[5:, :2].copy(),
                      reference_velocity=control.copy(), path=gamma[:, :2].copy(),
                      envelope_obstacles=np.array([[0.08, -1.8], [1.63, 0.77]]),
                      max_tracking_error=4.2)
""")
_ns: dict = {}
exec(MEMORY_SRC, _ns)  # noqa: S102 - our own source, shared with the child processes
memory = _ns["memory"]
