"""Run a supervisor + human model on a scenario over seeds and collect Table 2 metrics.

Every result is strict JSON data: a value that is not a finite number (the distance to the
nearest obstacle in a scenario without any) is ``None``, so ``json.dumps(result,
allow_nan=False)`` works. Outputs are checked before the first episode (a recording, a
knowledge-base file, the traces, a video): an existing one is replaced only with ``force``.

Traces (``record_trace``, :mod:`hmrcs_marl.envs.trace`): :func:`run_episode` writes its
episode's trace to a file, :func:`evaluate` and :func:`evaluate_memory` one per seed (and
pass) into a folder, named by :func:`trace_file`. ``video``: the episode (for
:func:`evaluate`, the first seed's) rendered to an MP4 or GIF file (:mod:`hmrcs_marl.eval
.video`).
"""

from __future__ import annotations

import math
import sys
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

from tqdm import tqdm

from hmrcs_marl.agents.base import Supervisor, require_rl
from hmrcs_marl.agents.registry import (
    make_supervisor,
    needs_torch,
    scenario_for,
    supervisor_inputs,
)
from hmrcs_marl.config import Scenario, load_scenario
from hmrcs_marl.envs import hmrcs_v0
from hmrcs_marl.envs.trace import save_trace
from hmrcs_marl.eval.figures.video import check_video_path, video_rows, write_video
from hmrcs_marl.eval.metrics import episode_total, summarize
from hmrcs_marl.fileio import OutputError, check_output
from hmrcs_marl.human_models import InterventionRecorder, make_human
from hmrcs_marl.human_models.pool import find_pool, fleet_episode_metrics, with_operators
from hmrcs_marl.human_models.recorded import input_files

__all__ = ["run_episode", "evaluate", "evaluate_memory", "parse_seeds",
           "strict_json_data", "check_fresh_knowledge_bases", "trace_file"]

#: The most episodes one ``--seeds`` may ask for (one run's results are kept in memory).
MAX_SEEDS = 1_000_000


def strict_json_data(value: Any) -> Any:
    """``value`` with every non-finite float (inf, nan) replaced by ``None``, recursively
    through dicts, lists and tuples (tuples become lists)."""
    if isinstance(value, float):  # also numpy's float64
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: strict_json_data(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [strict_json_data(v) for v in value]
    return value


def _progress(seeds: Iterable[int], label: str | None) -> Iterator[int]:
    """The seeds, with a tqdm bar on stderr named ``label`` (none when ``label`` is None)."""
    if label is None:
        yield from seeds
        return
    seeds = list(seeds)
    with tqdm(total=len(seeds), desc=label, unit="episode", file=sys.stderr) as bar:
        for s in seeds:
            bar.set_postfix(seed=s)
            yield s
            bar.update(1)


def run_inputs(scenario: Any, supervisor: Any) -> list[Path]:
    """The files a run reads besides its human model's: the scenario file (when given by
    path) and the supervisor's (``rlts:FILE``, ``benchmarl:PATH``, ...), which an output must
    never replace."""
    files = []
    if isinstance(scenario, (str, Path)) and Path(scenario).is_file():
        files.append(Path(scenario))
    return files + supervisor_inputs(supervisor)


def trace_file(folder: str | Path, seed: int, run_pass: int = 1) -> Path:
    """Where a run writes seed ``seed``'s trace: ``FOLDER/trace_seed<N>.npz`` (the knowledge
    base's later passes: ``trace_seed<N>_pass<K>.npz``)."""
    suffix = "" if run_pass == 1 else f"_pass{run_pass}"
    return Path(folder) / f"trace_seed{seed}{suffix}.npz"


def _check_trace_outputs(folder: str | Path | None, seeds: Iterable[int], passes: int,
                         force: bool, protect: list[Path]) -> None:
    """Make the trace folder and check every trace file a run will write, before it starts."""
    if folder is None:
        return
    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise OutputError(f"{folder}: is a file, expected a folder for the traces (--trace)")
    folder.mkdir(parents=True, exist_ok=True)
    for s in seeds:
        for k in range(1, passes + 1):
            check_output(trace_file(folder, s, k), force=force, protect=protect, what="trace")


def _label(supervisor: Any) -> str:
    return supervisor if isinstance(supervisor, str) else type(supervisor).__name__


def run_episode(
    scenario: str | Scenario = "paper_sim",
    supervisor: str | Supervisor = "fsa",
    human: Any = None,
    seed: int = 0,
    *,
    record_trace: str | Path | None = None,
    video: str | Path | None = None,
    speed: float = 1.0,
    force: bool = False,
    supervisor_label: str | None = None,
    **env_kwargs: Any,
) -> dict[str, Any]:
    """One episode; returns ``{"seed", "total", "robots", "waits"}`` (``waits``: the decision
    waiting time of each intervention, per robot), strict JSON data (see the module).

    ``record_trace``: write the episode's trace to this file (``.npz``); ``video``: render it
    to this ``.mp4``/``.gif`` at ``speed`` × real time. Both are checked before the episode
    and replace an existing file only with ``force``. ``supervisor_label``: the name the
    trace's header gives the supervisor (default: ``supervisor``'s)."""
    if record_trace is not None:
        check_output(record_trace, force=force, protect=run_inputs(scenario, supervisor),
                     what="trace")
    if video is not None:
        video_rows(1, speed)  # (checks speed)
        check_video_path(video, force=force, protect=run_inputs(scenario, supervisor))
    sc = load_scenario(scenario)
    tracing = record_trace is not None or video is not None
    env = hmrcs_v0.parallel_env(scenario=sc, human=human, record_trace=tracing, **env_kwargs)
    sup = make_supervisor(supervisor, env.scenario, env)
    own = scenario_for(sup, env.scenario)  # a supervisor trained in another observation layout
    if own is not env.scenario:
        env.close()
        env = hmrcs_v0.parallel_env(scenario=own, human=human, record_trace=tracing,
                                    **env_kwargs)
    sup.reset()
    obs, infos = env.reset(seed=seed)
    while env.agents:
        obs, _, _, _, infos = env.step(sup.act(obs, infos))
    robots = env.episode_metrics()
    counters = env.engine.counters
    waits = {a: list(counters.waits[0][env._idx(a)]) for a in env.possible_agents}
    duration = int(env.engine.world.step_count[0]) * env.scenario.dt
    operator = env.engine.operator
    pool = find_pool(operator)
    trace = env.trace(supervisor_label or _label(supervisor)) if tracing else None
    env.close()
    out = {"seed": seed, "total": episode_total(robots, duration), "robots": robots,
           "waits": waits}
    if hasattr(operator, "episode_events"):  # a knowledge base: its matches and reloads
        out["knowledge_base"] = operator.episode_events(0)
    if pool is not None:  # a pool of operators: the fleet metrics
        out["fleet"] = fleet_episode_metrics(pool, robots)
    if record_trace is not None:
        save_trace(record_trace, trace, force=force)
    if video is not None:
        write_video(trace, video, speed=speed, force=force)  # (a tqdm bar on stderr)
    return strict_json_data(out)


def evaluate(
    scenario: str | Scenario = "paper_sim",
    supervisor: str | Supervisor = "fsa",
    human: Any = None,
    seeds: list[int] | range = range(10),
    record_humans: str | Path | None = None,
    kb: Any = None,
    *,
    force: bool = False,
    progress: str | None = None,
    record_trace: str | Path | None = None,
    video: str | Path | None = None,
    speed: float = 1.0,
    **env_kwargs: Any,
) -> dict[str, Any]:
    """The ``hmrcs eval --json`` object for these seeds (strict JSON data).

    ``human``: a name (``scripted``, ``ddm``, ``recorded:FILE``, a registered model), an
    operator object, or ``None`` for the scenario's default. One model object serves all
    seeds in order (a recorded human replays episode k at the k-th seed). ``record_humans``:
    write every human intervention of the run to this file (recorded-human format).
    ``kb``: a knowledge-base file (or an open store) wrapped around the human model
    (:class:`~hmrcs_marl.agents.knowledge_base.agent.KnowledgeBaseAgent`); it is shared by the
    seeds in order, so what seed 0 memorizes is reloaded in seed 1.

    ``force``: replace an existing ``record_humans`` file (never the replayed recording,
    never the knowledge base, never any knowledge base), traces and the video. ``progress``: a
    label; shows a tqdm bar on stderr, one step per seed. ``record_trace``: a folder; each
    seed's trace goes to :func:`trace_file` there (the folder is made if missing).
    ``video``: the first seed's episode as an ``.mp4``/``.gif`` file, at ``speed`` × real
    time.

    Raises:
        OutputError: ``record_humans``, a trace or the video must not be written (checked
            before any episode).
        MissingExtraError: an RLTS supervisor or ``kb`` without the ``[rl]`` extra.
    """
    sc = load_scenario(scenario)
    sup_label = supervisor if isinstance(supervisor, str) else type(supervisor).__name__
    if kb is not None:
        require_rl("the knowledge base", ("torch",))
    name = sc.human.model if human is None else human
    model = with_operators(make_human(name), sc)  # the scenario's [operators]: a pool
    recorder = None
    if record_humans is not None:  # never onto what the run reads: a recording, a kb file
        inputs = input_files(model)
        kb_file = kb if isinstance(kb, (str, Path)) else getattr(kb, "path", None)
        if kb_file:
            inputs.append(Path(kb_file))
        inputs += run_inputs(scenario, supervisor)
        recorder = InterventionRecorder(record_humans, sc, force=force, protect=inputs)
    seeds = list(seeds)
    if video is not None:
        video_rows(1, speed)  # (checks speed)
        check_video_path(video, force=force, protect=run_inputs(scenario, supervisor))
    _check_trace_outputs(record_trace, seeds, 1, force, run_inputs(scenario, supervisor))
    if needs_torch(supervisor):
        supervisor = make_supervisor(supervisor, sc)  # load the network once
    if kb is not None:
        # lazy: torch is the [rl] extra
        from hmrcs_marl.agents.knowledge_base.agent import KnowledgeBaseAgent

        model = KnowledgeBaseAgent(model, store=kb)
    episodes = [run_episode(sc, supervisor, model, s, record_humans=recorder,
                            record_trace=None if record_trace is None
                            else trace_file(record_trace, s),
                            video=video if i == 0 else None, speed=speed, force=force,
                            supervisor_label=sup_label, **env_kwargs)
                for i, s in enumerate(_progress(seeds, progress))]
    if recorder is not None:
        recorder.save()
    if kb is not None:
        model.close()
    label = name if isinstance(name, str) else getattr(name, "name", type(name).__name__)
    if kb is not None:
        label = f"kb+{label}"
    return {"scenario": sc.name, "supervisor": sup_label, "human": label,
            "episodes": episodes, "summary": summarize(episodes)}


def parse_seeds(text: str) -> list[int]:
    """``"0-9"`` → 0..9, ``"1,3,5"`` → [1, 3, 5], ``"4"`` → [4]."""
    seeds: list[int] = []
    try:
        for part in text.split(","):
            part = part.strip()
            if "-" in part:
                lo, hi = (int(x) for x in part.split("-", 1))
                if hi < lo:
                    raise ValueError
                if hi - lo >= MAX_SEEDS or len(seeds) + hi - lo >= MAX_SEEDS:
                    raise ValueError(f"--seeds: at most {MAX_SEEDS} seeds, got {text!r}")
                seeds.extend(range(lo, hi + 1))
            else:
                seeds.append(int(part))
    except ValueError as err:
        if str(err).startswith("--seeds"):
            raise
        raise ValueError(f"--seeds: expected e.g. '0-9' or '1,3,5', got {text!r}") from None
    if not seeds or min(seeds) < 0:
        raise ValueError(f"--seeds: expected non-negative seeds, got {text!r}")
    return seeds


def evaluate_memory(
    scenario: str | Scenario = "paper_sim",
    supervisor: str | Supervisor = "fsa",
    human: Any = None,
    seeds: list[int] | range = range(10),
    kb_dir: str | Path = "runs/kb",
    passes: int = 2,
    *,
    force: bool = False,
    progress: str | None = None,
    record_trace: str | Path | None = None,
    **env_kwargs: Any,
) -> list[dict[str, Any]]:
    """The knowledge-base experiment of Table 2: every seed starts from its own empty
    knowledge-base file ``kb_dir/kb_seed<N>.sqlite``, pass 2 (3, …) runs the seed again on the
    same file. Returns one ``hmrcs eval --json`` object per pass.

    ``force``: an existing ``kb_seed<N>.sqlite`` is deleted and started again from empty;
    without it, one is refused before any episode. ``progress``: a label; a tqdm bar per
    pass on stderr (``LABEL``, ``LABEL 2nd``, …), one step per seed. ``record_trace``: a
    folder for each seed's and pass's trace (:func:`trace_file`), checked before any episode
    (an existing trace is replaced only with ``force``).

    Raises:
        OutputError: a knowledge-base file exists and ``force`` is not given.
    """
    require_rl("the knowledge base", ("torch",))
    # lazy: torch is the [rl] extra
    from hmrcs_marl.agents.knowledge_base.agent import KnowledgeBaseAgent

    sc = load_scenario(scenario)
    kb_dir = Path(kb_dir)
    files = {s: kb_dir / f"kb_seed{s}.sqlite" for s in seeds}
    if not force:
        check_fresh_knowledge_bases(files.values())
    _check_trace_outputs(record_trace, seeds, passes, force, run_inputs(scenario, supervisor))
    kb_dir.mkdir(parents=True, exist_ok=True)
    sup_label = supervisor if isinstance(supervisor, str) else type(supervisor).__name__
    if needs_torch(supervisor):
        supervisor = make_supervisor(supervisor, sc)
    name = sc.human.model if human is None else human
    for file in files.values():
        for suffix in ("", "-wal", "-shm"):
            Path(f"{file}{suffix}").unlink(missing_ok=True)
    results = []
    for k in range(passes):
        episodes = []
        bar = None if progress is None else f"{progress}{_pass_suffix(k)}"
        for s in _progress(seeds, bar):
            model = KnowledgeBaseAgent(with_operators(make_human(name), sc), store=files[s])
            episodes.append(run_episode(
                sc, supervisor, model, s, record_trace=None if record_trace is None
                else trace_file(record_trace, s, k + 1), force=force,
                supervisor_label=sup_label, **env_kwargs))
            model.close()
        label = name if isinstance(name, str) else getattr(name, "name", type(name).__name__)
        results.append({"scenario": sc.name, "supervisor": sup_label, "human": f"kb+{label}",
                        "episodes": episodes, "summary": summarize(episodes),
                        "kb_files": [str(files[s]) for s in seeds]})
    return results


def _pass_suffix(k: int) -> str:
    """``""`` for the first pass, then ``" 2nd"``, ``" 3rd"``, ``" 4th"``, …"""
    return "" if k == 0 else {1: " 2nd", 2: " 3rd"}.get(k, f" {k + 1}th")


def check_fresh_knowledge_bases(files: Iterable[str | Path]) -> None:
    """Refuse existing knowledge-base files that a run would start again from empty.

    Raises:
        OutputError: naming the first existing file and the flag that replaces it.
    """
    for file in files:
        if Path(file).exists():
            raise OutputError(f"{file}: knowledge-base file exists; pass --force to start it "
                              "again from empty")
