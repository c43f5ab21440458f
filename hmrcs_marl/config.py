"""Scenario configuration: frozen, validated dataclasses loaded from TOML.

A scenario file has one table per section below. Every field is typed. Loading raises a
:class:`ScenarioError` that names the file and the field (``paper_sim.toml: safety.d_safe: ...``)
for a file that cannot be read or is not UTF-8 text, unknown keys, wrong types, non-positive gains
or radii, unknown task names and empty priority orders. It also refuses what no robot can run in:

* a number beyond ±:data:`MAX_MAGNITUDE` (1e6 in its unit: m, s, Hz, m/s, 1/s), or a positive
  one below :data:`MIN_POSITIVE` (1e-6);
* a horizon shorter than one step (``horizon · sampling_frequency`` rounds to 0 steps);
* a robot that starts inside an obstacle (closer than ``robot_radius + obstacle_radius``) or on
  another robot (closer than ``2 · robot_radius``): it would collide at t = 0;
* the same obstacle position listed twice.

Unusual scenarios are fine: 100 robots and 20 000 obstacles load in about half a second.

Two scenarios ship as package data (``hmrcs_marl/scenarios``): ``paper_sim`` (the paper's Table 1,
sec 4) and ``paper_experiment`` (sec 5). Numbers from the paper carry a comment naming their
source there. Each default lives in one place, the dataclass fields below, and equals paper_sim's
value: a file that omits a key or a whole table gets paper_sim's physics. A shipped file's
comment says "default" only for that value; a value a scenario chooses itself says "this
scenario" (tested).

>>> from hmrcs_marl.config import load_scenario
>>> sc = load_scenario("paper_sim")
>>> sc.safety.d_safe
1.8
>>> sc.replace(safety__d_safe=2.0).safety.d_safe
2.0
"""

from __future__ import annotations

import dataclasses
import functools
import math
import numbers
import sys
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any, get_args, get_origin, get_type_hints

import numpy as np

from hmrcs_marl.validation import check_int, check_keys, doc, documented

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

__all__ = [
    "ELEMENTARY_TASKS",
    "MAX_MAGNITUDE",
    "MIN_POSITIVE",
    "ScenarioError",
    "Scenario",
    "load_scenario",
    "available_scenarios",
]

#: Names of the elementary tasks a priority order may list: motion tracking (eq 18), obstacle
#: avoidance (eq 20), hold position (the WT order's task), the human operator's reference (eq 22)
#: and the knowledge base's replayed reference (the KT stack's task).
ELEMENTARY_TASKS = ("motion", "obstacle", "hold", "human", "memory")


#: Largest magnitude of any number in a scenario, in its unit (m, s, Hz, m/s, 1/s, ...). With it
#: and :data:`MIN_POSITIVE`, the derived quantities (1/d_o, Δt = 1/F, noise², horizon·F ≤ 1e12, a
#: reference ρ_md + ρ̇_md·t ≤ 1e12, Λ·e ≤ 1e18) stay finite in float64, and observations and
#: rewards far inside float32's range (3.4e38).
MAX_MAGNITUDE = 1e6

#: Smallest positive value of a field that must be > 0 (its inverse, e.g. Δt = 1/F, stays ≤ 1e6).
MIN_POSITIVE = 1e-6


class ScenarioError(ValueError):
    """A scenario file or override is invalid; the message names the file and field."""


def _pos(text: str) -> dict:
    """A field that must be > 0 (:func:`check_value` reads ``positive``)."""
    return doc(text, positive=True)


def _nonneg(text: str) -> dict:
    """A field that must be ≥ 0."""
    return doc(text, nonneg=True)


def _extension(text: str) -> dict:
    """A reward term not in the paper (≥ 0; 0 = eq 24-26 exactly)."""
    return _nonneg(f"extension, not in the paper: {text} (0 = eq 24-26 exactly)")


def _prob(text: str) -> dict:
    """A probability, in [0, 1]."""
    return doc(text, probability=True)


@dataclass(frozen=True)
class ScenarioInfo:
    name: str = field(metadata=doc("scenario name"))
    description: str = documented("", "one-line description")
    sampling_frequency: float = field(default=20.0, metadata=_pos("F (Hz): control/sample rate"))
    horizon: float = field(default=100.0, metadata=_pos("episode length (s)"))


@dataclass(frozen=True)
class Gains:
    motion: float = field(default=0.4, metadata=_pos("Λ_m, motion task CLIK gain (eq 18)"))
    obstacle: float = field(default=5.0, metadata=_pos("Λ_o, obstacle task gain (eq 20)"))
    human: float = field(default=1.0, metadata=_pos("Λ_h, human task gain (eq 22)"))
    memory: float = field(default=1.0, metadata=_pos("gain of the memory (KT) task"))
    hold: float = field(default=1.0, metadata=_pos("gain of the hold task (WT)"))


@dataclass(frozen=True)
class Safety:
    d_safe: float = field(default=1.8, metadata=_pos("safe distance to obstacles (m), eq 20"))
    activation_radius: float = field(
        default=2.2,
        metadata=_pos("an obstacle's avoidance task is active within this (m); by default "
                      "= potential.influence_radius"),
    )
    robot_d_safe: float = field(default=0.8, metadata=_pos("safe distance between robots (m)"))
    robot_activation_radius: float = field(
        default=1.2, metadata=_pos("robot-robot avoidance active within this (m)")
    )
    max_obstacle_rows: int = field(
        default=4, metadata=_pos("at most this many avoidance rows per robot, nearest first")
    )
    robot_radius: float = field(default=0.2, metadata=_pos("robot body radius (m)"))
    obstacle_radius: float = field(default=0.3, metadata=_pos("obstacle body radius (m)"))


@dataclass(frozen=True)
class Potential:
    gain: float = field(default=1.0, metadata=_pos("λ of eq 10"))
    influence_radius: float = field(default=2.2, metadata=_pos("d_o of eq 10 (m)"))


@dataclass(frozen=True)
class Sensing:
    sensor_range: float = field(
        default=3.0, metadata=_pos("obstacles are seen (and newly detected) within this (m)")
    )
    index: str = documented("auto", "neighbour search: dense (every robot measures every "
                                      "obstacle and robot) | grid (a uniform grid: only those "
                                      "near it; the same results, bit for bit) | auto (grid "
                                      "with the nearest observation layout where it spares "
                                      "each robot 100 or more of the obstacles and robots, "
                                      "else dense)")


@dataclass(frozen=True)
class Dynamics:
    max_speed: float = field(default=1.0, metadata=_pos("speed saturation (m/s)"))
    speed_lag: float = field(
        default=0.1, metadata=_pos("time constant of the on-board PID speed loop (s)")
    )
    disturbance_std: float = field(
        default=0.0, metadata=_nonneg("std of the velocity disturbance (m/s)")
    )


@dataclass(frozen=True)
class UWB:
    enabled: bool = documented(False, "noisy positioning + Kalman filter")
    noise_std: float = field(default=0.05, metadata=_pos("measurement noise std (m)"))
    outlier_rate: float = field(default=0.0, metadata=_prob("probability of an outlier"))
    outlier_std: float = field(default=1.0, metadata=_pos("outlier offset std (m)"))
    dropout_rate: float = field(default=0.0, metadata=_prob("probability of no measurement"))
    process_var: float = field(
        default=1.0, metadata=_pos("white-noise acceleration variance of the CV model")
    )
    gate: float = field(
        default=13.8, metadata=_pos("innovation gate, Mahalanobis² (χ²₂ 99.9 %: 13.8)")
    )


@dataclass(frozen=True)
class Reward:
    k_r: float = field(default=0.4, metadata=_pos("k_r of eq 25 (Table 1)"))
    tracking_scale: float = field(default=15.0, metadata=_pos("the 15 of eq 25"))
    safety_penalty: float = field(default=12.0, metadata=_nonneg("the 12 of eq 26"))
    switch_penalty: float = field(
        default=0.0, metadata=_extension("subtracted when a robot's mode changes"))
    intervention_penalty: float = field(
        default=0.0, metadata=_extension("subtracted when an operator takes a robot over"))
    collision_penalty: float = field(
        default=0.0, metadata=_extension("subtracted on the step a robot collides"))
    tracking_penalty: float = field(
        default=0.0,
        metadata=_extension("subtracted per step and per metre of tracking error while the "
                            "supervisor's own order drives the robot, not during HT/KT"))
    help_penalty: float = field(
        default=0.0,
        metadata=_extension("subtracted per step the supervisor's order requests help (a help "
                            "order such as WT)"))
    safety_depth_penalty: float = field(
        default=0.0,
        metadata=_extension("subtracted per step and per metre inside d_safe (d_safe − nearest "
                            "obstacle distance) while the supervisor's own order drives the "
                            "robot, not during HT/KT"))


@dataclass(frozen=True)
class Decision:
    threshold: float = field(default=4.0, metadata=_pos("ξ, the decision threshold"))
    alert_level: float = field(
        default=2.0,
        metadata=_pos("decision information above this near obstacles puts a robot in distress"),
    )


@dataclass(frozen=True)
class HumanDefaults:
    model: str = documented("scripted", "default human model of the env and `hmrcs eval`")
    reaction_delay: float = field(
        default=1.0, metadata=_nonneg("scripted human: delay above threshold before take-over (s)")
    )
    speed: float = field(default=0.6, metadata=_pos("speed the human drives at (m/s)"))
    clearance: float = field(
        default=0.8, metadata=_pos("distance the human keeps from obstacle centres (m)")
    )
    ddm_drift_gain: float = field(
        default=1.5, metadata=_pos("DDM: drift A = gain · (decision information − baseline)")
    )
    ddm_baseline: float = field(
        default=2.5, metadata=_nonneg("DDM: decision information with zero drift (m)")
    )
    ddm_noise: float = field(default=0.7, metadata=_pos("DDM: diffusion c of dx = A dt + c dW"))


@dataclass(frozen=True)
class FSADefaults:
    stall_time: float = field(default=3.0, metadata=_pos("window of the stall test (s)"))
    stall_distance: float = field(
        default=0.03, metadata=_pos("stalled: moved less than this within the window (m)")
    )
    stall_min_error: float = field(
        default=0.5, metadata=_pos("stalled only while the tracking error exceeds this (m)")
    )


@dataclass(frozen=True)
class Operators:
    """How many people supervise the robots of a world, and who is helped next
    (:class:`~hmrcs_marl.human_models.pool.OperatorPool`)."""

    count: int = field(
        default=0, metadata=_nonneg("operators per world, each attending one robot at a time "
                                    "(0: the human model attends every robot at once)")
    )
    policy: str = documented("fifo", "which waiting robot a free operator takes: fifo | random "
                                      "| most_urgent | a registered allocation policy")
    min_intervention_time: float = field(
        default=0.0, metadata=_nonneg("an operator is busy at least this long after a "
                                      "take-over (s)")
    )


@dataclass(frozen=True)
class Episode:
    terminate_on_collision: bool = documented(
        True, "a robot that collides is terminated (and stops)")
    hard_reset_time: float = field(
        default=0.0, metadata=_nonneg("extension, not in the paper: a robot that collides "
                                      "stops and waits for an operator, who resets it in this "
                                      "time (s), instead of being terminated (0: terminated)")
    )


@dataclass(frozen=True)
class Robot:
    start: tuple[float, float] = field(metadata=doc("initial position (m)"))
    target: tuple[float, float] = field(metadata=doc("target position (m)"))
    motion_offset: tuple[float, float] = field(metadata=doc("ρ_md(0) (m)"))
    motion_velocity: tuple[float, float] = field(metadata=doc("ρ̇_md (m/s)"))


@dataclass(frozen=True)
class Obstacle:
    position: tuple[float, float] = field(metadata=doc("centre (m)"))
    newly_detected: bool = documented(False, "unknown until a robot's sensor sees it")


#: The neighbour searches of the world's sensing (:mod:`hmrcs_marl._neighbours`). ``auto``
#: picks ``grid`` for the ``nearest`` observation layout where the grid spares each robot
#: enough of the candidates the dense search measures, from the scene's candidates and the
#: area they spread over (:func:`hmrcs_marl._neighbours.auto_index`), ``dense`` otherwise: the
#: paper layout reads the distance to every obstacle and robot, which the grid would compute
#: on top of its own pass.
SPATIAL_INDEXES = ("auto", "dense", "grid")

#: The observation layouts (:mod:`hmrcs_marl.envs._observations`): the paper's, and a fixed-size
#: one.
OBSERVATION_LAYOUTS = ("paper", "nearest")


@dataclass(frozen=True)
class Observation:
    """Which observation each robot gets (layouts: :mod:`hmrcs_marl.envs.hmrcs_v0`)."""

    layout: str = documented("paper", "paper: the distance to every obstacle and robot (size "
                                       "grows with the scene) | nearest: the k nearest in the "
                                       "robot's frame, with presence masks (fixed size)")
    nearest_obstacles: int = field(
        default=8, metadata=_nonneg("nearest layout: how many visible obstacles it lists")
    )
    nearest_robots: int = field(
        default=4, metadata=_nonneg("nearest layout: how many other robots it lists")
    )


#: The operator channel's stacks when a file has no [operator_stacks]: a human drives (HT), the
#: knowledge base replays (KT); both keep obstacle avoidance below.
DEFAULT_OPERATOR_STACKS = {"HT": ["human", "obstacle"], "KT": ["memory", "obstacle"]}

#: The orders that request help when a file has no help_orders (sec 4.3: WT).
DEFAULT_HELP_ORDERS = ("WT",)

SECTIONS = {
    "scenario": ScenarioInfo,
    "gains": Gains,
    "safety": Safety,
    "potential": Potential,
    "sensing": Sensing,
    "dynamics": Dynamics,
    "uwb": UWB,
    "reward": Reward,
    "decision": Decision,
    "human": HumanDefaults,
    "fsa": FSADefaults,
    "operators": Operators,
    "episode": Episode,
    "observation": Observation,
}


@dataclass(frozen=True)
class Scenario:
    """A whole scenario: one frozen dataclass per TOML section.

    ``orders`` maps each supervisor action name (the env's ``Discrete`` actions, in file order) to
    its task stack, highest priority first; ``operator_stacks`` holds the stacks the operator
    channel imposes (``HT`` while a human drives, ``KT`` while the knowledge base replays).
    ``help_orders`` lists the orders that request help (WT).
    """

    scenario: ScenarioInfo
    robots: tuple[Robot, ...]
    obstacles: tuple[Obstacle, ...]
    orders: tuple[tuple[str, tuple[str, ...]], ...]
    operator_stacks: tuple[tuple[str, tuple[str, ...]], ...]
    help_orders: tuple[str, ...] = DEFAULT_HELP_ORDERS
    gains: Gains = Gains()
    safety: Safety = Safety()
    potential: Potential = Potential()
    sensing: Sensing = Sensing()
    dynamics: Dynamics = Dynamics()
    uwb: UWB = UWB()
    reward: Reward = Reward()
    decision: Decision = Decision()
    human: HumanDefaults = HumanDefaults()
    fsa: FSADefaults = FSADefaults()
    operators: Operators = Operators()
    episode: Episode = Episode()
    observation: Observation = Observation()
    source: str = "<memory>"

    # ----------------------------------------------------------------- derived, read-only
    @property
    def name(self) -> str:
        return self.scenario.name

    @property
    def dt(self) -> float:
        """Sampling interval Δt = 1/F (s)."""
        return 1.0 / self.scenario.sampling_frequency

    @property
    def num_steps(self) -> int:
        """Steps in one episode: horizon · F."""
        return int(round(self.scenario.horizon * self.scenario.sampling_frequency))

    @property
    def hard_reset_steps(self) -> int:
        """An operator's steps on a hard reset: ``ceil(episode.hard_reset_time · F)``, at least
        1 (0: no hard resets; a robot that collides is terminated)."""
        t_r = self.episode.hard_reset_time * self.scenario.sampling_frequency
        return max(1, int(np.ceil(t_r - 1e-9))) if self.episode.hard_reset_time > 0 else 0

    @property
    def order_names(self) -> tuple[str, ...]:
        return tuple(n for n, _ in self.orders)

    @property
    def mode_names(self) -> tuple[str, ...]:
        """Supervisor orders followed by operator stacks (MT, OT, WT, HT, KT by default)."""
        return self.order_names + tuple(n for n, _ in self.operator_stacks)

    @property
    def mode_stacks(self) -> tuple[tuple[str, ...], ...]:
        return tuple(s for _, s in self.orders) + tuple(s for _, s in self.operator_stacks)

    # ----------------------------------------------------------------- overrides
    def replace(self, **overrides: Any) -> Scenario:
        """A new, re-validated scenario with some fields changed.

        Keys are ``section__field`` (``safety__d_safe=2.0``), a whole section as a dict
        (``safety={"d_safe": 2.0}``), or ``robots``/``obstacles``/``orders`` as in the TOML file.
        """
        raw = self.to_dict()
        for key, value in overrides.items():
            if "__" in key:
                section, fname = key.split("__", 1)
                if section not in SECTIONS:
                    raise ScenarioError(f"override {key!r}: unknown section {section!r}")
                raw.setdefault(section, {})[fname] = value
            elif key in SECTIONS and isinstance(value, dict):
                raw.setdefault(key, {}).update(value)
            elif key in ("robots", "obstacles", "orders", "operator_stacks", "help_orders"):
                raw[key] = value
            else:
                raise ScenarioError(
                    f"override {key!r}: expected 'section__field', a section name "
                    f"({', '.join(SECTIONS)}) or robots/obstacles/orders"
                )
        return scenario_from_dict(raw, source=f"{self.source} (with overrides)")

    def to_dict(self) -> dict[str, Any]:
        """The scenario as plain TOML-like data (round-trips through ``scenario_from_dict``)."""
        out: dict[str, Any] = {}
        for section in SECTIONS:
            out[section] = dataclasses.asdict(getattr(self, section))
        out["robots"] = [
            {k: list(v) for k, v in dataclasses.asdict(r).items()} for r in self.robots
        ]
        out["obstacles"] = [
            {"position": list(o.position), "newly_detected": o.newly_detected}
            for o in self.obstacles
        ]
        out["orders"] = {n: list(s) for n, s in self.orders}
        out["operator_stacks"] = {n: list(s) for n, s in self.operator_stacks}
        out["help_orders"] = list(self.help_orders)
        return out


# --------------------------------------------------------------------------- loading


def check_value(where: str, ftype: Any, value: Any, meta: dict) -> Any:
    if ftype is bool:
        if not isinstance(value, bool):
            raise ScenarioError(f"{where}: expected true/false, got {value!r}")
        return value
    if ftype is str:
        if not isinstance(value, str):
            raise ScenarioError(f"{where}: expected a string, got {value!r}")
        return value
    if ftype is int:  # numpy's integers too (np.int64, ...); never a bool
        out: Any = check_int(value, where, error=ScenarioError)
    elif ftype is float:
        # numbers.Real: numpy's scalars too (np.float32, ...) and fractions; never a bool
        if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real):
            raise ScenarioError(f"{where}: expected a number, got {value!r}")
        try:
            out = float(value)
        except OverflowError:  # an integer beyond float64
            out = math.inf
        if not math.isfinite(out):
            raise ScenarioError(f"{where}: expected a finite number, got {value!r}")
    elif get_origin(ftype) is tuple:
        args = get_args(ftype)
        # a list, a tuple or a 1-D numpy array (its items are numpy numbers: checked below)
        if (not isinstance(value, (list, tuple, np.ndarray)) or np.ndim(value) != 1
                or len(value) != len(args)):
            raise ScenarioError(f"{where}: expected a list of {len(args)} numbers, got {value!r}")
        if all(a is float and type(v) is float and abs(v) <= MAX_MAGNITUDE  # fast path (valid)
               for a, v in zip(args, value)):
            return tuple(value)
        return tuple(check_value(f"{where}[{i}]", a, v, {}) for i, (a, v) in enumerate(
            zip(args, value)))
    else:  # pragma: no cover - a programming error in this module
        raise TypeError(f"unsupported field type {ftype!r}")
    if not abs(out) <= MAX_MAGNITUDE:
        raise ScenarioError(f"{where}: must be within ±{MAX_MAGNITUDE:g} (the scenario limit "
                            f"that keeps observations and rewards finite), got {value!r}")
    if meta.get("positive") and not out > 0:
        raise ScenarioError(f"{where}: must be > 0, got {value!r}")
    if meta.get("positive") and out < MIN_POSITIVE:
        raise ScenarioError(f"{where}: must be at least {MIN_POSITIVE:g} (the scenario limit "
                            f"that keeps its inverse finite), got {value!r}")
    if meta.get("nonneg") and not out >= 0:
        raise ScenarioError(f"{where}: must be >= 0, got {value!r}")
    if meta.get("probability") and not 0 <= out <= 1:
        raise ScenarioError(f"{where}: must be a probability in [0, 1], got {value!r}")
    return out


@functools.cache
def _fields(cls: type) -> tuple[dict[str, Any], dict[str, dataclasses.Field]]:
    """Type hints and fields of a section dataclass (computed once: 20 000 obstacles)."""
    return get_type_hints(cls), {f.name: f for f in dataclasses.fields(cls)}


def _build(cls: type, data: Any, where: str, src: str) -> Any:
    if not isinstance(data, dict):
        raise ScenarioError(f"{src}: {where}: expected a table, got {data!r}")
    hints, fields = _fields(cls)
    check_keys(data, fields, f"{src}: {where}", error=ScenarioError)
    kwargs = {}
    for name, f in fields.items():
        if name not in data:
            if f.default is dataclasses.MISSING:
                raise ScenarioError(f"{src}: {where}.{name}: missing (required)")
            continue
        try:
            kwargs[name] = check_value(f"{where}.{name}", hints[name], data[name], f.metadata)
        except ScenarioError as err:
            raise ScenarioError(f"{src}: {err}") from None
    return cls(**kwargs)


def _stacks(data: Any, where: str, src: str) -> tuple[tuple[str, tuple[str, ...]], ...]:
    if not isinstance(data, dict) or not data:
        raise ScenarioError(f"{src}: {where}: expected a non-empty table of name = [tasks]")
    out = []
    for name, tasks in data.items():
        if not isinstance(tasks, list) or not tasks:
            raise ScenarioError(f"{src}: {where}.{name}: expected a non-empty list of task names")
        for t in tasks:
            if t not in ELEMENTARY_TASKS:
                raise ScenarioError(
                    f"{src}: {where}.{name}: unknown task {t!r} "
                    f"(expected one of {', '.join(ELEMENTARY_TASKS)})"
                )
        if len(set(tasks)) != len(tasks):
            raise ScenarioError(f"{src}: {where}.{name}: a task is listed twice: {tasks}")
        out.append((str(name), tuple(tasks)))
    return tuple(out)


def scenario_from_dict(raw: dict[str, Any], source: str = "<dict>") -> Scenario:
    """Validate TOML-like data and build a :class:`Scenario` (errors name ``source``)."""
    if not isinstance(raw, dict):
        raise ScenarioError(f"{source}: expected a table at top level")
    known = set(SECTIONS) | {"robots", "obstacles", "orders", "operator_stacks", "help_orders"}
    check_keys(raw, sorted(known), source, error=ScenarioError, noun="section")
    if "scenario" not in raw:
        raise ScenarioError(f"{source}: scenario: missing section (needs at least name)")
    sections = {
        name: _build(cls, raw.get(name, {}), name, source) for name, cls in SECTIONS.items()
    }
    robots_raw = raw.get("robots")
    if not isinstance(robots_raw, list) or not robots_raw:
        raise ScenarioError(f"{source}: robots: expected a non-empty array of [[robots]] tables")
    robots = tuple(_build(Robot, r, f"robots[{i}]", source) for i, r in enumerate(robots_raw))
    obstacles_raw = raw.get("obstacles", [])
    if not isinstance(obstacles_raw, list):
        raise ScenarioError(f"{source}: obstacles: expected an array of [[obstacles]] tables")
    obstacles = tuple(
        _build(Obstacle, o, f"obstacles[{i}]", source) for i, o in enumerate(obstacles_raw)
    )
    orders = _stacks(raw.get("orders"), "orders", source)
    operator_stacks = _stacks(
        raw.get("operator_stacks", DEFAULT_OPERATOR_STACKS),
        "operator_stacks",
        source,
    )
    names = [n for n, _ in orders] + [n for n, _ in operator_stacks]
    if len(set(names)) != len(names):
        raise ScenarioError(f"{source}: orders/operator_stacks: duplicate mode names {names}")
    for n, s in orders:
        if "human" in s or "memory" in s:
            raise ScenarioError(
                f"{source}: orders.{n}: 'human'/'memory' are operator tasks; "
                "put them in operator_stacks"
            )
    op = dict(operator_stacks)
    for key, task in (("HT", "human"), ("KT", "memory")):
        if key not in op or task not in op[key]:
            raise ScenarioError(
                f"{source}: operator_stacks.{key}: required, and must contain {task!r}"
            )
    help_orders = raw.get("help_orders", list(DEFAULT_HELP_ORDERS))
    if not isinstance(help_orders, list) or any(h not in dict(orders) for h in help_orders):
        raise ScenarioError(
            f"{source}: help_orders: expected a list of order names from orders "
            f"({', '.join(dict(orders))}), got {help_orders!r}"
        )
    sc = Scenario(
        robots=robots,
        obstacles=obstacles,
        orders=orders,
        operator_stacks=operator_stacks,
        help_orders=tuple(help_orders),
        source=source,
        **sections,
    )
    s = sc.safety
    if s.activation_radius <= s.d_safe:
        raise ScenarioError(
            f"{source}: safety.activation_radius: must exceed safety.d_safe "
            f"({s.activation_radius} <= {s.d_safe})"
        )
    if s.robot_activation_radius <= s.robot_d_safe:
        raise ScenarioError(
            f"{source}: safety.robot_activation_radius: must exceed safety.robot_d_safe"
        )
    if sc.episode.hard_reset_time > 0 and not sc.episode.terminate_on_collision:
        raise ScenarioError(
            f"{source}: episode.hard_reset_time: needs episode.terminate_on_collision = true "
            "(a hard reset replaces the termination of a robot that collides)"
        )
    if sc.sensing.index not in SPATIAL_INDEXES:
        raise ScenarioError(
            f"{source}: sensing.index: expected one of {', '.join(SPATIAL_INDEXES)}, "
            f"got {sc.sensing.index!r}"
        )
    if sc.observation.layout not in OBSERVATION_LAYOUTS:
        raise ScenarioError(
            f"{source}: observation.layout: expected one of {', '.join(OBSERVATION_LAYOUTS)}, "
            f"got {sc.observation.layout!r}"
        )
    _check_steps(sc, source)
    _check_geometry(sc, source)
    return sc


def _check_steps(sc: Scenario, source: str) -> None:
    """An episode has at least one step."""
    if sc.num_steps < 1:
        info = sc.scenario
        raise ScenarioError(
            f"{source}: scenario.horizon: {info.horizon:g} s gives 0 steps at "
            f"scenario.sampling_frequency = {info.sampling_frequency:g} Hz (horizon · "
            f"sampling_frequency is rounded to the step count; one step is {sc.dt:g} s)"
        )


def _first_pair_closer(a: np.ndarray, b: np.ndarray, radius: float,
                       below_diagonal: bool = False) -> tuple[int, int, float] | None:
    """``(i, j, ‖a_i − b_j‖)`` of the first pair (smallest i, then j) closer than ``radius``.

    ``a [N, 2]``, ``b [M, 2]``; with ``below_diagonal`` only ``j < i`` (a = b). The distance is
    the world's ``sqrt(dx² + dy²)``. Chunks of ``a`` keep the ``[n, M]`` arrays near 1 M values.
    """
    chunk = max(1, 2**20 // max(len(b), 1))
    for lo in range(0, len(a), chunk):
        dx = a[lo:lo + chunk, None, 0] - b[None, :, 0]  # [n, M]
        dy = a[lo:lo + chunk, None, 1] - b[None, :, 1]
        distance = np.sqrt(dx * dx + dy * dy)
        close = distance < radius
        if below_diagonal:
            close &= np.arange(len(b))[None, :] < np.arange(lo, lo + len(dx))[:, None]
        if close.any():
            i, j = np.argwhere(close)[0]
            return lo + int(i), int(j), float(distance[i, j])
    return None


def _check_geometry(sc: Scenario, source: str) -> None:
    """No robot collides at t = 0, and no obstacle is listed twice (vectorized)."""
    s = sc.safety
    start = np.array([r.start for r in sc.robots], dtype=float).reshape(-1, 2)  # [R, 2]
    obstacles = np.array([o.position for o in sc.obstacles], dtype=float).reshape(-1, 2)  # [O, 2]
    if len(obstacles) > 1:
        _, first, inverse = np.unique(obstacles, axis=0, return_index=True, return_inverse=True)
        first_of = first[inverse.reshape(-1)]  # [O] the first index with the same position
        repeated = np.flatnonzero(first_of != np.arange(len(obstacles)))
        if repeated.size:
            j = int(repeated[0])
            i = int(first_of[j])
            raise ScenarioError(
                f"{source}: obstacles[{j}].position: the same as obstacles[{i}] "
                f"{sc.obstacles[j].position}: an obstacle is listed twice"
            )
    reach = s.robot_radius + s.obstacle_radius
    hit = _first_pair_closer(start, obstacles, reach)
    if hit is not None:
        i, j, d = hit
        raise ScenarioError(
            f"{source}: robots[{i}].start: inside obstacles[{j}] (distance {d:.3g} m < "
            f"robot_radius + obstacle_radius = {reach:g} m): it would collide at t = 0"
        )
    hit = _first_pair_closer(start, start, 2 * s.robot_radius, below_diagonal=True)
    if hit is not None:
        i, j, d = hit
        raise ScenarioError(
            f"{source}: robots[{i}].start: on robots[{j}] (distance {d:.3g} m < "
            f"2 · robot_radius = {2 * s.robot_radius:g} m): they would collide at t = 0"
        )


def available_scenarios() -> list[str]:
    """Names of the scenarios shipped with the package."""
    files = resources.files("hmrcs_marl.scenarios").iterdir()
    return sorted(p.name[:-5] for p in files if p.name.endswith(".toml"))


def _read_text(path: Path) -> str:
    """A scenario file's text; a ScenarioError naming the file when it cannot be read as UTF-8."""
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise ScenarioError(f"{path}: no such scenario file") from None
    except OSError as err:
        reason = err.strerror or type(err).__name__
        raise ScenarioError(f"{path}: cannot read: {reason[:1].lower()}{reason[1:]}") from None
    try:
        return data.decode("utf-8-sig")  # a UTF-8 byte-order mark is allowed, and dropped
    except UnicodeDecodeError as err:
        raise ScenarioError(
            f"{path}: not a UTF-8 text file (byte {err.start}: {err.reason}); a scenario is a "
            "TOML file saved as UTF-8"
        ) from None


def load_scenario(name_or_path: str | Path | Scenario) -> Scenario:
    """Load a shipped scenario by name (``"paper_sim"``) or any TOML file by path.

    A ``.toml`` path, or an existing file, is read as a path; a folder is read as a path too,
    unless a shipped scenario has its name (a run folder ``paper_sim/`` does not hide it)."""
    if isinstance(name_or_path, Scenario):
        return name_or_path
    text: str
    p = Path(name_or_path)
    name = str(name_or_path)
    shipped = p.suffix != ".toml" and name in available_scenarios()
    if p.suffix == ".toml" or p.is_file() or (p.exists() and not shipped):
        source, text = str(p), _read_text(p)
    elif shipped:
        ref = resources.files("hmrcs_marl.scenarios") / f"{name}.toml"
        source, text = f"{name}.toml", ref.read_text(encoding="utf-8")
    else:
        raise ScenarioError(
            f"unknown scenario {name!r}: expected a path to a .toml file or one of "
            f"{', '.join(available_scenarios())}"
        )
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ScenarioError(f"{source}: not valid TOML: {err}") from None
    return scenario_from_dict(raw, source=source)
