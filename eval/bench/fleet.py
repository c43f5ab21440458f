"""``hmrcs bench fleet``: the cost of a step per robot as the scene grows, against the paper scene.

Issue 17's goal: the cost per world-robot step at 100 robots / 300 obstacles and at 1 000 robots
/ 3 000 obstacles within **2×** of the 3-robot paper scene (paper_sim, 3 robots / 8 obstacles),
measured in one run. This benchmark measures it and reports the check as measured: it does not
assume that it is met. The generated scenes use the fixed-size ``nearest`` observation
(:data:`FLEET_LAYOUT`), so ``[sensing] index = "auto"`` gives the larger ones the spatial index
(a uniform grid, :mod:`hmrcs_marl._neighbours`: where it spares each robot enough of the
candidates the dense search measures, :func:`~hmrcs_marl._neighbours.auto_index`). Each
generated
scene is also measured with the other index (``other us``; ``grid_over_dense``, the grid's
cost over the dense search's in the same rounds), which shows where the threshold lies: the
dense search measures every obstacle and every other robot, the grid has a fixed cost per
world. The reference is paper_sim as shipped (the paper layout, dense).

What is measured
----------------

:class:`~hmrcs_marl.envs.vector.HMRCSVectorEnv` with the scripted human and uniformly random
orders (drawn before timing), from its reset, stepped ``steps`` steps per round; the cost is
µs of wall time per world-robot step, ``time / (steps · worlds · robots)``. Every scene of the run
is built first, then the rounds interleave them: round r steps each scene in turn, so machine
noise hits them all alike. A scene's cost is the median over the rounds. Its ratio to the paper
scene is the median of the per-round ratios (scene / paper_sim in the same round). CPU time
(``*_cpu``) is reported beside the wall time; it counts less of the other load on a shared
machine (the step is single-threaded).

The points, each a scene of its own (:data:`FULL`; ``--quick``: :data:`QUICK`):

* ``paper`` — paper_sim, 3 robots / 8 obstacles: the reference.
* ``robots`` — generated lanes scenes (:func:`hmrcs_marl.scenarios.generate_scenario`, kind
  ``lanes``, seed 0, no traps), 3 obstacles per robot, from 10 / 30 to 1 000 / 3 000, in
  ``round(√(robots / 4))`` groups of lanes (fleet_100's 5 groups at 100 robots). The lanes
  scenes hold one obstacle per ~55 m² at every size, so a robot has about as many neighbours
  in a large scene as in a small one.
* ``obstacles`` — generated clutter scenes, 3 robots with 8, 80 and 800 obstacles, on a square
  field of :data:`OBSTACLE_AREA_M2` per obstacle (the lanes scenes' density; at least the
  paths' 20 m).
* ``tiled`` — paper_sim tiled t times (:func:`tiled_paper`: copies :data:`TILE_PITCH` apart in
  a near-square grid, the ``nearest`` layout), t = 8 and 11 (24 robots / 64 obstacles, 33 /
  88): either side of where ``auto`` turns to the grid (:func:`hmrcs_marl._neighbours.
  auto_index`), each run with both indexes.

Fewer worlds for larger scenes, so that each fits in memory; the steps of a round are
``ceil(WORK / (worlds · robots))``, about the same work (:data:`WORK` world-robot steps) at every
point. All measured steps fall in the first episode (paper_sim's 2 000 steps). A step also has
a fixed cost (Python, numpy's calls) shared by its worlds · robots rows, so a small scene in few
worlds costs more per robot than in many: the reference runs 64 worlds (192 robots a call), as
issue 17's measurements did.

The peer
--------

VMAS ``navigation`` on CPU (the peer of ``hmrcs bench vector``), with as many agents as the
robots of each ``robots`` point (and 3 for the paper scene), collisions on (each agent's
LiDAR and collision forces see every other agent), on a spawning square that grows with the
agents (``world_spawning_x = y = max(1, √agents / 2)``: one agent per m², 3 agents as in
``bench vector``), uniformly random continuous actions drawn before timing; µs per world-agent
step, in the same interleaved rounds, one torch thread. VMAS runs the same worlds as ours up to
100 agents; at 300 agents one world and one step a round (one VMAS step of 300 agents takes
seconds). At 1 000 agents
it is not run: its pairwise collision loop is quadratic in Python, and the run reports the
cost it would take, extrapolated from the 300-agent point measured in the same run
(``(1000/300)²``), instead of a measurement.

The goal check (``result["goal"]``): for each of :data:`GOAL_SIZES` in the run, the measured
wall-time ratio to the paper scene and whether it is at most :data:`GOAL_RATIO`.

``--quick``: a smoke run of seconds (small sizes, few steps, two rounds; the goal's 100 / 300
point with one world), so ``make test`` runs the command; its numbers mean little. ``--json``
prints the result as JSON instead of the table. ``--steps N``: N steps per round at every point.
``--plot FILE``: also draw the curves (:func:`curve_figure`; ``--force`` overwrites FILE).
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from typing import Any

import numpy as np

from hmrcs_marl.config import load_scenario
from hmrcs_marl.envs.vector import HMRCSVectorEnv
from hmrcs_marl.eval.bench.common import GOALS, require_peer
from hmrcs_marl.eval.figures.paper import new_figure
from hmrcs_marl.eval.runner import strict_json_data
from hmrcs_marl.fileio import check_output
from hmrcs_marl.scenarios import generate_scenario
from hmrcs_marl.style import save_figure

__all__ = ["Point", "FULL", "QUICK", "GOAL_RATIO", "GOAL_SIZES", "FLEET_LAYOUT", "bench_fleet",
           "goal_check", "curve_figure", "run", "tiled_paper", "TILE_PITCH"]

#: The issue's goal: cost per world-robot step at most this many times the paper scene's.
GOAL_RATIO = GOALS["fleet"].bound
#: (robots, obstacles) of the goal.
GOAL_SIZES = ((100, 300), (1000, 3000))
#: Scene area per obstacle (m²) of the obstacles curve's clutter fields: the lanes scenes'.
OBSTACLE_AREA_M2 = 55.0
#: World-robot steps per point and round (full run); VMAS: world-agent steps per point and round.
WORK = 24_000
VMAS_WORK = 2_000
#: The VMAS scenario, and the largest number of agents it is run with (beyond: extrapolated).
VMAS_SCENARIO = "navigation"
VMAS_MAX_AGENTS = 300
#: Rounds of the full run.
ROUNDS = 5
#: The generated scenes' observation layout: the fixed-size one (the paper layout lists every
#: obstacle and robot, so its observation alone grows with the scene).
FLEET_LAYOUT = "nearest"
#: The offset (m) between the copies of paper_sim in a ``tiled`` scene (its box is 30 × 22 m).
TILE_PITCH = (40.0, 30.0)


def tiled_paper(tiles: int, layout: str = FLEET_LAYOUT) -> Any:
    """paper_sim tiled ``tiles`` times: copies :data:`TILE_PITCH` apart, ``ceil(√tiles)`` to a
    row, each with its 3 robots (starts, targets, motion paths) and 8 obstacles, in the
    observation ``layout``."""
    sc = load_scenario("paper_sim")
    cols = math.ceil(math.sqrt(tiles))
    robots, obstacles = [], []
    for t in range(tiles):
        dx, dy = (t % cols) * TILE_PITCH[0], (t // cols) * TILE_PITCH[1]
        for r in sc.robots:
            robots.append({"start": [r.start[0] + dx, r.start[1] + dy],
                           "target": [r.target[0] + dx, r.target[1] + dy],
                           "motion_offset": [r.motion_offset[0] + dx, r.motion_offset[1] + dy],
                           "motion_velocity": list(r.motion_velocity)})
        obstacles += [{"position": [o.position[0] + dx, o.position[1] + dy],
                       "newly_detected": o.newly_detected} for o in sc.obstacles]
    return sc.replace(robots=robots, obstacles=obstacles, observation__layout=layout,
                      scenario__name=f"paper_tiled_{tiles}")


@dataclasses.dataclass(frozen=True)
class Point:
    """One scene of the benchmark.

    Args:
        curve: ``paper`` (the reference), ``robots``, ``obstacles`` or ``tiled``.
        kind: ``paper_sim`` (the shipped scenario), ``paper_tiled`` (:func:`tiled_paper`) or a
            generator kind (``lanes``, ``clutter``).
        robots: the scene's robots.
        obstacles: the scene's obstacles.
        worlds: worlds of the vector env.
        steps: steps per round.
        vmas_worlds: worlds of the VMAS peer with ``robots`` agents (0: no peer at this point).
        vmas_steps: VMAS steps per round.
    """

    curve: str
    kind: str
    robots: int
    obstacles: int
    worlds: int
    steps: int
    vmas_worlds: int = 0
    vmas_steps: int = 0

    @property
    def name(self) -> str:
        return "paper_sim" if self.kind == "paper_sim" else (
            f"{self.kind}_{self.robots}x{self.obstacles}")

    def options(self) -> dict[str, Any]:
        """The generator's options of this scene (lane groups, or the clutter field's side)."""
        if self.kind == "lanes":
            return {"lane_groups": max(1, round(math.sqrt(self.robots / 4)))}
        if self.kind == "clutter":
            return {"side": max(20.0, round(math.sqrt(OBSTACLE_AREA_M2 * self.obstacles), 1))}
        return {}


def _point(curve: str, kind: str, robots: int, obstacles: int, worlds: int,
           vmas_worlds: int = 0, vmas_steps: int = 0) -> Point:
    """A point whose steps per round do about :data:`WORK` world-robot steps (VMAS: about
    :data:`VMAS_WORK` world-agent steps, unless ``vmas_steps`` is given)."""
    if vmas_worlds and not vmas_steps:
        vmas_steps = math.ceil(VMAS_WORK / (vmas_worlds * robots))
    return Point(curve, kind, robots, obstacles, worlds, math.ceil(WORK / (worlds * robots)),
                 vmas_worlds, vmas_steps)


#: The full run's points: the paper scene, the robots curve (lanes), the obstacles curve.
FULL = (
    _point("paper", "paper_sim", 3, 8, 64, vmas_worlds=64),
    _point("robots", "lanes", 10, 30, 64, vmas_worlds=64),
    _point("robots", "lanes", 30, 90, 32, vmas_worlds=32),
    _point("robots", "lanes", 100, 300, 16, vmas_worlds=16),
    _point("robots", "lanes", 300, 900, 4, vmas_worlds=1, vmas_steps=1),  # VMAS: ~6 s a step
    _point("robots", "lanes", 1000, 3000, 1),
    _point("obstacles", "clutter", 3, 8, 64),
    _point("obstacles", "clutter", 3, 80, 64),
    _point("obstacles", "clutter", 3, 800, 64),
    _point("tiled", "paper_tiled", 24, 64, 16),
    _point("tiled", "paper_tiled", 33, 88, 16),
)
#: ``--quick``: tiny sizes (and the goal's 100 / 300 with one world), few steps.
QUICK = (
    Point("paper", "paper_sim", 3, 8, 4, 10, vmas_worlds=4, vmas_steps=2),
    Point("robots", "lanes", 10, 30, 2, 5, vmas_worlds=2, vmas_steps=2),
    Point("robots", "lanes", 100, 300, 1, 3),
    Point("obstacles", "clutter", 3, 80, 4, 5),
    Point("tiled", "paper_tiled", 33, 88, 2, 5),
)
QUICK_ROUNDS = 2


class _Ours:
    """One point's vector env, reset, with its random orders drawn (``index``: the scene's
    ``[sensing] index``)."""

    def __init__(self, point: Point, seed: int, index: str = "auto"):
        t = time.perf_counter()
        if point.kind == "paper_sim":
            scenario = point.kind
        elif point.kind == "paper_tiled":
            scenario = tiled_paper(point.robots // 3)
        else:
            scenario = generate_scenario(
                point.kind, robots=point.robots, obstacles=point.obstacles, seed=seed,
                observation_layout=FLEET_LAYOUT, **point.options())
        self.generate_s = time.perf_counter() - t if point.kind != "paper_sim" else 0.0
        self.env = HMRCSVectorEnv(point.worlds, scenario=scenario, human="scripted",
                                  sensing__index=index)
        self.index = self.env.engine.world.index
        if (self.env.num_robots, len(self.env.scenario.obstacles)) != (point.robots,
                                                                     point.obstacles):
            raise ValueError(f"{point.name}: the scene has {self.env.num_robots} robots and "
                             f"{len(self.env.scenario.obstacles)} obstacles, expected "
                             f"{point.robots} and {point.obstacles}")
        self.env.reset(seed=seed)
        rng = np.random.default_rng(seed)
        self.actions = rng.integers(0, self.env.single_action_space.n,
                                    (point.steps, point.worlds, point.robots))
        self.env.step(self.actions[0])  # warm-up: the first call's one-time work

    def run(self) -> None:
        for a in self.actions:
            self.env.step(a)


class _Vmas:
    """VMAS navigation with one point's number of agents, reset, its random actions drawn."""

    def __init__(self, agents: int, worlds: int, steps: int, seed: int):
        # lazy: vmas, the peer, is in [dev] only; torch is the [rl] extra
        import torch
        import vmas

        side = max(1.0, math.sqrt(agents) / 2)
        t = time.perf_counter()
        self.env = vmas.make_env(VMAS_SCENARIO, num_envs=worlds, device="cpu",
                                 continuous_actions=True, n_agents=agents, seed=seed,
                                 world_spawning_x=side, world_spawning_y=side)
        self.env.reset()
        self.make_s = time.perf_counter() - t
        gen = torch.Generator().manual_seed(seed)
        self.actions = torch.rand((steps, agents, worlds, 2), generator=gen) * 2 - 1
        self.env.step(list(self.actions[0]))  # warm-up

    def run(self) -> None:
        for a in self.actions:
            self.env.step(list(a))


def _timed(runner: Any) -> tuple[float, float]:
    """(wall s, CPU s) of one ``runner.run()``."""
    t, c = time.perf_counter(), time.process_time()
    runner.run()
    return time.perf_counter() - t, time.process_time() - c


def goal_check(points: list[dict]) -> dict[str, Any]:
    """Issue 17's goal from measured points (``bench_fleet``'s ``points``): for each of
    :data:`GOAL_SIZES` in them, its ratio to the paper scene and whether it is at most
    :data:`GOAL_RATIO`; ``met`` over the sizes measured, ``complete`` if all were."""
    checks = []
    for robots, obstacles in GOAL_SIZES:
        row = next((p for p in points if p["curve"] == "robots" and p["robots"] == robots
                    and p["obstacles"] == obstacles), None)
        if row is not None:
            checks.append({"robots": robots, "obstacles": obstacles, "ratio": row["ratio"],
                           "ratio_cpu": row["ratio_cpu"], "met": row["ratio"] <= GOAL_RATIO})
    return {"max_ratio": GOAL_RATIO, "checks": checks,
            "met": bool(checks) and all(c["met"] for c in checks),
            "complete": len(checks) == len(GOAL_SIZES)}


def bench_fleet(points: tuple[Point, ...] = FULL, rounds: int = ROUNDS,
                seed: int = 0) -> dict[str, Any]:
    """Measure every point and its VMAS peer in ``rounds`` interleaved rounds (see the module
    docstring); a JSON-able dict: ``points`` (ours), ``vmas`` (the peer), ``goal``."""
    import torch  # lazy: torch is the [rl] extra (VMAS's)

    if rounds < 1:
        raise ValueError(f"rounds: expected a positive number of rounds, got {rounds}")
    if [p.curve for p in points].count("paper") != 1:
        raise ValueError("points: expected exactly one point of curve 'paper' (the reference)")
    t_start = time.perf_counter()
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        ours = [_Ours(p, seed) for p in points]
        # each generated scene with the other index too (where the threshold lies)
        other = {i: _Ours(p, seed, "dense" if o.index == "grid" else "grid")
                 for i, (p, o) in enumerate(zip(points, ours)) if p.kind != "paper_sim"}
        peers = {i: _Vmas(p.robots, p.vmas_worlds, p.vmas_steps, seed)
                 for i, p in enumerate(points)
                 if p.vmas_worlds and p.robots <= VMAS_MAX_AGENTS}
        wall = np.zeros((rounds, len(points)))
        cpu = np.zeros_like(wall)
        vmas_wall = {i: np.zeros(rounds) for i in peers}
        vmas_cpu = {i: np.zeros(rounds) for i in peers}
        other_wall = {i: np.zeros(rounds) for i in other}
        for r in range(rounds):
            for i, runner in enumerate(ours):
                wall[r, i], cpu[r, i] = _timed(runner)
                if i in other:
                    other_wall[i][r] = _timed(other[i])[0]
                if i in peers:
                    vmas_wall[i][r], vmas_cpu[i][r] = _timed(peers[i])
    finally:
        torch.set_num_threads(threads)
    work = np.array([p.steps * p.worlds * p.robots for p in points], dtype=float)
    us, us_cpu = wall / work * 1e6, cpu / work * 1e6  # [rounds, points]
    ref = [p.curve for p in points].index("paper")
    rows = []
    for i, (p, runner) in enumerate(zip(points, ours)):
        rows.append({
            "curve": p.curve, "scene": p.name, "kind": p.kind, "robots": p.robots,
            "obstacles": p.obstacles, "worlds": p.worlds, "steps": p.steps,
            "observation_size": int(runner.env.single_observation_space.shape[0]),
            "generate_s": runner.generate_s,
            "alive_at_end": float(runner.env.engine.world.alive.mean()),
            "us": float(np.median(us[:, i])), "us_cpu": float(np.median(us_cpu[:, i])),
            "us_rounds": us[:, i].tolist(), "us_cpu_rounds": us_cpu[:, i].tolist(),
            "ratio": float(np.median(us[:, i] / us[:, ref])),
            "ratio_cpu": float(np.median(us_cpu[:, i] / us_cpu[:, ref])),
            "index": runner.index,
            "other_index": other[i].index if i in other else None,
            "other_us": (float(np.median(other_wall[i] / work[i] * 1e6)) if i in other
                         else None),
            "grid_over_dense": (float(np.median((wall[:, i] / other_wall[i])
                                                ** (1 if runner.index == "grid" else -1)))
                                if i in other else None)})
    peer_rows = []
    for i, p in enumerate(points):
        if not p.vmas_worlds and p.curve != "robots":
            continue
        row = {"agents": p.robots, "worlds": p.vmas_worlds, "steps": p.vmas_steps,
               "hmrcs_us": rows[i]["us"]}
        if i in peers:
            n = p.vmas_steps * p.vmas_worlds * p.robots
            row |= {"us": float(np.median(vmas_wall[i])) / n * 1e6,
                    "us_cpu": float(np.median(vmas_cpu[i])) / n * 1e6,
                    "us_rounds": (vmas_wall[i] / n * 1e6).tolist(),
                    "make_s": peers[i].make_s}
            row["vmas_over_hmrcs"] = row["us"] / rows[i]["us"]
        else:
            row |= {"worlds": 0, "steps": 0, "us": None, "skipped": _skip_reason(p, peer_rows)}
        peer_rows.append(row)
    return {"benchmark": "fleet", "rounds": rounds, "seed": seed, "human": "scripted",
            "orders": "uniformly random", "reference": rows[ref]["scene"],
            "points": rows, "vmas": peer_rows, "vmas_scenario": VMAS_SCENARIO,
            "goal": goal_check(rows), "wall_s": time.perf_counter() - t_start}


def _skip_reason(point: Point, measured: list[dict]) -> str:
    """Why VMAS does not run at ``point``, with the cost extrapolated from the largest
    VMAS point measured in this run (quadratic in the agents)."""
    done = [r for r in measured if r.get("us") is not None]
    if point.robots <= VMAS_MAX_AGENTS or not done:
        return "not run at this point"
    last = done[-1]
    per_step = last["us"] * 1e-6 * point.robots * (point.robots / last["agents"]) ** 2
    return (f"not run: beyond {VMAS_MAX_AGENTS} agents; its step is quadratic in the agents, "
            f"~{per_step:.0f} s per step of one world here (extrapolated from "
            f"{last['agents']} agents, {last['us']:.0f} us per agent-step in this run)")


def table(result: dict[str, Any]) -> str:
    """The result as text: one line per point, the VMAS peer beside the robots curve."""
    peers = {r["agents"]: r for r in result["vmas"]}
    lines = [f"hmrcs bench fleet: HMRCSVectorEnv, scripted human, random orders; median of "
             f"{result['rounds']} interleaved rounds; cost in us per world-robot step (wall; CPU), "
             f"ratio to {result['reference']} in the same round",
             f"{'curve':<10}{'scene':<18}{'robots':>7}{'obst.':>7}{'worlds':>7}{'steps':>6}"
             f"{'index':>6}{'us':>9}{'cpu us':>9}{'ratio':>8}{'ratio cpu':>10}{'other us':>15}"
             f"{'grid/dense':>11}"
             f"   VMAS {result['vmas_scenario']} (us per world-agent step, worlds)"]
    for p in result["points"]:
        peer = peers.get(p["robots"]) if p["curve"] in ("paper", "robots") else None
        vm = ""
        if peer is not None and peer["us"] is not None:
            worlds = f"{peer['worlds']} world{'s' if peer['worlds'] > 1 else ''}"
            vm = (f"{peer['us']:10.1f} ({worlds}): "
                  f"{peer['vmas_over_hmrcs']:.1f}x ours")
        elif peer is not None:
            vm = peer["skipped"]
        other = ("" if p["other_us"] is None
                 else f"{p['other_us']:.2f} ({p['other_index']})")
        ratio = "" if p["grid_over_dense"] is None else f"{p['grid_over_dense']:.2f}"
        lines.append(f"{p['curve']:<10}{p['scene']:<18}{p['robots']:>7}{p['obstacles']:>7}"
                     f"{p['worlds']:>7}{p['steps']:>6}{p['index']:>6}{p['us']:>9.2f}"
                     f"{p['us_cpu']:>9.2f}{p['ratio']:>8.2f}{p['ratio_cpu']:>10.2f}"
                     f"{other:>15}{ratio:>11}   {vm}")
    goal = result["goal"]
    for c in goal["checks"]:
        lines.append(f"goal at {c['robots']} robots / {c['obstacles']} obstacles: ratio "
                     f"{c['ratio']:.2f} (CPU {c['ratio_cpu']:.2f}), goal <= {goal['max_ratio']:g}: "
                     f"{'met' if c['met'] else 'NOT met'}")
    if not goal["complete"]:
        lines.append("goal: not every goal size is in this run (--quick)")
    lines.append(f"wall time {result['wall_s']:.0f} s")
    return "\n".join(lines)


def curve_figure(result: dict[str, Any]) -> Any:
    """The run's curves: µs per world-robot step over the robots (lanes scenes, with the dense
    and grid searches and VMAS) and over the obstacles (3 robots), the goal's line at
    :data:`GOAL_RATIO` × the paper scene."""
    fig = new_figure(11, 4.2)
    by_robots, by_obstacles = fig.subplots(1, 2)
    ref = next(p for p in result["points"] if p["curve"] == "paper")
    for ax, curve, x_key, xlabel in (
            (by_robots, "robots", "robots", "robots (3 obstacles per robot, lanes scenes)"),
            (by_obstacles, "obstacles", "obstacles", "obstacles (3 robots, clutter scenes)")):
        rows = [p for p in result["points"] if p["curve"] == curve]
        x = [p[x_key] for p in rows]
        for index, style in (("dense", "o--"), ("grid", "s-")):
            y = [p["us"] if p["index"] == index else p["other_us"] for p in rows]
            ax.plot(x, y, style, label=f"hmrcs, {index} search")
        chosen = [p["us"] for p in rows]
        ax.plot(x, chosen, "k.", markersize=10, label="hmrcs, auto (what a user gets)")
        ax.axhline(ref["us"], color="grey", lw=1, label=f"paper_sim ({ref['us']:.2f} us)")
        ax.axhline(GOAL_RATIO * ref["us"], color="tab:red", lw=1, ls=":",
                   label=f"goal: {GOAL_RATIO:g}x paper_sim")
        if curve == "robots":
            peers = [r for r in result["vmas"] if r.get("us") is not None and r["agents"] > 3]
            if peers:
                ax.plot([r["agents"] for r in peers], [r["us"] for r in peers], "^-",
                        color="tab:purple", label="VMAS navigation (as many agents)")
        ax.set_xscale("log")
        if curve == "robots":  # (the obstacles curve spans less than a decade: linear)
            ax.set_yscale("log")
        else:
            ax.set_ylim(bottom=0)
        ax.set_xlabel(xlabel)
        ax.set_ylabel("cost per world-robot step (us, wall)")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    by_robots.set_title("over the fleet size")
    by_obstacles.set_title("over the obstacles")
    fig.suptitle(f"hmrcs bench fleet: scripted human, random orders, median of "
                 f"{result['rounds']} rounds" + (" (--quick)" if result.get("quick") else ""))
    return fig


def run(quick: bool = False, steps: int | None = None, as_json: bool = False,
        plot: str | None = None, force: bool = False) -> int:
    """``hmrcs bench fleet``: measure every point and print the table (``as_json``: the
    result as strict JSON); ``plot``: also draw the curves to that file (checked first)."""
    if plot:  # (refused before the run, not after it)
        check_output(plot, force=force, what="figure")
    require_peer("fleet", "torch", "vmas")
    points = QUICK if quick else FULL
    if steps:
        points = tuple(dataclasses.replace(p, steps=steps) for p in points)
    result = bench_fleet(points, rounds=QUICK_ROUNDS if quick else ROUNDS)
    result["quick"] = quick
    if plot:
        save_figure(curve_figure(result), plot, force=force)
    print(json.dumps(strict_json_data(result), indent=2, allow_nan=False) if as_json
          else table(result))
    return 0

