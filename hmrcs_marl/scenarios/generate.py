"""Procedural scenes at any size: ``generate(kind, robots, obstacles, seed, **options)``.

The paper's scenes hold three robots and eight obstacles. A fleet study needs hundreds of
robots. This module builds such scenes as ordinary scenario files: the text it returns loads
with :func:`hmrcs_marl.config.load_scenario`, and the generator runs that validation itself
before it returns.

>>> from hmrcs_marl.scenarios import generate, generate_scenario
>>> text = generate("lanes", robots=10, obstacles=30, seed=0, trap_rate=0.3)
>>> text.splitlines()[0]
'# lanes_10: a generated lanes scene, 10 robots and 30 obstacles with 3 traps.'
>>> sc = generate_scenario("lanes", robots=10, obstacles=30, seed=0, trap_rate=0.3)
>>> len(sc.robots), len(sc.obstacles), len(find_traps(sc))
(10, 30, 3)

:func:`generate` returns the TOML text (what ``hmrcs scenarios generate`` writes);
:func:`generate_scenario` returns the validated :class:`~hmrcs_marl.config.Scenario` parsed
from that same text. Bad arguments raise :class:`GeneratorError` (a ``ValueError``) naming the
argument and what was expected.

Kinds
-----
Every robot's motion task is a straight path at constant speed: ρ_md(0) is the robot's start
and ρ_md(horizon) its target. The start sits on the path (no tracking error at t = 0).

=============  ==========================================================================
kind           scene
=============  ==========================================================================
``lanes``      parallel lanes along +x, ``lane_spacing`` apart, ``lane_length`` long, in
               ``lane_groups`` groups side by side; obstacles uniform over the field
``warehouse``  a grid of shelf blocks (``shelf_length`` × ``shelf_depth`` obstacles,
               ``shelf_pitch`` apart) with aisles ``aisle_width`` wide between them; robots
               drive along the aisles, several one after the other in an aisle; the
               obstacles decide the grid's size, the robots share its aisles
``clutter``    straight paths of ``path_length`` with random headings in a square of
               ``side``; obstacles uniform over it
=============  ==========================================================================

Options every kind takes, then each kind's own, are the fields of :class:`SceneOptions` and
its subclasses (:data:`KINDS`); the CLI's flags are derived from them. A scene keeps:

* obstacles at least ``endpoint_clearance`` from every start and target, and at least
  ``path_clearance`` from every path (the segment start → target), except a trap's two
  obstacles from their own path;
* obstacles at least ``2 · obstacle_radius`` apart (no two bodies overlap);
* unless ``crossing``: paths at least ``path_gap`` apart, so no two motion tasks cross. With
  ``crossing``, lanes alternate between +x and +y over a square field, warehouse robots use
  the cross aisles too, and clutter paths may cross.

Traps
-----
A *trap* is a pair of obstacles closer than ``2 · d_safe`` whose connecting segment crosses a
robot's path: both obstacles' avoidance tasks hold the robot at ``d_safe``, which leaves no
null space for the motion task between them (the paper's local minimum: paper_sim's o3/o7 and
o4/o8, 3 m apart; :func:`find_traps` finds exactly these two there). The generator places
``round(trap_rate · robots)`` traps on as many robots' paths (one each, robots drawn at
random): two obstacles ``trap_gap`` apart, across the path, at a random point of its middle
half. It places no other trap: an obstacle that would form one with another is refused. The
file's header says how many traps it holds and each trap's obstacles carry a comment
``# trap K: robots[I]``.

Limits
------
A scene holds at most :data:`MAX_ROBOTS` robots and :data:`MAX_OBSTACLES` obstacles (a
warehouse block too): larger counts are refused at once, naming the argument and the limit.
Every rejection-sampling loop is bounded: an obstacle's place after
``_REJECTIONS_WHEN_FULL`` refusals in a row or ``_CANDIDATES_PER_OBSTACLE`` candidates per
obstacle in all, a clutter path after ``_TRIES_PER_PATH`` tries, a trap after
``_TRIES_PER_TRAP`` tries per path, a heading after ``_HEADING_TRIES`` draws; each ends in a
:class:`GeneratorError` that says what to change. Generation takes
seconds at the fleet benchmark's 1 000 robots / 3 000 obstacles and grows with robots ×
obstacles: minutes near the limits.

Determinism
-----------
One ``np.random.SeedSequence(seed)`` spawns the generators of the paths, the traps and the
other obstacles; no global RNG. Same arguments → the same text, byte for byte. Positions are
rounded to the millimetre. The header holds the command that regenerates the file. The
physics are the package's defaults (paper_sim's, :mod:`hmrcs_marl.config`), written out one
per line.
"""

from __future__ import annotations

import dataclasses
import json
import math
import re
from dataclasses import dataclass
from typing import Any, NamedTuple, get_type_hints

import numpy as np

from hmrcs_marl.config import (
    DEFAULT_HELP_ORDERS,
    DEFAULT_OPERATOR_STACKS,
    OBSERVATION_LAYOUTS,
    SECTIONS,
    Dynamics,
    Safety,
    Scenario,
    ScenarioError,
    ScenarioInfo,
    check_value,
    load_scenario,
    scenario_from_dict,
    tomllib,
)
from hmrcs_marl.validation import documented, field_doc, is_int

__all__ = [
    "KINDS",
    "ClutterOptions",
    "GeneratorError",
    "LanesOptions",
    "SceneOptions",
    "WarehouseOptions",
    "MAX_OBSTACLES",
    "MAX_ROBOTS",
    "check_counts",
    "command_line",
    "find_traps",
    "generate",
    "generate_scenario",
]

_SAFETY, _DYNAMICS, _INFO = Safety(), Dynamics(), ScenarioInfo(name="")

#: A path shorter than this (m) is refused: a robot would barely move.
MIN_PATH_LENGTH = 1.0

#: A trap sits at a random point of this part of its path (fractions of its length).
TRAP_SPAN = (0.25, 0.75)

#: Slack of every distance comparison (m): positions are millimetres in decimal, so a
#: designed distance (a shelf pitch, a gap) equals its limit only within a few ulps in binary.
_TOLERANCE = 1e-9

#: Tries of a trap's place on one path before the next robot is tried.
_TRIES_PER_TRAP = 20

#: Tries of a clutter path's place before the generator says the field is full.
_TRIES_PER_PATH = 1000

#: Candidate places refused in a row after which the generator says the scene is full.
_REJECTIONS_WHEN_FULL = 5000

#: Candidate places drawn per obstacle asked for (beyond :data:`_REJECTIONS_WHEN_FULL`) after
#: which the generator gives up on a scene that is filling too slowly.
_CANDIDATES_PER_OBSTACLE = 200

#: Draws of a random heading before the generator gives up (each is kept with probability
#: about 0.78: never reached but by a broken random generator).
_HEADING_TRIES = 1000

#: The most robots a generated scene holds (5 × the 1 000 of the fleet benchmark's largest
#: scene): more makes a file no env steps in useful time, and the generator's own checks
#: grow with robots × obstacles.
MAX_ROBOTS = 5_000

#: The most obstacles a generated scene holds (a warehouse block included), about 7 × the
#: 3 000 of the fleet benchmark's largest scene.
MAX_OBSTACLES = 20_000


class GeneratorError(ValueError):
    """A generator argument is invalid; the message names it and says what was expected."""


# --------------------------------------------------------------------------- options


@dataclass(frozen=True)
class SceneOptions:
    """The options of every kind (defaults from the package's physics, :mod:`config`)."""

    name: str = documented("",
        "scenario name: letters, digits, '_', '.', '-' (default KIND_ROBOTS, e.g. lanes_100; "
        "the CLI's default is the --out file's name)")
    trap_rate: float = documented(0.0,
        "fraction of the robots whose path crosses one trap", probability=True)
    trap_gap: float = documented(3.0,
        "distance between a trap's two obstacles (m), between 2·(robot_radius + "
        "obstacle_radius) and 2·d_safe; 3 m as paper_sim's o3/o7 and o4/o8", positive=True)
    path_clearance: float = documented(2 * (_SAFETY.robot_radius + _SAFETY.obstacle_radius),
            "least distance from an obstacle to any path (m), a trap's obstacles to their "
            "own path excepted; default twice robot_radius + obstacle_radius", nonneg=True)
    endpoint_clearance: float = documented(2 * (_SAFETY.robot_radius + _SAFETY.obstacle_radius),
            "least distance from an obstacle to any start or target (m), at least "
            "robot_radius + obstacle_radius; default twice that", positive=True)
    path_gap: float = documented(_SAFETY.robot_activation_radius,
        "least distance between two robots' paths (m) unless crossing; default "
        "robot_activation_radius", positive=True)
    crossing: bool = documented(False,
        "let motion tasks cross: lanes alternate +x and +y, warehouse robots use the cross "
        "aisles too, clutter paths are not kept apart")
    observation_layout: str = documented("paper",
        "the scene's [observation] layout: paper (the distance to every obstacle and robot) | "
        "nearest (the k nearest, fixed size; large scenes then take the spatial index)")


@dataclass(frozen=True)
class LanesOptions(SceneOptions):
    """``lanes``: parallel lanes (the paper's robots drive side by side)."""

    lane_length: float = documented(30.0,
        "length of every lane (m): 30 m in the 100 s horizon is 0.3 m/s, the paper's robots' "
        "speed", positive=True)
    lane_spacing: float = documented(5.0,
        "distance between neighbouring parallel lanes (m)", positive=True)
    lane_groups: int = documented(1,
        "groups of lanes side by side, lane_spacing apart (a big fleet's field is then not one "
        "long strip)", positive=True)


@dataclass(frozen=True)
class WarehouseOptions(SceneOptions):
    """``warehouse``: shelf blocks in a grid, robots in the aisles."""

    aisle_width: float = documented(2 * _SAFETY.activation_radius,
        "distance across an aisle between the shelf obstacles' centres (m), at least "
        "2·d_safe; default 2·activation_radius: a robot in the middle activates no shelf",
        positive=True)
    shelf_length: int = documented(5, "obstacles of a shelf block along its aisle", positive=True)
    shelf_depth: int = documented(2, "rows of obstacles of a shelf block", positive=True)
    shelf_pitch: float = documented(2 * _SAFETY.obstacle_radius,
        "distance between neighbouring obstacles of a block (m), at least 2·obstacle_radius "
        "(the default: they touch)", positive=True)


@dataclass(frozen=True)
class ClutterOptions(SceneOptions):
    """``clutter``: random headings, random obstacles."""

    path_length: float = documented(20.0, "length of every robot's path (m)", positive=True)
    side: float = documented(0.0,
        "side of the square field (m); 0: path_length · max(2, √robots)", nonneg=True)


#: The kinds and their options' dataclasses.
KINDS: dict[str, type[SceneOptions]] = {
    "lanes": LanesOptions,
    "warehouse": WarehouseOptions,
    "clutter": ClutterOptions,
}


def _options(kind: str, options: dict[str, Any]) -> SceneOptions:
    """The kind's options dataclass from keyword options, each value type-checked."""
    cls = KINDS[kind]
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(options) - set(fields))
    if unknown:  # (named first, as every generator argument's error is)
        raise GeneratorError(f"{unknown[0]}: not an option of kind {kind} (its options: "
                             f"{', '.join(fields)})")
    hints = get_type_hints(cls)
    values = {}
    for key, value in options.items():
        try:
            values[key] = check_value(key, hints[key], value, fields[key].metadata)
        except ScenarioError as err:
            raise GeneratorError(str(err)) from None
    return cls(**values)


def check_counts(robots: Any, obstacles: Any, seed: Any = 0, *, prefix: str = "") -> None:
    """The scene's counts are integers within the generator's limits (:data:`MAX_ROBOTS`,
    :data:`MAX_OBSTACLES`); the error names each argument with ``prefix`` (the CLI's
    ``--``)."""
    for name, value, least, most in (("robots", robots, 1, MAX_ROBOTS),
                                     ("obstacles", obstacles, 0, MAX_OBSTACLES),
                                     ("seed", seed, 0, None)):
        if not is_int(value) or value < least:
            what = "a positive" if least else "a non-negative"
            raise GeneratorError(f"{prefix}{name}: expected {what} integer, got {value!r}")
        if most is not None and value > most:
            raise GeneratorError(f"{prefix}{name}: expected at most {most} (the generator's "
                                 f"limit, MAX_{name.upper()}), got {value}")


def _check_arguments(kind: Any, robots: Any, obstacles: Any, seed: Any) -> None:
    if kind not in KINDS:
        raise GeneratorError(f"kind: expected one of {', '.join(KINDS)}, got {kind!r}")
    check_counts(robots, obstacles, seed)


def _check_option_values(o: SceneOptions) -> None:
    """Options that would give no valid scene: each refused by name."""
    reach = _SAFETY.robot_radius + _SAFETY.obstacle_radius
    if o.name and not re.fullmatch(r"[A-Za-z0-9_.-]+", o.name):
        raise GeneratorError(f"name: expected letters, digits, '_', '.' or '-', got {o.name!r}")
    if o.observation_layout not in OBSERVATION_LAYOUTS:
        raise GeneratorError(f"observation_layout: expected one of "
                             f"{', '.join(OBSERVATION_LAYOUTS)}, got {o.observation_layout!r}")
    if not 2 * reach < o.trap_gap < 2 * _SAFETY.d_safe:
        raise GeneratorError(
            f"trap_gap: expected more than {2 * reach:g} m (2·(robot_radius + obstacle_radius): "
            f"a robot on its path would touch the obstacles) and less than "
            f"{2 * _SAFETY.d_safe:g} m (2·d_safe: farther apart is no trap), got {o.trap_gap:g}")
    if o.endpoint_clearance < reach:
        raise GeneratorError(
            f"endpoint_clearance: expected at least robot_radius + obstacle_radius = {reach:g} "
            f"m (a robot would start inside an obstacle), got {o.endpoint_clearance:g}")
    if isinstance(o, WarehouseOptions):
        if o.aisle_width < 2 * _SAFETY.d_safe:
            raise GeneratorError(
                f"aisle_width: expected at least 2·d_safe = {2 * _SAFETY.d_safe:g} m (facing "
                f"shelves closer than that trap every robot of the aisle), got "
                f"{o.aisle_width:g}")
        if o.shelf_length * o.shelf_depth > MAX_OBSTACLES:
            raise GeneratorError(
                f"shelf_length: a block of {o.shelf_length} x {o.shelf_depth} obstacles holds "
                f"more than the generator's limit of {MAX_OBSTACLES} obstacles (MAX_OBSTACLES)")
        if o.shelf_pitch < 2 * _SAFETY.obstacle_radius:
            raise GeneratorError(
                f"shelf_pitch: expected at least 2·obstacle_radius = "
                f"{2 * _SAFETY.obstacle_radius:g} m (the obstacles would overlap), got "
                f"{o.shelf_pitch:g}")


# --------------------------------------------------------------------------- geometry


def _point_segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance from each point ``p [K, 2]`` to each segment ``a [N, 2] → b [N, 2]``: ``[K, N]``."""
    abx, aby = b[:, 0] - a[:, 0], b[:, 1] - a[:, 1]  # [N]
    length2 = np.maximum(abx * abx + aby * aby, 1e-300)
    out = np.empty((len(p), len(a)))
    chunk = max(1, 2**18 // max(len(a), 1))  # [chunk, N] blocks stay in cache
    for lo in range(0, len(p), chunk):
        apx = p[lo:lo + chunk, 0, None] - a[None, :, 0]  # [k, N]
        apy = p[lo:lo + chunk, 1, None] - a[None, :, 1]
        t = np.clip((apx * abx + apy * aby) / length2, 0.0, 1.0)
        dx, dy = apx - t * abx, apy - t * aby
        out[lo:lo + chunk] = np.sqrt(dx * dx + dy * dy)
    return out


def _norm(v: np.ndarray) -> np.ndarray:
    """Length of each vector ``v [..., 2]``: ``sqrt(x² + y²)``, IEEE-exact on every platform
    (``np.hypot`` is libm's, whose last bit may differ)."""
    return np.sqrt(v[..., 0] * v[..., 0] + v[..., 1] * v[..., 1])


def _point_distance(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Distance from each point ``p [K, 2]`` to each point ``q [N, 2]``: ``[K, N]``."""
    dx = p[:, 0, None] - q[None, :, 0]
    dy = p[:, 1, None] - q[None, :, 1]
    return np.sqrt(dx * dx + dy * dy)


def _block(n: int) -> int:
    """Rows of a ``[rows, n]`` block of pairs that stays small (2**18 entries)."""
    return max(1, 2**18 // max(n, 1))


def _min_point_distance(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Distance from each point ``p [K, 2]`` to the nearest point of ``q [N, 2]``: ``[K]``
    (``_point_distance(p, q).min(1)``, block by block: no ``[K, N]`` array)."""
    step = _block(len(q))
    return np.concatenate([_point_distance(p[lo:lo + step], q).min(1)
                           for lo in range(0, len(p), step)] or [np.zeros(0)])


def _min_point_segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance from each point ``p [K, 2]`` to the nearest segment ``a [N, 2] → b [N, 2]``:
    ``[K]``, block by block."""
    step = _block(len(a))
    return np.concatenate([_point_segment_distance(p[lo:lo + step], a, b).min(1)
                           for lo in range(0, len(p), step)] or [np.zeros(0)])


def _orient(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Twice the signed area of the triangles (a, b, c), broadcast."""
    return ((b[..., 0] - a[..., 0]) * (c[..., 1] - a[..., 1])
            - (b[..., 1] - a[..., 1]) * (c[..., 0] - a[..., 0]))


def _segments_cross(p: np.ndarray, q: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Whether segment ``p_k → q_k`` [K, 2] meets segment ``a_n → b_n`` [N, 2]: ``[K, N]``
    (touching counts; collinear segments meet when they overlap)."""
    p, q = p[:, None, :], q[:, None, :]
    a, b = a[None, :, :], b[None, :, :]
    straddle = ((_orient(a, b, p) * _orient(a, b, q) <= 0)
                & (_orient(p, q, a) * _orient(p, q, b) <= 0))
    boxes = ((np.minimum(p, q) <= np.maximum(a, b)) & (np.minimum(a, b) <= np.maximum(p, q)))
    return straddle & boxes.all(-1)


def _segment_distance(p: np.ndarray, q: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Least distance between segments ``p_k → q_k`` and ``a_n → b_n``: ``[K, N]``."""
    d = np.minimum.reduce([
        _point_segment_distance(p, a, b), _point_segment_distance(q, a, b),
        _point_segment_distance(a, p, q).T, _point_segment_distance(b, p, q).T])
    return np.where(_segments_cross(p, q, a, b), 0.0, d)


def _close_pairs(points: np.ndarray, radius: float) -> np.ndarray:
    """Index pairs ``(i, j)``, i < j, of points closer than ``radius``: ``[P, 2]``."""
    out = []
    chunk = max(1, 2**20 // max(len(points), 1))
    for lo in range(0, len(points), chunk):
        d = _point_distance(points[lo:lo + chunk], points)
        i, j = np.nonzero(d < radius)
        keep = j > lo + i
        out.append(np.stack([lo + i[keep], j[keep]], axis=1))
    return np.concatenate(out) if out else np.zeros((0, 2), dtype=np.int64)


def find_traps(scenario: Scenario) -> list[tuple[int, int, int]]:
    """The traps of a scenario: ``(i, j, r)`` for each pair of obstacles i < j closer than
    ``2 · d_safe`` whose connecting segment crosses robot r's path (start → target), sorted.

    A pair that crosses several paths is listed once per path. On paper_sim: o3/o7 and o4/o8,
    both on robot_1's path (``[(2, 6, 1), (3, 7, 1)]``)."""
    obstacles = np.array([o.position for o in scenario.obstacles], dtype=float).reshape(-1, 2)
    start = np.array([r.start for r in scenario.robots], dtype=float)  # [R, 2]
    target = np.array([r.target for r in scenario.robots], dtype=float)
    pairs = _close_pairs(obstacles, 2 * scenario.safety.d_safe - _TOLERANCE)  # [P, 2]
    out = []
    for lo in range(0, len(pairs), 4096):
        chunk = pairs[lo:lo + 4096]
        k, r = np.nonzero(_segments_cross(obstacles[chunk[:, 0]], obstacles[chunk[:, 1]],
                                          start, target))
        out += [(int(chunk[a, 0]), int(chunk[a, 1]), int(b)) for a, b in zip(k, r)]
    return sorted(out)


# --------------------------------------------------------------------------- layouts


class _Layout(NamedTuple):
    """The paths of a scene and where its other obstacles may go."""

    start: np.ndarray  # [R, 2]
    target: np.ndarray  # [R, 2]
    box: tuple[float, float, float, float]  # x0, y0, x1, y1: candidates drawn uniformly
    slots: np.ndarray | None  # [S, 2] the only candidate places (warehouse), else None
    summary: str  # one line for the file's header


def _mm(x: np.ndarray) -> np.ndarray:
    """Rounded to the millimetre (and -0.0 → 0.0)."""
    return np.round(np.asarray(x, dtype=float), 3) + 0.0


def _split(total: int, parts: int) -> list[int]:
    """``total`` as ``parts`` near-equal counts, the larger ones first."""
    return [total // parts + (k < total % parts) for k in range(parts)]


def _lanes(robots: int, fill: int, o: LanesOptions, rng: np.random.Generator) -> _Layout:
    """Lanes in groups side by side; with crossing, each group a square field whose lanes
    alternate +x and +y."""
    length, spacing = o.lane_length, o.lane_spacing
    groups = min(o.lane_groups, robots)
    start, target = [], []
    for g, count in enumerate(_split(robots, groups)):
        x0 = g * (length + spacing)
        if not o.crossing:
            for i in range(count):
                start.append((x0, i * spacing))
                target.append((x0 + length, i * spacing))
            continue
        across, along = (count + 1) // 2, count // 2  # +x lanes, +y lanes
        for name, n in (("+x", across), ("+y", along)):
            if n and length / n < o.path_gap:
                raise GeneratorError(
                    f"lane_length: {n} {name} lanes in a {length:g} m field are "
                    f"{length / n:.3g} m apart, less than path_gap = {o.path_gap:g} m; give a "
                    "longer lane_length or more lane_groups")
        for i in range(count):
            k = i // 2
            if i % 2 == 0:
                y = (k + 0.5) * length / across
                start.append((x0, y))
                target.append((x0 + length, y))
            else:
                x = x0 + (k + 0.5) * length / along
                start.append((x, 0.0))
                target.append((x, length))
    start, target = _mm(start), _mm(target)
    lo, hi = np.minimum(start, target).min(0), np.maximum(start, target).max(0)
    margin = spacing / 2
    box = (lo[0] - margin, lo[1] - margin, hi[0] + margin, hi[1] + margin)
    how = "lanes along +x and +y" if o.crossing else "parallel lanes along +x"
    summary = (f"{robots} {how}, {length:g} m long, in {groups} group(s); "
               + ("crossing" if o.crossing else f"{spacing:g} m apart"))
    return _Layout(start, target, box, None, summary)


def _warehouse(robots: int, fill: int, o: WarehouseOptions,
               rng: np.random.Generator) -> _Layout:
    """Shelf blocks in a near-square grid sized by the obstacles; robots in the aisles."""
    per_block = o.shelf_length * o.shelf_depth
    blocks = max(1, math.ceil(fill / per_block))
    block_w = (o.shelf_length - 1) * o.shelf_pitch + o.aisle_width  # block + cross aisle
    block_h = (o.shelf_depth - 1) * o.shelf_pitch + o.aisle_width  # block + aisle
    rows = max(1, round(math.sqrt(blocks * block_w / block_h)))
    cols = math.ceil(blocks / rows)
    rows = math.ceil(blocks / cols)
    width = (cols - 1) * block_w + (o.shelf_length - 1) * o.shelf_pitch  # obstacle extent
    height = (rows - 1) * block_h + (o.shelf_depth - 1) * o.shelf_pitch
    ix, iy = np.meshgrid(np.arange(o.shelf_length), np.arange(o.shelf_depth))
    cell = np.stack([ix.ravel() * o.shelf_pitch, iy.ravel() * o.shelf_pitch], 1)  # [B, 2]
    corners = np.array([(c * block_w, r * block_h) for r in range(rows) for c in range(cols)])
    slots = _mm((corners[:, None, :] + cell[None, :, :]).reshape(-1, 2))
    half = o.aisle_width / 2
    # aisle centre lines: (start point, end point); the robots' paths stop at the blocks' ends
    aisles = [((0.0, r * block_h - half), (width, r * block_h - half)) for r in range(rows + 1)]
    if o.crossing:
        aisles += [((c * block_w - half, 0.0), (c * block_w - half, height))
                   for c in range(cols + 1)]
    aisles = aisles[:robots]
    start, target = [], []
    for (a, b), count in zip(aisles, _split(robots, len(aisles))):
        a, b = np.array(a), np.array(b)
        if rng.random() < 0.5:  # each aisle's traffic goes one way, drawn at random
            a, b = b, a
        total = float(_norm(b - a))
        # floored to the millimetre: the gaps between an aisle's paths stay path_gap exactly
        each = math.floor((total - (count - 1) * o.path_gap) / count * 1000) / 1000
        if each < MIN_PATH_LENGTH:
            raise GeneratorError(
                f"robots: {robots} robots share {len(aisles)} aisles of about {total:.3g} m "
                f"(the grid that {fill} shelf obstacles make): {each:.3g} m each, less than "
                f"{MIN_PATH_LENGTH:g} m; give fewer robots, more obstacles or crossing=True")
        unit = (b - a) / total
        for k in range(count):
            s = a + k * (each + o.path_gap) * unit
            start.append(s)
            target.append(s + each * unit)
    summary = (f"{rows} x {cols} shelf blocks of {o.shelf_length} x {o.shelf_depth} obstacles, "
               f"aisles {o.aisle_width:g} m wide; {robots} robots in "
               + (f"{len(aisles)} aisles, crossing" if o.crossing else f"{len(aisles)} aisles"))
    return _Layout(_mm(start), _mm(target), (0.0, 0.0, width, height), slots, summary)


def _unit_vectors(rng: np.random.Generator, n: int) -> np.ndarray:
    """``n`` uniform headings: points of the unit disc, normalised (arithmetic and sqrt only,
    so the same bits on every platform)."""
    out = []
    for _ in range(_HEADING_TRIES * n):
        if len(out) == n:
            break
        v = rng.uniform(-1.0, 1.0, size=2)
        r = math.sqrt(v[0] * v[0] + v[1] * v[1])
        if 0.1 < r <= 1.0:
            out.append(v / r)
    if len(out) < n:
        raise GeneratorError(f"seed: drew {len(out)} of {n} headings in {_HEADING_TRIES * n} "
                             "draws (the random generator is broken)")
    return np.array(out).reshape(-1, 2)


def _clutter(robots: int, fill: int, o: ClutterOptions, rng: np.random.Generator) -> _Layout:
    """Random straight paths, each kept ``path_gap`` from the others unless crossing."""
    length = o.path_length
    side = o.side or length * max(2.0, math.sqrt(robots))
    if side < length:
        raise GeneratorError(f"side: expected at least path_length = {length:g} m, got "
                             f"{side:g}")
    start = np.zeros((0, 2))
    target = np.zeros((0, 2))
    for i in range(robots):
        for _ in range(_TRIES_PER_PATH):
            s = _mm(rng.uniform(0.0, side, size=2))
            t = _mm(s + length * _unit_vectors(rng, 1)[0])
            if not ((0 <= t) & (t <= side)).all():
                continue
            if len(start):
                ends = np.concatenate([start, target])
                if (_norm(ends - s).min() < o.path_gap
                        or _norm(ends - t).min() < o.path_gap):
                    continue
                if not o.crossing and _segment_distance(
                        s[None], t[None], start, target).min() < o.path_gap:
                    continue
            start, target = np.vstack([start, s]), np.vstack([target, t])
            break
        else:
            raise GeneratorError(
                f"robots: placed only {i} of {robots} paths of {length:g} m in a {side:g} m "
                f"square, each {o.path_gap:g} m from the others; give a larger side, a shorter "
                "path_length or crossing=True")
    summary = (f"{robots} paths of {length:g} m with random headings in a {side:g} m square"
               + (", crossing" if o.crossing else ""))
    return _Layout(start, target, (0.0, 0.0, side, side), None, summary)


_LAYOUTS = {"lanes": _lanes, "warehouse": _warehouse, "clutter": _clutter}

#: The argument that sets the paths' length, per kind (an error about a length names it).
_LENGTH_ARGUMENT = {"lanes": "lane_length", "warehouse": "obstacles", "clutter": "path_length"}


# --------------------------------------------------------------------------- obstacles


class _Placer:
    """The obstacles placed so far and the rules a new one must keep (module docstring).

    The placed obstacles are also filed in a grid of square cells ``trap_span`` wide: every
    obstacle closer than that to a point lies in the point's 3 × 3 cells, so a candidate is
    compared with its neighbours only (the same comparisons, each on the same numbers, as
    with every placed obstacle: the same scene)."""

    def __init__(self, layout: _Layout, o: SceneOptions, capacity: int):
        self.start, self.target, self.o = layout.start, layout.target, o
        self.ends = np.concatenate([layout.start, layout.target])  # [2R, 2]
        self.points = np.zeros((capacity, 2))
        self.count = 0
        self.trap_span = 2 * _SAFETY.d_safe
        self.spacing = 2 * _SAFETY.obstacle_radius
        assert self.spacing <= self.trap_span
        self.cells: dict[tuple[int, int], list[int]] = {}  # cell → placed obstacles in it

    def _cell(self, p: np.ndarray) -> tuple[int, int]:
        return math.floor(p[0] / self.trap_span), math.floor(p[1] / self.trap_span)

    def neighbours(self, p: np.ndarray) -> np.ndarray:
        """``[N, 2]`` the placed obstacles in the 3 × 3 cells around point ``p [2]``, in the
        order they were placed (every one closer than ``trap_span`` among them)."""
        cx, cy = self._cell(p)
        found = [i for dx in (-1, 0, 1) for dy in (-1, 0, 1)
                 for i in self.cells.get((cx + dx, cy + dy), ())]
        return self.points[sorted(found)]

    @property
    def placed(self) -> np.ndarray:
        return self.points[:self.count]

    def clear_of_ends(self, p: np.ndarray) -> np.ndarray:
        """Which of the candidates ``p [K, 2]`` keep the endpoint clearance."""
        return _min_point_distance(p, self.ends) >= self.o.endpoint_clearance - _TOLERANCE

    def clear_of_paths(self, p: np.ndarray) -> np.ndarray:
        """Which of the candidates ``p [K, 2]`` keep the endpoint and path clearances."""
        paths = _min_point_segment_distance(p, self.start, self.target)
        return self.clear_of_ends(p) & (paths >= self.o.path_clearance - _TOLERANCE)

    def fits(self, p: np.ndarray) -> bool:
        """Whether point ``p [2]`` keeps the spacing to the placed obstacles and forms no trap
        with any of them."""
        placed = self.neighbours(p)
        d = _norm(placed - p)  # [N]
        if (d < self.spacing - _TOLERANCE).any():
            return False
        near = placed[d < self.trap_span - _TOLERANCE]
        return not (len(near) and _segments_cross(
            np.broadcast_to(p, near.shape), near, self.start, self.target).any())

    def add(self, p: np.ndarray) -> int:
        self.points[self.count] = p
        self.cells.setdefault(self._cell(p), []).append(self.count)
        self.count += 1
        return self.count - 1


def _place_traps(placer: _Placer, rng: np.random.Generator, count: int,
                 o: SceneOptions) -> list[tuple[int, int, int]]:
    """``count`` traps on as many robots' paths: ``(i, j, robot)`` with obstacles i, j.

    The robots are tried in a random order; one whose path has no room for a trap (other
    paths or ends too close) is passed over for the next."""
    robots = len(placer.start)
    traps = []
    for r in rng.permutation(robots):
        if len(traps) == count:
            break
        others = np.arange(robots) != r
        a, b = placer.start[r], placer.target[r]
        along = (b - a) / _norm(b - a)
        normal = np.array([-along[1], along[0]])
        for _ in range(_TRIES_PER_TRAP):
            centre = a + rng.uniform(*TRAP_SPAN) * (b - a)
            pair = _mm([centre + o.trap_gap / 2 * normal, centre - o.trap_gap / 2 * normal])
            paths = _point_segment_distance(pair, placer.start[others], placer.target[others])
            if (not placer.clear_of_ends(pair).all()
                    or (paths.size and paths.min() < o.path_clearance - _TOLERANCE)
                    or _segments_cross(pair[:1], pair[1:], placer.start[others],
                                       placer.target[others]).any()
                    or not placer.fits(pair[0]) or not placer.fits(pair[1])):
                continue
            traps.append((placer.add(pair[0]), placer.add(pair[1]), int(r)))
            break
    if len(traps) < count:
        raise GeneratorError(
            f"trap_rate: found room for {len(traps)} of {count} traps (a trap's obstacles, "
            f"{o.trap_gap:g} m apart across a path, keep path_clearance from the other paths "
            "and endpoint_clearance from the ends); give a lower trap_rate or more room")
    return sorted(traps)


def _candidates(layout: _Layout, rng: np.random.Generator, count: int):
    """Candidate places in batches: the layout's slots in a random order (once), or points
    uniform over its box (without end)."""
    if layout.slots is not None:
        yield layout.slots[rng.permutation(len(layout.slots))]
        return
    x0, y0, x1, y1 = layout.box
    while True:
        yield _mm(rng.uniform((x0, y0), (x1, y1), size=(max(64, 2 * count), 2)))


def _place_obstacles(placer: _Placer, rng: np.random.Generator, count: int,
                     layout: _Layout, kind: str) -> None:
    """``count`` more obstacles, each candidate kept only where it keeps the rules; the scene
    is full after :data:`_REJECTIONS_WHEN_FULL` candidates in a row are refused, or after
    :data:`_CANDIDATES_PER_OBSTACLE` · ``count`` more candidates in all."""
    goal = placer.count + count
    refused = 0
    budget = _REJECTIONS_WHEN_FULL + _CANDIDATES_PER_OBSTACLE * count  # candidates in all
    for batch in _candidates(layout, rng, count):
        if placer.count == goal:
            return
        for p, clear in zip(batch[:budget], placer.clear_of_paths(batch[:budget])):
            if clear and placer.fits(p):
                placer.add(p)
                refused = 0
                if placer.count == goal:
                    return
            else:
                refused += 1
                if refused == _REJECTIONS_WHEN_FULL:
                    break
        budget -= len(batch)
        if refused == _REJECTIONS_WHEN_FULL or budget <= 0:
            break
    if placer.count < goal:
        raise GeneratorError(
            f"obstacles: placed only {placer.count} of {goal} obstacles: the {kind} scene has "
            "no room left for more (each keeps path_clearance from the paths, "
            "endpoint_clearance from the ends, 2·obstacle_radius from the others, and forms "
            "no trap); give fewer obstacles or more room")


# --------------------------------------------------------------------------- the file


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value + 0.0)
    if isinstance(value, str):
        return json.dumps(value, ensure_ascii=False)
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    return str(value)


def _flag(name: str) -> str:
    return "--" + name.replace("_", "-")


def command_line(kind: str, robots: int, obstacles: int, seed: int,
                 options: SceneOptions) -> str:
    """The ``hmrcs scenarios generate`` command that writes this scene (every option given,
    so a later default cannot change what it writes)."""
    words = ["hmrcs scenarios generate", f"--kind {kind}", f"--robots {robots}",
             f"--obstacles {obstacles}", f"--seed {seed}"]
    for f in dataclasses.fields(options):
        value = getattr(options, f.name)
        if isinstance(value, bool):
            words.append(_flag(f.name) if value else _flag("no_" + f.name))
        else:
            words.append(f"{_flag(f.name)} {value!r}" if isinstance(value, float)
                         else f"{_flag(f.name)} {value}")
    words.append(f"--out {options.name}.toml")
    return " ".join(words)


def _default_lines(cls: type, instance: Any) -> list[str]:
    """``key = value  # default: doc`` for every field of a physics section (``# set by
    the generator: doc`` where the value is not the default)."""
    lines = []
    for f in dataclasses.fields(cls):
        value = getattr(instance, f.name)
        assignment = f"{f.name} = {_toml_value(value)}"
        said = "default" if value == f.default else "set by the generator"
        lines.append(f"{assignment:<30}# {said}: {field_doc(f)}")
    return lines


def _write(kind: str, robots: int, obstacles: int, seed: int, o: SceneOptions,
           layout: _Layout, points: np.ndarray, traps: list[tuple[int, int, int]]) -> str:
    info = ScenarioInfo(name=o.name)
    d_safe = _SAFETY.d_safe
    header = [
        f"# {o.name}: a generated {kind} scene, {robots} robots and {obstacles} obstacles "
        f"with {len(traps)} traps.",
        f"# {layout.summary}.",
        "# Written by hmrcs_marl.scenarios.generate; this command writes it again, byte for "
        "byte:",
        f"#   {command_line(kind, robots, obstacles, seed, o)}",
        f"# A trap: two obstacles closer than 2·d_safe = {2 * d_safe:g} m whose connecting "
        "segment crosses a",
        "# robot's path (start → target): the paper's local minimum. Each trap's obstacles say",
        "# \"trap K: robots[I]\"; no other pair of obstacles is one.",
        "# Motion tasks: ρ_md(t) = start + motion_velocity · t reaches the target at the "
        "horizon",
        f"# ({info.horizon:g} s). Every other number is the package's default (paper_sim's "
        "physics,",
        "# hmrcs_marl/config.py).",
        "",
        f"help_orders = {_toml_value(list(DEFAULT_HELP_ORDERS))}"
        "          # default: the orders that request help (WT)",
        "",
        "[scenario]",
        f"name = {_toml_value(o.name)}",
        f"description = {_toml_value(_description(kind, robots, obstacles, len(traps), seed))}",
        *(line for line in _default_lines(ScenarioInfo, info)
          if not line.startswith(("name ", "description "))),
    ]
    lines = header
    for section, cls in SECTIONS.items():
        if section == "observation":
            lines += ["", f"[{section}]", *_default_lines(cls, cls(layout=o.observation_layout))]
        elif section != "scenario":
            lines += ["", f"[{section}]", *_default_lines(cls, cls())]
    paper = load_scenario("paper_sim")
    lines += ["", "[orders]                      # paper_sim's: sec 4.3 / Fig. 8"]
    lines += [f"{name} = {_toml_value(list(tasks))}" for name, tasks in paper.orders]
    lines += ["", "[operator_stacks]             # the package's default operator stacks"]
    lines += [f"{name} = {_toml_value(tasks)}" for name, tasks in DEFAULT_OPERATOR_STACKS.items()]
    velocity = np.round((layout.target - layout.start) / info.horizon, 9) + 0.0
    for r in range(robots):
        lines += ["", "[[robots]]",
                  f"start = {_toml_value(layout.start[r].tolist())}",
                  f"target = {_toml_value(layout.target[r].tolist())}",
                  f"motion_offset = {_toml_value(layout.start[r].tolist())}",
                  f"motion_velocity = {_toml_value(velocity[r].tolist())}"]
    trap_of = {}
    for k, (i, j, r) in enumerate(traps):
        trap_of[i] = trap_of[j] = f"  # trap {k}: robots[{r}]"
    lines.append("")
    for i, p in enumerate(points):
        lines += ["[[obstacles]]", f"position = {_toml_value(p.tolist())}{trap_of.get(i, '')}"]
    return "\n".join(lines) + "\n"


def _description(kind: str, robots: int, obstacles: int, traps: int, seed: int) -> str:
    return (f"Generated {kind} scene: {robots} robots, {obstacles} obstacles, {traps} traps "
            f"(seed {seed})")


# --------------------------------------------------------------------------- the API


def _generate(kind: str, robots: int, obstacles: int, seed: int,
              options: dict[str, Any]) -> tuple[str, Scenario]:
    _check_arguments(kind, robots, obstacles, seed)
    o = _options(kind, options)
    if not o.name:
        o = dataclasses.replace(o, name=f"{kind}_{robots}")
    _check_option_values(o)
    traps = round(o.trap_rate * robots)
    if 2 * traps > obstacles:
        raise GeneratorError(
            f"obstacles: {traps} traps (trap_rate {o.trap_rate:g} of {robots} robots) need "
            f"{2 * traps} obstacles, got {obstacles}; give more obstacles or a lower trap_rate")
    paths_rng, traps_rng, obstacles_rng = map(np.random.default_rng,
                                              np.random.SeedSequence(seed).spawn(3))
    layout = _LAYOUTS[kind](robots, obstacles - 2 * traps, o, paths_rng)
    lengths = _norm(layout.target - layout.start)
    fastest = lengths.max() / _INFO.horizon
    if fastest > _DYNAMICS.max_speed:
        raise GeneratorError(
            f"{_LENGTH_ARGUMENT[kind]}: a {lengths.max():.4g} m path in the "
            f"{_INFO.horizon:g} s horizon needs {fastest:.3g} m/s, more than "
            f"dynamics.max_speed = {_DYNAMICS.max_speed:g} m/s")
    if lengths.min() < MIN_PATH_LENGTH:
        raise GeneratorError(f"{kind}: a path of {lengths.min():.3g} m, expected at least "
                             f"{MIN_PATH_LENGTH:g} m")
    placer = _Placer(layout, o, obstacles)
    trap_list = _place_traps(placer, traps_rng, traps, o)
    _place_obstacles(placer, obstacles_rng, obstacles - 2 * traps, layout, kind)
    text = _write(kind, robots, obstacles, seed, o, layout, placer.placed, trap_list)
    scenario = scenario_from_dict(tomllib.loads(text), source=f"{o.name}.toml (generated)")
    _verify(scenario, o, trap_list)
    return text, scenario


def _verify(sc: Scenario, o: SceneOptions, traps: list[tuple[int, int, int]]) -> None:
    """The finished scene, checked as a whole against the rules the placement kept one
    obstacle at a time (a failure here is a bug of this module)."""
    problems = []
    if find_traps(sc) != sorted(traps):
        problems.append(f"traps {find_traps(sc)[:5]}... differ from the placed {traps[:5]}...")
    start = np.array([r.start for r in sc.robots])
    target = np.array([r.target for r in sc.robots])
    points = np.array([ob.position for ob in sc.obstacles]).reshape(-1, 2)
    if len(points):
        ends = np.concatenate([start, target])
        if _min_point_distance(points, ends).min() < o.endpoint_clearance - _TOLERANCE:
            problems.append("an obstacle inside endpoint_clearance")
        own = np.array([(i, r) for i, j, r in traps] + [(j, r) for i, j, r in traps],
                       dtype=np.int64).reshape(-1, 2)  # a trap's obstacles and their path
        step = _block(len(start))
        for lo in range(0, len(points), step):
            paths = _point_segment_distance(points[lo:lo + step], start, target)  # [m, R]
            mine = own[(own[:, 0] >= lo) & (own[:, 0] < lo + step)]
            paths[mine[:, 0] - lo, mine[:, 1]] = np.inf
            if paths.min() < o.path_clearance - _TOLERANCE:
                problems.append("an obstacle inside path_clearance")
                break
        if len(_close_pairs(points, 2 * _SAFETY.obstacle_radius - _TOLERANCE)):
            problems.append("two obstacles closer than 2·obstacle_radius")
    if not o.crossing and len(start) > 1:
        for lo in range(0, len(start), 256):
            d = _segment_distance(start[lo:lo + 256], target[lo:lo + 256], start, target)
            d[np.arange(len(d)), lo + np.arange(len(d))] = np.inf
            if d.min() < o.path_gap - _TOLERANCE:
                problems.append("two paths closer than path_gap")
                break
    if problems:
        raise RuntimeError(f"generator bug in {sc.name}: {'; '.join(problems)}")


def generate(kind: str, robots: int, obstacles: int, seed: int, **options: Any) -> str:
    """A scene of ``kind`` as scenario TOML text, validated (see the module docstring).

    Args:
        kind: ``"lanes"``, ``"warehouse"`` or ``"clutter"`` (:data:`KINDS`).
        robots: number of robots (≥ 1).
        obstacles: number of obstacles (≥ 0), a trap's two included.
        seed: root of the one ``np.random.SeedSequence`` (≥ 0).
        **options: the fields of the kind's options dataclass (``trap_rate=0.3``, ...).

    Raises:
        GeneratorError: an argument names no valid scene (the message names it).
    """
    return _generate(kind, robots, obstacles, seed, options)[0]


def generate_scenario(kind: str, robots: int, obstacles: int, seed: int,
                      **options: Any) -> Scenario:
    """The validated :class:`~hmrcs_marl.config.Scenario` of :func:`generate`'s text."""
    return _generate(kind, robots, obstacles, seed, options)[1]
