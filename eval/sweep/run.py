"""Ablation sweeps: a declared grid of conditions × seeds, run as independent tasks.

A sweep file is TOML with one ``[sweep]`` table (every key: :class:`SweepSpec`'s fields)::

    [sweep]
    name = "human_models"
    seeds = "0-29"                        # the episodes of every cell
    scenario = ["paper_sim", "paper_experiment"]
    supervisor = ["fsa", "rlts"]
    human = ["scripted", "ddm", "ddm+kb"] # "+kb": wrapped by the knowledge base
    [sweep.grid]                          # any scenario field: "section.field" = [values]
    "safety.d_safe" = [1.5, 1.8, 2.1]
    [[sweep.zip]]                         # fields that vary together (equal-length lists)
    "safety.d_safe" = [1.5, 2.1]
    "safety.activation_radius" = [1.9, 2.5]

The cells are the Cartesian product of ``scenario × supervisor × human × each grid key ×
each zip group`` (:func:`expand_cells`). Every key is checked before anything runs
(:func:`load_sweep`): an unknown key, a value the scenario refuses, an unknown model or a
missing checkpoint is a :class:`SweepError` naming the sweep file, the key and the valid
choices; so are a value listed twice (``[2, 2.0]``), a value outside a field's choices
(``human.model``), a ``rlts:FILE`` that is not a checkpoint fitting the scenario, and a grid of
more than :data:`MAX_CELLS` cells (counted before any is built); an empty grid is refused.

Tasks (:func:`plan_tasks`): a cell's seed is one task, and its row is what ``hmrcs eval
--seeds SEED`` gives for the same settings (each episode's seed is the task's seed). A
knowledge-base cell (``human = "NAME+kb"``) learns across its seeds, so its seeds are one
task, a *chain*: in order, on one knowledge base (seed 0 memorizes, later seeds may reload),
``kb_passes`` times on the same file (pass 2 is the paper's "with memory" rerun). With
``kb_chains = K`` the seeds split into K contiguous chains, each from an empty knowledge
base: K tasks that run in parallel (the split is part of the cell: its numbers depend on it).

:func:`run_task` runs one task anywhere (a pool process, a Ray worker) from plain data and
returns plain data; it catches the task's own error and returns it with its traceback. Torch
runs one thread per task, so a row is the same bit for bit on every backend.
:func:`run_sweep` runs the tasks that the results store (:mod:`.sweep_store`) does not hold
yet — ``serial`` (in this process), ``local`` (a process pool) or ``ray`` (Ray core tasks) —
and commits each result as it arrives. One driver runs on a results folder at a time (a
lock on ``OUT/.lock``); the local pool's workers and forkserver end with the driver, however
it ends.
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import dataclasses
import hashlib
import itertools
import json
import math
import multiprocessing
import os
import signal
import socket
import sys
import threading
import time
import traceback
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hmrcs_marl import __version__
from hmrcs_marl.config import Scenario, ScenarioError, available_scenarios, load_scenario

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

__all__ = ["SweepError", "SweepSpec", "Task", "load_sweep", "spec_from_dict", "expand_cells",
           "plan_tasks", "run_task", "run_sweep", "SweepRun", "BACKENDS", "KB_SUFFIX",
           "grid_keys", "cell_id", "scenario_hash", "count_cells", "MAX_CELLS", "LOCK_FILE"]

#: Where a sweep's tasks run: in this process, a local process pool, Ray core tasks.
BACKENDS = ("serial", "local", "ray")

#: The suffix of a human model wrapped by the knowledge base (``"ddm+kb"``).
KB_SUFFIX = "+kb"

#: The most cells a sweep may have (scenario x supervisor x human x each grid key x each zip
#: group): each is validated before anything runs (about 16 ms a cell), so a larger grid is
#: refused at once, naming the count; split it into several sweep files (docs/sweeps.md).
MAX_CELLS = 10_000

#: The lock file of a results folder: one driver at a time (an exclusive ``flock``, released
#: by the kernel when the driver ends, however it ends), holding the driver's pid.
LOCK_FILE = ".lock"

#: How often (s) a pool worker checks that its driver and its forkserver are alive.
WATCH_INTERVAL_S = 0.5

#: Set in a driver's environment while it starts its process pool: the pool's forkserver (a
#: child of the driver that imports this module) then dies with the driver.
_DRIVER_ENV = "HMRCS_SWEEP_DRIVER"


class SweepError(ValueError):
    """A sweep file is invalid; the message names the file, the key and what was expected."""


def _doc(doc: str) -> dict:
    return {"doc": doc}


@dataclass(frozen=True)
class SweepSpec:
    """A sweep: its ``[sweep]`` table, validated (:func:`load_sweep`). The fields are the keys."""

    name: str = field(metadata=_doc("the sweep's name (letters, digits, _ and -); a results "
                                    "folder holds one sweep"))
    seeds: tuple[int, ...] = field(metadata=_doc("the episodes of every cell: \"0-29\", "
                                                 "\"1,3,5\" or a list of integers"))
    scenario: tuple[str, ...] = field(
        default=("paper_sim",),
        metadata=_doc("scenario names or .toml paths (one or a list)"))
    supervisor: tuple[str, ...] = field(
        default=("fsa",), metadata=_doc("a supervisor of hmrcs eval --supervisor (fsa | rlts | "
                                        "rlts:CHECKPOINT; one or a list)"))
    human: tuple[str, ...] = field(
        default=("scripted",),
        metadata=_doc("human models: scripted | ddm | a registered name, each optionally "
                      "with +kb (wrapped by the knowledge base); one or a list"))
    kb_passes: int = field(default=1, metadata=_doc(
        "knowledge-base cells: passes over the seeds on the same knowledge base (2: the "
        "paper's rerun with memory); each pass is reported on its own (kb_pass)"))
    kb_chains: int = field(default=1, metadata=_doc(
        "knowledge-base cells: independent chains the seeds split into (contiguous blocks, "
        "each from an empty knowledge base, one task each)"))
    grid: tuple[tuple[str, tuple[Any, ...]], ...] = field(default=(), metadata=_doc(
        "[sweep.grid]: \"section.field\" = [values] for any scenario field (the human "
        "models' parameters are the [human] section's); each key is a dimension"))
    zip: tuple[tuple[tuple[str, tuple[Any, ...]], ...], ...] = field(default=(), metadata=_doc(
        "[[sweep.zip]]: tables of \"section.field\" = [values] with equal lengths; the i-th "
        "values of one table go together (one dimension per table)"))
    source: str = field(default="<memory>", metadata=_doc("where the spec was read (not a key)"))

    @property
    def keys(self) -> tuple[str, ...]:
        """The grid and zip keys, in cell-parameter order."""
        return tuple(k for k, _ in self.grid) + tuple(k for g in self.zip for k, _ in g)

    def to_dict(self) -> dict[str, Any]:
        """The spec as TOML-like data (``spec_from_dict`` reads it back)."""
        return {"name": self.name, "seeds": list(self.seeds), "scenario": list(self.scenario),
                "supervisor": list(self.supervisor), "human": list(self.human),
                "kb_passes": self.kb_passes, "kb_chains": self.kb_chains,
                "grid": {k: list(v) for k, v in self.grid},
                "zip": [{k: list(v) for k, v in g} for g in self.zip]}


#: The keys of a ``[sweep]`` table (derived from :class:`SweepSpec`).
SPEC_KEYS: tuple[str, ...] = tuple(f.name for f in dataclasses.fields(SweepSpec)
                                   if f.name != "source")


def grid_keys() -> tuple[str, ...]:
    """Every ``section.field`` a grid may vary: the scenario's sections' fields."""
    hints = section_types()
    return tuple(f"{s}.{f.name}" for s, cls in hints.items() for f in dataclasses.fields(cls))


def section_types() -> dict[str, type]:
    """The scenario's sections (its dataclass-typed fields) and their classes."""
    import typing

    hints = typing.get_type_hints(Scenario)
    return {name: t for name, t in hints.items()
            if isinstance(t, type) and dataclasses.is_dataclass(t)}


# --------------------------------------------------------------------------- loading


def load_sweep(path: str | Path) -> SweepSpec:
    """Read and validate a sweep file (see the module). Raises :class:`SweepError`."""
    p = Path(path)
    try:
        text = p.read_bytes().decode("utf-8-sig")
    except FileNotFoundError:
        raise SweepError(f"{p}: no such sweep file") from None
    except OSError as err:
        raise SweepError(f"{p}: cannot read: {err.strerror or err}") from None
    except UnicodeDecodeError:
        raise SweepError(f"{p}: not a UTF-8 text file; a sweep is a TOML file") from None
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise SweepError(f"{p}: not valid TOML: {err}") from None
    return spec_from_dict(raw, source=str(p))


def _strings(value: Any, where: str) -> tuple[str, ...]:
    vals = [value] if isinstance(value, str) else value
    if not isinstance(vals, list) or not vals or not all(isinstance(v, str) for v in vals):
        raise SweepError(f"{where}: expected a name or a non-empty list of names, got "
                         f"{value!r}")
    if len(set(vals)) != len(vals):
        raise SweepError(f"{where}: lists a value twice: {vals!r}")
    return tuple(vals)


def _positive_int(value: Any, where: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise SweepError(f"{where}: expected a positive integer, got {value!r}")
    return value


def _values(key: str, value: Any, where: str) -> tuple[Any, ...]:
    valid = grid_keys()
    if key not in valid:
        section = key.split(".", 1)[0]
        fields = [k for k in valid if k.startswith(f"{section}.")]
        hint = (f"the [{section}] fields are {', '.join(fields)}" if fields else
                f"expected 'section.field' with a section of {', '.join(section_types())}")
        raise SweepError(f"{where}: unknown key {key!r}: {hint}")
    if not isinstance(value, list) or not value:
        raise SweepError(f"{where}.{key}: expected a non-empty list of values, got {value!r}")
    if any(isinstance(v, (dict, list)) for v in value):
        raise SweepError(f"{where}.{key}: expected plain values (numbers, strings, "
                         f"true/false), got {value!r}")
    seen: dict[tuple[str, Any], Any] = {}
    for v in value:
        same = seen.setdefault(_same(v), v)
        if same is not v:
            raise SweepError(f"{where}.{key}: lists a value twice: {same!r} and {v!r} are the "
                             f"same value (two identical cells): {value!r}")
    choices = _choices().get(key)
    if choices is not None:
        bad = [v for v in value if v not in choices]
        if bad:
            raise SweepError(f"{where}.{key}: unknown value(s) {', '.join(map(repr, bad))} "
                             f"(expected one of {', '.join(choices)})")
    return tuple(value)


def _same(value: Any) -> tuple[str, Any]:
    """What makes two grid values the same: ``2`` and ``2.0`` are one number."""
    if isinstance(value, bool):
        return ("bool", value)
    if isinstance(value, (int, float)):
        return ("number", float(value))
    return (type(value).__name__, value)


def _choices() -> dict[str, tuple[str, ...]]:
    """The scenario fields with a fixed set of values, and those values."""
    from hmrcs_marl.config import OBSERVATION_LAYOUTS, SPATIAL_INDEXES
    from hmrcs_marl.human_models import registered_humans

    return {"human.model": tuple(registered_humans()), "sensing.index": SPATIAL_INDEXES,
            "observation.layout": OBSERVATION_LAYOUTS}


def count_cells(spec: SweepSpec) -> int:
    """The number of cells :func:`expand_cells` gives, without building them."""
    n = len(spec.scenario) * len(spec.supervisor) * len(spec.human)
    for _, values in spec.grid:
        n *= len(values)
    for group in spec.zip:
        n *= len(group[0][1])
    return n


def spec_from_dict(raw: dict[str, Any], source: str = "<dict>") -> SweepSpec:
    """Validate TOML-like data into a :class:`SweepSpec`; errors name ``source``.

    Checks every key, builds every cell's scenario (so a value the scenario refuses fails
    here, naming the key), and refuses an empty grid."""
    from hmrcs_marl.eval.runner import parse_seeds

    extra = sorted(set(raw) - {"sweep"})
    if extra or "sweep" not in raw or not isinstance(raw["sweep"], dict):
        raise SweepError(f"{source}: expected one [sweep] table"
                         + (f", got unknown table(s) {', '.join(extra)}" if extra else ""))
    t = raw["sweep"]
    unknown = sorted(set(t) - set(SPEC_KEYS))
    if unknown:
        raise SweepError(f"{source}: [sweep]: unknown key(s) {', '.join(unknown)} (valid: "
                         f"{', '.join(SPEC_KEYS)})")
    for key in ("name", "seeds"):
        if key not in t:
            raise SweepError(f"{source}: sweep.{key}: missing (the sweep's name and its seeds "
                             "are required)")
    name = t["name"]
    if (not isinstance(name, str) or not name
            or not all(c.isalnum() or c in "_-" for c in name)):
        raise SweepError(f"{source}: sweep.name: expected letters, digits, _ or -, got "
                         f"{name!r}")
    seeds_raw = t["seeds"]
    try:
        if isinstance(seeds_raw, str):
            seeds = parse_seeds(seeds_raw)
        elif (isinstance(seeds_raw, list) and seeds_raw
              and all(isinstance(s, int) and not isinstance(s, bool) and s >= 0
                      for s in seeds_raw)):
            seeds = list(seeds_raw)
        else:
            raise ValueError(f"expected \"0-29\", \"1,3,5\" or a list of non-negative "
                             f"integers, got {seeds_raw!r}")
    except ValueError as err:
        raise SweepError(f"{source}: sweep.seeds: {str(err).removeprefix('--seeds: ')}"
                         ) from None
    if len(set(seeds)) != len(seeds):
        raise SweepError(f"{source}: sweep.seeds: lists a seed twice: {seeds_raw!r}")
    grid_raw = t.get("grid", {})
    if not isinstance(grid_raw, dict):
        raise SweepError(f"{source}: sweep.grid: expected a table \"section.field\" = [values]")
    grid = tuple((k, _values(k, v, f"{source}: sweep.grid")) for k, v in grid_raw.items())
    zip_raw = t.get("zip", [])
    if isinstance(zip_raw, dict):
        zip_raw = [zip_raw]
    if not isinstance(zip_raw, list) or not all(isinstance(g, dict) and g for g in zip_raw):
        raise SweepError(f"{source}: sweep.zip: expected [[sweep.zip]] tables of "
                         "\"section.field\" = [values]")
    groups = []
    for i, g in enumerate(zip_raw):
        where = f"{source}: sweep.zip[{i}]"
        group = tuple((k, _values(k, v, where)) for k, v in g.items())
        lengths = {k: len(v) for k, v in group}
        if len(set(lengths.values())) != 1:
            raise SweepError(f"{where}: the lists must have equal lengths, got {lengths}")
        groups.append(group)
    keys = [k for k, _ in grid] + [k for g in groups for k, _ in g]
    twice = sorted({k for k in keys if keys.count(k) > 1})
    if twice:
        raise SweepError(f"{source}: key(s) {', '.join(twice)} appear in more than one of "
                         "sweep.grid and sweep.zip")
    spec = SweepSpec(
        name=name, seeds=tuple(seeds),
        scenario=_strings(t.get("scenario", ["paper_sim"]), f"{source}: sweep.scenario"),
        supervisor=_strings(t.get("supervisor", ["fsa"]), f"{source}: sweep.supervisor"),
        human=_strings(t.get("human", ["scripted"]), f"{source}: sweep.human"),
        kb_passes=_positive_int(t.get("kb_passes", 1), f"{source}: sweep.kb_passes"),
        kb_chains=_positive_int(t.get("kb_chains", 1), f"{source}: sweep.kb_chains"),
        grid=grid, zip=tuple(groups), source=source)
    if spec.kb_chains > len(spec.seeds):
        raise SweepError(f"{source}: sweep.kb_chains: {spec.kb_chains} chains for "
                         f"{len(spec.seeds)} seeds (at most one chain per seed)")
    n = count_cells(spec)
    if n > MAX_CELLS:
        raise SweepError(f"{source}: {n} cells (scenario x supervisor x human x each grid key "
                         f"x each zip group) exceed the limit of {MAX_CELLS} (MAX_CELLS, "
                         "docs/sweeps.md): split the sweep into several files")
    _check_models(spec)
    cells = expand_cells(spec)  # builds every cell's scenario: refuses a bad value here
    if not cells:  # pragma: no cover - every dimension is non-empty
        raise SweepError(f"{source}: the grid is empty: no cell to run")
    return spec


def _check_models(spec: SweepSpec) -> None:
    """Scenarios, supervisors and human models exist (and their extras are installed)."""
    from hmrcs_marl.agents.base import require_rl
    from hmrcs_marl.human_models import registered_humans

    src = spec.source
    for name in spec.scenario:
        try:
            load_scenario(_relative(name, src))
        except ScenarioError as err:
            raise SweepError(f"{src}: sweep.scenario {name!r}: {err} (shipped: "
                             f"{', '.join(available_scenarios())})") from None
    from hmrcs_marl.eval.runner import SUPERVISORS

    # the runner's list is the one source: plain names, and PREFIX:FILE forms
    names = [s for s in SUPERVISORS if ":" not in s]
    prefixes = [s.split(":", 1)[0] + ":" for s in SUPERVISORS if ":" in s]
    for sup in spec.supervisor:
        prefix = next((p for p in prefixes if sup.startswith(p)), None)
        if prefix is not None:
            file = Path(_relative(sup[len(prefix):], src))
            if not sup[len(prefix):] or not file.is_file():
                raise SweepError(f"{src}: sweep.supervisor {sup!r}: no file {file} (expected "
                                 f"one of {', '.join(SUPERVISORS)})")
        elif sup not in names:
            raise SweepError(f"{src}: sweep.supervisor: unknown {sup!r} (expected one of "
                             f"{', '.join(SUPERVISORS)})")
        if _needs_torch(sup):
            require_rl(f"{src}: supervisor {sup!r}", ("torch",))
        if prefix is not None:
            _check_checkpoint(spec, sup, f"{prefix}{file}")
    known = list(registered_humans())
    for human in spec.human:
        base = human.removesuffix(KB_SUFFIX)
        if base not in known:
            why = (" (a sweep's episodes are independent; replay a recording with hmrcs "
                   "eval)" if base.startswith("recorded:") else "")
            raise SweepError(f"{src}: sweep.human: unknown model {human!r}{why} (expected one "
                             f"of {', '.join(known)}, each optionally with {KB_SUFFIX})")
        if human.endswith(KB_SUFFIX):
            require_rl(f"{src}: human {human!r} (the knowledge base)", ("torch",))


def _check_checkpoint(spec: SweepSpec, supervisor: str, resolved: str) -> None:
    """A ``PREFIX:FILE`` supervisor loads (the runner's loader checks every field and tensor)
    and fits each of the sweep's scenarios."""
    from hmrcs_marl.eval.runner import make_supervisor

    src = spec.source
    for name in spec.scenario:
        try:
            make_supervisor(resolved, load_scenario(_relative(name, src)))
        except ValueError as err:  # CheckpointError included
            raise SweepError(f"{src}: sweep.supervisor {supervisor!r} (scenario {name!r}): "
                             f"{err}") from None


def _needs_torch(supervisor: str) -> bool:
    """Every supervisor but the FSA is a torch network."""
    return supervisor != "fsa"


def _resolve_supervisor(supervisor: str, source: str) -> str:
    """``PREFIX:FILE`` with FILE relative to the sweep file's folder; a name as it is."""
    prefix, colon, file = supervisor.partition(":")
    return f"{prefix}:{_relative(file, source)}" if colon else supervisor


def _relative(name: str, source: str) -> str:
    """A path in a sweep file is relative to the file's folder (a name stays a name)."""
    if (name.endswith(".toml") or name.endswith(".pt") or "/" in name) and not Path(
            name).is_absolute() and not source.startswith("<"):
        return str(Path(source).parent / name)
    return name


# --------------------------------------------------------------------------- cells and tasks


def expand_cells(spec: SweepSpec) -> list[dict[str, Any]]:
    """Every cell's parameters, in order: ``{"scenario", "supervisor", "human", grid keys…,
    zip keys…}`` (plus ``"kb_chains"`` for a knowledge-base cell split into chains).

    Raises:
        SweepError: a value the scenario refuses (naming the key and the value).
    """
    dims: list[list[dict[str, Any]]] = [
        [{"scenario": s} for s in spec.scenario],
        [{"supervisor": s} for s in spec.supervisor],
        [{"human": h} for h in spec.human],
    ]
    dims += [[{key: v} for v in values] for key, values in spec.grid]
    dims += [[{k: vals[i] for k, vals in g} for i in range(len(g[0][1]))] for g in spec.zip]
    cells = []
    for combo in itertools.product(*dims):
        params: dict[str, Any] = {}
        for part in combo:
            params.update(part)
        if params["human"].endswith(KB_SUFFIX) and spec.kb_chains > 1:
            params["kb_chains"] = spec.kb_chains
        cells.append(params)
    bases: dict[str, Scenario] = {}
    for params in cells:  # every value checked by the scenario before anything runs
        resolve_scenario(params, spec.source, bases)
    return cells


def resolve_scenario(params: dict[str, Any], source: str = "<sweep>",
                     bases: dict[str, Scenario] | None = None) -> Scenario:
    """The cell's scenario with its grid values applied; ``bases``: the scenarios already
    loaded, by name (each file is read once per call of :func:`expand_cells`)."""
    name = _relative(params["scenario"], source)
    overrides = {k.replace(".", "__"): v for k, v in params.items() if "." in k}
    bases = {} if bases is None else bases
    try:
        if name not in bases:
            bases[name] = load_scenario(name)
        return bases[name].replace(**overrides) if overrides else bases[name]
    except ScenarioError as err:
        keys = ", ".join(f"{k} = {v!r}" for k, v in params.items() if "." in k)
        raise SweepError(f"{source}: the cell {keys} of scenario {params['scenario']!r}: "
                         f"{err}") from None


def _digest(data: Any) -> str:
    return hashlib.sha256(json.dumps(data, sort_keys=True, allow_nan=False).encode()
                          ).hexdigest()[:16]


def cell_id(params: dict[str, Any]) -> str:
    """A cell's id: a hash of its parameters (stable across runs and machines)."""
    return _digest(params)


def scenario_hash(sc: Scenario) -> str:
    """A hash of the resolved scenario (every section, robot and obstacle)."""
    return _digest(sc.to_dict())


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
        return _digest({"cell": self.cell_id, "seeds": list(self.seeds),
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
    :func:`expand_cells`, where already made."""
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
    if not (_needs_torch(params["supervisor"]) or params["human"].endswith(KB_SUFFIX)):
        return lambda: None
    try:
        import torch
    except ImportError:  # the task's own require_rl names the extra
        return lambda: None

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    return lambda: torch.set_num_threads(before)


def run_task(task: dict[str, Any]) -> dict[str, Any]:
    """Run one task (``Task.to_dict()``); returns ``{"task_id", "episodes": [{"seed",
    "kb_pass", "total", "robots", "waits"[, "knowledge_base"]}], "wall_s", "worker"}``, or
    ``{"task_id", "error", "traceback", "wall_s", "worker"}`` when the task raises."""
    import tempfile

    from hmrcs_marl.eval.runner import evaluate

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
        supervisor = _resolve_supervisor(t.params["supervisor"], t.source)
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


# --------------------------------------------------------------------------- backends


def _lost(task: Task, why: str) -> dict[str, Any]:
    return {"task_id": task.task_id, "error": why, "traceback": "", "wall_s": math.nan,
            "worker": "?"}


def _serial(tasks: list[Task], workers: int, address: str | None
            ) -> Iterator[tuple[Task, dict[str, Any]]]:
    for t in tasks:
        yield t, run_task(t.to_dict())


def _die_with_parent() -> None:
    """Linux: this process is sent SIGKILL when its parent ends (``prctl(PR_SET_PDEATHSIG)``);
    elsewhere nothing (the worker's watcher thread still ends it)."""
    if not sys.platform.startswith("linux"):
        return
    import ctypes

    try:
        ctypes.CDLL(None, use_errno=True).prctl(1, int(signal.SIGKILL), 0, 0, 0)
    except (OSError, AttributeError):  # pragma: no cover - no prctl in this libc
        pass


def _alive(pid: int) -> bool:
    """Whether process ``pid`` runs (a zombie, dead but not yet reaped, does not)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except FileNotFoundError:
        if Path("/proc/self/stat").exists():
            return False
    except OSError:
        pass
    else:
        return stat.rsplit(")", 1)[1].split()[0] not in ("Z", "X")
    try:  # no /proc
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        pass
    return True


def _watch(driver: int, parent: int) -> None:
    """A worker's watcher thread: end the worker once its driver or its parent (the
    forkserver) is gone, whatever killed them."""
    while os.getppid() == parent and _alive(driver):
        time.sleep(WATCH_INTERVAL_S)
    os._exit(1)


def _worker_init(driver: int) -> None:
    """A pool worker's initializer: it dies with its forkserver (PDEATHSIG) and, through a
    watcher thread, with the driver, however they die (a SIGKILL included)."""
    parent = os.getppid()
    _die_with_parent()
    if os.getppid() != parent or not _alive(driver):  # gone before PDEATHSIG was set
        os._exit(1)
    threading.Thread(target=_watch, args=(driver, parent), daemon=True,
                     name="hmrcs-sweep-watch").start()


@contextlib.contextmanager
def _forkserver_dies_with(driver: int) -> Iterator[None]:
    """While the pool starts: a forkserver this process starts dies with it (it imports this
    module, which then sets its PDEATHSIG, see the end of the module)."""
    before = os.environ.get(_DRIVER_ENV)
    os.environ[_DRIVER_ENV] = str(driver)
    try:
        yield
    finally:
        if before is None:
            os.environ.pop(_DRIVER_ENV, None)
        else:
            os.environ[_DRIVER_ENV] = before


def _local(tasks: list[Task], workers: int, address: str | None
           ) -> Iterator[tuple[Task, dict[str, Any]]]:
    """A process pool of ``workers`` processes (forkserver: the package is imported once
    and every worker forks from it). At most ``workers`` tasks are in flight, so a worker
    killed by a signal loses those: they are reported as failures and a new pool runs the
    rest. The workers and the forkserver end when the driver ends, however it ends."""
    ctx = multiprocessing.get_context("forkserver")
    ctx.set_forkserver_preload(["hmrcs_marl.eval.sweep.run", "hmrcs_marl.eval.runner"])
    queue = list(reversed(tasks))
    while queue:
        with _forkserver_dies_with(os.getpid()), cf.ProcessPoolExecutor(
                max_workers=workers, mp_context=ctx, initializer=_worker_init,
                initargs=(os.getpid(),)) as pool:
            running: dict[cf.Future, Task] = {}
            broken = False
            while (queue or running) and not broken:
                while queue and len(running) < workers:
                    t = queue.pop()
                    running[pool.submit(run_task, t.to_dict())] = t
                done, _ = cf.wait(running, return_when=cf.FIRST_COMPLETED)
                for fut in done:
                    t = running.pop(fut)
                    try:
                        yield t, fut.result()
                    except cf.process.BrokenProcessPool:
                        broken = True
                        yield t, _lost(t, "the worker process died (killed by a signal?)")
            for t in running.values():  # a broken pool: the rest in flight are lost
                yield t, _lost(t, "the worker process died (killed by a signal?)")


def ray_init_kwargs(workers: int, address: str | None) -> dict[str, Any]:
    """``ray.init`` arguments: the cluster at ``address``, or a local instance of
    ``workers`` CPUs without the dashboard."""
    if address:
        return {"address": address, "log_to_driver": False}
    return {"num_cpus": workers, "include_dashboard": False, "log_to_driver": False}


def _ray(tasks: list[Task], workers: int, address: str | None
         ) -> Iterator[tuple[Task, dict[str, Any]]]:
    """Ray core tasks (one CPU each, no retries: a task is rerun by rerunning the sweep).
    Uses the Ray instance already initialised in this process, else ``ray.init`` on
    ``address`` (a cluster) or a local instance; shuts down only what it started. At most
    ``2 · workers`` tasks are in flight; each result travels back to the driver through
    Ray's object store, and the driver commits it."""
    from hmrcs_marl.extras import require_extra

    require_extra("hmrcs sweep run --backend ray", "ray", ("ray",))
    import ray

    started = not ray.is_initialized()
    if started:
        ray.init(**ray_init_kwargs(workers, address))
    try:
        remote = ray.remote(num_cpus=1, max_retries=0)(run_task)
        queue = list(reversed(tasks))
        running: dict[Any, Task] = {}
        while queue or running:
            while queue and len(running) < 2 * workers:
                t = queue.pop()
                running[remote.remote(t.to_dict())] = t
            ready, _ = ray.wait(list(running), num_returns=1)
            for ref in ready:
                t = running.pop(ref)
                try:
                    yield t, ray.get(ref)
                except ray.exceptions.RayError as err:  # the worker died
                    yield t, _lost(t, f"Ray: {type(err).__name__}: {str(err)[:300]}")
    finally:
        if started:
            ray.shutdown()


_BACKEND_RUNNERS = {"serial": _serial, "local": _local, "ray": _ray}
assert tuple(_BACKEND_RUNNERS) == BACKENDS


# --------------------------------------------------------------------------- a whole sweep


@contextlib.contextmanager
def _driver_lock(out: Path) -> Iterator[None]:
    """One driver per results folder: an exclusive ``flock`` on ``OUT/.lock``, which holds the
    driver's pid; the kernel releases it when the driver ends, however it ends. A second
    driver is refused at once, naming the first one's pid. A read-only folder without the
    file is not locked (nothing can write there)."""
    import fcntl

    from hmrcs_marl.eval.sweep.store import folder_read_only

    lock = out / LOCK_FILE
    try:
        if folder_read_only(out) is not None:  # no write bit: not even root makes the file
            raise PermissionError
        fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o666)
    except OSError:
        try:
            fd = os.open(lock, os.O_RDONLY)
        except OSError:
            yield
            return
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            pid = os.pread(fd, 32, 0).decode("ascii", "replace").strip() or "?"
            raise SweepError(f"{out}: another hmrcs sweep run (pid {pid}) is running on this "
                             f"results folder ({lock} is locked): wait for it to end, stop it "
                             f"(kill {pid}), or use another --out") from None
        mine = f"{os.getpid()}\n".encode()
        with contextlib.suppress(OSError):  # a read-only lock file: locked, pid not shown
            os.pwrite(fd, mine, 0)
            os.ftruncate(fd, len(mine))
        yield
    finally:
        os.close(fd)


@dataclass
class SweepRun:
    """What :func:`run_sweep` did: tasks planned, already stored, run, failed."""

    planned: int
    skipped: int
    ran: int = 0
    failed: int = 0
    failures: list[tuple[dict[str, Any], str]] = field(default_factory=list)
    wall_s: float = 0.0


def run_sweep(spec: SweepSpec, out: str | Path, backend: str = "local",
              workers: int | None = None, address: str | None = None,
              progress: bool = True, announce: Callable[[str], None] | None = None
              ) -> SweepRun:
    """Run the tasks of ``spec`` that ``out``'s results store does not hold yet.

    ``workers``: processes (local) or concurrent Ray tasks; default the machine's cores.
    ``progress``: a tqdm bar on stderr (tasks done / total, failures, ETA). ``announce``
    receives one line with the number of cells, episodes and tasks before anything runs.
    Each result is committed at once (one transaction); a failed task is stored with its
    error and retried by the next run.

    Raises:
        SweepError: an unknown backend, a bad ``workers``, or ``out`` holding another sweep
            (or this sweep's cells from another package version or scenario), a file that is
            not a results store or a corrupt one, a read-only store with tasks to run, or
            another driver on ``out`` (naming its pid). A read-only store with nothing to run
            is reported, not written.
    """
    from hmrcs_marl.eval.sweep.store import SweepStore

    if backend not in BACKENDS:
        raise SweepError(f"--backend: unknown {backend!r} (expected one of "
                         f"{', '.join(BACKENDS)})")
    workers = (os.cpu_count() or 1) if workers is None else workers
    if workers < 1:
        raise SweepError(f"--workers: expected a positive number, got {workers}")
    if address and backend != "ray":
        raise SweepError("--address: only with --backend ray")
    if backend == "ray":  # before the results folder is made
        from hmrcs_marl.extras import require_extra

        require_extra("hmrcs sweep run --backend ray", "ray", ("ray",))
    cells = expand_cells(spec)
    tasks = plan_tasks(spec, cells)
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise SweepError(f"--out {out}: is a file, expected the results folder")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise SweepError(f"--out {out}: cannot create the results folder: "
                         f"{err.strerror or err}") from None
    t0 = time.perf_counter()
    with _driver_lock(out), SweepStore(out / "results.sqlite") as store:
        done = store.done_task_ids()
        todo = [t for t in tasks if t.task_id not in done]
        if store.writable and (todo or not store.recorded(spec, tasks)):
            store.begin(spec, cells, tasks)
        else:  # nothing to record (or nothing may be written): only read
            store.check(spec, tasks)
            if todo:
                raise SweepError(f"{store.path}: {store.read_only_reason()}, and "
                                 f"{len(todo)} of {len(tasks)} task(s) are still to run: make "
                                 "it writable (chmod u+w, and its folder), or use another "
                                 "--out")
        run = SweepRun(planned=len(tasks), skipped=len(tasks) - len(todo))
        episodes = len(cells) * len(spec.seeds)
        if announce is not None:
            kb = sum(c["human"].endswith(KB_SUFFIX) for c in cells)
            passes = f" x {spec.kb_passes} passes on {kb} knowledge-base cell(s)" if (
                kb and spec.kb_passes > 1) else ""
            ro = f" (read-only: {store.read_only_reason()}; nothing written)" if (
                not store.writable) else ""
            announce(f"{spec.name}: {len(cells)} cells x {len(spec.seeds)} seeds = {episodes} "
                     f"episodes{passes}; {len(tasks)} tasks, {run.skipped} already in {out}, "
                     f"{len(todo)} to run ({backend}, {workers} worker(s)){ro}")
        bar = None
        if progress:
            from tqdm import tqdm

            bar = tqdm(total=len(tasks), initial=run.skipped, desc=spec.name, unit="task",
                       file=sys.stderr)
        try:
            for task, result in _BACKEND_RUNNERS[backend](todo, workers, address):
                store.commit(task, result)
                run.ran += 1
                if "error" in result:
                    run.failed += 1
                    run.failures.append((task.params | {"seeds": list(task.seeds)},
                                         result["error"]))
                if bar is not None:
                    bar.set_postfix(failed=run.failed)
                    bar.update(1)
        finally:
            if bar is not None:
                bar.close()
    run.wall_s = time.perf_counter() - t0
    return run


if os.environ.get(_DRIVER_ENV) == str(os.getppid()):  # the forkserver of a sweep's pool
    _die_with_parent()
