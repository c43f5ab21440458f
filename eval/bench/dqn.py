"""``hmrcs bench dqn``: gradient steps/s of the three batched RLTS agents against three
separate networks updated in a Python loop, and act() latency (p50/p99) for all robots; then
one agent trained on gymnasium's CartPole-v1 by :func:`hmrcs_marl.agents.learn` (steps/s of
the whole loop: act, env step, store, learn) against a plain torch DQN with the same
hyperparameters (:func:`plain_torch_dqn`, the 60-line CleanRL-style loop a user would write).
"""

from __future__ import annotations

import time

import gymnasium as gym
import numpy as np

from hmrcs_marl.eval.bench.common import GOALS, measurement, require_peer

__all__ = ["bench_dqn", "bench_dqn_single", "plain_torch_dqn", "run", "CARTPOLE_DQN", "QUICK"]

#: ``quick``: the keyword arguments of each measurement.
QUICK = {
    "dqn": {"steps": 10, "latency_calls": 50, "rounds": 1},
    "dqn_single": {"steps": 600, "rounds": 1},
}


def bench_dqn(steps: int = 300, latency_calls: int = 2000,
              rounds: int = 5) -> dict[str, float]:
    """Gradient steps/s of the three batched agents against three separate networks updated
    in a Python loop, and act() latency for all robots.

    The peer is three ``DuelingQNetwork`` (rsl_rl MLP trunk, same sizes), each with its own
    target network and its own Adam (the same ``foreach`` implementation the agents use),
    trained on the same replay with the same batch size, loss and per-network gradient clip,
    under the same torch intra-op thread count as the agents. Both are timed in ``rounds``
    interleaved rounds so machine noise hits both alike."""
    # lazy: torch is the [rl] extra
    import torch

    from hmrcs_marl.agents.dqn import DQNAgents, DQNConfig, DuelingQNetwork
    from hmrcs_marl.agents.dqn_fast import intra_op_threads

    obs_dim, n_act, k, batch = 21, 3, 3, 64
    cfg = DQNConfig(learning_starts=batch, batch_size=batch)
    agents = DQNAgents(obs_dim, n_act, k, cfg, seed=0)
    rng = np.random.default_rng(0)
    for _ in range(cfg.buffer_capacity // 10):
        o = rng.normal(size=(k, 10, obs_dim)).astype(np.float32)
        agents.observe(o, rng.integers(0, n_act, (k, 10)), rng.normal(size=(k, 10)), o,
                       np.zeros((k, 10)))
    # peer: three nn.Modules, three optimizers, the same replay and loss, updated in a loop
    nets = [DuelingQNetwork(obs_dim, n_act, cfg.hidden_dims) for _ in range(k)]
    targets = [DuelingQNetwork(obs_dim, n_act, cfg.hidden_dims) for _ in range(k)]
    opts = [torch.optim.Adam(n.parameters(), lr=cfg.learning_rate, foreach=True) for n in nets]

    def looped_step() -> None:
        slots, w, (o, a, r, o2, d) = agents.replay.sample(batch, 0.4, rng)
        tds = []
        for i in range(k):
            x, x2 = torch.as_tensor(o[i]), torch.as_tensor(o2[i])
            with torch.no_grad():
                y = torch.as_tensor(r[i]) + cfg.gamma * (1 - torch.as_tensor(d[i])) * (
                    targets[i](x2).max(-1).values)
            q = nets[i](x).gather(-1, torch.as_tensor(a[i])[:, None])[:, 0]
            td = y - q
            loss = (torch.as_tensor(w[i]) * td.pow(2)).mean()
            opts[i].zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(nets[i].parameters(), cfg.grad_clip)
            opts[i].step()
            tds.append(td.detach().numpy())
        agents.replay.update_priorities(slots, np.stack(tds))

    agents.learn()  # warm-up, both
    with intra_op_threads(agents.num_threads):
        looped_step()
    per_round = max(1, steps // rounds)
    t_batched = t_looped = 0.0
    for _ in range(rounds):
        t = time.perf_counter()
        for _ in range(per_round):
            agents.learn()
        t_batched += time.perf_counter() - t
        t = time.perf_counter()
        with intra_op_threads(agents.num_threads):
            for _ in range(per_round):
                looped_step()
        t_looped += time.perf_counter() - t
    batched = rounds * per_round / t_batched
    looped = rounds * per_round / t_looped
    agents.explore = False
    o = rng.normal(size=(1, k, obs_dim)).astype(np.float32)
    for _ in range(50):
        agents.act_batch(o)
    lat = []
    for _ in range(latency_calls):
        t = time.perf_counter()
        agents.act_batch(o)
        lat.append(time.perf_counter() - t)
    lat_ms = np.array(lat) * 1e3
    return {"batched_grad_steps_per_s": batched, "looped_grad_steps_per_s": looped,
            "ratio": batched / looped, "act_p50_ms": float(np.percentile(lat_ms, 50)),
            "act_p99_ms": float(np.percentile(lat_ms, 99))}


#: The CartPole-v1 hyperparameters of :func:`bench_dqn_single` (and of the CartPole test).
CARTPOLE_DQN = {"epsilon_start": 1.0, "epsilon_decay": 0.9995, "epsilon_min": 0.02,
                "target_update_interval": 100, "buffer_capacity": 10_000,
                "learning_starts": 500}


def plain_torch_dqn(env, steps: int, config, seed: int = 0) -> None:
    """The peer of :func:`bench_dqn_single`: a plain torch DQN, as a user writes it (CleanRL's
    ``dqn.py`` loop): an MLP of ``config.hidden_dims``, uniform replay of
    ``config.buffer_capacity``, Adam, ε-greedy with ``config``'s schedule, a hard target copy
    every ``target_update_interval`` gradient steps, one gradient step per env step."""
    # lazy: torch is the [rl] extra
    import torch
    from torch import nn

    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    d, n, cfg = env.observation_space.shape[0], int(env.action_space.n), config

    def mlp() -> nn.Module:
        layers, width = [], d
        for h in cfg.hidden_dims:
            layers += [nn.Linear(width, h), nn.ReLU()]
            width = h
        return nn.Sequential(*layers, nn.Linear(width, n))

    q, target = mlp(), mlp()
    target.load_state_dict(q.state_dict())
    opt = torch.optim.Adam(q.parameters(), lr=cfg.learning_rate)
    cap = cfg.buffer_capacity
    obs_buf, next_buf = np.zeros((cap, d), np.float32), np.zeros((cap, d), np.float32)
    act_buf = np.zeros(cap, np.int64)
    rew_buf, done_buf = np.zeros(cap, np.float32), np.zeros(cap, np.float32)
    size = cursor = grads = 0
    eps = cfg.epsilon_start
    obs, _ = env.reset(seed=seed)
    for _ in range(steps):
        if rng.random() < eps:
            a = int(rng.integers(n))
        else:
            with torch.no_grad():
                a = int(q(torch.as_tensor(obs, dtype=torch.float32)).argmax())
        nxt, r, terminated, truncated, _ = env.step(a)
        obs_buf[cursor], act_buf[cursor], rew_buf[cursor] = obs, a, r
        next_buf[cursor], done_buf[cursor] = nxt, terminated
        cursor, size = (cursor + 1) % cap, min(size + 1, cap)
        obs = env.reset()[0] if terminated or truncated else nxt
        eps = max(cfg.epsilon_min, eps * cfg.epsilon_decay)
        if size >= cfg.learning_starts:
            i = rng.integers(0, size, cfg.batch_size)
            o, o2 = torch.as_tensor(obs_buf[i]), torch.as_tensor(next_buf[i])
            with torch.no_grad():
                y = torch.as_tensor(rew_buf[i]) + cfg.gamma * (
                    1 - torch.as_tensor(done_buf[i])) * target(o2).max(-1).values
            q_sa = q(o).gather(1, torch.as_tensor(act_buf[i])[:, None])[:, 0]
            loss = (q_sa - y).pow(2).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
            grads += 1
            if grads % cfg.target_update_interval == 0:
                target.load_state_dict(q.state_dict())


def bench_dqn_single(steps: int = 5000, rounds: int = 3) -> dict[str, float]:
    """Env steps/s of one agent trained on CartPole-v1 by :func:`hmrcs_marl.agents.learn`
    against :func:`plain_torch_dqn`, same hyperparameters (:data:`CARTPOLE_DQN`), both under
    one torch intra-op thread, timed in ``rounds`` interleaved rounds of ``steps``. Ours does
    more per step than the peer: prioritized replay, the dueling head, the observation
    normaliser and the gradient clip."""
    # lazy: torch is the [rl] extra
    import torch

    from hmrcs_marl.agents.dqn import DQNConfig
    from hmrcs_marl.agents.dqn_fast import intra_op_threads
    from hmrcs_marl.agents.learn import learn

    cfg = DQNConfig(**CARTPOLE_DQN)
    t_ours = t_plain = 0.0
    with intra_op_threads(1):
        torch.manual_seed(0)
        for r in range(rounds):
            t = time.perf_counter()
            learn(gym.make("CartPole-v1"), steps, cfg, seed=r)
            t_ours += time.perf_counter() - t
            t = time.perf_counter()
            plain_torch_dqn(gym.make("CartPole-v1"), steps, cfg, seed=r)
            t_plain += time.perf_counter() - t
    n = rounds * steps
    return {"ours_steps_per_s": n / t_ours, "plain_steps_per_s": n / t_plain,
            "ratio": t_plain / t_ours}


def run(quick: bool = False, steps: int | None = None) -> int:
    """``hmrcs bench dqn``: measure both and print."""
    require_peer("dqn", "torch", "rsl_rl")
    kwargs = measurement(QUICK["dqn"], quick, steps)
    res = bench_dqn(**kwargs)
    print(f"batched dueling DQNs (3 agents): {res['batched_grad_steps_per_s']:8.1f} "
          f"gradient steps/s")
    print(f"3 separate networks in a loop:   {res['looped_grad_steps_per_s']:8.1f} "
          f"gradient steps/s")
    print(f"ratio batched / loop: {res['ratio']:.2f}x ({GOALS['dqn'].text})")
    print(f"act() for all robots: p50 {res['act_p50_ms']:.3f} ms, p99 "
          f"{res['act_p99_ms']:.3f} ms ({GOALS['dqn_act'].text})")
    one = bench_dqn_single(**(QUICK["dqn_single"] if quick else {}))
    print(f"one agent on CartPole-v1, whole loop: hmrcs_marl.agents.learn "
          f"{one['ours_steps_per_s']:7.0f} steps/s, plain torch DQN "
          f"{one['plain_steps_per_s']:7.0f} steps/s: ratio {one['ratio']:.2f}x "
          f"({GOALS['dqn_cartpole'].text})")
    return 0
