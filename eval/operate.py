"""``hmrcs operate``: a person is the operator, at a browser console.

::

    hmrcs operate --scenario paper_sim --supervisor rlts --kb mine.sqlite --record me.jsonl
    # prints http://127.0.0.1:8765/?token=... and opens it (--no-browser: only prints it)
    hmrcs eval --scenario paper_sim --supervisor rlts --seeds 0 --human recorded:me.jsonl

The supervisor runs the robots; when one is in distress the page alerts the person, who
takes it over, drives it and hands it back (:mod:`hmrcs_marl.human_models.web`: the
person's input, the queue, the safety rules and the stale-input bound). The person is one more
human model (:class:`~hmrcs_marl.human_models.web.operator.WebOperator`); with ``--kb`` the
knowledge base wraps it, as ``hmrcs eval --kb`` wraps a simulated human, so the second time
the person meets the same trap the memory drives (KT) and the page shows it.

One episode (``--seed``), real-time at ``--speed`` (one step every dt / speed seconds; the page
changes it from 0.25× to 2×). The simulation tick is a task in the server's asyncio loop
(aiohttp). A step takes about a millisecond and runs in the loop. With ``--kb`` every step
runs in one worker thread (the step thread), because one step is long: that of a hand-back
memorizes the intervention (the knowledge base trains its LSTM, seconds), and the page stays
live (and says so) meanwhile; the knowledge base is made, used and closed in that thread only
(its SQLite connection belongs to the thread that opened it).

Outputs, each checked before the server starts (an existing file is replaced only with
``--force``, never an input, never a knowledge base):

* ``--record FILE``: every human intervention in the recorded-human format
  (:mod:`hmrcs_marl.human_models.recorded`), the file rewritten atomically after every
  completed intervention (the header from the start), so a crash of the browser or the
  server loses nothing completed; replayed with ``--human recorded:FILE`` on the same seed
  and supervisor it gives the same trajectories, bit for bit. The recording holds the
  person's interventions (HT) only: a ``--kb`` session's KT stretches come from the knowledge
  base, which the session changed, so it replays bit for bit with ``--kb`` on a copy of the
  knowledge base as it was *before* the session (none, if the session created it), which
  memorizes and trains as the session did (``docs/operate.md``).
* ``--trace FILE``: the episode's trace (``docs/traces.md``; ``hmrcs plot``, ``hmrcs render``).

At the end the page shows the episode's Table 2 row and the command prints it (the same metrics
as ``hmrcs eval``; ``--json``: the ``hmrcs eval --json`` object, plus ``console``: the tick
and input timings). Ctrl-C stops the run: the recording (with the intervention in progress)
and the knowledge base are closed cleanly, and the metrics so far are printed.
"""

from __future__ import annotations

import asyncio
import functools
import logging
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from hmrcs_marl.agents.base import require_rl
from hmrcs_marl.agents.registry import SUPERVISOR_FORMS, make_supervisor, scenario_for
from hmrcs_marl.config import load_scenario
from hmrcs_marl.envs import hmrcs_v0
from hmrcs_marl.envs.trace import save_trace
from hmrcs_marl.eval.metrics import episode_total, summarize
from hmrcs_marl.eval.runner import run_inputs, strict_json_data
from hmrcs_marl.fileio import check_output
from hmrcs_marl.human_models.recorded import InterventionRecorder, save_recording
from hmrcs_marl.human_models.web.operator import DistressTimes, WebOperator, scene_of
from hmrcs_marl.human_models.web.protocol import check_speed, state_message
from hmrcs_marl.human_models.web.server import require_aiohttp
from hmrcs_marl.metrics import METRICS
from hmrcs_marl.validation import documented, from_mapping, is_int

__all__ = ["OperateConfig", "OperateSession", "FlushingRecorder", "operate", "DEFAULT_PORT"]

log = logging.getLogger("hmrcs_marl.operate")

#: The port ``hmrcs operate`` listens on unless ``--port`` says another (0: any free one).
DEFAULT_PORT = 8765


@dataclass(frozen=True)
class OperateConfig:
    """Everything ``hmrcs operate`` takes; each field is one flag (``--field-name``)."""

    scenario: str = documented("paper_sim", "name or path of a scenario TOML")
    supervisor: str = documented("fsa", f"task supervisor: {SUPERVISOR_FORMS}")
    kb: str | None = documented(None, "wrap the person in a knowledge base stored in FILE "
                                "(SQLite; created if missing)")
    record: str | None = documented(None, "write every human intervention to FILE (JSON Lines, "
                                    "flushed per intervention; replay with --human "
                                    "recorded:FILE)")
    trace: str | None = documented(None, "write the episode's trace to FILE (.npz)")
    seed: int = documented(0, "the episode's seed")
    speed: float = documented(1.0, "simulation speed, 0.25 to 2 (× real time)")
    port: int = documented(DEFAULT_PORT, "port to listen on (0: any free port)")
    host: str = documented("127.0.0.1", "address to listen on (other than 127.0.0.1 lets other "
                           "machines in, with the token)")
    max_cycles: int | None = documented(None, "end the episode after N steps (default: the "
                                        "scenario's horizon)")
    no_browser: bool = documented(False, "only print the URL; do not open a browser")
    json: bool = documented(False, "print one JSON object at the end (strict: a missing number "
                            "is null)")
    force: bool = documented(False, "replace an existing --record or --trace FILE (never an "
                             "input or a knowledge base)")

    def __post_init__(self) -> None:
        check_speed(self.speed)
        if not is_int(self.port) or not 0 <= self.port <= 65535:
            raise ValueError(f"--port: expected 0 to 65535, got {self.port!r}")
        if not is_int(self.seed) or self.seed < 0:
            raise ValueError(f"--seed: expected an integer >= 0, got {self.seed!r}")
        if self.max_cycles is not None and (not is_int(self.max_cycles) or self.max_cycles < 1):
            raise ValueError(f"--max-cycles: expected a positive number of steps, got "
                             f"{self.max_cycles!r}")

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> OperateConfig:
        """Build from a dict, rejecting unknown keys (names them)."""
        return from_mapping(cls, data)


class FlushingRecorder(InterventionRecorder):
    """An :class:`~hmrcs_marl.human_models.recorded.InterventionRecorder` that rewrites its
    file (atomically) at every episode start and after every completed intervention."""

    def reset(self) -> None:
        super().reset()
        self._flush()

    def _close(self, r: int) -> None:
        super()._close(r)
        self._flush()

    def _flush(self) -> None:
        done = sorted(self.interventions, key=lambda iv: (iv["episode"], iv["time_s"],
                                                          iv["robot"]))
        save_recording(self.path, self.scenario.name, self.scenario.dt, done,
                       episodes=self.episode + 1)


def _percentiles(values: list[float]) -> dict[str, Any]:
    if not values:
        return {"n": 0, "p50": None, "p99": None, "max": None}
    a = np.asarray(values)
    return {"n": int(a.size), "p50": float(np.percentile(a, 50)),
            "p99": float(np.percentile(a, 99)), "max": float(a.max())}


class OperateSession:
    """One ``hmrcs operate`` run: the env, its supervisor, the person (behind the knowledge
    base with ``kb``), the console and the tick. Outputs are checked when it is made.

    ``kb_config``: the knowledge base's :class:`~hmrcs_marl.agents.knowledge_base.agent.
    KnowledgeBaseConfig` (or a dict of its fields; default: Table 1's, as ``hmrcs eval
    --kb``), e.g. fewer training epochs.

    Raises:
        OutputError: ``record`` or ``trace`` must not be written.
        MissingExtraError: aiohttp (``[operate]``) or, with ``kb`` or a learned supervisor,
            torch (``[rl]``) is missing.
    """

    def __init__(self, config: OperateConfig, kb_config: Any = None):
        require_aiohttp("hmrcs operate")
        c = self.config = config
        sc = load_scenario(c.scenario)
        inputs = run_inputs(c.scenario, c.supervisor) + ([Path(c.kb)] if c.kb else [])
        if c.record is not None:
            check_output(c.record, force=c.force, protect=inputs, what="recording")
        if c.trace is not None:
            check_output(c.trace, force=c.force, protect=inputs, what="trace")
            if c.record is not None and Path(c.trace).resolve() == Path(c.record).resolve():
                raise ValueError(f"--trace: {c.trace} is the --record file too")
        if c.kb is not None:
            require_rl("the knowledge base", ("torch",))
        self.web = WebOperator(port=c.port, host=c.host, speed=c.speed)
        self.web.paced_externally = True
        self.console = self.web.console
        #: the step thread (used with a knowledge base: see the module docstring)
        self.pool = ThreadPoolExecutor(1, thread_name_prefix="hmrcs-step")
        human: Any = self.web
        self.kb = None
        if c.kb is not None:
            from hmrcs_marl.agents.knowledge_base.agent import KnowledgeBaseAgent  # torch

            human = self.kb = self.pool.submit(KnowledgeBaseAgent, self.web, store=c.kb,
                                               config=kb_config).result()
        self.human_label = getattr(human, "name", "web")
        recorder = (FlushingRecorder(c.record, sc, force=c.force, protect=inputs)
                    if c.record is not None else None)
        self.supervisor = make_supervisor(c.supervisor, sc)
        sc = scenario_for(self.supervisor, sc)  # (its own observation layout, if it has one)
        self.env = hmrcs_v0.parallel_env(scenario=sc, human=human, record_humans=recorder,
                                         record_trace=True, max_cycles=c.max_cycles)
        # per tick (ms): the step itself (the supervisor and env.step); the state message
        # (built from the infos, json.dumps, queued for every page: sending is the pages'
        # writers' work, outside the tick); the whole tick but the step (latching the input
        # and the state); the tick's start after its due time; the speed it ran at
        self.step_ms: list[float] = []
        self.state_ms: list[float] = []
        self.tick_overhead_ms: list[float] = []
        self.lateness_ms: list[float] = []
        self.tick_speed: list[float] = []
        self.url: str | None = None
        self._infos: dict[str, dict[str, Any]] = {}
        self._reset = False
        self._outputs_closed: set[str] = set()  #: what close() has closed so far
        self._closed = False

    # ------------------------------------------------------------------ the run
    async def run(self, on_url: Any = None) -> dict[str, Any]:
        """Serve the console, run the episode in real time, return the result (see
        :meth:`result`); the server stops and the outputs are closed however it ends."""
        try:
            self.url = await self.console.start()
            if on_url is not None:
                on_url(self.url)
            await self._episode()
            result = self.result()
            self.console.finish({**result, "metrics": [
                {"name": m.name, "unit": m.unit, "description": m.description}
                for m in METRICS]})
            await self.console.drain(2.0)  # (the pages receive the end before it stops)
            return result
        finally:
            await self.close()

    async def _episode(self) -> None:
        env, c = self.env, self.config
        R = len(env.possible_agents)
        # the scene first: a page may connect while the reset runs in the step thread
        self.console.reset_episode(scene_of(env.scenario, supervisor=c.supervisor,
                                            human=self.human_label, seed=c.seed), R,
                                   env.scenario.dt)
        self.supervisor.reset()
        obs, infos = await self._in_step_thread(functools.partial(env.reset, seed=c.seed))
        self._reset = True
        self._infos = dict(infos)
        self._distress = DistressTimes(R)
        self.console.publish(self._state(0.0))
        loop = asyncio.get_running_loop()
        while env.agents:
            person = await self.console.next_tick()
            start = time.perf_counter()
            self.lateness_ms.append(max(0.0, loop.time() - self.console.tick_due) * 1e3)
            self.tick_speed.append(self.console.speed)
            self.web.latch(person)
            if self.kb is not None:  # (in the step thread; a hand-back's trains)
                obs, infos, step_s = await self._threaded_step(
                    obs, infos, person.hand_back and self.web.driving >= 0)
            else:  # (the usual step, ~1 ms: in the loop, no thread hand-off)
                obs, infos, step_s = self._step(obs, infos)
            self._infos.update(infos)
            built = time.perf_counter()
            self.console.publish(self._state(step_s * 1e3))
            end = time.perf_counter()
            self.step_ms.append(step_s * 1e3)
            self.state_ms.append((end - built) * 1e3)
            self.tick_overhead_ms.append((end - start - step_s) * 1e3)

    async def _in_step_thread(self, fn: Any) -> Any:
        """``fn()`` in the step thread with a knowledge base, else here."""
        if self.kb is None:
            return fn()
        return await asyncio.get_running_loop().run_in_executor(self.pool, fn)

    async def _threaded_step(self, obs: Any, infos: Any, hand_back: bool
                             ) -> tuple[Any, Any, float]:
        """One step in the step thread. A hand-back's memorizes the intervention (trains
        the LSTM, seconds): the pages stay live and, after half a second, are told why
        nothing moves."""
        future = asyncio.get_running_loop().run_in_executor(self.pool, self._step, obs, infos)
        loop = asyncio.get_running_loop()
        while not future.done():
            done, _ = await asyncio.wait({future}, timeout=0.5)
            if not done:
                self.console.busy = ("the knowledge base is memorizing the intervention "
                                     "(training its LSTM)…" if hand_back else
                                     "a step is taking long…")
                self.console.publish(self.console.last_state, record=False)
        if self.console.busy is not None:  # (input sent meanwhile waited for the step)
            self.console.held_at = loop.time()
        self.console.busy = None
        return future.result()

    def _step(self, obs: Any, infos: Any) -> tuple[Any, Any, float]:
        """One step: the supervisor's orders, then env.step."""
        start = time.perf_counter()
        actions = self.supervisor.act(obs, infos)
        obs, _, _, _, infos = self.env.step(actions)
        return obs, infos, time.perf_counter() - start

    def _state(self, step_ms: float) -> dict[str, Any]:
        """The ``state`` message after a step, from the env's infos."""
        env = self.env
        names = env.scenario.mode_names
        rows = [self._infos[a] for a in env.possible_agents]
        world = env.engine.world
        t = float(world.time[0])
        distress = np.array([bool(i["in_distress"]) for i in rows])
        alive = world.alive[0].copy()
        extra = {"wait_s": np.array([i["waiting_s"] for i in rows]),
                 "ht": np.array([i["interventions"] for i in rows]),
                 "kt": np.array([i["reloads"] for i in rows]),
                 "collided": np.array([bool(i["collided"]) for i in rows]),
                 "kb_memory": np.array([int(i.get("kb_memory", -1)) for i in rows])}
        return state_message(
            t, int(world.step_count[0]), np.array([i["position"] for i in rows]),
            np.array([i["desired_position"] for i in rows]),
            [names[i["mode"]] if i["mode"] >= 0 else None for i in rows],
            np.array([i["intervention"] for i in rows]),
            np.array([i["decision_information"] for i in rows]), distress,
            self._distress.update(t, distress), self._distress.since, alive, extra,
            world.detected[0].any(axis=0), self.web.driving, self.web.latched.velocity,
            step_ms) | {"steps": int(env.engine.max_cycles), "notes": self.web.take_notes()}

    def _timings(self, speed: float | None) -> dict[str, Any]:
        """The tick's timings (ms) at one speed (None: all)."""
        c = self.console
        keep = [speed is None or v == speed for v in self.tick_speed]
        delays = [d * 1e3 for d, v in zip(c.apply_delays, c.apply_speeds)
                  if speed is None or v == speed]
        return {"ticks": int(sum(keep)),
                **{name: _percentiles([x for x, k in zip(values, keep) if k]) for name, values
                   in (("step_ms", self.step_ms), ("state_ms", self.state_ms),
                       ("tick_overhead_ms", self.tick_overhead_ms))},
                "input_to_step_ms": _percentiles(delays)}

    def result(self) -> dict[str, Any]:
        """The ``hmrcs eval --json`` object of the episode so far (one episode), plus
        ``console``: the tick's timings (ms: the step, the state message, the whole tick
        beside the step, a new input's arrival to the step that applied it; also per speed,
        ``at_speed``), each state's send to a page (in the page's writer, outside the tick)
        and the number of rejected messages."""
        env, c = self.env, self.config
        robots = env.episode_metrics()
        counters = env.engine.counters
        waits = {a: list(counters.waits[0][i]) for i, a in enumerate(env.possible_agents)}
        duration = int(env.engine.world.step_count[0]) * env.scenario.dt
        episode = {"seed": c.seed, "total": episode_total(robots, duration), "robots": robots,
                   "waits": waits}
        if self.kb is not None:
            episode["knowledge_base"] = self.kb.episode_events(0)
        console = {**self._timings(None),
                   "tick_lateness_ms": _percentiles(self.lateness_ms),
                   "input_age_at_step_ms": _percentiles([d * 1e3 for d in
                                                         self.console.input_ages]),
                   "send_ms": _percentiles([d * 1e3 for d in self.console.send_s]),
                   "at_speed": {f"{v:g}": self._timings(v)
                                for v in sorted(set(self.tick_speed))},
                   "rejected_messages": self.console.rejected_count,
                   "t_s": float(env.engine.world.time[0])}
        return strict_json_data({
            "scenario": env.scenario.name, "supervisor": c.supervisor,
            "human": self.human_label, "episodes": [episode], "summary": summarize([episode]),
            "console": console})

    async def close(self) -> None:
        """Stop the server; then, after a step in progress (in the step thread, with a
        knowledge base), close the env (its recording: the intervention in progress is
        saved), save the trace and close the knowledge base. Each is closed even when one
        before it fails or is interrupted (a second Ctrl-C); the session counts as closed
        only once all are, so a close that did not finish may be called again (as
        :func:`operate` does)."""
        if self._closed:
            return
        try:
            if "console" not in self._outputs_closed:
                await self.console.stop()
                self._outputs_closed.add("console")
        finally:
            if self.kb is None:
                self._close_outputs()
            else:  # (queued behind a step in progress: the knowledge base may be training)
                if self.console.busy:
                    log.warning("waiting for the knowledge base to finish memorizing before "
                                "it closes")
                self.pool.submit(self._close_outputs).result()
        self.pool.shutdown(wait=True)
        self._closed = True

    def _close_outputs(self) -> None:
        """Close the env (its recording), the knowledge base and save the trace, each however
        the others fare (an error or a second Ctrl-C in one is raised once all have run);
        a step that completed is not run again by a later call."""
        steps = [("env", self.env.close), ("trace", self._save_trace)]
        if self.kb is not None:
            steps.append(("kb", self.kb.close))
        first: BaseException | None = None
        for name, step in steps:
            if name in self._outputs_closed:
                continue
            try:
                step()
                self._outputs_closed.add(name)
            except BaseException as err:  # noqa: BLE001 - the others still close; raised below
                first = first or err
        if first is not None:
            raise first

    def _save_trace(self) -> None:
        if self.config.trace is not None and self._reset:
            save_trace(self.config.trace, self.env.trace(self.config.supervisor),
                       force=self.config.force)


def operate(config: OperateConfig, on_url: Any = None) -> dict[str, Any]:
    """Run one ``hmrcs operate`` session to its end; returns :meth:`OperateSession.result`.
    Ctrl-C ends it early: the outputs are closed and the result so far is returned with
    ``"interrupted": true``."""
    session = OperateSession(config)
    try:
        return asyncio.run(session.run(on_url))
    except KeyboardInterrupt:
        if not session._closed:  # (interrupted before the loop ran its clean-up)
            asyncio.run(session.close())
        return {**session.result(), "interrupted": True} if session._reset else {
            "interrupted": True}
