"""A sweep file: a declared grid of conditions × seeds, checked before anything runs.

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
each zip group`` (:func:`expand_cells`; a cell's scenario: :func:`resolve_scenario`; its id:
:func:`cell_id`). Every key is checked before anything runs (:func:`load_sweep`): an unknown
key, a value the scenario refuses, an unknown model or a missing checkpoint is a
:class:`SweepError` naming the sweep file, the key and the valid choices; so are a value
listed twice (``[2, 2.0]``), a value outside a field's choices (``human.model``), a
``rlts:FILE`` that is not a checkpoint fitting the scenario, and a grid of more than
:data:`MAX_CELLS` cells (counted before any is built: :func:`count_cells`); an empty grid is
refused.

The cells' tasks: :mod:`~hmrcs_marl.eval.sweep.tasks`; the backends that run them:
:mod:`~hmrcs_marl.eval.sweep.backends`.
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
import sys
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hmrcs_marl.agents.base import require_rl
from hmrcs_marl.agents.registry import (
    SUPERVISOR_FORMS,
    make_supervisor,
    needs_torch,
    supervisor_inputs,
    supervisor_kind,
)
from hmrcs_marl.config import (
    OBSERVATION_LAYOUTS,
    SPATIAL_INDEXES,
    Scenario,
    ScenarioError,
    available_scenarios,
    load_scenario,
)
from hmrcs_marl.eval.runner import parse_seeds
from hmrcs_marl.human_models import registered_humans
from hmrcs_marl.validation import check_keys, is_int

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

__all__ = ["SweepError", "SweepSpec", "SPEC_KEYS", "load_sweep", "spec_from_dict",
           "expand_cells", "resolve_scenario", "KB_SUFFIX", "grid_keys", "section_types",
           "cell_id", "scenario_hash", "stable_hash", "count_cells", "MAX_CELLS",
           "resolve_supervisor"]

#: The suffix of a human model wrapped by the knowledge base (``"ddm+kb"``).
KB_SUFFIX = "+kb"

#: The most cells a sweep may have (scenario x supervisor x human x each grid key x each zip
#: group): each is validated before anything runs (about 16 ms a cell), so a larger grid is
#: refused at once, naming the count; split it into several sweep files (docs/sweeps.md).
MAX_CELLS = 10_000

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
        default=("fsa",), metadata=_doc(f"supervisors of hmrcs eval --supervisor ("
                                        f"{SUPERVISOR_FORMS}; one or a list)"))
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
    if not is_int(value) or value < 1:
        raise SweepError(f"{where}: expected a positive integer, got {value!r}")
    return int(value)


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
    extra = sorted(set(raw) - {"sweep"})
    if extra or "sweep" not in raw or not isinstance(raw["sweep"], dict):
        raise SweepError(f"{source}: expected one [sweep] table"
                         + (f", got unknown table(s) {', '.join(extra)}" if extra else ""))
    t = raw["sweep"]
    check_keys(t, SPEC_KEYS, f"{source}: [sweep]", error=SweepError,
               tail=f"(valid: {', '.join(SPEC_KEYS)})")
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
              and all(is_int(s) and s >= 0 for s in seeds_raw)):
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
    src = spec.source
    for name in spec.scenario:
        try:
            load_scenario(_relative(name, src))
        except ScenarioError as err:
            raise SweepError(f"{src}: sweep.scenario {name!r}: {err} (shipped: "
                             f"{', '.join(available_scenarios())})") from None
    # the registry is the one source of the names (hmrcs_marl.agents.registry)
    for sup in spec.supervisor:
        try:
            supervisor_kind(sup)
        except ValueError as err:  # "supervisor: ..." / "supervisor 'x': ..."
            raise SweepError(f"{src}: sweep.{err}") from None
        resolved = resolve_supervisor(sup, src)
        for file in supervisor_inputs(resolved):
            if not file.exists():
                raise SweepError(f"{src}: sweep.supervisor {sup!r}: no file {file}")
        if needs_torch(sup):
            require_rl(f"{src}: supervisor {sup!r}", ("torch",))
        if resolved != "fsa":
            _check_checkpoint(spec, sup, resolved)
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
    src = spec.source
    for name in spec.scenario:
        try:
            make_supervisor(resolved, load_scenario(_relative(name, src)))
        except ValueError as err:  # CheckpointError included
            raise SweepError(f"{src}: sweep.supervisor {supervisor!r} (scenario {name!r}): "
                             f"{err}") from None


def resolve_supervisor(supervisor: str, source: str) -> str:
    """``PREFIX:FILE`` with FILE relative to the sweep file's folder (a supervisor that reads a
    file); any other name as it is."""
    prefix, colon, file = supervisor.partition(":")
    if colon and supervisor_inputs(supervisor) and not Path(file).is_absolute() and not (
            source.startswith("<")):
        return f"{prefix}:{Path(source).parent / file}"
    return supervisor


def _relative(name: str, source: str) -> str:
    """A path in a sweep file is relative to the file's folder (a name stays a name)."""
    if (name.endswith(".toml") or name.endswith(".pt") or "/" in name) and not Path(
            name).is_absolute() and not source.startswith("<"):
        return str(Path(source).parent / name)
    return name


# --------------------------------------------------------------------------- cells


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


def stable_hash(data: Any) -> str:
    """A short hash of plain data, the same on every machine and run (16 hex digits of the
    SHA-256 of its sorted JSON)."""
    return hashlib.sha256(json.dumps(data, sort_keys=True, allow_nan=False).encode()
                          ).hexdigest()[:16]


def cell_id(params: dict[str, Any]) -> str:
    """A cell's id: a hash of its parameters (stable across runs and machines)."""
    return stable_hash(params)


def scenario_hash(sc: Scenario) -> str:
    """A hash of the resolved scenario (every section, robot and obstacle)."""
    return stable_hash(sc.to_dict())
