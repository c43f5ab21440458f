"""Benchmarks; each prints ratios against a peer measured in the same run.

``hmrcs bench env`` then also prints (``hmrcs bench vector`` alone) the world-robot-steps/s
of the vector env at B = 1, 64, 1024 against VMAS (``navigation``, 3 agents, CPU, same B).

``hmrcs bench train``: wall time of training the shipped checkpoint from scratch and its
result against the FSA evaluated in the same run.

``hmrcs bench dqn``: gradient steps/s of the three batched RLTS agents against three separate
networks updated in a Python loop, and act() latency (p50/p99) for all robots; then one agent
trained on gymnasium's CartPole-v1 by :func:`hmrcs_marl.agents.learn` (steps/s of the whole
loop: act, env step, store, learn) against a plain torch DQN with the same hyperparameters
(:func:`plain_torch_dqn`, the 60-line CleanRL-style loop a user would write).

``hmrcs bench env`` (or ``python -m hmrcs_marl.eval.bench.env env``): env steps/s and
robot-steps/s of ``hmrcs_v0`` (paper_sim, uniformly random orders, scripted human) against
PettingZoo MPE ``simple_spread_v4`` with 3 agents (the ``mpe2`` package), both through the
ParallelEnv API, interleaved in rounds so machine noise hits both alike.

``--quick`` (every target): a smoke run of seconds, a few steps of each measurement, so the
tests run every benchmark command; its numbers mean little. The peers (mpe2, vmas) come with
the ``[dev]`` extra, torch with ``[rl]``.
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib
import time
from typing import Any

import numpy as np

__all__ = ["bench_env", "bench_vector_env", "bench_dqn", "bench_dqn_single", "plain_torch_dqn",
           "bench_train", "main", "QUICK"]

#: ``--quick``: the keyword arguments of each measurement.
QUICK = {
    "env": {"steps": 100, "rounds": 1},
    "vector": {"batch_sizes": (1, 8), "steps": 20, "chunks": 2},
    "dqn": {"steps": 10, "latency_calls": 50, "rounds": 1},
    "dqn_single": {"steps": 600, "rounds": 1},
    "train": {"seeds": (0,), "quick": True},
}

#: A peer's module → the package that provides it (in the ``[dev]`` extra).
_PEERS = {"mpe2": "mpe2", "vmas": "vmas"}


def require_peer(what: str, *modules: str) -> None:
    """Import what benchmark ``what`` needs, or say in one line which install gives it."""
    from hmrcs_marl.agents.base import MissingExtraError, require_rl

    require_rl(f"hmrcs bench {what}", tuple(m for m in modules if m not in _PEERS))
    for module in (m for m in modules if m in _PEERS):
        try:
            importlib.import_module(module)
        except ModuleNotFoundError as err:
            if err.name != module:
                raise
            raise MissingExtraError(
                f"hmrcs bench {what} measures against {_PEERS[module]}: pip install "
                f"'hmrcs-marl[dev]'") from err


def _steps_per_second(make, steps: int, seed: int) -> float:
    env = make()
    rng = np.random.default_rng(seed)
    obs, _ = env.reset(seed=seed)
    n_actions = {a: env.action_space(a).n for a in env.possible_agents}
    done = 0
    t0 = time.perf_counter()
    while done < steps:
        if not env.agents:
            env.reset(seed=seed + done)
        acts = {a: int(rng.integers(n_actions[a])) for a in env.agents}
        env.step(acts)
        done += 1
    dt = time.perf_counter() - t0
    env.close()
    return steps / dt


def bench_env(steps: int = 2000, rounds: int = 3) -> dict[str, float]:
    """Median steps/s of hmrcs_v0 and of MPE simple_spread_v4 over interleaved rounds."""
    from mpe2 import simple_spread_v4

    from hmrcs_marl.envs import hmrcs_v0

    ours, mpe = [], []
    for r in range(rounds):
        ours.append(_steps_per_second(lambda: hmrcs_v0.parallel_env(scenario="paper_sim"),
                                      steps, r))
        mpe.append(_steps_per_second(
            lambda: simple_spread_v4.parallel_env(N=3, max_cycles=25), steps, r))
    h, m = float(np.median(ours)), float(np.median(mpe))
    return {"hmrcs_steps_per_s": h, "hmrcs_robot_steps_per_s": 3 * h,
            "mpe_steps_per_s": m, "mpe_agent_steps_per_s": 3 * m, "ratio": h / m}


def bench_vector_env(batch_sizes: tuple[int, ...] = (1, 64, 1024), steps: int | None = None,
                     chunks: int = 4) -> list[dict[str, float]]:
    """World-robot-steps/s of HMRCSVectorEnv (paper_sim, random orders, scripted human) against
    VMAS ``navigation`` with 3 agents on CPU, same number of worlds, in the same run.

    Both run the same number of steps (default: one whole paper_sim episode, so the state-
    dependent cost of obstacle avoidance and human take-overs is covered, not only the start)
    with uniformly random actions drawn before timing, in ``chunks`` interleaved segments so
    machine noise hits both alike. Both run single-threaded (numpy is; torch is limited to
    one thread here, which on a shared machine also keeps its thread pool from spinning).
    Also reports CPU-time rates (``*_cpu``), less sensitive to other load on the machine.
    """
    import torch
    import vmas

    from hmrcs_marl.envs.vector import HMRCSVectorEnv

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    rows = []
    try:
        for b in batch_sizes:
            ours = HMRCSVectorEnv(b, scenario="paper_sim", human="scripted")
            n = steps or ours.engine.max_cycles
            ours.reset(seed=0)
            rng = np.random.default_rng(0)
            acts = rng.integers(0, ours.single_action_space.n, (n, b, ours.num_robots))
            peer = vmas.make_env("navigation", num_envs=b, device="cpu",
                                 continuous_actions=True, n_agents=3, seed=0)
            peer.reset()
            gen = torch.Generator().manual_seed(0)
            peer_acts = torch.rand((n, len(peer.agents), b, 2), generator=gen) * 2 - 1
            wall, cpu = np.zeros(2), np.zeros(2)
            for part in np.array_split(np.arange(n), chunks):
                t, c = time.perf_counter(), time.process_time()
                for i in part:
                    ours.step(acts[i])
                wall[0] += time.perf_counter() - t
                cpu[0] += time.process_time() - c
                t, c = time.perf_counter(), time.process_time()
                for i in part:
                    peer.step(list(peer_acts[i]))
                wall[1] += time.perf_counter() - t
                cpu[1] += time.process_time() - c
            work = n * b * 3
            rows.append({"worlds": b, "steps": n, "hmrcs": work / wall[0],
                         "vmas": work / wall[1], "ratio": wall[1] / wall[0],
                         "hmrcs_cpu": work / cpu[0], "vmas_cpu": work / cpu[1],
                         "ratio_cpu": cpu[1] / cpu[0]})
    finally:
        torch.set_num_threads(threads)
    return rows


def bench_dqn(steps: int = 300, latency_calls: int = 2000,
              rounds: int = 5) -> dict[str, float]:
    """Gradient steps/s of the three batched agents against three separate networks updated
    in a Python loop, and act() latency for all robots.

    The peer is three ``DuelingQNetwork`` (rsl_rl MLP trunk, same sizes), each with its own
    target network and its own Adam (the same ``foreach`` implementation the agents use),
    trained on the same replay with the same batch size, loss and per-network gradient clip,
    under the same torch intra-op thread count as the agents. Both are timed in ``rounds``
    interleaved rounds so machine noise hits both alike."""
    import torch

    from hmrcs_marl.agents.dqn import DQNAgents, DQNConfig, DuelingQNetwork, intra_op_threads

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
    import gymnasium as gym
    import torch

    from hmrcs_marl.agents.dqn import DQNConfig, intra_op_threads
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


#: The training command that regenerates the shipped checkpoint (see hmrcs_marl.checkpoints).
SHIPPED_TRAINING = {"scenario": "paper_sim", "human": "scripted", "num_worlds": 16,
                    "total_steps": 3500, "switch_penalty": 3.0, "intervention_penalty": 0.0,
                    "eval_every": 250, "seed": 2, "stagger_starts": True, "fsa_guidance": 0.8,
                    "safety_depth_penalty": 100.0, "help_penalty": 6.0,
                    "tracking_penalty": 3.0,
                    "dqn": {"double_dqn": True, "learning_rate": 3e-4}}
"""The shipped checkpoint's ``hmrcs train`` command (``hmrcs_marl/checkpoints``); its model is
the final ``checkpoint.pt``."""


#: ``bench train --quick``: the shipped command cut to a few steps, short evaluation episodes.
QUICK_TRAINING = {**SHIPPED_TRAINING, "num_worlds": 2, "total_steps": 20, "max_cycles": 40,
                  "eval_every": 0, "dqn": {**SHIPPED_TRAINING["dqn"], "hidden_dims": (16, 16),
                                           "learning_starts": 8, "batch_size": 8}}
QUICK_EVAL_CYCLES = 200


def bench_train(seeds: tuple[int, ...] = (0, 1, 2), quick: bool = False) -> dict[str, float]:
    """Wall time of training the RLTS from scratch (the shipped checkpoint's command) and
    whether the result meets issue 4's goal against the FSA evaluated in the same run (DDM
    human): at most a quarter of the FSA's switches, no collision, tracking no worse, no more
    interventions. ``quick``: :data:`QUICK_TRAINING`, evaluated on the first 200 steps."""
    from hmrcs_marl.agents.dqn import DQNAgents
    from hmrcs_marl.agents.train import TrainConfig, train

    def train_and_load(out: str) -> Any:
        train(TrainConfig.from_dict(QUICK_TRAINING if quick else SHIPPED_TRAINING), out,
              progress=False)
        agents = DQNAgents.load(f"{out}/checkpoint.pt")
        agents.explore = False
        return agents

    return _against_the_fsa(train_and_load, seeds, quick, tracking_goal=True)


def bench_train_ppo(seeds: tuple[int, ...] = (0, 1, 2), quick: bool = False
                    ) -> dict[str, float]:
    """Wall time of training the PPO supervisor from scratch (the shipped
    ``ppo_paper_sim.toml``) and whether the result meets its goal against the FSA evaluated in
    the same run (DDM human): at most a quarter of the FSA's switches, no collision, no more
    interventions. ``quick``: 2 iterations of 2 worlds, evaluated on the first 200 steps."""
    from hmrcs_marl.agents.ppo import PPOConfig, PPOSupervisor, train_ppo
    from hmrcs_marl.checkpoints import PPO_PAPER_SIM_CONFIG, shipped_checkpoint

    cfg = PPOConfig.from_toml(shipped_checkpoint(PPO_PAPER_SIM_CONFIG))
    if quick:
        cfg = dataclasses.replace(cfg, num_worlds=2, iterations=2, num_steps_per_env=4,
                                  max_cycles=40)
    return _against_the_fsa(lambda out: PPOSupervisor.load(train_ppo(cfg, out)), seeds, quick,
                            tracking_goal=False)


def _against_the_fsa(train_and_load: Any, seeds: tuple[int, ...], quick: bool,
                     tracking_goal: bool) -> dict[str, float]:
    """Time ``train_and_load(folder) -> supervisor``, then evaluate it and the FSA on the same
    seeds (DDM human; ``quick``: the first 200 steps) and check the goal."""
    import tempfile

    from hmrcs_marl.eval.runner import evaluate

    episode = {"max_cycles": QUICK_EVAL_CYCLES} if quick else {}
    with tempfile.TemporaryDirectory() as out:
        t = time.perf_counter()
        supervisor = train_and_load(out)
        wall = time.perf_counter() - t
        ours = evaluate("paper_sim", supervisor, "ddm", list(seeds), **episode)["summary"]
    fsa = evaluate("paper_sim", "fsa", "ddm", list(seeds), **episode)["summary"]
    met = (ours["collisions"] == 0 and ours["switches"] <= fsa["switches"] / 4
           and ours["interventions"] <= fsa["interventions"]
           and (not tracking_goal or ours["mean_tracking_error"] <= fsa["mean_tracking_error"]))
    return {"wall_s": wall, "goal_s": 600.0, "met": float(met),
            "ours_switches": ours["switches"], "fsa_switches": fsa["switches"],
            "ours_tracking": ours["mean_tracking_error"],
            "fsa_tracking": fsa["mean_tracking_error"],
            "ours_interventions": ours["interventions"], "fsa_interventions": fsa["interventions"]}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="hmrcs bench")
    parser.add_argument("what", choices=["env", "vector", "dqn", "train"])
    parser.add_argument("--algo", choices=["dqn", "ppo"], default="dqn",
                        help="train: the RLTS (dqn) or the PPO supervisor (ppo)")
    parser.add_argument("--steps", type=int, default=0)
    parser.add_argument("--quick", action="store_true",
                        help="a smoke run of seconds (its numbers mean little)")
    args = parser.parse_args(argv)
    needs = {"env": ("torch", "mpe2", "vmas"), "vector": ("torch", "vmas"),
             "dqn": ("torch", "rsl_rl"), "train": ("torch", "rsl_rl", "tensorboard")}
    require_peer(args.what, *needs[args.what])
    quick = {k: dict(v) for k, v in QUICK.items()} if args.quick else {k: {} for k in QUICK}
    if args.steps:  # --steps wins over --quick's
        for what in ("env", "vector", "dqn"):
            quick[what]["steps"] = args.steps
    if args.what == "vector":
        _print_vector(quick["vector"])
        return 0
    if args.algo != "dqn" and args.what != "train":
        parser.error("--algo: only with train")
    if args.what == "train":
        ppo = args.algo == "ppo"
        res = (bench_train_ppo if ppo else bench_train)(**quick["train"])
        what = ("quick smoke run (200-step episodes)" if args.quick
                else "ppo_paper_sim.toml" if ppo else "the shipped checkpoint's command")
        if ppo:
            what = f"PPO, {what}"
        ratio = (res["ours_switches"] / res["fsa_switches"] if res["fsa_switches"]
                 else float("nan"))
        seeds = ",".join(str(s) for s in quick["train"].get("seeds", (0, 1, 2)))
        print(f"training from scratch ({what}): {res['wall_s']:.0f} s "
              f"wall, {res['wall_s'] / res['goal_s']:.2f} of the 600 s goal")
        print(f"result vs FSA (same run, DDM human, seeds {seeds}): switches "
              f"{res['ours_switches']:.0f} vs {res['fsa_switches']:.0f} "
              f"(ratio {ratio:.2f}, goal <= 0.25), "
              f"tracking {res['ours_tracking']:.2f} vs {res['fsa_tracking']:.2f} m, "
              f"interventions {res['ours_interventions']:.0f} vs {res['fsa_interventions']:.0f}: "
              f"{'goal met' if res['met'] else 'goal NOT met'}")
        return 0
    if args.what == "dqn":
        res = bench_dqn(**quick["dqn"])
        print(f"batched dueling DQNs (3 agents): {res['batched_grad_steps_per_s']:8.1f} "
              f"gradient steps/s")
        print(f"3 separate networks in a loop:   {res['looped_grad_steps_per_s']:8.1f} "
              f"gradient steps/s")
        print(f"ratio batched / loop: {res['ratio']:.2f}x (goal >= 2x)")
        print(f"act() for all robots: p50 {res['act_p50_ms']:.3f} ms, p99 "
              f"{res['act_p99_ms']:.3f} ms (goal p99 < 1 ms)")
        one = bench_dqn_single(**quick["dqn_single"])
        print(f"one agent on CartPole-v1, whole loop: hmrcs_marl.agents.learn "
              f"{one['ours_steps_per_s']:7.0f} steps/s, plain torch DQN "
              f"{one['plain_steps_per_s']:7.0f} steps/s: ratio {one['ratio']:.2f}x "
              "(goal >= 1x)")
        return 0
    res = bench_env(**quick["env"])
    print(f"hmrcs_v0 (paper_sim, 3 robots): {res['hmrcs_steps_per_s']:9.0f} steps/s  "
          f"{res['hmrcs_robot_steps_per_s']:9.0f} robot-steps/s")
    print(f"MPE simple_spread_v4 (3 agents): {res['mpe_steps_per_s']:9.0f} steps/s  "
          f"{res['mpe_agent_steps_per_s']:9.0f} agent-steps/s")
    print(f"ratio hmrcs_v0 / MPE: {res['ratio']:.2f}x (goal >= 3x)")
    _print_vector(quick["vector"])
    return 0


def _print_vector(kwargs: dict) -> None:
    for row in bench_vector_env(**kwargs):
        print(f"B = {row['worlds']:5d}: HMRCSVectorEnv {row['hmrcs']:10.0f} world-robot-steps/s  "
              f"VMAS navigation {row['vmas']:10.0f} world-agent-steps/s  ratio "
              f"{row['ratio']:.2f}x (CPU time {row['ratio_cpu']:.2f}x; goal at B = 1024: >= 10x)")
    print(f"(both single-threaded, {row['steps']} steps each, interleaved)")


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
