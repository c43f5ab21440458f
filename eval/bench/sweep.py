"""``hmrcs bench sweep``: the same small sweep on every backend, and what each costs per task.

The sweep: paper_sim, FSA, the scripted and the DDM human, 8 seeds each (16 tasks of one
episode; ``--quick``: 2 seeds of a 10 s episode; ``--steps N``: episodes of N steps). It runs

* ``serial`` — in this process, after one warm-up episode: the episode's own time;
* ``local`` with 1 and with 2 workers (goal: 2 workers ≥ 1.8 × one);
* ``ray`` with 2 workers on a local Ray instance started here, loopback only (goal: within
  20 % of the 2-worker process pool); the instance's start is timed on its own, and the
  sweep runs twice on it: ``ray-cold`` (its workers import the package at their first task)
  and ``ray-warm`` (the workers reused, as on a cluster that runs sweep after sweep).

For each: the wall time, tasks per second, the episode's own time (the median task's time
measured inside the task), the start (until the first result, less that task's own time: the
pool or the Ray workers starting, the package imported there) and the overhead per task —
the wall time times the workers, less the tasks' own time, per task: the start spread over
the tasks, task start, argument and result transfer, the driver's commit, idle workers.
Every backend must store the same rows (checked). Speed depends on the machine's free
cores: on a shared machine, compare ratios from one run.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from hmrcs_marl.config import load_scenario
from hmrcs_marl.eval.bench.common import GOALS
from hmrcs_marl.eval.runner import run_episode
from hmrcs_marl.eval.sweep.backends import run_sweep
from hmrcs_marl.eval.sweep.spec import expand_cells, resolve_scenario, spec_from_dict
from hmrcs_marl.eval.sweep.store import SweepStore
from hmrcs_marl.extras import require_extra

__all__ = ["run", "bench_spec"]


def bench_spec(seeds: int, steps: int | None) -> Any:
    """The benchmark's sweep: 2 cells x ``seeds`` (episodes of ``steps`` steps, or the
    scenario's horizon)."""
    sweep: dict[str, Any] = {"name": "bench", "seeds": f"0-{seeds - 1}",
                             "scenario": "paper_sim", "supervisor": "fsa",
                             "human": ["scripted", "ddm"]}
    if steps:
        dt = load_scenario("paper_sim").dt
        sweep["grid"] = {"scenario.horizon": [steps * dt]}
    return spec_from_dict({"sweep": sweep}, source="<bench sweep>")


def _measure(spec: Any, backend: str, workers: int, root: Path, label: str = ""
             ) -> dict[str, Any]:

    label = label or backend
    out = root / f"{label}{workers}"
    t0, c0 = time.perf_counter(), time.time()
    run = run_sweep(spec, out, backend=backend, workers=workers, progress=False)
    wall = time.perf_counter() - t0
    if run.failed:
        raise RuntimeError(f"bench sweep: {backend}: {run.failures[0][1]}")
    with SweepStore(out / "results.sqlite", readonly=True) as store:
        tasks = sorted(store.tasks(), key=lambda t: t["finished_at"])
        rows = store.rows("results")
    own = [t["wall_s"] for t in tasks]
    n = len(tasks)
    # the start: until the first result, less that task's own time (the pool or the Ray
    # workers starting, the package imported there); the overhead: the workers' time not
    # spent inside a task, per task (the start included)
    start = tasks[0]["finished_at"] - c0 - own[0]
    return {"backend": label, "workers": workers, "tasks": n, "wall_s": wall,
            "task_s": float(np.median(own)), "start_s": start,
            "overhead_ms": 1e3 * (wall * workers - sum(own)) / n, "rows": rows}


def run(quick: bool = False, steps: int | None = None) -> int:
    """``hmrcs bench sweep``: run the sweep on every backend and print its table; returns 0
    (1 if the backends' rows differ). ``steps``: episodes of that many steps (``quick``: 200,
    2 seeds; default: the scenario's horizon, 8 seeds)."""
    steps = steps or (200 if quick else None)
    spec = bench_spec(2 if quick else 8, steps)
    require_extra("hmrcs bench sweep", "ray", ("ray",))
    import ray  # lazy: ray is the [ray] extra

    run_episode(resolve_scenario(expand_cells(spec)[0]), "fsa", "scripted", 0)  # warm-up
    results = []
    with tempfile.TemporaryDirectory(prefix="hmrcs-bench-sweep-") as tmp:
        root = Path(tmp)
        results.append(_measure(spec, "serial", 1, root))
        results.append(_measure(spec, "local", 1, root))
        results.append(_measure(spec, "local", 2, root))
        t0 = time.perf_counter()
        started = not ray.is_initialized()  # a caller's instance is used as it is
        if started:
            ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False,
                     _node_ip_address="127.0.0.1")
        ray_start = time.perf_counter() - t0
        try:  # a new instance's workers import the package at their first task: cold, warm
            results.append(_measure(spec, "ray", 2, root, "ray-cold"))
            results.append(_measure(spec, "ray", 2, root, "ray-warm"))
        finally:
            if started:
                ray.shutdown()
    same = all(r["rows"] == results[0]["rows"] for r in results)
    print(f"bench sweep: {spec.name}, 2 cells x {len(spec.seeds)} seeds "
          f"({steps or 'full'} steps per episode); ray start {ray_start:.1f} s (not in its "
          "wall time)")
    print(f"{'backend':<9} {'workers':>7} {'tasks':>5} {'wall_s':>7} {'tasks/s':>7} "
          f"{'episode_s':>9} {'start_s':>7} {'overhead_ms/task':>16}")
    for r in results:
        print(f"{r['backend']:<9} {r['workers']:>7} {r['tasks']:>5} {r['wall_s']:>7.2f} "
              f"{r['tasks'] / r['wall_s']:>7.2f} {r['task_s']:>9.3f} {r['start_s']:>7.2f} "
              f"{r['overhead_ms']:>16.0f}")
    local1, local2, cold, ray2 = results[1:]
    print(f"local 2 workers / 1 worker: {local1['wall_s'] / local2['wall_s']:.2f}x "
          f"({GOALS['sweep_local'].text})")
    print(f"ray 2 workers (warm) / local 2 workers: {local2['wall_s'] / ray2['wall_s']:.2f}x "
          f"({GOALS['sweep_ray'].text}: within 20%); cold: "
          f"{local2['wall_s'] / cold['wall_s']:.2f}x")
    print(f"same rows on every backend: {same}")
    return 0 if same else 1
