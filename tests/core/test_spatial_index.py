"""The grid neighbour search (``[sensing] index = "grid"``) is the dense one, bit for bit.

A uniform grid over the sensor range lets a robot measure only the obstacles and robots near
it (issue 17, :mod:`hmrcs_marl.world`); the dense search measures every one. What a user sees
must not depend on the choice. Each case here runs the same episodes twice, in lockstep, once
with ``sensing__index="dense"`` and once with ``"grid"`` (each env with its own supervisor,
human model and action generator), and after every reset and every step asserts that the two
agree exactly:

* everything the env hands out, as the digests of ``tests/test_step_bit_for_bit.py`` hash it
  (observations, the actions taken, rewards, terminations and truncations with the agents
  left, infos, ``state()``; at an episode's end the episode metrics, the waits and the trace):
  the running digests of the two runs are compared after each step, so a mismatch names the
  step and the component;
* the world's arrays (:data:`WORLD_ARRAYS`) byte for byte, and the dense ``[W, R, O]`` /
  ``[W, R, R]`` views (:data:`WORLD_VIEWS`, which the grid may hold as lazy objects) as
  ``np.asarray(x)`` and through the indexing the library uses on them: ``x[0]``,
  ``x[mask]`` (a ``[W, R]`` bool mask), ``x[wi, ri]`` (index arrays) and ``x[w, r]``.

Each scene is checked to contain its hard case (collisions happen, a newly detected obstacle
gets latched, two obstacles tie in distance, a robot leaves the obstacles' bounding box, ...),
so no case passes on a scene where the grid has nothing to get wrong. The first tests check
that the comparison itself sees a single-ulp change.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import pytest
from helpers.digests import COMPONENTS as STEP_COMPONENTS
from helpers.digests import Digest, ReplayingOperator, step_header
from helpers.scenes import robot

from hmrcs_marl._neighbours import GRID_MIN_SPARED, auto_index, expected_grid_visits
from hmrcs_marl.agents.fsa import FSASupervisor
from hmrcs_marl.config import (
    ScenarioError,
    available_scenarios,
    load_scenario,
)
from hmrcs_marl.envs import hmrcs_v0
from hmrcs_marl.envs.vector import HMRCSVectorEnv
from hmrcs_marl.eval.bench.fleet import tiled_paper
from hmrcs_marl.scenarios import generate_scenario
from hmrcs_marl.world import World

#: The two searches compared: the first is the reference.
INDEXES = ("dense", "grid")

#: World arrays compared byte for byte after every reset and step.
WORLD_ARRAYS = (
    "time", "position", "velocity", "est_position", "est_velocity", "alive", "collided",
    "mode", "potential", "min_obstacle_distance", "nearest_detected_distance",
    "nearest_robot_distance", "near_obstacle", "decision_information", "true_tracking_error",
    "desired_position", "desired_velocity", "tracking_error", "fused_velocity", "hold_anchor",
    "awaiting_reset", "last_safe_position", "nearest_visible_distance",
)

#: The dense ``[W, R, O]`` and ``[W, R, R]`` arrays; the grid may give lazy objects for them.
WORLD_VIEWS = ("detected", "obstacle_distance", "obstacle_visible", "true_obstacle_distance",
               "robot_distance", "true_robot_distance")

#: The digest components: those of test_step_bit_for_bit, and the actions each run took.
COMPONENTS = (*STEP_COMPONENTS, "actions")

PAPER = load_scenario("paper_sim")


# ---------------------------------------------------------------------- comparison
def _first_difference(want: np.ndarray, got: np.ndarray) -> str:
    """Where two arrays of one dtype and shape first differ in their bits, and the values."""
    a = np.ascontiguousarray(want).reshape(-1).view(np.uint8).reshape(want.size, -1)
    b = np.ascontiguousarray(got).reshape(-1).view(np.uint8).reshape(got.size, -1)
    i = int(np.flatnonzero((a != b).any(axis=1))[0])
    at = np.unravel_index(i, want.shape)
    return f"first at {tuple(int(k) for k in at)}: dense {want[at]!r}, grid {got[at]!r}"


def assert_same_bits(want: Any, got: Any, what: str) -> None:
    """``got`` (an array or anything ``np.asarray`` takes) is ``want`` in dtype, shape and
    every byte (so ``-0.0 != 0.0`` and NaN payloads count)."""
    want, got = np.asarray(want), np.asarray(got)
    if want.dtype != got.dtype or want.shape != got.shape:
        raise AssertionError(f"{what}: dense {want.dtype}{want.shape}, grid {got.dtype}"
                             f"{got.shape}")
    if np.ascontiguousarray(want).tobytes() != np.ascontiguousarray(got).tobytes():
        raise AssertionError(f"{what}: grid differs from dense ({_first_difference(want, got)})")


def assert_same_view(dense: Any, grid: Any, what: str, mask: np.ndarray) -> None:
    """A ``[W, R, ...]`` view of the grid world equals the dense one whole and through the
    row selections the library makes (``x[0]``, ``x[mask]``, ``x[wi, ri]``, ``x[w, r]``)."""
    assert_same_bits(dense, grid, what)
    W, R = mask.shape
    wi, ri = np.nonzero(mask)
    for label, key in (("[0]", 0), ("[mask]", mask), ("[wi, ri]", (wi, ri)),
                       ("[~mask]", ~mask), (f"[{W - 1}, {R - 1}]", (W - 1, R - 1)),
                       ("[none]", (wi[:0], ri[:0]))):
        assert_same_bits(dense[key], grid[key], f"{what}{label}")


def assert_same_world(dense: World, grid: World, where: str, rng: np.random.Generator) -> None:
    """Every array of :data:`WORLD_ARRAYS` and view of :data:`WORLD_VIEWS` is the same."""
    for name in WORLD_ARRAYS:
        assert_same_bits(getattr(dense, name), getattr(grid, name), f"{where}: world.{name}")
    masks = (rng.random(dense.alive.shape) < 0.5, np.asarray(dense.near_obstacle))
    for name in WORLD_VIEWS:
        d, g = getattr(dense, name), getattr(grid, name)
        for mask in masks:
            assert_same_view(d, g, f"{where}: world.{name}", mask)


def assert_same_digests(d: list[dict[str, Digest]], where: str) -> None:
    """The running digests of the dense and grid runs agree, component by component."""
    changed = [k for k in COMPONENTS if d[0][k].hex() != d[1][k].hex()]
    assert not changed, f"{where}: {changed} differ between index=dense and index=grid"


def check_index(world: World, want: str) -> None:
    """The world resolved ``[sensing] index`` to ``want``."""
    assert world.index == want, f"world.index is {world.index!r}, expected {want!r}"


@dataclass
class Seen:
    """What the dense run's scene held (each test asserts its hard case was there)."""

    steps: int = 0
    collisions: bool = False  # a robot collided
    newly_latched: bool = False  # a newly detected obstacle got detected
    near: bool = False  # a detected obstacle within the activation radius (avoidance rows)
    row_tie: bool = False  # two detected obstacles at exactly one distance within activation
    visible_tie: bool = False  # two visible obstacles at exactly one distance
    robot_tie: bool = False  # two other robots at exactly one distance within sensor range
    outside: bool = False  # a robot outside the obstacles' bounding box
    robots_in_range: bool = False  # another robot within the sensor range
    robots_near: bool = False  # another robot within the robot activation radius
    contact: bool = False  # two robots closer than 2 robot radii
    estimate_differs: bool = False  # estimated and true obstacle and robot distances differ
    metrics: dict | None = None  # the last episode's episode_metrics() (hmrcs_v0)

    def watch(self, w: World) -> None:
        sc = w.scenario
        self.collisions |= bool(w.collided.any())
        self.near |= bool(np.asarray(w.near_obstacle).any())
        detected = np.asarray(w.detected)
        self.newly_latched |= bool(detected[..., w.newly_detected].any())
        od = np.asarray(w.obstacle_distance)
        row = np.where(detected & (od < sc.safety.activation_radius), od, np.inf)
        self.row_tie |= _tied(row)
        self.visible_tie |= _tied(np.where(np.asarray(w.obstacle_visible), od, np.inf))
        rd = np.asarray(w.robot_distance)
        self.robot_tie |= _tied(np.where(rd <= sc.sensing.sensor_range, rd, np.inf))
        self.robots_in_range |= bool((rd <= sc.sensing.sensor_range).any())
        self.robots_near |= bool((rd < sc.safety.robot_activation_radius).any())
        self.contact |= bool((np.asarray(w.true_robot_distance) < 2 * sc.safety.robot_radius)
                             .any())
        self.estimate_differs |= bool(
            not np.array_equal(od, np.asarray(w.true_obstacle_distance))
            and not np.array_equal(rd, np.asarray(w.true_robot_distance)))
        if w.num_obstacles:
            lo, hi = w.obstacles.min(axis=0), w.obstacles.max(axis=0)
            self.outside |= bool(((w.position < lo) | (w.position > hi)).any())


def _tied(d: np.ndarray) -> bool:
    """Two finite entries of one ``[..., n]`` row are exactly equal."""
    if d.shape[-1] < 2:
        return False
    s = np.sort(d, axis=-1)
    return bool(((s[..., 1:] == s[..., :-1]) & np.isfinite(s[..., 1:])).any())


# ---------------------------------------------------------------------- lockstep runs
Human = str | Callable[[], Any]


def _human(spec: Human) -> Any:
    """A human model's name (the scenario's [operators] pool applies), or a fresh object."""
    return spec if isinstance(spec, str) else spec()


def run_parallel_pair(scenario: Any, *, human: Human = "ddm", orders: str = "random",
                      seeds: tuple[int, ...] = (0,), max_cycles: int | None = None,
                      record_trace: bool = False, want_index: str = "grid",
                      tamper: Callable[[Any, int], None] | None = None,
                      **overrides: Any) -> Seen:
    """``hmrcs_v0`` episodes with index=dense and index=grid, compared after every reset and
    step (orders ``"fsa"``: an FSASupervisor per run; ``"random"``: uniform, one generator
    per run with the same seed; ``"mt"``: always the first order, MT, whose motion task
    leaves no avoidance: robots run into each other). ``tamper(grid_env, step)`` changes the
    grid run after each step (the tests of the comparison itself). ``want_index``: what the
    second run's ``world.index`` resolves to."""
    envs = [hmrcs_v0.parallel_env(scenario=scenario, human=_human(human), max_cycles=max_cycles,
                                  record_trace=record_trace, sensing__index=ix, **overrides)
            for ix in INDEXES]
    check_index(envs[0].engine.world, "dense")
    check_index(envs[1].engine.world, want_index)
    sups = [FSASupervisor(e.scenario) if orders == "fsa" else None for e in envs]
    rngs = [np.random.default_rng(11) for _ in envs]
    digests = [{k: Digest() for k in COMPONENTS} for _ in envs]
    seen, masks = Seen(), np.random.default_rng(5)
    for seed in seeds:
        last = []
        for env, sup, d in zip(envs, sups, digests):
            if sup is not None:
                sup.reset()
            obs, infos = env.reset(seed=seed)
            d["obs"].feed(obs)
            d["infos"].feed(infos)
            d["state"].feed(env.state())
            last.append((obs, infos))
        where = f"seed {seed}, reset"
        assert_same_digests(digests, where)
        assert_same_world(envs[0].engine.world, envs[1].engine.world, where, masks)
        seen.watch(envs[0].engine.world)
        step = 0
        while envs[0].agents:
            step += 1
            for i, (env, sup, rng, d) in enumerate(zip(envs, sups, rngs, digests)):
                obs, infos = last[i]
                if sup is not None:
                    actions = sup.act(obs, infos)
                elif orders == "mt":
                    actions = {a: 0 for a in env.agents}
                else:
                    actions = {a: int(rng.integers(env.action_space(a).n)) for a in env.agents}
                obs, rewards, terms, truncs, infos = env.step(actions)
                if i == 1 and tamper is not None:
                    tamper(env, step)
                d["actions"].feed(actions)
                d["obs"].feed(obs)
                d["rewards"].feed(rewards)
                d["dones"].feed([terms, truncs, list(env.agents)])
                d["infos"].feed(infos)
                d["state"].feed(env.state())
                last[i] = (obs, infos)
            where = f"seed {seed}, step {step}"
            assert_same_digests(digests, where)
            assert_same_world(envs[0].engine.world, envs[1].engine.world, where, masks)
            seen.watch(envs[0].engine.world)
            seen.steps += 1
        seen.metrics = envs[0].episode_metrics()
        for env, d in zip(envs, digests):
            d["metrics"].feed(env.episode_metrics())
            c = env.engine.counters
            d["metrics"].feed([list(c.waits[0][r]) for r in range(env.engine.num_robots)])
            if record_trace:
                trace = env.trace(supervisor=orders)
                d["trace"].feed([step_header(trace), trace.arrays, trace.events])
        assert_same_digests(digests, f"seed {seed}, end of episode")
    for env in envs:
        env.close()
    return seen


_COUNTERS = ("switches", "interventions", "reloads", "collisions", "min_obstacle_distance",
             "tracking_error_sum", "max_tracking_error", "steps", "time_to_target")


def run_vector_pair(num_worlds: int, scenario: Any, steps: int, *, human: Human = "ddm",
                    orders: str = "random", max_cycles: int | None = None,
                    trace_world: int | None = None, want_index: str = "grid",
                    **overrides: Any) -> tuple[Seen, int]:
    """``HMRCSVectorEnv`` with index=dense and index=grid for ``steps`` steps (auto-resets
    included), compared after every step; returns what the scene held and the number of
    worlds that were auto-reset."""
    traced = None if trace_world is None else [trace_world]
    envs = [HMRCSVectorEnv(num_worlds, scenario=scenario, human=_human(human),
                           max_cycles=max_cycles, trace_worlds=traced, sensing__index=ix,
                           **overrides) for ix in INDEXES]
    check_index(envs[0].engine.world, "dense")
    check_index(envs[1].engine.world, want_index)
    sups = [FSASupervisor(e.scenario) if orders == "fsa" else None for e in envs]
    rngs = [np.random.default_rng(7) for _ in envs]
    digests = [{k: Digest() for k in COMPONENTS} for _ in envs]
    seen, masks, resets = Seen(), np.random.default_rng(5), 0
    seeds = list(range(3, 3 + num_worlds))
    infos_of = []
    for env, d in zip(envs, digests):
        obs, infos = env.reset(seed=seeds)
        d["obs"].feed(obs)
        d["infos"].feed(infos)
        d["state"].feed(env.state())
        infos_of.append(infos)
    assert_same_digests(digests, "reset")
    assert_same_world(envs[0].engine.world, envs[1].engine.world, "reset", masks)
    seen.watch(envs[0].engine.world)
    R = envs[0].num_robots
    for step in range(1, steps + 1):
        for i, (env, sup, rng, d) in enumerate(zip(envs, sups, rngs, digests)):
            if sup is not None:
                infos = infos_of[i]
                actions = sup.act_batch(infos["estimated_position"],
                                        infos["nearest_detected_obstacle"],
                                        infos["decision_information"])
            else:
                actions = rng.integers(0, env.single_action_space.n, (num_worlds, R))
            obs, rewards, terms, truncs, infos = env.step(actions)
            if sup is not None and "_final" in infos:
                sup.reset_worlds(np.flatnonzero(infos["_final"]))
            d["actions"].feed(np.asarray(actions))
            d["obs"].feed(obs)
            d["rewards"].feed(rewards)
            d["dones"].feed([terms, truncs])
            d["infos"].feed(infos)
            d["state"].feed(env.state())
            infos_of[i] = infos
        if "_final" in infos_of[0]:
            resets += int(np.sum(infos_of[0]["_final"]))
        where = f"step {step}"
        assert_same_digests(digests, where)
        assert_same_world(envs[0].engine.world, envs[1].engine.world, where, masks)
        seen.watch(envs[0].engine.world)
        seen.steps += 1
    for env, d in zip(envs, digests):
        d["metrics"].feed({k: getattr(env.engine.counters, k) for k in _COUNTERS})
        if trace_world is not None:
            for trace in env.pop_traces() + [env.trace(trace_world)]:
                d["trace"].feed([step_header(trace), trace.arrays, trace.events])
    assert_same_digests(digests, "end")
    return seen, resets


# ---------------------------------------------------------------------- the comparison fails
def test_the_comparison_sees_one_ulp_in_a_world_array():
    """A grid run whose potential is one ulp off at step 3 fails, naming step and array."""
    def tamper(env, step):
        if step == 3:
            w = env.engine.world
            w.potential[0, 1] = np.nextafter(w.potential[0, 1], np.inf)

    with pytest.raises(AssertionError, match=r"step 3: world\.potential: grid differs"):
        run_parallel_pair("paper_sim", max_cycles=10, tamper=tamper)


def test_the_comparison_sees_another_episode():
    """Runs of two seeds differ (UWB noise): the digests say 'obs'."""
    d = [{k: Digest() for k in COMPONENTS} for _ in range(2)]
    for dig, seed in zip(d, (0, 1)):
        env = hmrcs_v0.parallel_env(scenario="paper_experiment", human="ddm")
        env.reset(seed=seed)
        for _ in range(5):
            obs, *_ = env.step({a: 0 for a in env.agents})
        dig["obs"].feed(obs)
    assert_same_digests([d[0], d[0]], "one run")
    with pytest.raises(AssertionError, match=r"two seeds: \['obs'\] differ"):
        assert_same_digests(d, "two seeds")


class _WrongRows:
    """A lazy-looking view that is right as a whole but wrong for one row selection."""

    def __init__(self, x: np.ndarray, wrong: str):
        self.x, self.wrong = x, wrong

    def __array__(self, dtype=None, copy=None):
        return self.x if dtype is None else self.x.astype(dtype)

    def __getitem__(self, key):
        out = np.array(self.x[key])
        kind = ("mask" if isinstance(key, np.ndarray) else
                "index" if isinstance(key, tuple) and isinstance(key[0], np.ndarray) else
                "int")
        if kind == self.wrong and out.size:
            out.reshape(-1)[-1] = -out.reshape(-1)[-1] + 1.0
        return out


@pytest.mark.parametrize("wrong", ["int", "mask", "index"])
def test_the_comparison_sees_a_wrong_row_selection(wrong):
    rng = np.random.default_rng(0)
    x = rng.random((3, 4, 5))
    mask = np.array([[1, 0, 1, 0], [0, 0, 1, 1], [1, 1, 0, 0]], dtype=bool)
    assert_same_view(x, _WrongRows(x, "nothing"), "x", mask)
    with pytest.raises(AssertionError, match=r"x\[.*\]: grid differs"):
        assert_same_view(x, _WrongRows(x, wrong), "x", mask)


def test_the_comparison_tells_minus_zero_from_zero():
    with pytest.raises(AssertionError, match="first at"):
        assert_same_bits(np.zeros(3), np.array([0.0, -0.0, 0.0]), "x")


# ---------------------------------------------------------------------- the index chosen
def _row(n: int, layout: str = "nearest"):
    """paper_sim with obstacles in a row 2 m apart far below its robots, making ``n``
    obstacles + robots, in the observation ``layout``: each robot's search visits a few."""
    obstacles = [{"position": [2.0 * i, -40.0]} for i in range(n - len(PAPER.robots))]
    return PAPER.replace(obstacles=obstacles, observation__layout=layout)


def _lanes(robots, obstacles):
    return generate_scenario("lanes", robots=robots, obstacles=obstacles, seed=0,
                             observation_layout="nearest",
                             lane_groups=max(1, round((robots / 4) ** 0.5)))


def _clutter(obstacles):
    return generate_scenario("clutter", robots=3, obstacles=obstacles, seed=0,
                             observation_layout="nearest",
                             side=max(20.0, round((55.0 * obstacles) ** 0.5, 1)))


# the answers measured by hmrcs bench fleet (docs/fleet.md, "Which index auto picks": the
# grid/dense column), and the paper layout, which reads every pair (dense)
@pytest.mark.parametrize(("scenario", "want"), [
    ("paper_sim", "dense"),
    ("paper_experiment", "dense"),
    (PAPER.replace(observation__layout="nearest"), "dense"),
    ("fleet_100", "grid"),  # (its layout is nearest)
    (load_scenario("fleet_100").replace(observation__layout="paper"), "dense"),
    (tiled_paper(11), "grid"),  # 33 robots / 88 obstacles: count-based auto said dense
    (tiled_paper(8), "dense"),  # 24 / 64
    (tiled_paper(11, "paper"), "dense"),
    (_lanes(10, 30), "dense"),
    (_lanes(30, 90), "grid"),  # 120 candidates: count-based auto said dense
    (_clutter(80), "dense"),
    (_clutter(800), "grid"),
], ids=["paper_sim", "paper_experiment", "paper_sim-nearest", "fleet_100", "fleet_100-paper",
        "tiled-33x88", "tiled-24x64", "tiled-33x88-paper", "lanes-10x30", "lanes-30x90",
        "clutter-3x80", "clutter-3x800"])
def test_auto_picks_the_index_measured_faster(scenario, want):
    """``auto``: the grid with the nearest layout where it spares each robot at least
    GRID_MIN_SPARED of the candidates the dense search measures, dense otherwise and with the
    paper layout; an explicit choice is kept whatever the scene."""
    sc = load_scenario(scenario)
    assert sc.sensing.index == "auto"
    assert World(sc).index == auto_index(sc) == want
    for ix in INDEXES:
        assert World(sc.replace(sensing__index=ix)).index == ix


def test_auto_turns_to_the_grid_at_the_candidates_it_spares():
    # a row of obstacles far from the robots: each robot's search visits a few of them, so
    # the candidates spared grow with the row; the grid from GRID_MIN_SPARED spared on
    spared = {n: n - 1 - expected_grid_visits(_row(n)) for n in range(90, 121)}
    first = min(n for n, k in spared.items() if k >= GRID_MIN_SPARED)
    assert auto_index(_row(first)) == "grid" and auto_index(_row(first - 1)) == "dense"
    assert 0 < first - 1 - GRID_MIN_SPARED < 10  # (a few visited)
    assert auto_index(_row(first, "paper")) == "dense"


def test_auto_keeps_dense_where_the_search_would_visit_everything():
    # 200 obstacles packed within one search box (0.25 m apart): the grid would visit every
    # one from a robot among them, so it spares none — dense, though the count is large
    obstacles = [{"position": [20.0 + 0.25 * (i % 14), -20.0 + 0.25 * (i // 14)]}
                 for i in range(200)]
    sc = PAPER.replace(obstacles=obstacles, observation__layout="nearest")
    assert expected_grid_visits(sc) > 200
    assert World(sc).index == "dense"
    # the same 200 obstacles spread over a row: the grid
    assert World(_row(203)).index == "grid"


def test_an_unknown_index_is_refused_naming_the_field():
    with pytest.raises(ScenarioError, match=r"sensing\.index: expected one of auto, dense, "
                                            r"grid, got 'kd'"):
        PAPER.replace(sensing__index="kd")


# ---------------------------------------------------------------------- the paper's scenes
@pytest.mark.parametrize("scenario", available_scenarios())
def test_every_shipped_scenario_briefly(scenario):
    """Random orders for 40 steps (the longer cases below name each scenario)."""
    seen = run_parallel_pair(scenario, human="ddm", max_cycles=40)
    assert seen.steps == 40


@pytest.mark.parametrize(("scenario", "human", "orders", "seeds", "max_cycles", "extra"), [
    # FSA, DDM human, the whole episode (2000 steps), traced
    pytest.param("paper_sim", "ddm", "fsa", (1,), None, {}, marks=pytest.mark.slow),
    # UWB positioning and the velocity disturbance (paper_experiment ships both)
    ("paper_experiment", "scripted", "fsa", (0,), 800, {}),
    # random orders: help orders, holds, collisions
    ("paper_sim", "ddm", "random", (4, 5), 500, {}),
    # a pool of two operators, the most urgent robot first
    ("paper_sim", "ddm", "random", (2,), 600,
     {"operators__count": 2, "operators__policy": "most_urgent"}),
    # the fixed-size observation
    ("paper_sim", "scripted", "fsa", (0,), 900, {"observation__layout": "nearest"}),
], ids=["fsa-ddm", "experiment-uwb", "random", "pool-most-urgent", "nearest"])
def test_paper_scenarios(scenario, human, orders, seeds, max_cycles, extra):
    seen = run_parallel_pair(scenario, human=human, orders=orders, seeds=seeds,
                             max_cycles=max_cycles, record_trace=True, want_index="grid",
                             **extra)
    assert seen.near and seen.newly_latched


def test_uwb_noise_and_disturbance_on_paper_sim():
    """Estimated and true distances differ (each has its own array); the disturbance moves
    the robots off their commanded velocity; outliers hit the filter's gate."""
    seen = run_parallel_pair("paper_sim", human="ddm", seeds=(3,), max_cycles=400,
                             uwb__enabled=True, uwb__outlier_rate=0.05,
                             dynamics__disturbance_std=0.05)
    assert seen.estimate_differs and seen.near


def test_fsa_with_a_replaying_operator():
    """The memory (KT) stack and failed reloads (test_step_bit_for_bit's operator)."""
    seen = run_parallel_pair("paper_sim", human=ReplayingOperator, orders="fsa", seeds=(2,),
                             max_cycles=900)
    assert seen.near


@pytest.mark.slow
def test_fsa_with_the_knowledge_base():
    """The real knowledge base (small LSTM): it memorizes robot_1's first trap from the DDM
    human and reloads it at the second, reading the obstacle views through the Situation."""
    from hmrcs_marl.agents.knowledge_base.agent import KnowledgeBaseAgent
    from hmrcs_marl.human_models import make_human

    def kb():
        return KnowledgeBaseAgent(make_human("ddm"), config={"epochs": 20, "hidden_units": 16})

    seen = run_parallel_pair("paper_sim", human=kb, orders="fsa", seeds=(0,))
    assert seen.metrics["robot_1"]["reloads"] >= 1  # the case reached the KT stack


# ---------------------------------------------------------------------- generated scenes
def _generated(kind: str, robots: int, obstacles: int, **options: Any):
    if kind == "lanes":  # (one group has no room for the traps of 40 crossing robots)
        options.setdefault("lane_groups", 1 if robots <= 10 else 2)
    if kind == "clutter" and robots > 10:  # a field small enough for robots to meet
        options.setdefault("side", 40.0)
    return generate_scenario(kind, robots=robots, obstacles=obstacles, seed=1, crossing=True,
                             trap_rate=0.2, **options)


@pytest.mark.parametrize("kind", ["lanes", "warehouse", "clutter"])
@pytest.mark.parametrize(("robots", "obstacles", "layout"),
                         [(10, 30, "paper"), (40, 120, "nearest")])
def test_generated_scenes(kind, robots, obstacles, layout):
    """Crossing motion tasks (robot-robot neighbours), random orders."""
    sc = _generated(kind, robots, obstacles)
    seen = run_parallel_pair(sc, human="ddm", max_cycles=250, observation__layout=layout)
    assert seen.near and seen.robots_in_range


def test_generated_scene_with_uwb_and_nearest_layout_in_the_vector_env():
    sc = _generated("clutter", 30, 90)
    seen, resets = run_vector_pair(3, sc, 130, human="scripted", max_cycles=60, trace_world=2,
                                   uwb__enabled=True, dynamics__disturbance_std=0.05,
                                   observation__layout="nearest")
    assert resets == 6 and seen.near


# ---------------------------------------------------------------------- hard cases
def _cells_scene(**overrides: Any):
    """Obstacles on the grid's cell boundaries: at integer multiples of the sensor range
    (3 m), negative ones included, every other one newly detected. Robots drive between two
    rows (at exactly equal distance from both: ties), start on cell corners outside the
    obstacles' bounding box and drive away from it, sit at exactly the sensor range from an
    obstacle, or far from everything."""
    step = PAPER.sensing.sensor_range
    obstacles = [{"position": [step * i, step * j], "newly_detected": bool((i + j) % 2)}
                 for i in range(-2, 7) for j in range(0, 3)]
    robots = [
        robot((-3 * step, step / 2), (0.75, 0.0)),  # along y = 1.5, between two rows
        robot((1.5 * step, -2 * step), (0.0, 0.75)),  # along x = 4.5, between two columns
        robot((-3 * step, -step), (-0.3, -0.3)),  # a cell corner, leaving the box
        robot((7 * step, 3 * step), (0.3, 0.2)),  # the box's corner + 3 m, leaving it
        robot((3 * step, 3 * step)),  # 3 m (the sensor range) from obstacle (9, 6)
        robot((4 * step, -PAPER.safety.activation_radius)),  # the activation radius
        robot((20 * step, 20 * step)),  # nothing in range
    ]
    return PAPER.replace(robots=robots, obstacles=obstacles, **overrides)


@pytest.mark.parametrize("extra", [
    {"safety__max_obstacle_rows": 1},
    {"uwb__enabled": True, "observation__layout": "nearest"},
], ids=["one-row", "uwb-nearest"])
def test_obstacles_on_cell_boundaries_and_robots_outside_the_box(extra):
    seen = run_parallel_pair(_cells_scene(**extra), human="ddm", seeds=(0, 1), max_cycles=400)
    assert seen.outside and seen.newly_latched and seen.near
    if not extra.get("uwb__enabled"):
        assert seen.row_tie


@pytest.mark.parametrize("index", INDEXES)
def test_an_obstacle_at_exactly_the_sensor_range_is_seen(index):
    """(The cells scene's fifth robot: ``d == sensor_range`` is inside the range.)"""
    env = hmrcs_v0.parallel_env(scenario=_cells_scene(), sensing__index=index)
    env.reset(seed=0)
    w = env.engine.world
    o = int(np.flatnonzero((w.obstacles == [9.0, 6.0]).all(axis=1))[0])
    assert np.asarray(w.true_obstacle_distance)[0, 4, o] == PAPER.sensing.sensor_range
    assert np.asarray(w.detected)[0, 4, o] and np.asarray(w.obstacle_visible)[0, 4, o]
    assert w.obstacle_visible[0, 4][o] and w.obstacle_visible[[0], [4]][0, o]


def _ties_scene(**overrides: Any):
    """Exact ties that last: robots that stay where they are (no motion task velocity, no
    obstacle within the activation radius) with two obstacles, or two robots, at exactly
    the same distance; one more robot between two obstacles inside the activation radius
    with a single avoidance row (the tie decides which obstacle it follows)."""
    return PAPER.replace(
        robots=[robot((0.0, 0.0)), robot((0.0, 2.0)), robot((0.0, -2.0)),
                robot((20.0, 0.0))],
        obstacles=[{"position": [2.8, 0.0]}, {"position": [-2.8, 0.0]},
                   {"position": [20.0, 2.0]}, {"position": [20.0, -2.0]},
                   {"position": [20.0, 2.9], "newly_detected": True}],
        safety__max_obstacle_rows=1, observation__nearest_obstacles=1,
        observation__nearest_robots=1, **overrides)


@pytest.mark.parametrize("layout", ["nearest", "paper"])
def test_distance_ties(layout):
    seen = run_parallel_pair(_ties_scene(observation__layout=layout), human="scripted",
                             seeds=(0,), max_cycles=300)
    assert seen.visible_tie and seen.robot_tie and seen.row_tie


@pytest.mark.parametrize("terminate", [True, False])
@pytest.mark.parametrize("orders", ["mt", "random"])
def test_robots_in_contact(orders, terminate):
    """Three robots meeting at one point (two head-on, one across), one driving into an
    obstacle; with terminate_on_collision off they stay in contact and drive through."""
    sc = PAPER.replace(
        robots=[robot((0.0, 0.0), (0.5, 0.0)), robot((10.0, 0.0), (-0.5, 0.0)),
                robot((5.0, -5.0), (0.0, 0.5)), robot((0.0, 5.0), (0.5, 0.0))],
        obstacles=[{"position": [5.0, 5.0]}, {"position": [12.0, 3.0]}],
        episode__terminate_on_collision=terminate)
    seen = run_parallel_pair(sc, human="ddm", orders=orders, seeds=(0,), max_cycles=300)
    assert seen.robots_near
    if orders == "mt":  # (random orders: the avoidance rows may keep them apart)
        assert seen.collisions and seen.contact


def test_robots_in_contact_with_hard_resets():
    """Hard resets (episode.hard_reset_time): the robots that collide stand still, the
    operator resets them, and they stand again before their contact (a sense after the
    step)."""
    sc = PAPER.replace(
        robots=[robot((0.0, 0.0), (0.5, 0.0)), robot((10.0, 0.0), (-0.5, 0.0)),
                robot((5.0, -5.0), (0.0, 0.5)), robot((0.0, 5.0), (0.5, 0.0))],
        obstacles=[{"position": [5.0, 5.0]}, {"position": [12.0, 3.0]}],
        episode__hard_reset_time=0.5)
    seen = run_parallel_pair(sc, human="scripted", orders="mt", seeds=(0,), max_cycles=400)
    assert seen.collisions and seen.contact


def test_one_robot():
    seen = run_parallel_pair(PAPER.replace(robots=[PAPER.to_dict()["robots"][1]]),
                             human="ddm", orders="fsa", seeds=(0,), max_cycles=800)
    assert seen.near and seen.newly_latched


def test_no_obstacles():
    sc = PAPER.replace(obstacles=[])
    assert len(sc.obstacles) == 0
    seen = run_parallel_pair(sc, human="ddm", seeds=(0,), max_cycles=300)
    assert not seen.near
    seen = run_parallel_pair(sc.replace(robots=[PAPER.to_dict()["robots"][0]]), human="ddm",
                             seeds=(0,), max_cycles=100, observation__layout="nearest")
    assert seen.steps == 100


# ---------------------------------------------------------------------- the vector env
def test_vector_env_past_auto_resets():
    seen, resets = run_vector_pair(4, "paper_sim", 300, human="ddm", max_cycles=120,
                                   trace_world=1)
    assert resets >= 4 and seen.near


def test_vector_env_fsa_with_a_pool():
    seen, resets = run_vector_pair(3, "paper_sim", 250, orders="fsa", max_cycles=200,
                                   operators__count=2, operators__policy="most_urgent")
    assert resets == 3 and seen.near


# ---------------------------------------------------------------------- 100 robots
@pytest.mark.parametrize("layout", ["paper", "nearest"])
def test_fleet_100_in_hmrcs_v0(layout):
    seen = run_parallel_pair("fleet_100", human="ddm", orders="fsa", seeds=(0,), max_cycles=50,
                             record_trace=True, observation__layout=layout)
    assert seen.steps == 50


def test_fleet_100_in_the_vector_env():
    seen, resets = run_vector_pair(2, "fleet_100", 60, human="ddm", max_cycles=50)
    assert resets == 2 and seen.steps == 60
