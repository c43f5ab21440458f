"""A sweep's tasks: what runs where, as plain data, and how one runs.

A cell's seed is one task (:func:`plan_tasks`), and its row is what ``hmrcs eval --seeds
SEED`` gives for the same settings (each episode's seed is the task's seed). A
knowledge-base cell (``human = "NAME+kb"``) learns across its seeds, so its seeds are one
task, a *chain*: in order, on one knowledge base (seed 0 memorizes, later seeds may reload),
``kb_passes`` times on the same file (pass 2 is the paper's "with memory" rerun). With
``kb_chains = K`` the seeds split into K contiguous chains, each from an empty knowledge
base: K tasks that run in parallel (the split is part of the cell: its numbers depend on it).

:func:`run_task` runs one task anywhere (a pool process, a Ray worker) from plain data and
returns plain data; it catches the task's own error and returns it with its traceback. Torch
runs one thread per task, so a row is the same bit for bit on every backend. The sweep file
and its cells: :mod:`~hmrcs_marl.eval.sweep.spec`; the backends that run the tasks:
:mod:`~hmrcs_marl.eval.sweep.backends`.
"""

from __future__ import annotations

import dataclasses
import os
import socket
import tempfile
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hmrcs_marl import __version__
from hmrcs_marl.agents.registry import needs_torch
from hmrcs_marl.config import Scenario
from hmrcs_marl.eval.runner import evaluate
from hmrcs_marl.eval.sweep.spec import (
    KB_SUFFIX,
    SweepSpec,
    cell_id,
    expand_cells,
    resolve_scenario,
    resolve_supervisor,
    scenario_hash,
    stable_hash,
)

__all__ = ["Task", "plan_tasks", "run_task"]


@dataclass(frozen=True)
class Task:
    """One unit of work: a cell's seed, or a knowledge-base chain (its seeds, in order,
    ``passes`` times on one knowledge base). Plain data, so any worker can run it."""

    params: dict[str, Any]
    seeds: tuple[int, ...]
    passes: int
    scenario_hash: str
    version: str = __version__
    source: str = "<sweep>"

    @property
    def cell_id(self) -> str:
        return cell_id(self.params)

    @property
    def task_id(self) -> str:
        """Hash of the cell, seeds, passes, package version and resolved scenario: a row of
        another version or scenario is another task, never mixed in silently."""
        return stable_hash({"cell": self.cell_id, "seeds": list(self.seeds),
                        "passes": self.passes, "scenario": self.scenario_hash,
                        "version": self.version})

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self) | {"seeds": list(self.seeds)}


def _chains(seeds: tuple[int, ...], k: int) -> list[tuple[int, ...]]:
    """``seeds`` in ``k`` contiguous blocks, the first ones one longer when uneven."""
    size, extra = divmod(len(seeds), k)
    out, start = [], 0
    for i in range(k):
        n = size + (i < extra)
        out.append(seeds[start:start + n])
        start += n
    return out


def plan_tasks(spec: SweepSpec, cells: list[dict[str, Any]] | None = None) -> list[Task]:
    """The sweep's tasks, in cell order (see the module); ``cells``: its
    :func:`~hmrcs_marl.eval.sweep.spec.expand_cells`, where already made."""
    tasks = []
    # workers resolve the spec's relative paths against its folder, wherever their cwd is
    source = spec.source if spec.source.startswith("<") else str(Path(spec.source).resolve())
    bases: dict[str, Scenario] = {}
    for params in expand_cells(spec) if cells is None else cells:
        h = scenario_hash(resolve_scenario(params, spec.source, bases))
        if params["human"].endswith(KB_SUFFIX):
            tasks += [Task(params, chain, spec.kb_passes, h, source=source)
                      for chain in _chains(spec.seeds, spec.kb_chains)]
        else:
            tasks += [Task(params, (s,), 1, h, source=source) for s in spec.seeds]
    return tasks


# --------------------------------------------------------------------------- one task


def _one_torch_thread(params: dict[str, Any]) -> Callable[[], None]:
    """Torch on one thread for a task that uses it (a learned supervisor, the knowledge
    base): the same row bit for bit whatever the worker's cores; returns the undo."""
    if not (needs_torch(params["supervisor"]) or params["human"].endswith(KB_SUFFIX)):
        return lambda: None
    try:
        import torch  # lazy: torch is the [rl] extra (only a task that needs it)
    except ImportError:  # the task's own require_rl names the extra
        return lambda: None

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    return lambda: torch.set_num_threads(before)


def run_task(task: dict[str, Any]) -> dict[str, Any]:
    """Run one task (``Task.to_dict()``); returns ``{"task_id", "episodes": [{"seed",
    "kb_pass", "total", "robots", "waits"[, "knowledge_base"]}], "wall_s", "worker"}``, or
    ``{"task_id", "error", "traceback", "wall_s", "worker"}`` when the task raises."""
    t0 = time.perf_counter()
    t = Task(**{**task, "seeds": tuple(task["seeds"])})
    worker = f"{socket.gethostname()}:{os.getpid()}"
    undo = _one_torch_thread(t.params)
    try:
        sc = resolve_scenario(t.params, t.source)
        if scenario_hash(sc) != t.scenario_hash or t.version != __version__:
            raise RuntimeError(
                f"this worker ({worker}) runs hmrcs-marl {__version__} with scenario hash "
                f"{scenario_hash(sc)}; the driver planned {t.version} / {t.scenario_hash}: "
                "install the same version and scenario files on every worker")
        supervisor = resolve_supervisor(t.params["supervisor"], t.source)
        human = t.params["human"]
        episodes = []
        if human.endswith(KB_SUFFIX):
            with tempfile.TemporaryDirectory(prefix="hmrcs-sweep-kb-") as tmp:
                kb = Path(tmp) / "kb.sqlite"
                for k in range(t.passes):
                    res = evaluate(sc, supervisor, human.removesuffix(KB_SUFFIX),
                                   list(t.seeds), kb=kb)
                    episodes += [ep | {"kb_pass": k + 1} for ep in res["episodes"]]
        else:
            res = evaluate(sc, supervisor, human, list(t.seeds))
            episodes = [ep | {"kb_pass": 1} for ep in res["episodes"]]
        return {"task_id": t.task_id, "episodes": episodes,
                "wall_s": time.perf_counter() - t0, "worker": worker}
    except Exception as err:  # recorded with its traceback; the sweep goes on
        return {"task_id": t.task_id, "error": f"{type(err).__name__}: {err}",
                "traceback": traceback.format_exc(), "wall_s": time.perf_counter() - t0,
                "worker": worker}
    finally:
        undo()
