"""``hmrcs bench trace``: what recording a trace costs, against the same run untraced.

Peer: the same env stepped the same way without tracing, in the same process. Rounds
alternate traced and untraced runs (the order flips every round, so machine noise and
warm-up hit both alike); each round gives one ratio and the benchmark prints the median.

* ``hmrcs_v0`` at one world (paper_sim, DDM human, uniformly random orders from a fixed
  stream, the same for both): the step time with ``record_trace=True`` over the step time
  without. The goal is at most +20 %.
* the finishing cost per episode: ``env.trace()`` (copies, events) plus ``save_trace``
  (compressed ``.npz``), against one episode's stepping.
* the vector env at B = 64 and 512 worlds with ``trace_worlds=[0]`` against none: tracing
  one world must not slow the others (the added microseconds per step do not grow with B);
  and the recorder's own per-step copy (``TraceRecorder.record``, timed alone, best of 7) at
  B = 1, 64, 512: the same microseconds whatever B.

``--quick``: a few hundred steps and one round (a smoke run: the numbers mean little).
``--steps N``: steps per measured run (default one paper_sim episode, 2000; the vector env
500).
"""

from __future__ import annotations

import tempfile
import time
import timeit
from pathlib import Path

import numpy as np

from hmrcs_marl.envs import hmrcs_v0
from hmrcs_marl.envs.trace import save_trace
from hmrcs_marl.envs.vector import HMRCSVectorEnv
from hmrcs_marl.eval.bench.common import GOALS

__all__ = ["run", "bench_single", "bench_vector", "bench_record", "QUICK"]

SCENARIO, HUMAN = "paper_sim", "ddm"

#: ``--quick``: the keyword arguments of each measurement.
QUICK = {"single": {"steps": 200, "rounds": 1}, "vector": {"steps": 20, "rounds": 1},
         "vector_sizes": (8,)}

#: The vector env's sizes B of a full run.
VECTOR_SIZES = (64, 512)


def _run_single(traced: bool, actions: np.ndarray, seed: int) -> tuple[float, float, int]:
    """Step hmrcs_v0 through ``actions`` ``[steps, R]``; returns (seconds stepping, seconds
    finishing traces, episodes)."""
    env = hmrcs_v0.parallel_env(scenario=SCENARIO, human=HUMAN, record_trace=traced)
    names = env.possible_agents
    stepping = finishing = 0.0
    episodes = 0
    with tempfile.TemporaryDirectory(prefix="hmrcs-bench-trace-") as tmp:
        t0 = time.perf_counter()
        env.reset(seed=seed)
        for a in actions:
            if not env.agents:
                stepping += time.perf_counter() - t0
                if traced:
                    t1 = time.perf_counter()
                    save_trace(Path(tmp) / f"e{episodes}.npz", env.trace("random"))
                    finishing += time.perf_counter() - t1
                episodes += 1
                t0 = time.perf_counter()
                env.reset(seed=seed + episodes)
            env.step({n: int(a[i]) for i, n in enumerate(names) if n in env.agents})
        stepping += time.perf_counter() - t0
        if traced:  # the last (maybe partial) episode's trace
            t1 = time.perf_counter()
            save_trace(Path(tmp) / "last.npz", env.trace("random"))
            finishing += time.perf_counter() - t1
    env.close()
    return stepping, finishing, episodes + 1


def bench_single(steps: int = 2000, rounds: int = 5, seed: int = 0) -> dict[str, float]:
    """hmrcs_v0 step time with and without tracing (see the module docstring)."""
    rng = np.random.default_rng(seed)
    actions = rng.integers(0, 3, size=(steps, 3))
    _run_single(True, actions[:50], seed)  # warm-up (numba, imports) of both paths
    _run_single(False, actions[:50], seed)
    ratios, plain, traced, finish, eps = [], [], [], [], []
    for r in range(rounds):
        order = (False, True) if r % 2 == 0 else (True, False)
        got = {t: _run_single(t, actions, seed) for t in order}
        plain.append(got[False][0] / steps)
        traced.append(got[True][0] / steps)
        finish.append(got[True][1] / got[True][2])
        eps.append(got[True][0] / got[True][2])
        ratios.append(got[True][0] / got[False][0])
    return {"untraced_us": float(np.median(plain)) * 1e6,
            "traced_us": float(np.median(traced)) * 1e6,
            "ratio": float(np.median(ratios)), "ratios": ratios,
            "finish_ms": float(np.median(finish)) * 1e3,
            "finish_share": float(np.median(np.array(finish) / np.array(eps)))}


def _run_vector(trace_worlds: list[int] | None, num_worlds: int, actions: np.ndarray,
                seed: int) -> float:
    env = HMRCSVectorEnv(num_worlds, scenario=SCENARIO, human=HUMAN, trace_worlds=trace_worlds)
    env.reset(seed=seed)
    t0 = time.perf_counter()
    for a in actions:
        env.step(a)
        env.pop_traces()
    return time.perf_counter() - t0


def bench_vector(num_worlds: int = 64, steps: int = 500, rounds: int = 5,
                 seed: int = 0) -> dict[str, float]:
    """The vector env's step time with ``trace_worlds=[0]`` over none."""
    rng = np.random.default_rng(seed)
    actions = rng.integers(0, 3, size=(steps, num_worlds, 3))
    _run_vector([0], num_worlds, actions[:10], seed)
    _run_vector(None, num_worlds, actions[:10], seed)
    ratios, plain, traced = [], [], []
    for r in range(rounds):
        order = (None, [0]) if r % 2 == 0 else ([0], None)
        got = {str(t): _run_vector(t, num_worlds, actions, seed) for t in order}
        plain.append(got["None"] / steps)
        traced.append(got["[0]"] / steps)
        ratios.append(got["[0]"] / got["None"])
    return {"num_worlds": num_worlds, "untraced_us": float(np.median(plain)) * 1e6,
            "traced_us": float(np.median(traced)) * 1e6, "ratio": float(np.median(ratios)),
            "ratios": ratios}


def bench_record(num_worlds: int, calls: int = 2000) -> float:
    """Microseconds of one ``TraceRecorder.record`` (one traced world of ``num_worlds``), the
    best of 7 repeats of ``calls`` calls on a stepped vector env."""
    env = HMRCSVectorEnv(num_worlds, scenario=SCENARIO, human=HUMAN, trace_worlds=[0])
    env.reset(seed=0)
    actions = np.ones((num_worlds, 3), dtype=np.int64)
    for _ in range(3):
        env.step(actions)
    rec, rewards = env._tracer, np.zeros((num_worlds, 3))

    def one() -> None:
        rec.rows[:] = 10  # (rewrite the same row: the buffer never fills)
        rec.record(actions, rewards)

    return min(timeit.repeat(one, number=calls, repeat=7)) / calls * 1e6


def run(quick: bool = False, steps: int | None = None) -> int:
    """``hmrcs bench trace``: traced against untraced, printed (``steps``: per measured run,
    default 2000; the vector env: 500)."""
    single = dict(QUICK["single"]) if quick else {"steps": 2000, "rounds": 5}
    vector = dict(QUICK["vector"]) if quick else {"steps": 500, "rounds": 5}
    sizes = QUICK["vector_sizes"] if quick else VECTOR_SIZES
    if steps:
        single["steps"] = vector["steps"] = steps
    s = bench_single(**single)
    print(f"hmrcs bench trace: {SCENARIO}, {HUMAN} human, random orders; "
          f"{single['steps']} steps per run, median of {single['rounds']} rounds "
          f"(traced / untraced, same process, alternating)")
    print(f"  hmrcs_v0, 1 world     untraced {s['untraced_us']:8.1f} us/step   traced "
          f"{s['traced_us']:8.1f} us/step   overhead {100 * (s['ratio'] - 1):+6.1f} %  "
          f"({GOALS['trace'].text}; rounds: {', '.join(f'{r:.3f}' for r in s['ratios'])})")
    print(f"  per episode: trace() + save_trace {s['finish_ms']:.1f} ms "
          f"({100 * s['finish_share']:.1f} % of the episode's stepping)")
    for b in sizes:
        v = bench_vector(num_worlds=b, **vector)
        added = v["untraced_us"] * (v["ratio"] - 1)
        print(f"  vector env, B={b:<4}   untraced {v['untraced_us']:8.1f} us/step   "
              f"trace_worlds=[0] {v['traced_us']:8.1f} us/step   overhead "
              f"{100 * (v['ratio'] - 1):+6.1f} % ({added:+.0f} us/step)")
    calls = 50 if quick else 2000
    costs = {b: bench_record(b, calls) for b in (1, *sizes)}
    print("  TraceRecorder.record alone: " + ", ".join(f"B={b}: {us:.1f} us"
                                                      for b, us in costs.items()))
    return 0

