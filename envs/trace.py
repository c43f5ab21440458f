"""Episode traces: what every robot did at every step of one episode of one world, in one file.

A trace is what the figures (``hmrcs plot``), the videos (``hmrcs render``) and the
reproduction report are drawn from, without running the simulation again. The format is
documented in ``docs/traces.md``; in short:

* one ``.npz`` file per (episode, world): a numpy archive (a zip of ``.npy`` arrays) holding
  the arrays of :data:`ARRAYS`, plus two JSON texts, ``header.json`` (the scenario and the
  run's parameters) and ``events.json`` (the episode's events);
* ``T = steps + 1`` rows: row 0 is the state after reset (``t = 0``), row ``k`` the state after
  step ``k``; the robot axis is second: ``position[k, r]`` is robot ``r``'s position after
  step ``k``;
* ``header["version"]`` is :data:`TRACE_VERSION`; :func:`load_trace` refuses any other with a
  :class:`TraceVersionError`, and a file holding impossible values (a size its header does not
  give, an index beyond its list, NaN or inf where none may be, a reversed time, an event of
  no robot or step of the trace) with a one-line :class:`TraceError` naming the file and the
  field: each member's size is checked before it is read (``docs/traces.md``, "What loading
  checks").

Recording (:class:`TraceRecorder`) copies the traced worlds' rows of the engine's arrays into
buffers preallocated for the longest episode; it reads the state and never changes it, so a
traced episode is the same, bit for bit, as an untraced one. The events are derived from the
recorded arrays when the episode ends (edges of ``in_distress``, ``mode``, ``collided``,
``failed_reload``) and from a knowledge base's own events (failed reloads' reasons, memories).
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import json
import math
import zipfile
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from hmrcs_marl import __version__
from hmrcs_marl.config import scenario_from_dict
from hmrcs_marl.fileio import NpyHeaderTooLong, atomic_write, check_output, read_npy_header
from hmrcs_marl.human_models import STATUS_NAMES

__all__ = ["TRACE_VERSION", "TraceVersionError", "TraceError", "Trace", "ArraySpec", "ARRAYS",
           "HEADER_FIELDS", "EVENT_KINDS", "DEFLATE_MAX_RATIO", "MAX_VALUE", "NPY_HEADER_MAX",
           "save_trace", "load_trace", "trace_header", "trace_events", "TraceRecorder"]

#: The version of the trace format this package writes and reads. A change that renames,
#: removes or re-means an array or header field raises it; adding one does not.
TRACE_VERSION: int = 1


class TraceError(ValueError):
    """A trace file is not a valid trace; the message names the file and the array or field."""


class TraceVersionError(TraceError):
    """A trace written in another format version; the message names the file, its version and
    the supported one."""


@dataclass(frozen=True)
class ArraySpec:
    """One array of a trace: its axes after the step axis, dtype kind, unit, meaning and the
    values :func:`load_trace` accepts.

    ``axes`` names each axis: ``"T"`` steps + 1, ``"R"`` robots, ``"O"`` obstacles, a number
    a fixed size. ``kind`` is the numpy dtype kind (``"f"`` float64, ``"i"`` int64, ``"b"``
    bool). A float array holds finite numbers, NaN too where ``nan``, none below ``minimum``
    (None: no bound). An integer array is an index into the header list ``index``, from
    ``minimum`` (-1: "none") to the list's last."""

    axes: tuple[str | int, ...]
    kind: str
    unit: str
    doc: str
    nan: bool = False
    minimum: float | None = None
    index: str | None = None


#: Every array of a trace (version 1), in the order ``docs/traces.md`` lists them.
ARRAYS: dict[str, ArraySpec] = {
    "t": ArraySpec(("T",), "f", "s", "time of the row: k · dt"),
    "position": ArraySpec(("T", "R", 2), "f", "m", "true position"),
    "estimated_position": ArraySpec(("T", "R", 2), "f", "m",
                                    "the position estimate p̂ the controllers use (equals "
                                    "position without sensing noise)"),
    "desired_position": ArraySpec(("T", "R", 2), "f", "m",
                                  "the motion task's desired point ρ_md(t)"),
    "velocity": ArraySpec(("T", "R", 2), "f", "m/s", "true velocity"),
    "mode": ArraySpec(("T", "R"), "i", "",
                      "the mode that drove the step into this row, an index into "
                      "header['mode_names'] (MT, OT, WT, HT, KT); -1 in row 0",
                      minimum=-1, index="mode_names"),
    "operator_state": ArraySpec(("T", "R"), "i", "",
                                "the operator's state for the robot, an index into "
                                "header['operator_states'] (idle, deciding, human, memory)",
                                minimum=0, index="operator_states"),
    "action": ArraySpec(("T", "R"), "i", "",
                        "the supervisor's priority order for the step, an index into "
                        "header['order_names']; -1 in row 0 and for a stopped robot",
                        minimum=-1, index="order_names"),
    "tracking_error": ArraySpec(("T", "R"), "f", "m", "true task tracking error ‖ρ_md − p‖",
                                minimum=0.0),
    "decision_information": ArraySpec(("T", "R"), "f", "m",
                                      "what the human's decision watches: ‖ρ_md − p̂‖ (the "
                                      "estimated tracking error)", minimum=0.0),
    "ddm_evidence": ArraySpec(("T", "R"), "f", "",
                              "the DDM's accumulated evidence x, in the units of its threshold "
                              "±ξ (header['ddm_threshold']: take-over at +ξ); NaN when the "
                              "human is not a DDM, and in row 0", nan=True),
    "in_distress": ArraySpec(("T", "R"), "b", "",
                             "the robot was in distress at the step (asked for help, or its "
                             "decision information was at the alert level near an obstacle, "
                             "or the operator drove it)"),
    "help_requested": ArraySpec(("T", "R"), "b", "", "the supervisor's order asked for help (WT)"),
    "collided": ArraySpec(("T", "R"), "b", "", "the robot has collided (latched)"),
    "alive": ArraySpec(("T", "R"), "b", "", "the robot still moves (not terminated)"),
    "failed_reload": ArraySpec(("T", "R"), "b", "",
                               "a knowledge base aborted a reload at the step (always False "
                               "without one)"),
    "obstacle_distance": ArraySpec(("T", "R", "O"), "f", "m",
                                   "true distance to each obstacle the robot has detected; NaN "
                                   "where not (yet) detected", nan=True, minimum=0.0),
    "min_obstacle_distance": ArraySpec(("T", "R"), "f", "m",
                                       "true distance to the nearest obstacle, detected or not "
                                       "(NaN in a scenario without obstacles)", nan=True,
                                       minimum=0.0),
    "potential": ArraySpec(("T", "R"), "f", "",
                           "the potential field value of eq 10 at the robot (detected "
                           "obstacles, estimated position)", minimum=0.0),
    "reward": ArraySpec(("T", "R"), "f", "", "the step's reward; NaN in row 0 and for a "
                        "stopped robot", nan=True),
}

#: The header's fields (a JSON object); :func:`load_trace` requires every one.
HEADER_FIELDS: dict[str, str] = {
    "version": "the trace format version (TRACE_VERSION)",
    "package_version": "hmrcs_marl.__version__ of the writer",
    "scenario": "the scenario's name",
    "scenario_source": "where the scenario came from (file path, or a note)",
    "scenario_config": "the resolved scenario as plain data (Scenario.to_dict())",
    "scenario_hash": "SHA-256 of scenario_config as canonical JSON",
    "supervisor": "the task supervisor (fsa, rlts:FILE, ...; null when the env was stepped "
                  "by hand)",
    "human": "the human model's name (kb+NAME behind a knowledge base)",
    "seed": "the episode's seed (an integer), or null",
    "world": "the world's index in its env (0 for hmrcs_v0)",
    "episode": "the episode's index in that world since the env's reset (0 = first)",
    "steps": "the number of steps recorded (T - 1)",
    "dt": "the sampling interval (s)",
    "robots": "the agent names, in robot-axis order",
    "mode_names": "the names the mode array indexes",
    "order_names": "the names the action array indexes",
    "operator_states": "the names the operator_state array indexes",
    "obstacles": "[O, 2] obstacle centres (m), in obstacle-axis order",
    "obstacle_radius": "m",
    "robot_radius": "m",
    "d_safe": "the obstacle task's safe distance (m)",
    "activation_radius": "the obstacle task's activation radius (m)",
    "sensor_range": "obstacles are detected within this distance (m)",
    "alert_level": "distress threshold on the decision information (m)",
    "ddm_threshold": "the DDM's decision threshold ξ (m), null when the human is not a DDM",
    "starts": "[R, 2] start positions (m)",
    "targets": "[R, 2] target positions (m)",
}

#: The event kinds a trace can hold.
EVENT_KINDS = ("distress_onset", "take_over", "hand_back", "reload", "failed_reload",
               "memorized", "collision")


@dataclass(frozen=True)
class Trace:
    """One episode of one world: ``header`` (JSON data), ``arrays`` (:data:`ARRAYS`, each
    ``[T, ...]``) and ``events`` (a list of ``{"step", "t", "robot", "kind", ...}``, in step
    order). Frozen: the dict fields are not copied, do not modify them."""

    header: dict[str, Any]
    arrays: dict[str, np.ndarray]
    events: list[dict[str, Any]] = field(default_factory=list)

    def __getitem__(self, name: str) -> np.ndarray:
        """``trace["position"]``: an array by name."""
        return self.arrays[name]

    @property
    def dt(self) -> float:
        return float(self.header["dt"])

    @property
    def robots(self) -> list[str]:
        return list(self.header["robots"])

    @property
    def t(self) -> np.ndarray:
        """``[T]`` the time of each row (s)."""
        return self.arrays["t"]

    @property
    def num_steps(self) -> int:
        """Steps recorded (T - 1)."""
        return len(self.arrays["t"]) - 1

    @property
    def num_robots(self) -> int:
        return len(self.header["robots"])

    @property
    def obstacles(self) -> np.ndarray:
        """``[O, 2]`` obstacle centres (m)."""
        return np.asarray(self.header["obstacles"], dtype=float).reshape(-1, 2)

    @property
    def mode_names(self) -> list[str]:
        return list(self.header["mode_names"])

    @property
    def operator_states(self) -> list[str]:
        return list(self.header["operator_states"])

    def events_of(self, kind: str, robot: str | None = None) -> list[dict[str, Any]]:
        """The events of one kind (and one robot, if given)."""
        return [e for e in self.events
                if e["kind"] == kind and (robot is None or e["robot"] == robot)]

    def with_header(self, **fields: Any) -> Trace:
        """A copy with some header fields set (e.g. the supervisor, known by the runner)."""
        return dataclasses.replace(self, header={**self.header, **fields})


# --------------------------------------------------------------------------- file format
_HEADER_MEMBER, _EVENTS_MEMBER = "header.json", "events.json"

#: The most bytes one compressed byte of a deflated member can give (deflate's limit is about
#: 1032:1): a member whose ``.npy`` header claims more data than its compressed bytes can hold
#: is refused before anything is allocated.
DEFLATE_MAX_RATIO = 1032

#: The largest magnitude of a trace's numbers, in their units: a scenario's numbers lie within
#: ±1e6 (:data:`hmrcs_marl.config.MAX_MAGNITUDE`), so no robot gets farther than max_speed ·
#: horizon ≤ 1e12 m; a value beyond is no episode's (and overflows the figures' arithmetic).
MAX_VALUE = 1e12

#: The header fields that are distances (m): finite and not negative.
_DISTANCE_FIELDS = ("obstacle_radius", "robot_radius", "d_safe", "activation_radius",
                    "sensor_range", "alert_level")


def _json_text(data: Any, what: str) -> str:
    try:
        return json.dumps(data, allow_nan=False, sort_keys=True)
    except (TypeError, ValueError) as err:
        raise TraceError(f"trace {what}: not strict JSON data ({err})") from None


def _short(value: Any) -> str:
    """``repr(value)``, cut to a length an error line can hold."""
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _is_point(value: Any) -> bool:
    """An ``[x, y]`` pair of finite numbers."""
    return (isinstance(value, list) and len(value) == 2
            and all(_is_number(v) and math.isfinite(v) for v in value))


def _sizes(header: dict[str, Any]) -> dict[str, int]:
    """The axis sizes a (checked) header gives: ``T`` steps + 1, ``R`` robots, ``O``
    obstacles."""
    return {"T": header["steps"] + 1, "R": len(header["robots"]), "O": len(header["obstacles"])}


def _check_layout(name: str, shape: tuple[int, ...], dtype: np.dtype, sizes: dict[str, int],
                  where: str) -> None:
    """Array ``name`` of ``shape`` and ``dtype`` has the axes and kind of its :data:`ARRAYS`
    spec (``sizes`` from the header)."""
    spec = ARRAYS[name]
    want = tuple(sizes[ax] if isinstance(ax, str) else ax for ax in spec.axes)
    if tuple(shape) != want or dtype.kind != spec.kind:
        axes = ", ".join(str(ax) for ax in spec.axes)
        raise TraceError(f"{where}: array {name!r} is {dtype} {tuple(shape)}, expected "
                         f"[{axes}] = {want} of kind {spec.kind!r} (T = steps + 1, R = robots, "
                         f"O = obstacles of the header)")


def _check_names(names: Any, where: str) -> None:
    """The arrays are exactly :data:`ARRAYS`."""
    missing = [n for n in ARRAYS if n not in names]
    extra = [n for n in names if n not in ARRAYS]
    if missing:
        raise TraceError(f"{where}: missing array(s) {', '.join(missing)}")
    if extra:
        raise TraceError(f"{where}: unknown array(s) {', '.join(extra)} (a trace of version "
                         f"{TRACE_VERSION} holds {', '.join(ARRAYS)})")


def _check_arrays(arrays: dict[str, np.ndarray], header: dict[str, Any], where: str) -> None:
    """The arrays are exactly :data:`ARRAYS`, with the right kinds, shapes and values."""
    _check_names(arrays, where)
    sizes = _sizes(header)
    for name in ARRAYS:
        _check_layout(name, arrays[name].shape, arrays[name].dtype, sizes, where)
    _check_values(arrays, header, where)


def _at(spec: ArraySpec, header: dict[str, Any], index: tuple[int, ...]) -> str:
    """``step 3, robot_1`` (``, obstacle 2`` / ``, y``): where ``index`` is in an array."""
    parts = []
    for ax, i in zip(spec.axes, index):
        if ax == "T":
            parts.append(f"step {i}")
        elif ax == "R":
            parts.append(str(header["robots"][i]))
        elif ax == "O":
            parts.append(f"obstacle {i}")
        else:
            parts.append("xy"[i] if ax == 2 else f"component {i}")
    return ", ".join(parts)


def _check_values(arrays: dict[str, np.ndarray], header: dict[str, Any], where: str) -> None:
    """Every array's values are what its spec allows (finite numbers, NaN only where it may,
    no value below its minimum, indices into their header lists), and ``t`` increases."""
    for name, spec in ARRAYS.items():
        a = arrays[name]
        if spec.kind == "i":
            last = len(header[spec.index]) - 1
            bad = (a < spec.minimum) | (a > last)
            what = f"is not an index into {spec.index} ({spec.minimum}..{last})"
        elif spec.kind == "f":
            lo = -MAX_VALUE if spec.minimum is None else spec.minimum
            with np.errstate(invalid="ignore"):
                bad = (a < lo) | (a > MAX_VALUE)  # (False for NaN)
            if not spec.nan:
                bad |= np.isnan(a)
            what = (f"is not a number in [{lo:g}, {MAX_VALUE:g}]"
                    + (f" {spec.unit}" if spec.unit else "") + (" (or NaN)" if spec.nan else ""))
        else:
            continue
        if bad.any():
            index = tuple(int(i) for i in np.unravel_index(int(np.argmax(bad)), a.shape))
            value = a[index].item()
            shown = f"{value:g}" if isinstance(value, float) else repr(value)
            raise TraceError(f"{where}: {name}: value {shown} at "
                             f"{_at(spec, header, index)} {what}")
    t = arrays["t"]
    back = np.flatnonzero(t[1:] <= t[:-1])
    if len(back):
        k = int(back[0]) + 1
        raise TraceError(f"{where}: t: not increasing at step {k} ({t[k]:g} s after "
                         f"{t[k - 1]:g} s)")


def _check_header(header: Any, where: str) -> None:
    """The header is a JSON object of this version with every field, each of its type and
    range (the scenario's own data checked as a scenario file would be)."""
    if not isinstance(header, dict):
        raise TraceError(f"{where}: {_HEADER_MEMBER} must be a JSON object")
    version = header.get("version")
    if not _is_int(version) or version != TRACE_VERSION:
        raise TraceVersionError(f"{where}: trace format version {version!r}; this package "
                                f"reads version {TRACE_VERSION} (write the trace again with "
                                f"this version)")
    missing = [k for k in HEADER_FIELDS if k not in header]
    if missing:
        raise TraceError(f"{where}: header field(s) missing: {', '.join(missing)}")
    for key in ("robots", "obstacles", "mode_names", "operator_states", "order_names",
                "starts", "targets"):
        if not isinstance(header[key], list):
            raise TraceError(f"{where}: header field {key!r} must be a list")

    def bad(key: str, expected: str) -> TraceError:
        return TraceError(f"{where}: header field {key!r}: expected {expected}, got "
                          f"{_short(header[key])}")

    for key in ("steps", "world", "episode"):
        if not (_is_int(header[key]) and header[key] >= 0):
            raise bad(key, "an integer >= 0")
    if not (header["seed"] is None or _is_int(header["seed"])):
        raise bad("seed", "an integer or null")
    dt = header["dt"]
    if not (_is_number(dt) and math.isfinite(dt) and dt > 0):
        raise bad("dt", "a positive number of seconds")
    for key in ("robots", "mode_names", "operator_states", "order_names"):
        names = header[key]
        if not names or not all(isinstance(n, str) for n in names) or len(set(names)) < len(
                names):
            raise bad(key, "a non-empty list of distinct names")
    for i, point in enumerate(header["obstacles"]):
        if not _is_point(point):
            raise TraceError(f"{where}: header field 'obstacles': obstacle {i} is "
                             f"{_short(point)}, expected [x, y] (m, finite)")
    for key in ("starts", "targets"):
        points = header[key]
        if len(points) != len(header["robots"]) or not all(map(_is_point, points)):
            raise bad(key, f"{len(header['robots'])} points [x, y] (m, finite), one per robot")
    for key in _DISTANCE_FIELDS:
        value = header[key]
        if not (_is_number(value) and math.isfinite(value) and value >= 0):
            raise bad(key, "a finite distance >= 0 (m)")
    xi = header["ddm_threshold"]
    if not (xi is None or (_is_number(xi) and math.isfinite(xi) and xi > 0)):
        raise bad("ddm_threshold", "a positive number (m) or null")
    _check_scenario_config(header, where)


def _check_scenario_config(header: dict[str, Any], where: str) -> None:
    """The header's scenario is a valid scenario (:func:`~hmrcs_marl.config
    .scenario_from_dict`) and the header's copies of its numbers (dt, robots, obstacles,
    radii, ...) are its own."""
    config = header["scenario_config"]
    try:
        sc = scenario_from_dict(config, source=f"{where}: header field 'scenario_config'")
    except (ValueError, TypeError, KeyError) as err:
        raise TraceError(str(err).splitlines()[0]) from None
    for key, value in _scene_fields(sc).items():
        given = header[key]
        if given == value:
            continue
        if isinstance(value, list) and len(given) != len(value):
            raise TraceError(f"{where}: header field {key!r}: {len(given)} entries, its "
                             f"scenario_config has {len(value)}")
        if isinstance(value, list):  # the first entry that differs
            i = next(i for i, (a, b) in enumerate(zip(given, value)) if a != b)
            key, given, value = f"{key}[{i}]", given[i], value[i]
        raise TraceError(f"{where}: header field {key!r}: {_short(given)} is not its "
                         f"scenario_config's {_short(value)}")
    xi = header["ddm_threshold"]
    if xi is not None and xi != sc.decision.threshold:
        raise TraceError(f"{where}: header field 'ddm_threshold': {_short(xi)} is not its "
                         f"scenario_config's decision.threshold {sc.decision.threshold!r}")


def _check_events(events: Any, header: dict[str, Any], where: str) -> None:
    """Events are objects of a known kind, at a step of the trace, of one of its robots."""
    if not isinstance(events, list):
        raise TraceError(f"{where}: {_EVENTS_MEMBER} must be a JSON list")
    robots, steps = set(header["robots"]), header["steps"]
    for i, e in enumerate(events):
        if not isinstance(e, dict) or not {"step", "t", "robot", "kind"} <= set(e):
            raise TraceError(f"{where}: event {i} must be an object with step, t, robot, kind")
        if e["kind"] not in EVENT_KINDS:
            raise TraceError(f"{where}: event {i} has kind {e['kind']!r}, expected one of "
                             f"{', '.join(EVENT_KINDS)}")
        if not (_is_int(e["step"]) and 0 <= e["step"] <= steps):
            raise TraceError(f"{where}: event {i}: step {_short(e['step'])} is not a step of "
                             f"the trace (0..{steps})")
        if not (isinstance(e["robot"], str) and e["robot"] in robots):
            raise TraceError(f"{where}: event {i}: robot {_short(e['robot'])} is not one of "
                             f"the trace's robots ({', '.join(header['robots'][:5])}"
                             f"{', ...' if len(robots) > 5 else ''})")
        if not (_is_number(e["t"]) and math.isfinite(e["t"])):
            raise TraceError(f"{where}: event {i}: t {_short(e['t'])} is not a finite time (s)")


def save_trace(path: str | Path, trace: Trace, *, force: bool = False,
               protect: tuple = ()) -> Path:
    """Write ``trace`` to ``path`` (``.npz``), atomically; an existing file only with
    ``force`` (never a knowledge base or one of ``protect``; :func:`hmrcs_marl.fileio
    .check_output`). The trace is validated first, as :func:`load_trace` would."""
    p = check_output(path, force=force, protect=protect, what="trace")
    where = f"{p}"
    _check_header(trace.header, where)
    arrays = {k: np.asarray(v) for k, v in trace.arrays.items()}
    _check_arrays(arrays, trace.header, where)
    _check_events(trace.events, trace.header, where)
    members = {**arrays, _HEADER_MEMBER: np.array(_json_text(trace.header, "header")),
               _EVENTS_MEMBER: np.array(_json_text(trace.events, "events"))}
    atomic_write(p, _npz_bytes(members))
    return p


def _npz_bytes(members: dict[str, np.ndarray]) -> bytes:
    """An ``.npz`` archive (what ``np.savez_compressed`` writes, read by ``np.load``) with a
    fixed timestamp on every member: the same trace gives the same bytes, run after run."""
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        for name, value in members.items():
            info = zipfile.ZipInfo(f"{name}.npy", date_time=(1980, 1, 1, 0, 0, 0))
            info.compress_type = zipfile.ZIP_DEFLATED
            with zf.open(info, "w", force_zip64=True) as f:
                np.lib.format.write_array(f, np.asanyarray(value), allow_pickle=False)
    return buf.getvalue()


#: The longest ``.npy`` header a member may have (bytes; numpy's own default limit): a shape
#: and a dtype take a few dozen.
NPY_HEADER_MAX = 10_000


def _reason(err: BaseException) -> str:
    """A reader's error as one line, never its advice to load the file unsafely."""
    text = str(err).splitlines()[0] if str(err) else ""
    if not text or "allow_pickle" in text or "weights_only" in text:
        return type(err).__name__
    return text


#: Errors the zip and ``.npy`` readers raise for a damaged member.
_READ_ERRORS = (ValueError, EOFError, zipfile.BadZipFile, zlib.error, NotImplementedError)


class _Archive:
    """An ``.npz`` archive read member by member, each ``.npy`` header checked before its
    data is read (so a member claiming more than the file can hold allocates nothing)."""

    def __init__(self, zf: zipfile.ZipFile, where: str):
        self.zf, self.where = zf, where
        self.infos = {(i.filename[:-4] if i.filename.endswith(".npy") else i.filename): i
                      for i in zf.infolist()}

    def header(self, name: str) -> tuple[tuple[int, ...], np.dtype]:
        """Member ``name``'s shape and dtype, from its ``.npy`` header alone."""
        info, where = self.infos[name], f"{self.where}: {name}"
        if info.flag_bits & 0x1:
            raise TraceError(f"{where}: the member is encrypted")
        if info.compress_type not in (zipfile.ZIP_STORED, zipfile.ZIP_DEFLATED):
            raise TraceError(f"{where}: compressed with zip method {info.compress_type}; a "
                             "trace's members are stored or deflated (np.savez, "
                             "np.savez_compressed)")
        try:
            with self.zf.open(info) as f:
                shape, _, dtype, _ = read_npy_header(f, NPY_HEADER_MAX)
        except NpyHeaderTooLong as err:  # (numpy's own refusal advises an unsafe load)
            raise TraceError(f"{where}: {err}") from None
        except _READ_ERRORS as err:
            raise TraceError(f"{where}: not a .npy array ({_reason(err)})") from None
        if dtype.hasobject:
            raise TraceError(f"{where}: holds Python objects (a pickled array), not numbers "
                             "or text; a trace holds no objects")
        return tuple(shape), dtype

    def read(self, name: str) -> np.ndarray:
        """Member ``name``'s array; first its header's claim against the bytes the member
        holds (deflated: at most :data:`DEFLATE_MAX_RATIO` per compressed byte)."""
        info = self.infos[name]
        shape, dtype = self.header(name)
        need = math.prod(shape) * dtype.itemsize
        room = info.compress_size * (DEFLATE_MAX_RATIO if info.compress_type else 1)
        if need > min(room, info.file_size):
            raise TraceError(f"{self.where}: {name}: its .npy header claims {dtype} {shape} "
                             f"({need} bytes), more than the member's {info.compress_size} "
                             "compressed bytes hold")
        try:
            with self.zf.open(self.infos[name]) as f:
                return np.lib.format.read_array(f, allow_pickle=False)
        except _READ_ERRORS as err:
            raise TraceError(f"{self.where}: {name}: damaged ({_reason(err)})") from None

    def json(self, name: str) -> Any:
        """The JSON data of text member ``name`` (a 0-d unicode array)."""
        if name not in self.infos:
            raise TraceError(f"{self.where}: no {name} in the archive: not a trace file")
        shape, dtype = self.header(name)
        if shape != () or dtype.kind != "U":
            raise TraceError(f"{self.where}: {name}: expected JSON text (a 0-d unicode "
                             f"array), got {dtype} {shape}")
        try:
            return json.loads(str(self.read(name)))
        except json.JSONDecodeError as err:
            raise TraceError(f"{self.where}: {name} is not JSON: {_reason(err)}") from None
        except RecursionError:
            raise TraceError(f"{self.where}: {name}: JSON nested too deeply for a trace's "
                             "header or events") from None


def load_trace(path: str | Path) -> Trace:
    """Read and validate a trace file.

    Every member's ``.npy`` header is checked against the trace header's steps, robots and
    obstacles before its data is read; then every value (:data:`ARRAYS`' rules, the header's
    fields, the events' steps and robots).

    Raises:
        TraceVersionError: the file is a trace of another format version.
        TraceError: not a trace (not an ``.npz``, a missing or extra array, a wrong shape or
            dtype, a value out of range, a missing or bad header field, a bad event), in one
            line naming the file and what is wrong.
        OSError: the file cannot be read.
    """
    p = Path(path)
    where = str(p)
    try:
        zf = zipfile.ZipFile(p)
    except _READ_ERRORS as err:
        raise TraceError(f"{p}: not a trace file (.npz archive): {_reason(err)}") from None
    with zf:
        archive = _Archive(zf, where)
        header = archive.json(_HEADER_MEMBER)
        events = archive.json(_EVENTS_MEMBER)
        _check_header(header, where)
        names = [n for n in archive.infos if n not in (_HEADER_MEMBER, _EVENTS_MEMBER)]
        _check_names(names, where)
        sizes = _sizes(header)
        for name in ARRAYS:  # every shape against the header's, before any array is read
            _check_layout(name, *archive.header(name), sizes, where)
        arrays = {name: archive.read(name) for name in ARRAYS}
    _check_values(arrays, header, where)
    _check_events(events, header, where)
    return Trace(header=header, arrays=arrays, events=events)


def finite_or_none(x: float) -> float | None:
    """A float for JSON: ``None`` when it is not finite."""
    return float(x) if math.isfinite(x) else None


# --------------------------------------------------------------------------- the header
def scenario_hash(config: dict[str, Any]) -> str:
    """SHA-256 of a scenario's plain data as canonical JSON (sorted keys)."""
    return hashlib.sha256(json.dumps(config, sort_keys=True, allow_nan=False)
                          .encode()).hexdigest()


def trace_header(scenario: Any, *, human: str | None = None, ddm_threshold: float | None = None,
                 supervisor: str | None = None, seed: int | None = None, world: int = 0,
                 episode: int = 0, steps: int = 0) -> dict[str, Any]:
    """The header of a trace of ``scenario`` (a :class:`~hmrcs_marl.config.Scenario`)."""
    sc = scenario
    config = sc.to_dict()
    values = {
        "version": TRACE_VERSION, "package_version": __version__,
        "scenario": sc.name, "scenario_source": str(sc.source), "scenario_config": config,
        "scenario_hash": scenario_hash(config), "supervisor": supervisor, "human": human,
        "seed": seed, "world": int(world), "episode": int(episode), "steps": int(steps),
        "operator_states": list(STATUS_NAMES), "ddm_threshold": ddm_threshold,
        **_scene_fields(sc),
    }
    return {key: values[key] for key in HEADER_FIELDS}  # (in the documented order)


def _scene_fields(sc: Any) -> dict[str, Any]:
    """The header fields copied from the scenario (what :func:`load_trace` checks against the
    header's ``scenario_config``)."""
    return {
        "dt": sc.dt, "robots": [f"robot_{i}" for i in range(len(sc.robots))],
        "mode_names": list(sc.mode_names), "order_names": list(sc.order_names),
        "obstacles": [list(map(float, o.position)) for o in sc.obstacles],
        "obstacle_radius": sc.safety.obstacle_radius, "robot_radius": sc.safety.robot_radius,
        "d_safe": sc.safety.d_safe, "activation_radius": sc.safety.activation_radius,
        "sensor_range": sc.sensing.sensor_range, "alert_level": sc.decision.alert_level,
        "starts": [list(map(float, r.start)) for r in sc.robots],
        "targets": [list(map(float, r.target)) for r in sc.robots],
    }


# --------------------------------------------------------------------------- events
def _step_of(time_s: float, dt: float) -> int:
    """The step whose decision was made at ``time_s`` (the time before the step): the row
    after it. (An operator sees the situation at t = (k − 1) dt and acts in step k.)"""
    return int(round(time_s / dt)) + 1


def trace_events(arrays: dict[str, np.ndarray], header: dict[str, Any],
                 operator_events: list[dict[str, Any]] = ()) -> list[dict[str, Any]]:
    """The episode's events, from the recorded arrays and an operator's own events.

    From the arrays (edges between rows k − 1 and k, found with array operations): the
    *distress onset* (``in_distress`` rises), *take-over* (the mode becomes HT), *reload*
    (it becomes KT), *hand-back* (it leaves HT or KT for a supervisor's order; ``"from"``
    says which), *failed reload* (``failed_reload``) and *collision* (``collided`` rises).
    From ``operator_events`` (a knowledge base's :meth:`episode_events`): each failed
    reload's ``reasons`` and ``memory``, and the *memorized* events (``memory``, ``steps``).
    Sorted by step, then robot, then kind order (:data:`EVENT_KINDS`)."""
    names = header["mode_names"]
    robots = header["robots"]
    t, dt = arrays["t"], float(header["dt"])
    mode = arrays["mode"]
    ht, kt = names.index("HT"), names.index("KT")
    operator = np.isin(mode, (ht, kt))  # [T, R]
    was = np.zeros((1, mode.shape[1]), dtype=bool)

    def rises(a: np.ndarray) -> np.ndarray:  # [T, R]: False in row 0 (nothing before it)
        a = np.asarray(a, dtype=bool)
        return np.concatenate([was, a[1:] & ~a[:-1]])

    entered = np.concatenate([was, mode[1:] != mode[:-1]])
    found = {
        "distress_onset": rises(arrays["in_distress"]),
        "take_over": entered & (mode == ht),
        "reload": entered & (mode == kt),
        "hand_back": np.concatenate([was, operator[:-1] & ~operator[1:] & (mode[1:] >= 0)]),
        "failed_reload": np.asarray(arrays["failed_reload"], dtype=bool),
        "collision": rises(arrays["collided"]),
    }
    reasons = {(_step_of(e["time_s"], dt), e["robot"]): e for e in operator_events
               if e.get("event") == "failed_reload"}
    events = []
    for kind, mask in found.items():
        for k, r in zip(*np.nonzero(mask)):  # events are rare: one entry each
            e = {"step": int(k), "t": float(t[k]), "robot": robots[r], "kind": kind}
            if kind == "hand_back":
                e["from"] = names[mode[k - 1, r]]
            elif kind == "failed_reload":
                kb = reasons.get((int(k), robots[r]), {})
                e["reasons"] = list(kb.get("reasons", []))
                if "memory" in kb:
                    e["memory"] = int(kb["memory"])
            events.append(e)
    for kb in operator_events:
        if kb.get("event") == "memorized":
            k = min(_step_of(kb["time_s"], dt), len(t) - 1)
            events.append({"step": k, "t": float(t[k]), "robot": kb["robot"],
                           "kind": "memorized", "memory": int(kb["memory"]),
                           "steps": int(kb.get("steps", 0))})
    order = {kind: i for i, kind in enumerate(EVENT_KINDS)}
    events.sort(key=lambda e: (e["step"], e["robot"], order[e["kind"]]))
    return events


# --------------------------------------------------------------------------- recording
#: The arrays copied as they are from the engine at every recorded row, in the order of
#: :meth:`TraceRecorder._sources` (``obstacle_distance``, ``action`` and ``reward`` are
#: computed from the engine's arrays).
_COPIED = ("t", "position", "estimated_position", "desired_position", "velocity", "mode",
           "operator_state", "tracking_error", "decision_information", "in_distress",
           "help_requested", "collided", "alive", "min_obstacle_distance", "potential",
           "ddm_evidence", "failed_reload")
assert set(_COPIED) | {"obstacle_distance", "action", "reward"} == set(ARRAYS)
_DTYPES = {"f": np.float64, "i": np.int64, "b": np.bool_}


class TraceRecorder:
    """Records the traced worlds of an :class:`~hmrcs_marl.envs._engine.Engine` into buffers
    preallocated for its longest episode (``max_cycles + 1`` rows).

    The env calls :meth:`start` after a reset (row 0), :meth:`record` after each step and
    :meth:`finish` when a traced world's episode ends. Each call copies only the traced
    worlds' rows (one array operation per array, no loop over worlds or robots) and reads the
    engine's state without changing it.

    Args:
        engine: the engine whose worlds are traced.
        worlds: the traced worlds' indices (distinct, in range).
        human: the human model's name for the header.
    """

    def __init__(self, engine: Any, worlds: Any = (0,), human: str | None = None):
        W = engine.num_worlds
        ws = list(worlds)
        if (not ws or len(set(ws)) != len(ws)
                or not all(isinstance(w, (int, np.integer)) and not isinstance(w, bool)
                           and 0 <= w < W for w in ws)):
            raise ValueError(f"trace_worlds: expected distinct world indices in [0, {W}), "
                             f"got {worlds!r}")
        self.engine, self.human = engine, human
        self.worlds = np.array(ws, dtype=np.int64)  # [Wt]
        n = len(ws)
        R, O = engine.num_robots, engine.world.num_obstacles
        self.capacity = T = engine.max_cycles + 1
        sizes = {"T": T, "R": R, "O": O}
        self._buf = {}  # name → [T, Wt, ...]
        for name, spec in ARRAYS.items():
            shape = tuple(sizes[a] if isinstance(a, str) else a for a in spec.axes)
            self._buf[name] = np.empty((T, n, *shape[1:]), dtype=_DTYPES[spec.kind])
        self.rows = np.zeros(n, dtype=np.int64)  # rows recorded per traced world
        self.active = np.zeros(n, dtype=bool)  # a traced episode is open
        self.episode = np.full(n, -1, dtype=np.int64)
        self.seeds: list[Any] = [None] * n
        self._all = np.arange(n)
        self._copied = [self._buf[name] for name in _COPIED]
        self._no_evidence = np.full((W, R), np.nan)  # (a human that is not a DDM)
        self._no_failure = np.zeros((W, R), dtype=bool)  # (no knowledge base)
        self._header = trace_header(engine.scenario)  # (the scenario's part, computed once)

    # ------------------------------------------------------------------ the rows
    def _sources(self) -> list[np.ndarray]:
        """The engine's current ``[W, R, ...]`` arrays (``[W]`` for the time), in
        :data:`_COPIED` order (read, never written)."""
        e, w = self.engine, self.engine.world
        info = e.command_info
        return [w.time, w.position, w.est_position, w.desired_position, w.velocity,
                e.prev_mode, e.status, w.true_tracking_error, w.decision_information,
                e.in_distress, e.help_requested, w.collided, w.alive, w.min_obstacle_distance,
                w.potential, info.get("ddm_evidence", self._no_evidence),
                info.get("failed_reload", self._no_failure)]

    def _write(self, js: np.ndarray, actions: np.ndarray | None,
               rewards: np.ndarray | None) -> None:
        """Write the current state of the traced worlds ``js`` (positions in ``worlds``) into
        their next rows; ``actions``/``rewards`` ``[W, R]`` of the step (None at a reset):
        one copy per array, of the traced rows only."""
        buf, w = self._buf, self.engine.world
        if len(self.worlds) == 1:  # one traced world: plain indexing, the cheapest copies
            at, prev_at, ws = (int(self.rows[0]), 0), (int(self.rows[0]) - 1, 0), int(
                self.worlds[0])
        else:
            rows, ws = self.rows[js], self.worlds[js]
            if len(js) == len(self.worlds) and (rows == rows[0]).all():  # in step: one row
                at, prev_at = int(rows[0]), int(rows[0]) - 1
            else:
                at, prev_at = (rows, js), (rows - 1, js)
        for out, src in zip(self._copied, self._sources()):
            out[at] = src[ws]
        buf["obstacle_distance"][at] = np.where(w.detected[ws], w.true_obstacle_distance[ws],
                                                np.nan)
        if actions is None:
            buf["action"][at] = -1
            buf["reward"][at] = np.nan
        else:  # a robot stopped before the step has no order and no reward (as in hmrcs_v0)
            prev = buf["alive"][prev_at]
            buf["action"][at] = np.where(prev, np.asarray(actions)[ws], -1)
            buf["reward"][at] = np.where(prev, np.asarray(rewards)[ws], np.nan)
        self.rows[js] += 1

    def start(self, worlds: np.ndarray | None = None, seeds: list[Any] | None = None) -> None:
        """Open a traced episode (row 0) in the traced worlds among ``worlds`` (env indices;
        all by default) after they were reset; ``seeds`` (aligned with ``worlds``, or with
        all the env's worlds): each one's seed for the header (an integer, else None)."""
        env_worlds = np.arange(self.engine.num_worlds) if worlds is None else np.asarray(worlds)
        js = np.flatnonzero(np.isin(self.worlds, env_worlds))
        if len(js) == 0:
            return
        self.rows[js] = 0
        self.active[js] = True
        self.episode[js] += 1
        for j in js:
            i = int(np.flatnonzero(env_worlds == self.worlds[j])[0])
            seed = None if seeds is None else seeds[i]
            ok = isinstance(seed, (int, np.integer)) and not isinstance(seed, (bool, np.bool_))
            self.seeds[j] = int(seed) if ok else None
        self._write(js, None, None)

    def record(self, actions: np.ndarray, rewards: np.ndarray) -> None:
        """Record the row after a step: ``actions`` ``[W, R]`` (the supervisors' orders) and
        ``rewards`` ``[W, R]``. A traced world whose episode is closed (or full) is skipped."""
        open_ = self.active & (self.rows < self.capacity)
        if open_.all():
            self._write(self._all, actions, rewards)
        elif open_.any():
            self._write(np.flatnonzero(open_), actions, rewards)

    # ------------------------------------------------------------------ the trace
    def _position(self, world: int | None) -> int:
        """A traced world's position in ``worlds`` (``None``: the first)."""
        if world is None:
            return 0
        hit = np.flatnonzero(self.worlds == world)
        if len(hit) == 0:
            raise ValueError(f"world {world} is not traced (trace_worlds="
                             f"{self.worlds.tolist()})")
        return int(hit[0])

    def trace(self, world: int | None = None, supervisor: str | None = None, *,
              view: bool = False) -> Trace:
        """The trace of a traced world's current (or just ended) episode, rows so far:
        copies (recording on does not change it). ``world``: an env index (default the first
        traced world). ``view``: the arrays are views of the buffers (valid until the next
        step or reset) and the events are left out: what a live render needs, without
        copying the episode at every frame."""
        j = self._position(world)
        n = int(self.rows[j])
        if n == 0:
            raise RuntimeError("no traced episode yet: reset the env first")
        eng = self.engine
        op, w = eng.operator, int(self.worlds[j])
        arrays = {name: self._buf[name][:n, j] for name in ARRAYS}
        reports_ddm = "ddm_evidence" in eng.command_info or not np.isnan(
            arrays["ddm_evidence"]).all()
        header = {**self._header, "human": self.human or getattr(op, "name", type(op).__name__),
                  "ddm_threshold": eng.scenario.decision.threshold if reports_ddm else None,
                  "supervisor": supervisor, "seed": self.seeds[j], "world": w,
                  "episode": int(self.episode[j]), "steps": n - 1}
        if view:
            return Trace(header, arrays, [])
        arrays = {name: a.copy() for name, a in arrays.items()}
        arrays["min_obstacle_distance"][np.isinf(arrays["min_obstacle_distance"])] = np.nan
        kb_events = op.episode_events(w) if hasattr(op, "episode_events") else []
        return Trace(header, arrays, trace_events(arrays, header, kb_events))

    def finish(self, world: int | None = None) -> Trace:
        """Close a traced world's episode and return its trace (see :meth:`trace`)."""
        out = self.trace(world)
        self.active[self._position(world)] = False
        return out
