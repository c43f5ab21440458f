"""Benchmarks; each prints ratios against a peer measured in the same run.

``hmrcs bench env`` (or ``python -m hmrcs_marl.eval.bench env``): env steps/s and
robot-steps/s of ``hmrcs_v0`` (paper_sim, uniformly random orders, scripted human) against
PettingZoo MPE ``simple_spread_v3`` with 3 agents (the ``mpe2`` package), both through the
ParallelEnv API, interleaved in rounds so machine noise hits both alike.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

__all__ = ["bench_env", "main"]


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
    """Median steps/s of hmrcs_v0 and of MPE simple_spread_v3 over interleaved rounds."""
    from mpe2 import simple_spread_v3

    from hmrcs_marl.envs import hmrcs_v0

    ours, mpe = [], []
    for r in range(rounds):
        ours.append(_steps_per_second(lambda: hmrcs_v0.parallel_env(scenario="paper_sim"),
                                      steps, r))
        mpe.append(_steps_per_second(
            lambda: simple_spread_v3.parallel_env(N=3, max_cycles=25), steps, r))
    h, m = float(np.median(ours)), float(np.median(mpe))
    return {"hmrcs_steps_per_s": h, "hmrcs_robot_steps_per_s": 3 * h,
            "mpe_steps_per_s": m, "mpe_agent_steps_per_s": 3 * m, "ratio": h / m}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="hmrcs bench")
    parser.add_argument("what", choices=["env"])
    parser.add_argument("--steps", type=int, default=2000)
    args = parser.parse_args(argv)
    res = bench_env(args.steps or 2000)
    print(f"hmrcs_v0 (paper_sim, 3 robots): {res['hmrcs_steps_per_s']:9.0f} steps/s  "
          f"{res['hmrcs_robot_steps_per_s']:9.0f} robot-steps/s")
    print(f"MPE simple_spread_v3 (3 agents): {res['mpe_steps_per_s']:9.0f} steps/s  "
          f"{res['mpe_agent_steps_per_s']:9.0f} agent-steps/s")
    print(f"ratio hmrcs_v0 / MPE: {res['ratio']:.2f}x (goal >= 3x)")
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
