"""Training :class:`~hmrcs_marl.agents.dqn.DQNAgents` on any env — the loop in one place.

:func:`learn` trains independent dueling DQNs (Algorithm 1, the RLTS's learner) on an env that is
not ours: a gymnasium env (one agent), a gymnasium vector env (one agent, N copies of the env
adding N transitions per step) or a PettingZoo parallel env (one agent per
``possible_agents``)::

    import gymnasium as gym
    from hmrcs_marl.agents import DQNConfig, learn

    agents = learn(gym.make("CartPole-v1"), total_steps=20_000, seed=0,
                   config=DQNConfig(epsilon_decay=0.9995, target_update_interval=100))
    agents.explore = False
    action = agents.act(obs)            # an int for a gymnasium observation [D]

Every step: act ε-greedily, step the env, store each agent's transition (a truncation
bootstraps, a termination does not), decay ε, one gradient step for every agent. Our own env
trains with :func:`hmrcs_marl.agents.train.train` (its vector env, run folders, evaluations);
this loop keeps nothing on disk.

gymnasium vector envs reset a finished copy on the step after it ends (``NEXT_STEP``
autoreset, gymnasium's default): that step's transition (last observation → first of the next
episode) is not stored. A PettingZoo step's transitions are stored when every agent acted in
it (an env whose agents leave early stores up to the first one leaving).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from hmrcs_marl.agents.dqn import DQNAgents, DQNConfig
from hmrcs_marl.validation import is_int

__all__ = ["learn"]


def learn(env: Any, total_steps: int, config: DQNConfig | None = None, seed: int = 0,
          agents: DQNAgents | None = None,
          callback: Callable[[int, DQNAgents, float | None], Any] | None = None
          ) -> DQNAgents:
    """Train on ``env`` for ``total_steps`` env steps (vector envs: steps of all copies at
    once); returns the agents (``explore`` still on).

    Args:
        env: a gymnasium ``Env``, a gymnasium ``VectorEnv`` or a PettingZoo ``ParallelEnv``
            with a flat Box observation and a Discrete action.
        total_steps: env steps.
        config: hyperparameters (Table 1 defaults); ignored when ``agents`` is given.
        seed: seeds the agents and the env's first reset (later resets continue its RNG).
        agents: continue training these instead of new ones.
        callback: called after every step as ``callback(step, agents, loss)``; returning
            ``True`` stops the loop.

    Raises:
        ValueError: ``total_steps`` is not a non-negative integer.
        TypeError: the env's spaces do not fit a DQN (:meth:`DQNAgents.for_env`).
    """
    if not is_int(total_steps) or total_steps < 0:
        raise ValueError(f"learn: total_steps: expected a non-negative integer, got "
                         f"{total_steps!r}")
    if agents is None:
        agents = DQNAgents.for_env(env, config, seed=seed)
    if callable(getattr(env, "observation_space", None)):
        step = _PettingZooSteps(env, agents, seed)
    elif hasattr(env, "num_envs"):
        step = _VectorSteps(env, agents, seed)
    else:
        step = _GymSteps(env, agents, seed)
    for t in range(int(total_steps)):
        step()
        agents.decay_epsilon()
        loss = agents.learn()
        if callback is not None and callback(t, agents, loss) is True:
            break
    return agents


class _GymSteps:
    """One agent on a gymnasium env: ``obs [D]``, one transition per step."""

    def __init__(self, env: Any, agents: DQNAgents, seed: int):
        self.env, self.agents = env, agents
        self.obs, _ = env.reset(seed=seed)

    def __call__(self) -> None:
        action = self.agents.act(self.obs)
        nxt, reward, terminated, truncated, _ = self.env.step(action)
        self.agents.observe(np.asarray(self.obs, np.float32)[None], [action], [reward],
                            np.asarray(nxt, np.float32)[None], [float(terminated)])
        self.obs = self.env.reset()[0] if terminated or truncated else nxt


class _VectorSteps:
    """One agent on a gymnasium vector env: ``obs [N, D]``, up to N transitions per step."""

    def __init__(self, env: Any, agents: DQNAgents, seed: int):
        mode = getattr(env, "metadata", {}).get("autoreset_mode")
        if mode is not None and getattr(mode, "name", str(mode)) != "NEXT_STEP":
            raise ValueError(f"learn: gymnasium vector env with autoreset_mode {mode}: "
                             "expected NEXT_STEP (gymnasium's default)")
        self.env, self.agents = env, agents
        self.obs, _ = env.reset(seed=seed)
        self.resetting = np.zeros(env.num_envs, dtype=bool)  # [N] this step only resets

    def __call__(self) -> None:
        actions = self.agents.act(self.obs)  # [N]
        nxt, reward, terminated, truncated, _ = self.env.step(actions)
        keep = ~self.resetting
        if keep.any():
            self.agents.observe(np.asarray(self.obs, np.float32)[keep][None],
                                actions[keep][None], np.asarray(reward)[keep][None],
                                np.asarray(nxt, np.float32)[keep][None],
                                np.asarray(terminated, np.float32)[keep][None])
        self.resetting = np.asarray(terminated) | np.asarray(truncated)
        self.obs = nxt


class _PettingZooSteps:
    """K agents on a PettingZoo parallel env: one transition per agent per step."""

    def __init__(self, env: Any, agents: DQNAgents, seed: int):
        self.env, self.agents = env, agents
        self.names = list(agents.agent_names or env.possible_agents)
        self.obs, _ = env.reset(seed=seed)

    def __call__(self) -> None:
        actions = self.agents.act(self.obs)
        nxt, rewards, terms, truncs, _ = self.env.step(actions)
        names = self.names
        if all(a in actions and a in nxt for a in names):
            self.agents.observe(np.stack([self.obs[a] for a in names]).astype(np.float32),
                                [actions[a] for a in names], [rewards[a] for a in names],
                                np.stack([nxt[a] for a in names]).astype(np.float32),
                                [float(terms[a]) for a in names])
        self.obs = nxt if self.env.agents else self.env.reset()[0]
