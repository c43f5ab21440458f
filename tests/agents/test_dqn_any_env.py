"""Our DQN outside our env: exported, acting on arrays, sized for gymnasium vector envs, trained
by :func:`hmrcs_marl.agents.learn` on gymnasium and PettingZoo envs — and solving CartPole."""

import dataclasses

import gymnasium as gym
import numpy as np
import pytest
import torch

from hmrcs_marl.agents import DQNAgents, DQNConfig, learn
from hmrcs_marl.envs import hmrcs_v0
from hmrcs_marl.envs.vector import HMRCSVectorEnv
from hmrcs_marl.eval.bench.dqn import CARTPOLE_DQN

SMALL = DQNConfig(hidden_dims=(16, 16), learning_starts=32, batch_size=16, buffer_capacity=512)


def test_act_takes_arrays_of_a_gymnasium_env():
    agents = DQNAgents(4, 2, 1, SMALL)
    one = agents.act(np.zeros(4, np.float32))
    assert isinstance(one, int) and one in (0, 1)
    many = agents.act(np.zeros((5, 4), np.float32))  # a gymnasium vector env's [N, D]
    assert many.shape == (5,)
    three = DQNAgents(4, 2, 3, SMALL)
    assert three.act(np.zeros((3, 4))).shape == (3,)
    assert three.act(np.zeros((2, 3, 4))).shape == (2, 3)
    with pytest.raises(ValueError, match=r"shape \(5, 4\) does not fit 3 agent"):
        three.act(np.zeros((5, 4)))


def test_for_env_tells_a_gymnasium_vector_env_from_ours():
    vec = gym.vector.SyncVectorEnv([lambda: gym.make("CartPole-v1")] * 2)
    assert DQNAgents.for_env(vec, SMALL).num_agents == 1
    assert DQNAgents.for_env(HMRCSVectorEnv(2), SMALL).num_agents == 3
    assert DQNAgents.for_env(gym.make("CartPole-v1"), SMALL).num_agents == 1


def test_dict_actions_map_names_through_the_env_agents():
    from mpe2 import simple_spread_v4

    env = simple_spread_v4.parallel_env(N=2, continuous_actions=False)
    agents = DQNAgents.for_env(env, SMALL)
    obs, _ = env.reset(seed=0)
    actions = agents.act(obs)
    assert set(actions) == set(env.agents)
    with pytest.raises(ValueError, match="unknown agent 'other'"):
        agents.act({"other": next(iter(obs.values()))})
    with pytest.raises(ValueError, match="agent 'pilot': expected a name ending in _<index>"):
        DQNAgents(18, 5, 2, SMALL).act({"pilot": np.zeros(18)})


def test_learn_on_a_vector_env_never_stores_the_reset_step():
    """gymnasium resets a finished copy on the next step: that (last obs → first obs) pair
    is not a transition. Every stored CartPole transition moves the cart a little."""
    vec = gym.vector.SyncVectorEnv([lambda: gym.make("CartPole-v1")] * 3)
    agents = learn(vec, 300, dataclasses.replace(SMALL, buffer_capacity=2048), seed=1)
    n = len(agents.replay)
    assert 800 <= n < 900  # 3 per step, less one per finished episode
    r = agents.replay
    step = np.abs(r.next_obs[0, :n] - r.obs[0, :n]).max(axis=1)
    assert step.max() < 0.5  # a reset would jump (position, angle drawn anew)
    assert r.done[0, :n].sum() >= 1  # terminations are stored, with done = 1


def test_learn_on_our_parallel_env_and_same_seed_same_weights():
    def run():
        env = hmrcs_v0.parallel_env(max_cycles=40)
        return learn(env, 60, SMALL, seed=3)

    a, b = run(), run()
    assert len(a.replay) == 60 and a.stats.grad_steps == 60 - SMALL.learning_starts + 1
    for k in a.params:
        assert torch.equal(a.params[k], b.params[k])


def test_learn_rejects_a_bad_step_count():
    with pytest.raises(ValueError, match="total_steps: expected a non-negative integer"):
        learn(gym.make("CartPole-v1"), -1)


def _greedy_mean(agents: DQNAgents, seeds) -> float:
    agents.explore = False
    returns = []
    for s in seeds:
        env = gym.make("CartPole-v1")
        obs, _ = env.reset(seed=s)
        total, done = 0.0, False
        while not done:
            obs, r, terminated, truncated, _ = env.step(agents.act(obs))
            total, done = total + r, terminated or truncated
        returns.append(total)
    agents.explore = True
    return float(np.mean(returns))


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 2])
def test_dqn_solves_cartpole_within_a_step_budget(seed):
    """Greedy mean return >= 195 over 20 held-out episodes within 10 000 steps (checked
    every 1000), with bench dqn's hyperparameters."""
    solved_at = []

    def check(step, agents, loss):
        if (step + 1) % 1000 == 0 and _greedy_mean(agents, range(1000, 1020)) >= 195:
            solved_at.append(step + 1)
            return True
        return None

    learn(gym.make("CartPole-v1"), 10_000, DQNConfig(**CARTPOLE_DQN), seed=seed,
          callback=check)
    assert solved_at, "not solved within 10 000 steps"
