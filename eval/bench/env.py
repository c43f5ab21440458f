"""``hmrcs bench env`` and ``hmrcs bench vector``: the env's step against peers measured in the
same run.

* ``env``: env steps/s and robot-steps/s of ``hmrcs_v0`` (paper_sim, uniformly random orders,
  scripted human) against PettingZoo MPE ``simple_spread_v4`` with 3 agents (the ``mpe2``
  package), both through the ParallelEnv API, interleaved in rounds so machine noise hits both
  alike; then the ``vector`` table.
* ``vector``: world-robot-steps/s of the vector env at B = 1, 64, 1024 against VMAS
  (``navigation``, 3 agents, CPU, same B).

``quick``: a smoke run of seconds, a few steps of each measurement, so the tests run every
benchmark command; its numbers mean little. The peers (mpe2, vmas) come with the ``[dev]``
extra, torch with ``[rl]``.
"""

from __future__ import annotations

import time

import numpy as np

from hmrcs_marl.envs import hmrcs_v0
from hmrcs_marl.envs.vector import HMRCSVectorEnv
from hmrcs_marl.eval.bench.common import GOALS, measurement, require_peer

__all__ = ["bench_env", "bench_vector_env", "run_env", "run_vector", "QUICK"]

#: ``quick``: the keyword arguments of each measurement.
QUICK = {
    "env": {"steps": 100, "rounds": 1},
    "vector": {"batch_sizes": (1, 8), "steps": 20, "chunks": 2},
}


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
    from mpe2 import simple_spread_v4  # lazy: mpe2, the peer, is in [dev] only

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
    # lazy: vmas, the peer, is in [dev] only; torch is the [rl] extra
    import torch
    import vmas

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


def run_env(quick: bool = False, steps: int | None = None) -> int:
    """``hmrcs bench env``: measure and print, then the vector table."""
    require_peer("env", "torch", "mpe2", "vmas")
    kwargs = measurement(QUICK["env"], quick, steps)
    res = bench_env(**kwargs)
    print(f"hmrcs_v0 (paper_sim, 3 robots): {res['hmrcs_steps_per_s']:9.0f} steps/s  "
          f"{res['hmrcs_robot_steps_per_s']:9.0f} robot-steps/s")
    print(f"MPE simple_spread_v4 (3 agents): {res['mpe_steps_per_s']:9.0f} steps/s  "
          f"{res['mpe_agent_steps_per_s']:9.0f} agent-steps/s")
    print(f"ratio hmrcs_v0 / MPE: {res['ratio']:.2f}x ({GOALS['env'].text})")
    return run_vector(quick, steps, checked=True)


def run_vector(quick: bool = False, steps: int | None = None, checked: bool = False) -> int:
    """``hmrcs bench vector``: the vector env against VMAS at each B, printed."""
    if not checked:
        require_peer("vector", "torch", "vmas")
    kwargs = measurement(QUICK["vector"], quick, steps)
    for row in bench_vector_env(**kwargs):
        print(f"B = {row['worlds']:5d}: HMRCSVectorEnv {row['hmrcs']:10.0f} world-robot-steps/s  "
              f"VMAS navigation {row['vmas']:10.0f} world-agent-steps/s  ratio "
              f"{row['ratio']:.2f}x (CPU time {row['ratio_cpu']:.2f}x; at B = 1024: "
              f"{GOALS['vector'].text})")
    print(f"(both single-threaded, {row['steps']} steps each, interleaved)")
    return 0
