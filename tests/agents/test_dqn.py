"""The RLTS agent: dueling DQN, prioritized replay, target sync, ε, checkpoints."""

import os

import numpy as np
import pytest
import torch

from hmrcs_marl.agents.checkpoint import CheckpointError
from hmrcs_marl.agents.dqn import DQNAgents, DQNConfig, DuelingQNetwork
from hmrcs_marl.agents.replay import PrioritizedReplay


def test_config_defaults_are_table_1_and_unknown_keys_are_rejected():
    cfg = DQNConfig()
    assert cfg.hidden_dims == (128, 128) and cfg.buffer_capacity == 5000
    assert cfg.target_update_interval == 50
    assert (cfg.epsilon_start, cfg.epsilon_decay) == (0.8, 0.99985)
    assert not cfg.double_dqn
    with pytest.raises(ValueError, match="unknown key.*learning_rat"):
        DQNConfig.from_dict({"learning_rat": 1e-3})
    with pytest.raises(ValueError, match="batch_size must be an integer"):
        DQNConfig.from_dict({"batch_size": 1.5})
    assert DQNConfig.from_dict(cfg.to_dict()) == cfg


def test_dueling_head_subtracts_the_mean_advantage():
    net = DuelingQNetwork(4, 3, (16, 16))
    x = torch.randn(5, 4)
    h = net.trunk(x)
    q = net(x)
    torch.testing.assert_close(q.mean(-1, keepdim=True), net.value(h))


@pytest.mark.parametrize("hidden", [(32, 32), (16, 8, 8)])
def test_batched_forward_equals_separate_networks(hidden):
    # three hidden layers: rsl_rl's MLP repeats one activation module between them
    agents = DQNAgents(6, 3, 3, DQNConfig(hidden_dims=hidden), seed=1)
    obs = np.random.default_rng(0).normal(size=(4, 3, 6)).astype(np.float32)
    batched = agents.q_values(obs)
    for k in range(3):
        net = DuelingQNetwork(6, 3, hidden)
        net.load_state_dict({n: agents.params[n][k].detach() for n in agents.params})
        x = agents.normalizer(torch.as_tensor(obs))[:, k]
        np.testing.assert_allclose(batched[:, k], net(x).detach().numpy(), rtol=1e-5,
                                   atol=1e-6)
    assert not np.allclose(batched[:, 0], batched[:, 1])  # independent weights


def test_seeded_init_is_deterministic_and_leaves_the_global_rng_alone():
    torch.manual_seed(123)
    before = torch.rand(1)
    torch.manual_seed(123)
    a = DQNAgents(4, 3, 2, seed=5)
    after = torch.rand(1)
    b = DQNAgents(4, 3, 2, seed=5)
    assert before == after
    for k in a.params:
        torch.testing.assert_close(a.params[k], b.params[k])


def test_per_sampling_follows_priorities():
    rng = np.random.default_rng(0)
    buf = PrioritizedReplay(2, 8, 1, alpha=0.7)
    for i in range(8):
        buf.add(np.full((2, 1), i), np.zeros(2, int), np.zeros(2), np.zeros((2, 1)), np.zeros(2))
    td = np.array([[0.1, 0.5, 1, 2, 3, 4, 0.2, 1], [5, 1, 1, 1, 1, 1, 1, 0.05]])
    buf.update_priorities(np.tile(np.arange(8), (2, 1)), td)
    expect = (np.abs(td) + buf.eps) ** 0.7
    expect /= expect.sum(axis=1, keepdims=True)
    np.testing.assert_allclose(buf.probabilities(), expect, rtol=1e-12)
    n, draws = 64, 400
    counts = np.zeros((2, 8))
    for _ in range(draws):
        slots, weights, _ = buf.sample(n, 1.0, rng)
        np.add.at(counts, (np.repeat([[0], [1]], n, axis=1), slots), 1)
    freq = counts / (n * draws)
    se = np.sqrt(expect * (1 - expect) / (n * draws))
    assert np.all(np.abs(freq - expect) < 4 * se), (freq, expect)
    # importance weights: (N P)^-β normalised by the max
    slots, weights, _ = buf.sample(n, 1.0, rng)
    p = expect[np.arange(2)[:, None], slots]
    w = (8 * p) ** -1.0
    np.testing.assert_allclose(weights, w / w.max(axis=1, keepdims=True), rtol=1e-5)


def test_replay_keeps_at_most_its_capacity():
    buf = PrioritizedReplay(1, 5, 1)
    for i in range(12):
        buf.add(np.full((1, 1), i), np.zeros(1, int), np.zeros(1), np.zeros((1, 1)), np.zeros(1))
    assert len(buf) == 5
    assert sorted(buf.obs[0, :, 0].tolist()) == [7, 8, 9, 10, 11]


def test_epsilon_schedule():
    agents = DQNAgents(3, 2, 2, DQNConfig(epsilon_start=0.8, epsilon_decay=0.99, epsilon_min=0.3))
    for _ in range(50):
        agents.decay_epsilon()
    np.testing.assert_allclose(agents.epsilon, 0.8 * 0.99**50)
    for _ in range(500):
        agents.decay_epsilon()
    np.testing.assert_allclose(agents.epsilon, 0.3)


def test_exploring_orders_are_the_same_draws_with_or_without_a_greedy_pass():
    """act_batch skips the Q forward pass when every agent explores; the orders are the same
    draws as when some agents act greedily (same seed, same generator stream)."""
    obs = np.random.default_rng(1).normal(size=(5, 2, 3)).astype(np.float32)
    calls = []
    every, some = DQNAgents(3, 4, 2, seed=9), DQNAgents(3, 4, 2, seed=9)
    every.epsilon[:] = 1.0
    some.epsilon[:] = [1.0, 0.0]  # agent 1 greedy: a forward pass
    real = every.q_values
    every.q_values = lambda o: calls.append(1) or real(o)
    a, b = every.act_batch(obs), some.act_batch(obs)
    assert calls == []
    np.testing.assert_array_equal(a[:, 0], b[:, 0])
    np.testing.assert_array_equal(b[:, 1], some.q_values(obs).argmax(-1)[:, 1])
    expect = np.random.default_rng(np.random.SeedSequence(9).spawn(3)[1]).integers(0, 4, (5, 2))
    np.testing.assert_array_equal(a, expect)


def _fill(agents, rng, n):
    for _ in range(n):
        s = rng.integers(0, 2, agents.num_agents)
        obs = np.eye(2, dtype=np.float32)[s]
        a = rng.integers(0, 2, agents.num_agents)
        agents.observe(obs, a, (a == s).astype(np.float32), obs, np.ones(agents.num_agents))


def test_target_is_synced_every_n_c_gradient_steps():
    cfg = DQNConfig(hidden_dims=(8, 8), target_update_interval=5, learning_starts=10,
                    batch_size=8)
    agents = DQNAgents(2, 2, 2, cfg, seed=0)
    _fill(agents, np.random.default_rng(0), 20)
    key = next(iter(agents.params))
    for step in range(1, 11):
        agents.learn()
        same = torch.equal(agents.target[key], agents.params[key].detach())
        assert same == (step % 5 == 0), step


def test_dqn_learns_a_two_state_problem():
    """State s ∈ {0, 1}, one step: reward 1 for action s, else 0. Optimal: pick a = s."""
    cfg = DQNConfig(hidden_dims=(16, 16), learning_starts=32, batch_size=32,
                    learning_rate=3e-3, epsilon_decay=0.99)
    agents = DQNAgents(2, 2, 3, cfg, seed=2)
    rng = np.random.default_rng(1)
    for _ in range(600):
        s = rng.integers(0, 2, 3)
        obs = np.eye(2, dtype=np.float32)[s]
        a = agents.act_batch(obs[None])[0]
        agents.observe(obs, a, (a == s).astype(np.float32), obs, np.ones(3))
        agents.decay_epsilon()
        agents.learn()
    agents.explore = False
    greedy = agents.act_batch(np.stack([np.eye(2, dtype=np.float32)[[0, 0, 0]],
                                        np.eye(2, dtype=np.float32)[[1, 1, 1]]]))
    np.testing.assert_array_equal(greedy, [[0, 0, 0], [1, 1, 1]])
    q = agents.q_values(np.eye(2, dtype=np.float32)[[0, 1, 0]][None])[0]
    assert q[0, 0] == pytest.approx(1.0, abs=0.15) and q[0, 1] == pytest.approx(0.0, abs=0.15)


def test_checkpoint_round_trip_and_bad_checkpoints(tmp_path):
    agents = DQNAgents(5, 3, 3, DQNConfig(hidden_dims=(16, 16)), seed=4, scenario="paper_sim")
    _fill_obs = np.random.default_rng(0).normal(size=(2, 3, 5)).astype(np.float32)
    for o in _fill_obs:
        agents.observe(o, np.zeros(3, int), np.zeros(3), o, np.zeros(3))
    path = tmp_path / "rlts.pt"
    agents.save(path)
    assert [p.name for p in tmp_path.iterdir()] == ["rlts.pt"]
    mask = os.umask(0)
    os.umask(mask)
    assert path.stat().st_mode & 0o777 == 0o666 & ~mask  # not mkstemp's 0600
    again = DQNAgents.load(path, obs_dim=5, num_actions=3, num_agents=3)
    np.testing.assert_array_equal(again.q_values(_fill_obs), agents.q_values(_fill_obs))
    assert again.config == agents.config and again.scenario == "paper_sim"
    with pytest.raises(CheckpointError, match="obs_dim: the checkpoint was made for 5.*has 21"):
        DQNAgents.load(path, obs_dim=21)
    with pytest.raises(CheckpointError, match="num_actions: the checkpoint was made for 3"):
        DQNAgents.load(path, num_actions=4)
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="bad.pt: not a readable checkpoint"):
        DQNAgents.load(bad)
    with pytest.raises(CheckpointError, match="no such checkpoint"):
        DQNAgents.load(tmp_path / "missing.pt")
    other = tmp_path / "other.pt"
    torch.save({"format": "something-else"}, other)
    with pytest.raises(CheckpointError, match="format: not an hmrcs-rlts-checkpoint"):
        DQNAgents.load(other)


def test_agent_plays_the_env_through_the_supervisor_protocol():
    from hmrcs_marl.envs import hmrcs_v0

    env = hmrcs_v0.parallel_env(max_cycles=20)
    space = env.observation_space("robot_0")
    agents = DQNAgents(space.shape[0], env.action_space("robot_0").n, 3, seed=0)
    obs, infos = env.reset(seed=0)
    while env.agents:
        acts = agents.act(obs, infos)
        assert set(acts) == set(env.agents) and all(0 <= v < 3 for v in acts.values())
        obs, _, _, _, infos = env.step(acts)


def test_batched_add_wraps_like_single_adds():
    one, many = PrioritizedReplay(2, 7, 1), PrioritizedReplay(2, 7, 1)
    data = np.arange(20, dtype=np.float32)
    for x in data:
        one.add(np.full((2, 1), x), np.zeros(2, int), np.zeros(2), np.zeros((2, 1)), np.zeros(2))
    for chunk in np.split(data, [3, 9, 13]):
        n = len(chunk)
        many.add(np.broadcast_to(chunk[None, :, None], (2, n, 1)), np.zeros((2, n), int),
                 np.zeros((2, n)), np.zeros((2, n, 1)), np.zeros((2, n)))
    np.testing.assert_array_equal(one.obs, many.obs)
    np.testing.assert_allclose(one.probabilities(), many.probabilities())
    assert one.cursor == many.cursor and len(one) == len(many) == 7


def test_agents_for_a_gymnasium_env_and_a_pettingzoo_env():
    import gymnasium as gym

    from hmrcs_marl.envs import hmrcs_v0

    env = gym.make("CartPole-v1")
    agents = DQNAgents.for_env(env, DQNConfig(hidden_dims=(16, 16), learning_starts=16,
                                              batch_size=16), seed=0)
    assert (agents.obs_dim, agents.num_actions, agents.num_agents) == (4, 2, 1)
    obs, _ = env.reset(seed=0)
    for _ in range(40):
        a = int(agents.act_batch(obs[None, None])[0, 0])
        nxt, r, term, trunc, _ = env.step(a)
        agents.observe(obs[None], [a], [r], nxt[None], [float(term)])
        agents.decay_epsilon()
        agents.learn()
        obs = nxt if not (term or trunc) else env.reset()[0]
    assert agents.stats.grad_steps > 0
    par = DQNAgents.for_env(hmrcs_v0.parallel_env())
    assert (par.obs_dim, par.num_actions, par.num_agents) == (21, 3, 3)
    with pytest.raises(TypeError, match="Discrete action"):
        DQNAgents.for_env(gym.make("Pendulum-v1"))


def test_one_learn_step_equals_k_separate_rsl_rl_networks_with_their_own_adam():
    """learn() on the stacked agents = K separate DuelingQNetwork (rsl_rl MLP trunk) each with
    its own target net, torch Adam and gradient clip, on the same sampled batch."""
    cfg = DQNConfig(hidden_dims=(32, 32), learning_starts=16, batch_size=16, grad_clip=0.05,
                    double_dqn=True, learning_rate=1e-2)
    agents = DQNAgents(5, 3, 3, cfg, seed=7)
    rng = np.random.default_rng(3)
    for _ in range(8):
        o = rng.normal(size=(3, 4, 5)).astype(np.float32) * 2 + 1
        agents.observe(o, rng.integers(0, 3, (3, 4)), rng.normal(size=(3, 4)), o[:, ::-1],
                       (rng.random((3, 4)) < 0.2).astype(np.float32))
    nets, targets = [], []
    for k in range(3):
        net, tgt = DuelingQNetwork(5, 3, (32, 32)), DuelingQNetwork(5, 3, (32, 32))
        net.load_state_dict({n: agents.params[n][k].detach().clone() for n in agents.params})
        tgt.load_state_dict({n: agents.target[n][k].clone() for n in agents.target})
        nets.append(net)
        targets.append(tgt)
    sampled = {}
    real_sample = agents.replay.sample

    def spy(*args):
        sampled["batch"] = out = real_sample(*args)
        return out

    agents.replay.sample = spy
    mean, std = agents.normalizer._mean[0], agents.normalizer._std[0]
    agents.learn()
    _, w, (o, a, r, o2, d) = sampled["batch"]
    for k, net in enumerate(nets):
        opt = torch.optim.Adam(net.parameters(), lr=cfg.learning_rate)
        x = (torch.as_tensor(o[k]) - mean[k]) / (std[k] + agents.normalizer.eps)
        x2 = (torch.as_tensor(o2[k]) - mean[k]) / (std[k] + agents.normalizer.eps)
        with torch.no_grad():
            best = targets[k](x2).gather(-1, net(x2).argmax(-1, keepdim=True))[:, 0]
            y = torch.as_tensor(r[k]) + cfg.gamma * (1 - torch.as_tensor(d[k])) * best
        q = net(x).gather(-1, torch.as_tensor(a[k])[:, None])[:, 0]
        loss = (torch.as_tensor(w[k]) * (y - q).pow(2)).mean()
        loss.backward()
        norm = torch.nn.utils.clip_grad_norm_(net.parameters(), cfg.grad_clip)
        assert norm > cfg.grad_clip  # the clip is exercised
        opt.step()
        for n, p in net.named_parameters():
            torch.testing.assert_close(agents.params[n][k].detach(), p.detach(), rtol=1e-5,
                                       atol=1e-6, msg=f"agent {k} {n}")


@pytest.mark.parametrize("shape", [(1, 4, 2, 64, (128, 128)), (3, 21, 3, 16, (32, 32)),
                                   (2, 7, 4, 13, (16, 8, 8))])
def test_the_written_out_backward_is_autograds_bit_for_bit(shape):
    """ReLU trunks: the gradients (and TD errors, losses) of the written-out backward equal
    autograd's exactly, signed zeros and contiguity included, with and without a validity
    mask."""
    k, d, a, n, hidden = shape
    agents = DQNAgents(d, a, k, DQNConfig(hidden_dims=hidden), seed=k)
    assert agents._explicit_backward is not None
    rng = np.random.default_rng(0)
    for trial in range(4):
        obs = torch.as_tensor(rng.normal(size=(k, n, d)).astype(np.float32))
        act = torch.as_tensor(rng.integers(0, a, (k, n)))
        y = torch.as_tensor(rng.normal(size=(k, n)).astype(np.float32) * 3)
        w = torch.as_tensor(rng.random((k, n)).astype(np.float32))
        valid = (torch.as_tensor((rng.random((k, n)) < 0.7).astype(np.float32)) if trial % 2
                 else None)
        td, loss, grads = agents._autograd_loss_and_gradients(obs, act, y, w, valid)
        td2, loss2, grads2 = agents._explicit_backward(obs, act, y, w, valid)
        assert torch.equal(td, td2) and torch.equal(loss, loss2)
        for name, g, g2 in zip(agents.params, grads, grads2):
            assert torch.equal(g, g2), (shape, trial, name)
            assert torch.equal(torch.signbit(g), torch.signbit(g2)), name  # zeros' signs too
            assert g.is_contiguous() and g2.is_contiguous(), name  # as Adam reads them
            assert g.abs().sum() > 0, name  # every layer gets a gradient


def test_other_activations_take_their_gradients_from_autograd():
    """A non-ReLU trunk (ELU) has no written-out backward: autograd's gradients, those of K
    separate networks."""
    agents = DQNAgents(5, 3, 2, DQNConfig(hidden_dims=(16, 16), activation="elu"), seed=2)
    assert agents._explicit_backward is None
    rng = np.random.default_rng(1)
    obs = torch.as_tensor(rng.normal(size=(2, 8, 5)).astype(np.float32))
    act = torch.as_tensor(rng.integers(0, 3, (2, 8)))
    y = torch.as_tensor(rng.normal(size=(2, 8)).astype(np.float32))
    w = torch.as_tensor(rng.random((2, 8)).astype(np.float32))
    _, _, grads = agents._autograd_loss_and_gradients(obs, act, y, w, None)
    for k in range(2):
        net = DuelingQNetwork(5, 3, (16, 16), "elu")
        net.load_state_dict({n: agents.params[n][k].detach() for n in agents.params})
        q = net(obs[k]).gather(-1, act[k][:, None])[:, 0]
        (w[k] * (y[k] - q).pow(2)).mean().backward()
        for (name, p), g in zip(net.named_parameters(), grads):
            torch.testing.assert_close(g[k], p.grad, rtol=1e-5, atol=1e-7, msg=name)


def test_the_normaliser_update_is_rsl_rls_bit_for_bit():
    """update_normalizer (numpy on the buffers) = EmpiricalNormalization.update, every buffer
    exactly, for one and for many rows per update, signed zeros and large values included."""
    from rsl_rl.modules import EmpiricalNormalization

    from hmrcs_marl.agents.dqn_fast import update_normalizer

    ours, theirs = EmpiricalNormalization((3, 5)), EmpiricalNormalization((3, 5))
    rng = np.random.default_rng(0)
    for step in range(40):
        x = rng.normal(size=(1 if step % 3 else 16, 3, 5)).astype(np.float32)  # [n, K, D]
        x *= 10.0 ** rng.integers(-3, 4, size=x.shape)
        x[..., 0] = -0.0 if step < 5 else x[..., 0]
        if step == 30:
            x[0, 1, 2] = np.inf  # not finite: rsl_rl's own update, from then on
        update_normalizer(ours, x.transpose(1, 0, 2))  # [K, n, D], as observe() gets it
        theirs.update(torch.as_tensor(x))
        for name, tensor in theirs.state_dict().items():
            assert torch.equal(ours.state_dict()[name], tensor) or (
                step >= 30 and torch.equal(ours.state_dict()[name].isnan(), tensor.isnan())
                and torch.equal(ours.state_dict()[name].nan_to_num(), tensor.nan_to_num())
            ), (step, name)
            assert not tensor.is_floating_point() or (torch.signbit(ours.state_dict()[name])
                                                      == torch.signbit(tensor)).all()


def test_q_values_follow_every_normaliser_change():
    """The normaliser's scale is cached between changes: each update (and a loaded state)
    shows in the next Q values."""
    agents = DQNAgents(4, 2, 2, DQNConfig(hidden_dims=(8, 8)), seed=0)
    rng = np.random.default_rng(0)
    obs = rng.normal(size=(3, 2, 4)).astype(np.float32)

    def oracle():
        nz = agents.normalizer
        x = (torch.as_tensor(obs) - nz._mean) / (nz._std + nz.eps)
        return agents._q(agents._online_layers, x.transpose(0, 1)).transpose(0, 1).detach()

    seen = []
    for _ in range(3):
        o = rng.normal(size=(2, 5, 4)).astype(np.float32) * 3
        agents.observe(o, np.zeros((2, 5), int), np.zeros((2, 5)), o, np.zeros((2, 5)))
        seen.append(agents.q_values(obs))
        np.testing.assert_array_equal(seen[-1], oracle().numpy())
    assert not np.array_equal(seen[0], seen[1])
    other = DQNAgents(4, 2, 2, DQNConfig(hidden_dims=(8, 8)), seed=0)
    agents.normalizer.load_state_dict(other.normalizer.state_dict())
    np.testing.assert_array_equal(agents.q_values(obs), oracle().numpy())


def test_the_adam_step_is_torch_adams_bit_for_bit():
    """Adam (one flat buffer for the second moments) = torch.optim.Adam(foreach=True) on the
    same gradients, over many steps, for tensor sizes with and without vector tails."""
    from hmrcs_marl.agents.dqn_fast import Adam

    gen = torch.Generator().manual_seed(0)
    shapes = [(3, 128, 21), (3, 128), (3, 1, 128), (3, 1), (3, 3, 128), (3, 3), (1, 7, 5), (37,)]
    ours = [torch.randn(s, generator=gen) for s in shapes]
    theirs = [p.clone().requires_grad_(True) for p in ours]
    adam = Adam(ours, lr=3e-3)
    reference = torch.optim.Adam(theirs, lr=3e-3, foreach=True)
    for step in range(60):
        grads = [torch.randn(s, generator=gen) * (step % 4) for s in shapes]  # some all-zero
        for p, g in zip(theirs, grads):
            p.grad = g.clone()
        adam.step(grads)
        reference.step()
    for p, q in zip(ours, theirs):
        assert torch.equal(p, q.detach()), p.shape


def test_acting_and_learning_restore_the_callers_thread_count():
    agents = DQNAgents(2, 2, 2, DQNConfig(hidden_dims=(8, 8), learning_starts=4, batch_size=4))
    _fill(agents, np.random.default_rng(0), 8)
    before = torch.get_num_threads()
    try:
        torch.set_num_threads(2)
        agents.act_batch(np.zeros((1, 2, 2), np.float32))
        agents.learn()
        assert torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(before)


def test_learning_does_not_depend_on_the_thread_count():
    def run(threads):
        agents = DQNAgents(4, 3, 3, DQNConfig(hidden_dims=(256, 256), learning_starts=64,
                                              batch_size=64, grad_clip=0.1), seed=1)
        agents.num_threads = threads
        rng = np.random.default_rng(0)
        for _ in range(80):
            o = rng.normal(size=(3, 4, 4)).astype(np.float32)
            agents.observe(o, rng.integers(0, 3, (3, 4)), rng.normal(size=(3, 4)), o,
                           np.zeros((3, 4), np.float32))
            agents.learn()
        return agents

    before = torch.get_num_threads()
    try:
        torch.set_num_threads(2)
        one, two = run(1), run(None)
    finally:
        torch.set_num_threads(before)
    for k in one.params:
        assert torch.equal(one.params[k], two.params[k]), k


def test_sum_tree_nodes_are_the_sums_of_their_children():
    buf = PrioritizedReplay(2, 13, 1)
    rng = np.random.default_rng(0)
    for _ in range(5):
        n = 3
        buf.add(np.zeros((2, n, 1)), np.zeros((2, n), int), np.zeros((2, n)),
                np.zeros((2, n, 1)), np.zeros((2, n)))
        slots, _, _ = buf.sample(6, 0.5, rng)
        buf.update_priorities(slots, rng.normal(size=(2, 6)))
    inner = np.arange(1, buf.leaves)
    np.testing.assert_array_equal(buf.tree[:, inner], buf.tree[:, 2 * inner]
                                  + buf.tree[:, 2 * inner + 1])


def test_the_tree_descent_finds_the_leaf_of_each_prefix_sum_position():
    """The compiled descent: a position m falls in the leaf i with cumsum[i-1] < m <= cumsum[i]
    (the middle of each leaf's share, and 0 → the first leaf); never past the filled leaves."""
    from hmrcs_marl.agents.replay import _find_leaves

    buf = PrioritizedReplay(2, 11, 1, alpha=1.0)
    buf.add(np.zeros((2, 9, 1)), np.zeros((2, 9), int), np.zeros((2, 9)), np.zeros((2, 9, 1)),
            np.zeros((2, 9)))
    td = np.array([[1, 2, 0.5, 4, 8, 0.25, 3, 1, 2], [0.01, 0.01, 5, 0.01, 1, 0.01, 0.01,
                                                       0.01, 2]])
    buf.update_priorities(np.tile(np.arange(9), (2, 1)), td - buf.eps)
    leaves = buf.tree[:, buf.leaves:buf.leaves + 9]
    mass = np.concatenate([np.cumsum(leaves, axis=1) - leaves / 2, np.zeros((2, 1))], axis=1)
    slots = _find_leaves(buf.tree, mass, buf.leaves, len(buf))
    np.testing.assert_array_equal(slots, np.tile([*range(9), 0], (2, 1)))
    # a position past the filled leaves (rounding at the total) gives the last filled one
    past = _find_leaves(buf.tree, buf.tree[:, 1:2] * 2, buf.leaves, len(buf))
    np.testing.assert_array_equal(past, [[8], [8]])


def test_transitions_that_do_not_count_leave_the_weights_alone_and_lose_their_priority():
    """``observe(..., valid=False)`` (a step an operator drove): once sampled, no loss, no
    gradient (Adam moves nothing on a zero gradient), the smallest priority; valid ones
    still train."""
    import torch

    from hmrcs_marl.agents.dqn import DQNAgents, DQNConfig

    cfg = DQNConfig(hidden_dims=(8, 8), learning_starts=4, batch_size=4, buffer_capacity=16)
    agents = DQNAgents(3, 2, 2, cfg, seed=0)
    rng = np.random.default_rng(0)
    for _ in range(8):
        o = rng.normal(size=(2, 3)).astype(np.float32)
        agents.observe(o, [0, 1], [1.0, -1.0], o, [0.0, 0.0], valid=[False, False])
    assert agents.replay.has_invalid and not agents.replay.valid[:, :8].any()
    before = {k: v.detach().clone() for k, v in agents.params.items()}
    agents.learn()
    assert all(torch.equal(before[k], agents.params[k]) for k in before)
    leaves = agents.replay.tree[:, agents.replay.leaves:agents.replay.leaves + 8]
    assert (leaves.min(axis=1) <= cfg.per_eps ** cfg.per_alpha * 1.0001).all()
    o = rng.normal(size=(2, 3)).astype(np.float32)
    for _ in range(8):
        agents.observe(o, [0, 1], [1.0, -1.0], o, [0.0, 0.0])  # valid: these train
    agents.learn()
    assert any(not torch.equal(before[k], agents.params[k]) for k in before)
