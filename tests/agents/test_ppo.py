"""The PPO supervisor through rsl_rl: the categorical distribution in rsl_rl's interface, the
rsl_rl vector env (policy and critic groups, dones, time-outs, the operator-driven flag), the
global state, training with OnPolicyRunner and the supervisor it writes."""

import numpy as np
import pytest
import torch
from rsl_rl.modules.distribution import Distribution
from torch.distributions import Categorical

from hmrcs_marl.agents.ppo import (
    CategoricalDistribution,
    OperatorMaskedPPO,
    PPOConfig,
    PPOSupervisor,
    train_ppo,
)
from hmrcs_marl.envs._state import global_state, state_bounds, state_size
from hmrcs_marl.envs.rsl_rl import RslRlVecEnv
from hmrcs_marl.envs.vector import HMRCSVectorEnv
from hmrcs_marl.fileio import OutputError


def test_categorical_distribution_follows_rsl_rl_and_torch():
    dist = CategoricalDistribution(1, 3)
    assert isinstance(dist, Distribution) and dist.input_dim == 3
    logits = torch.tensor([[2.0, 0.0, -1.0], [0.0, 0.0, 0.0]])
    dist.update(logits)
    ref = Categorical(logits=logits)
    torch.manual_seed(0)
    sample = dist.sample()
    assert sample.shape == (2, 1) and sample.dtype == torch.float32
    assert set(sample.flatten().tolist()) <= {0.0, 1.0, 2.0}
    actions = torch.tensor([[0.0], [2.0]])
    assert torch.allclose(dist.log_prob(actions), ref.log_prob(actions[:, 0].long()))
    assert torch.allclose(dist.entropy, ref.entropy())
    assert dist.deterministic_output(logits).tolist() == [[0.0], [0.0]]
    assert dist.as_deterministic_output_module()(logits).tolist() == [[0.0], [0.0]]
    same = dist.kl_divergence(dist.params, dist.params)
    assert torch.allclose(same, torch.zeros(2))
    dist2 = CategoricalDistribution(1, 3)
    dist2.update(torch.tensor([[0.0, 2.0, -1.0], [0.0, 0.0, 0.0]]))
    kl = dist.kl_divergence(dist.params, dist2.params)
    ref_kl = torch.distributions.kl_divergence(ref, Categorical(
        logits=torch.tensor([[0.0, 2.0, -1.0], [0.0, 0.0, 0.0]])))
    assert torch.allclose(kl, ref_kl) and kl[0] > 0
    with pytest.raises(ValueError, match="num_categories: expected an integer >= 2"):
        CategoricalDistribution(1, 1)


@pytest.mark.parametrize("scenario", ["paper_sim", "paper_experiment"])
def test_global_state_stays_in_its_bounds(scenario):
    venv = HMRCSVectorEnv(4, scenario=scenario, max_cycles=300)
    low, high = state_bounds(venv.scenario, 300)
    assert low.shape == (state_size(venv.scenario),) and np.isfinite(low).all()
    venv.reset(seed=0)
    rng = np.random.default_rng(0)
    unclipped = (np.full_like(low, -np.inf), np.full_like(high, np.inf))
    for _ in range(300):
        venv.step(rng.integers(0, venv.single_action_space.n, (4, 3)))
        raw = global_state(venv.engine, *unclipped)
        assert ((raw >= low) & (raw <= high)).all()  # in bounds without the clip
    state = global_state(venv.engine, low, high)
    assert state.dtype == np.float32 and state.shape == (4, low.size)
    per_robot = (low.size - 1) // 3
    assert np.array_equal(state[:, 1:3], venv.engine.world.position[:, 0].astype(np.float32))
    assert np.array_equal(state[:, 1 + per_robot:3 + per_robot],
                          venv.engine.world.position[:, 1].astype(np.float32))


def test_rsl_rl_env_groups_dones_time_outs_and_the_operator_flag():
    """Order 0 (MT first) for robot_2: it collides at step 675 (paper_sim ends a robot's
    episode on a collision); the worlds are truncated at 1100; with order 1 (OT first) the
    scripted human takes robots 0 and 1 over."""
    env = RslRlVecEnv(2, max_cycles=1100, seed=0)
    obs = env.get_observations()
    d = obs["policy"].shape[1]
    assert obs["policy"].shape == (6, d) and obs["critic"].shape == (6, d + 70)
    assert env.num_envs == 6 and env.num_actions == 1
    driven_rows, events = set(), []
    for t in range(1100):
        obs, rew, dones, extras = env.step(torch.tensor([[1.0], [1.0], [0.0]] * 2))
        driven_rows |= set(np.flatnonzero(extras["operator_driven"].numpy()).tolist())
        if dones.any():
            events.append((t + 1, np.flatnonzero(dones.numpy()).tolist(),
                           np.flatnonzero(extras["time_outs"].numpy()).tolist(),
                           "/episode/return" in extras["log"]))
    assert events[0] == (675, [2, 5], [], False)  # terminated: done, not a time-out
    assert all(e[1:] == ([2, 5], [], False) for e in events[1:-1])  # done until the reset
    assert events[-1] == (1100, [0, 1, 2, 3, 4, 5], [0, 1, 3, 4], True)
    assert (env.episode_length_buf == 0).all()
    assert driven_rows == {0, 1, 3, 4}  # robots 0 and 1 of both worlds (rows w·3 + r)
    with pytest.raises(ValueError, match=r"order indices in \[0, 3\)"):
        env.step(torch.full((6, 1), 7.0))


def test_ppo_config_is_validated_and_rsl_rl_gets_a_copy():
    with pytest.raises(ValueError, match="PPOConfig: iterations: expected a positive integer"):
        PPOConfig(iterations=0)
    with pytest.raises(ValueError, match="unknown rsl_rl PPO key.*clip_parm"):
        PPOConfig(extra={"clip_parm": 0.1})
    with pytest.raises(ValueError, match=r"reward: unknown key\(s\) swich_penalty"):
        PPOConfig(reward={"swich_penalty": 1.0})
    with pytest.raises(ValueError, match=r"reward.help_penalty: expected a number >= 0"):
        PPOConfig(reward={"help_penalty": -1})
    with pytest.raises(ValueError, match="ppo.toml: unknown key.*itarations"):
        PPOConfig.from_dict({"itarations": 3}, source="ppo.toml")
    cfg = PPOConfig(extra={"clip_param": 0.1})
    first = cfg.rsl_rl_config(3)
    first["algorithm"]["learning_rate"] = 1.0  # as rsl_rl does to the dict it gets
    assert cfg.rsl_rl_config(3)["algorithm"]["learning_rate"] == cfg.learning_rate
    assert cfg.rsl_rl_config(3)["algorithm"]["clip_param"] == 0.1


def test_operator_driven_steps_are_left_out_of_the_policy_loss():
    """skip_operator_steps: rsl_rl builds OperatorMaskedPPO from its own config; after a
    rollout the steps an operator drove have a zero advantage, the others are normalised over
    themselves alone (mean 0, std 1), and the critic's returns are rsl_rl's."""
    from rsl_rl.runners import OnPolicyRunner

    cfg = PPOConfig(num_worlds=2, num_steps_per_env=64, decision_interval=10,
                    skip_operator_steps=True)
    env = RslRlVecEnv(cfg.num_worlds, seed=0, decision_interval=cfg.decision_interval)
    torch.manual_seed(0)
    alg = OnPolicyRunner(env, cfg.rsl_rl_config(env.num_orders), log_dir=None).alg
    assert type(alg) is OperatorMaskedPPO
    obs = env.get_observations()
    with torch.inference_mode():
        for _ in range(cfg.num_steps_per_env):
            obs, rewards, dones, extras = env.step(alg.act(obs))
            alg.process_env_step(obs, rewards, dones, extras)
        alg.compute_returns(obs)
    driven, adv = alg._driven, alg.storage.advantages
    assert 0 < int(driven.sum()) < driven.numel()  # the operator drove some steps, not all
    assert (adv[driven] == 0).all()
    kept = adv[~driven]
    assert abs(float(kept.mean())) < 1e-5 and abs(float(kept.std()) - 1) < 1e-4
    raw = alg.storage.returns - alg.storage.values
    assert torch.allclose(kept, (raw[~driven] - raw[~driven].mean()) / raw[~driven].std(),
                          atol=1e-5)
    assert PPOConfig().rsl_rl_config(3)["algorithm"]["class_name"] == "PPO"  # off by default
    with pytest.raises(ValueError, match="skip_operator_steps: expected true or false"):
        PPOConfig(skip_operator_steps=1)


@pytest.mark.slow
def test_train_ppo_writes_a_supervisor_that_acts(tmp_path):
    cfg = PPOConfig(num_worlds=2, iterations=2, num_steps_per_env=16, max_cycles=40)
    torch.manual_seed(123)
    caller_rng = torch.random.get_rng_state()
    path = train_ppo(cfg, tmp_path / "run")
    assert torch.equal(torch.random.get_rng_state(), caller_rng)  # a fork of it was seeded
    again = train_ppo(cfg, tmp_path / "again")
    first, second = (torch.load(p, weights_only=True)["actor"] for p in (path, again))
    assert all(torch.equal(first[k], second[k]) for k in first)  # same seed, same weights
    assert path.is_file() and (tmp_path / "run" / "model_2.pt").is_file()
    assert list((tmp_path / "run").glob("events.out.tfevents.*"))  # TensorBoard
    sup = PPOSupervisor.load(path, obs_dim=RslRlVecEnv(1).get_observations()["policy"].shape[1])
    venv = HMRCSVectorEnv(2, max_cycles=40)
    obs, _ = venv.reset(seed=0)
    orders = sup.act_batch(obs)
    assert orders.shape == (2, 3) and orders.min() >= 0 and orders.max() < 3
    with pytest.raises(OutputError, match="holds a PPO run"):
        train_ppo(cfg, tmp_path / "run")
    with pytest.raises(ValueError, match="obs_dim: the supervisor was made for"):
        PPOSupervisor.load(path, obs_dim=5)


@pytest.mark.slow
def test_cli_train_algo_ppo_then_eval_with_the_supervisor(tmp_path):
    from hmrcs_marl.cli.main import main

    config = tmp_path / "ppo.toml"
    config.write_text("num_worlds = 2\niterations = 2\nnum_steps_per_env = 8\n"
                      "max_cycles = 30\n[reward]\nswitch_penalty = 2.0\n")
    out = tmp_path / "run"
    assert main(["train", "--algo", "ppo", "--config", str(config), "--out", str(out),
                 "--quiet"]) == 0
    assert main(["eval", "--supervisor", f"ppo:{out / 'supervisor.pt'}", "--seeds", "0",
                 "--json"]) == 0
    assert main(["train", "--algo", "ppo", "--config", str(config), "--out", str(out)]) == 2


@pytest.mark.parametrize("argv, message", [
    (["--algo", "ppo", "--steps", "5"], "--total-steps: an RLTS option"),
    (["--algo", "ppo", "--config", "CONFIG"], "unknown key(s) itarations"),
    (["--config", "CONFIG"], "--config: only with --algo ppo"),
])
def test_cli_train_ppo_rejects_what_does_not_apply(tmp_path, capsys, argv, message):
    from hmrcs_marl.cli.main import main

    config = tmp_path / "bad.toml"
    config.write_text("itarations = 2\n")
    argv = [str(config) if a == "CONFIG" else a for a in argv]
    assert main(["train", *argv, "--out", str(tmp_path / "run")]) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "run").exists()


def test_decision_interval_holds_an_order_for_k_steps_and_sums_the_rewards():
    one = RslRlVecEnv(1, max_cycles=20, seed=0)
    five = RslRlVecEnv(1, max_cycles=20, seed=0, decision_interval=5)
    assert five.max_episode_length == 4
    order = torch.ones(3, 1)
    summed = torch.zeros(3)
    for _ in range(5):
        obs1, r1, _, _ = one.step(order)
        summed += r1
    obs5, r5, dones, _ = five.step(order)
    torch.testing.assert_close(r5, summed)
    assert torch.equal(obs5["policy"], obs1["policy"]) and not dones.any()
    for _ in range(3):
        _, _, dones, extras = five.step(order)
    assert dones.all() and extras["time_outs"].all()  # 4 decisions = the 20 steps
    with pytest.raises(ValueError, match="decision_interval: expected a positive integer"):
        RslRlVecEnv(1, decision_interval=0)


def test_supervisor_holds_its_orders_between_decisions():
    from rsl_rl.models import MLPModel
    from tensordict import TensorDict

    obs = TensorDict({"policy": torch.zeros(1, 4)}, batch_size=[1])
    actor = MLPModel(obs, {"actor": ["policy"]}, "actor", 1, hidden_dims=[8],
                     distribution_cfg={"class_name": CategoricalDistribution,
                                       "num_categories": 3})
    sup = PPOSupervisor(actor, 4, 3, decision_interval=3)
    rng = np.random.default_rng(0)
    sup.reset()
    seen = [sup.act_batch(rng.normal(size=(8, 3, 4)) * 5) for _ in range(6)]
    assert all(np.array_equal(seen[0], seen[k]) for k in (1, 2))
    assert all(np.array_equal(seen[3], seen[k]) for k in (4, 5))
    assert not np.array_equal(seen[0], seen[3])  # a new decision at step 3
