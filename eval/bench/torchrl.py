"""``hmrcs bench torchrl``: frames per second of the native TorchRL env through a TorchRL
collector, against the raw vector env and VMAS, measured in the same run.

* ours: :class:`~hmrcs_marl.envs.torchrl.HMRCSTorchRLEnv` (paper_sim, scripted human, B worlds)
  in a ``SyncDataCollector`` with its random policy (``policy=None``: uniformly random orders
  from the action spec), ``device="cpu"``;
* (a) the raw :class:`~hmrcs_marl.envs.vector.HMRCSVectorEnv` (the same B, scenario and human)
  stepped with uniformly random orders drawn each step (numpy): what TorchRL costs on top of
  the simulation (goal: ≥ 0.5×);
* (b) VMAS ``navigation`` (3 agents, CPU, continuous actions) through TorchRL's own
  ``VmasEnv``, same B and collector (goal: ≥ 1×);
* (c) the task's former env, for the record: B copies of ``PettingZooWrapper(hmrcs_v0)`` in a
  ``SerialEnv`` (a fortieth of the steps: it is that much slower).

A frame is one world's step (TorchRL's count: the env's batch elements). Every run is
single-threaded (torch limited to one thread, as numpy is), the measurements alternate in
``rounds`` so machine noise hits all alike, and the figures are each one's median; the CPU-time
ratios (``*_cpu``) are less sensitive to other load on a shared machine. ``steps``: steps per
measured run (default 2000: one paper_sim episode, so the state-dependent costs are covered);
the collector gathers ``chunk`` steps per batch.

``quick``: a smoke run of seconds (B = 8, a few steps of each); its numbers mean little.
"""

from __future__ import annotations

import time
import warnings

import numpy as np

from hmrcs_marl.eval.bench.common import GOALS, measurement, require_peer
from hmrcs_marl.extras import require_extra

__all__ = ["bench_torchrl", "run", "QUICK"]

#: ``quick``: the keyword arguments of the measurement.
QUICK = {"worlds": 8, "steps": 20, "rounds": 1, "chunk": 10}

SCENARIO, HUMAN = "paper_sim", "scripted"

#: The former env's batches (it runs a fortieth of the steps, at least one batch).
_OLD_CHUNK = 10


def _timed(fn) -> tuple[float, float]:
    """(wall, CPU) seconds of ``fn()``."""
    t, c = time.perf_counter(), time.process_time()
    fn()
    return time.perf_counter() - t, time.process_time() - c


def _collect(env, steps: int, chunk: int) -> tuple[float, float]:
    """(wall, CPU) seconds a ``SyncDataCollector`` with the random policy takes for ``steps``
    steps of ``env`` (its construction, first reset and first batch, a warm-up, not
    counted)."""
    from torchrl.collectors import SyncDataCollector

    B = env.batch_size[0]
    with warnings.catch_warnings():  # (SyncDataCollector's rename in torchrl 0.12)
        warnings.simplefilter("ignore", DeprecationWarning)
        collector = SyncDataCollector(env, policy=None, frames_per_batch=B * chunk,
                                      total_frames=B * (steps + chunk), device="cpu")
    try:
        batches = iter(collector)
        next(batches)
        return _timed(lambda: [None for _ in batches])
    finally:
        collector.shutdown()


def _ours(worlds: int, steps: int, chunk: int) -> tuple[float, float]:
    from hmrcs_marl.envs.torchrl import HMRCSTorchRLEnv

    return _collect(HMRCSTorchRLEnv(worlds, scenario=SCENARIO, human=HUMAN, seed=0), steps,
                    chunk)


def _raw(worlds: int, steps: int) -> tuple[float, float]:
    from hmrcs_marl.envs.vector import HMRCSVectorEnv

    env = HMRCSVectorEnv(worlds, scenario=SCENARIO, human=HUMAN)
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    shape, k = (worlds, env.num_robots), env.single_action_space.n
    for _ in range(10):  # (a warm-up, as the collectors' first batch)
        env.step(rng.integers(0, k, shape))

    def loop():
        for _ in range(steps):
            env.step(rng.integers(0, k, shape))

    return _timed(loop)


def _vmas(worlds: int, steps: int, chunk: int) -> tuple[float, float]:
    from torchrl.envs.libs.vmas import VmasEnv

    env = VmasEnv("navigation", num_envs=worlds, device="cpu", continuous_actions=True,
                  n_agents=3, seed=0)
    return _collect(env, steps, chunk)


def _pettingzoo(worlds: int, steps: int, chunk: int) -> tuple[float, float]:
    from torchrl.envs import PettingZooWrapper, SerialEnv

    from hmrcs_marl.envs import hmrcs_v0

    def copy():
        return PettingZooWrapper(hmrcs_v0.parallel_env(scenario=SCENARIO, human=HUMAN),
                                 use_mask=True, return_state=True, categorical_actions=True,
                                 done_on_any=False, seed=0)

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # ("PettingZoo in TorchRL is tested ...")
        return _collect(SerialEnv(worlds, copy), steps, chunk)


def bench_torchrl(worlds: int = 64, steps: int = 2000, rounds: int = 3, chunk: int = 100,
                  pettingzoo: bool = True) -> dict[str, float]:
    """Frames/s (wall and CPU time) of ours, the raw vector env, VMAS and (``pettingzoo``) the
    former PettingZooWrapper path, the medians over ``rounds`` alternated rounds, and the
    ratios ``ours / raw`` and ``ours / vmas``."""
    import torch

    steps = max(chunk, -(-steps // chunk) * chunk)  # whole batches
    old_steps = max(_OLD_CHUNK, steps // 40 // _OLD_CHUNK * _OLD_CHUNK)
    runs = {"ours": lambda: _ours(worlds, steps, chunk), "raw": lambda: _raw(worlds, steps),
            "vmas": lambda: _vmas(worlds, steps, chunk)}
    if pettingzoo:
        runs["pettingzoo"] = lambda: _pettingzoo(worlds, old_steps, _OLD_CHUNK)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    rates: dict[str, list[tuple[float, float]]] = {name: [] for name in runs}
    try:
        for r in range(rounds):
            order = list(runs) if r % 2 == 0 else list(reversed(runs))
            for name in order:
                n = old_steps if name == "pettingzoo" else steps
                wall, cpu = runs[name]()
                rates[name].append((worlds * n / wall, worlds * n / cpu))
    finally:
        torch.set_num_threads(threads)
    out: dict[str, float] = {"worlds": worlds, "steps": steps, "rounds": rounds,
                             "pettingzoo_steps": old_steps if pettingzoo else 0}
    for name, values in rates.items():
        out[name] = float(np.median([w for w, _ in values]))
        out[f"{name}_cpu"] = float(np.median([c for _, c in values]))
    for peer in ("raw", "vmas"):
        out[f"ratio_{peer}"] = out["ours"] / out[peer]
        out[f"ratio_{peer}_cpu"] = out["ours_cpu"] / out[f"{peer}_cpu"]
    return out


def run(quick: bool = False, steps: int | None = None) -> int:
    """``hmrcs bench torchrl``: measure and print."""
    require_peer("torchrl", "torch", "vmas")
    require_extra("hmrcs bench torchrl", "torchrl", ["torchrl"])
    res = bench_torchrl(**measurement(QUICK, quick, steps))
    B = res["worlds"]
    print(f"hmrcs bench torchrl: {SCENARIO}, {HUMAN} human, B = {B}, {res['steps']} steps per "
          f"run, median of {res['rounds']} alternated rounds, single-threaded; frames = world "
          f"steps")
    print(f"  HMRCSTorchRLEnv, SyncDataCollector (random policy) {res['ours']:10.0f} frames/s")
    print(f"  HMRCSVectorEnv, raw (random orders)                {res['raw']:10.0f} frames/s")
    print(f"  VMAS navigation, VmasEnv + SyncDataCollector       {res['vmas']:10.0f} frames/s")
    if res["pettingzoo_steps"]:
        print(f"  PettingZooWrapper x {B} in a SerialEnv (the former task env, "
              f"{res['pettingzoo_steps']} steps) {res['pettingzoo']:10.0f} frames/s")
    print(f"ratio TorchRL env / raw vector env: {res['ratio_raw']:.2f}x (CPU time "
          f"{res['ratio_raw_cpu']:.2f}x; {GOALS['torchrl'].text})")
    print(f"ratio TorchRL env / VMAS navigation: {res['ratio_vmas']:.2f}x (CPU time "
          f"{res['ratio_vmas_cpu']:.2f}x; {GOALS['torchrl_vmas'].text})")
    return 0
