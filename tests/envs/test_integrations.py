"""The trainers people reach for, kept working: SuperSuit's vector wrappers and RLlib's PPO with
one policy per robot through ``ParallelPettingZooEnv`` (a local Ray instance, loopback only)."""

import numpy as np
import pytest
import supersuit as ss

from hmrcs_marl.envs import hmrcs_v0


def _supersuit_vector_env(max_cycles: int, *, black_death: bool = False):
    env = hmrcs_v0.parallel_env(max_cycles=max_cycles)
    if black_death:
        env = ss.black_death_v3(env)
    env = ss.normalize_obs_v0(env, env_min=-1.0, env_max=1.0)  # needs finite bounds
    vec = ss.pettingzoo_env_to_vec_env_v1(env)
    return ss.concat_vec_envs_v1(vec, 2, num_cpus=0, base_class="gymnasium")


def test_supersuit_vector_env_normalizes_steps_and_resets():
    """Two copies of the 3-robot env as 6 gymnasium sub-envs, observations in [-1, 1] (only
    possible with finite bounds), and an automatic reset after the truncation."""
    vec = _supersuit_vector_env(max_cycles=12)
    obs, _ = vec.reset(seed=0)
    assert obs.shape == (6, hmrcs_v0.parallel_env().observation_space("robot_0").shape[0])
    rng = np.random.default_rng(0)
    truncated_at = []
    for t in range(20):
        obs, rewards, terms, truncs, _ = vec.step(rng.integers(0, vec.action_space.n, 6))
        assert obs.dtype == np.float32 and np.isfinite(obs).all()
        assert obs.min() >= -1.0 and obs.max() <= 1.0
        assert rewards.shape == (6,) and not terms.any()
        if truncs.any():
            assert truncs.all()
            truncated_at.append(t + 1)
    assert truncated_at == [12]  # then the copies reset and run on


@pytest.mark.xfail(strict=True, raises=RuntimeError, reason=(
    "SuperSuit <= 3.11.0's black_death_v3 ends an episode only when every agent is terminated "
    "AND truncated, so a max-cycles truncation never ends it and the vector env steps a "
    "finished env (fixed upstream in Farama-Foundation/SuperSuit#265, not yet released; this "
    "test then passes and strict=True asks to drop the mark)"))
def test_supersuit_black_death_ends_an_episode_on_truncation():
    vec = _supersuit_vector_env(max_cycles=5, black_death=True)
    vec.reset(seed=0)
    for _ in range(8):
        obs, _, _, truncs, _ = vec.step(np.zeros(6, dtype=np.int64))
    assert obs.shape[0] == 6


def test_supersuit_black_death_keeps_every_robot_until_the_end():
    """Before the episode's end black_death_v3 passes every robot's observation through."""
    vec = _supersuit_vector_env(max_cycles=5, black_death=True)
    obs, _ = vec.reset(seed=0)
    for _ in range(4):
        obs, *_ = vec.step(np.zeros(6, dtype=np.int64))
        assert obs.shape[0] == 6 and (np.abs(obs).sum(axis=1) > 0).all()  # none zeroed


@pytest.mark.slow
def test_rllib_ppo_one_policy_per_robot_one_iteration():
    """The README's RLlib recipe: PPO, one policy per robot, one training iteration on one
    CPU; the three policies learn from the env's steps."""
    import ray  # the [rllib] extra; `make test` installs it
    from ray.rllib.algorithms.ppo import PPOConfig
    from ray.rllib.core.rl_module.multi_rl_module import MultiRLModuleSpec
    from ray.rllib.core.rl_module.rl_module import RLModuleSpec
    from ray.rllib.env.wrappers.pettingzoo_env import ParallelPettingZooEnv
    from ray.tune.registry import register_env

    register_env("hmrcs_v0", lambda cfg: ParallelPettingZooEnv(
        hmrcs_v0.parallel_env(max_cycles=50)))
    robots = hmrcs_v0.parallel_env().possible_agents
    ray.init(num_cpus=1, include_dashboard=False, _node_ip_address="127.0.0.1",
             log_to_driver=False)
    try:
        config = (PPOConfig().environment("hmrcs_v0")
                  .env_runners(num_env_runners=0)
                  .training(train_batch_size_per_learner=200, minibatch_size=50, num_epochs=1)
                  .multi_agent(policies=set(robots),
                               policy_mapping_fn=lambda agent_id, *args, **kwargs: agent_id)
                  .rl_module(rl_module_spec=MultiRLModuleSpec(
                      rl_module_specs={r: RLModuleSpec() for r in robots}))
                  .debugging(seed=0))
        algo = config.build_algo()
        result = algo.train()
        algo.stop()
    finally:
        ray.shutdown()
    assert result["num_env_steps_sampled_lifetime"] >= 200
    assert set(robots) <= set(result["learners"])  # one learner result per robot's policy
