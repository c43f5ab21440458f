"""Recorded human interventions: a file format, a recorder, and :class:`RecordedHuman`.

File format: JSON Lines, version 1
----------------------------------
JSON Lines because every intervention carries a variable-length reference sequence (one sample
per step): one self-contained JSON object per intervention keeps a file appendable, greppable,
streamable and exact (Python writes floats with ``repr``, which reads back bit for bit), where
CSV would need one row per sample and a grouping key.

Line 1 is the header, a schema line naming every field and its unit::

    {"format": "hmrcs-human-recording", "version": 1, "scenario": "paper_sim", "dt": 0.05,
     "fields": {"episode": "...", "robot": "...", ...}}

The header may also say how many episodes the recording run had (``"episodes": 2``; written by
:class:`InterventionRecorder` and ``hmrcs kb export``), so a replay tells an episode in which
nobody needed the human from one that was never recorded.

Every following line is one intervention, in the order they happened::

    {"episode": 0, "robot": "robot_1", "time_s": 23.1, "onset_to_takeover_s": 11.5,
     "handback_s": 6.6, "reference_position": [[x, y], ...], "reference_velocity": [[vx, vy], ...]}

=======================  =====================================================================
field                    meaning (unit)
=======================  =====================================================================
episode                  index of the episode (0 = first reset) in the recording run
robot                    agent name, ``robot_<i>``
time_s                   episode time of the take-over (s); increasing per robot and episode
onset_to_takeover_s      decision waiting time: distress onset → take-over (s)
handback_s               take-over → hand-back (s) = number of samples · dt
reference_position       ρ_hd of eq 22 per step while the human drives (m)
reference_velocity       ρ̇_hd of eq 22 per step (m/s)
=======================  =====================================================================

Replay (:class:`RecordedHuman`): on its k-th reset the model replays episode k's interventions,
in order, per robot: it takes a robot over once it has been in distress for
``onset_to_takeover_s``, drives the recorded references, and hands back after the last sample.
A robot in distress with no recorded intervention left is not taken over, and
``infos[agent]["recording_exhausted"]`` says so. Recording a run and replaying it on the same
seed reproduces its trajectories bit for bit.

Checks: a file that is not UTF-8 text, a directory or an unreadable file is a
:class:`RecordingError` naming the file; the header is checked first (a ``dt`` every line
disagrees with is reported at line 1, not as a wrong ``handback_s``), then each line (file,
line, field). At reset the header's ``dt`` must be the scenario's (``FILE:1: dt``); a
:class:`RecordingWarning` names the file when the header's ``scenario`` is another one, and
when the episode being replayed is not in the recording (more seeds than recorded episodes):
nobody takes a robot over then.
"""

from __future__ import annotations

import json
import math
import re
import warnings
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np

from hmrcs_marl.fileio import atomic_write, check_output
from hmrcs_marl.human_models.base import DECIDING, HUMAN, IDLE, HumanModel, OperatorCommand
from hmrcs_marl.metrics import DistressClock
from hmrcs_marl.validation import check_keys, is_int, is_number

__all__ = ["FORMAT", "VERSION", "RecordingError", "RecordingWarning", "Intervention",
           "load_recording", "save_recording", "InterventionRecorder", "RecordedHuman",
           "input_files", "DistressClock"]

FORMAT = "hmrcs-human-recording"
VERSION = 1
FIELDS = {
    "episode": "index of the episode (0 = first reset) in the recording run",
    "robot": "agent name, robot_<i>",
    "time_s": "episode time of the take-over (s)",
    "onset_to_takeover_s": "decision waiting time, distress onset to take-over (s)",
    "handback_s": "take-over to hand-back (s) = samples * dt",
    "reference_position": "rho_hd of eq 22, one [x, y] per step (m)",
    "reference_velocity": "rho_hd dot of eq 22, one [vx, vy] per step (m/s)",
}
_ROBOT = re.compile(r"^robot_(\d+)$")


class RecordingError(ValueError):
    """A recording file is invalid; the message names the file, line and field."""


class RecordingWarning(UserWarning):
    """A recording that loads but may not replay what the user expects (another scenario,
    an episode it does not hold); the message names the file."""


class Intervention(dict):
    """One validated intervention (a dict with the fields above, arrays as numpy)."""


def _num(path: str, line: int, field: str, value: Any, nonneg: bool = True) -> float:
    if not is_number(value) or not math.isfinite(value):
        raise RecordingError(f"{path}:{line}: {field}: expected a finite number, got {value!r}")
    if nonneg and value < 0:
        raise RecordingError(f"{path}:{line}: {field}: must be >= 0, got {value!r}")
    return float(value)


def _series(path: str, line: int, field: str, value: Any) -> np.ndarray:
    if not isinstance(value, list) or not value:
        raise RecordingError(f"{path}:{line}: {field}: expected a non-empty list of [x, y]")
    for i, row in enumerate(value):
        if not isinstance(row, list) or len(row) != 2:
            raise RecordingError(f"{path}:{line}: {field}[{i}]: expected [x, y], got {row!r}")
        for v in row:
            _num(path, line, f"{field}[{i}]", v, nonneg=False)
    return np.array(value, dtype=float)


def _read_text(p: str) -> str:
    """The file's text; a directory, an unreadable or a non-UTF-8 file is a
    :class:`RecordingError` naming the file."""
    path = Path(p)
    if path.is_dir():
        raise RecordingError(f"{p}: is a directory, expected a recording file")
    try:
        data = path.read_bytes()
    except OSError as err:
        raise RecordingError(f"{p}: cannot read recording: {err.strerror}") from None
    try:
        return data.decode("utf-8-sig")  # a byte-order mark is still UTF-8 text
    except UnicodeDecodeError as err:
        raise RecordingError(f"{p}: not a UTF-8 text file (byte {err.start} is "
                             f"{data[err.start:err.start + 1]!r}); expected a JSON Lines "
                             f"recording, {FORMAT!r}") from None


def _check_header(p: str, n: int, header: Any) -> float:
    """Validate the header line ``n``; returns its ``dt``."""
    if not isinstance(header, dict) or header.get("format") != FORMAT:
        raise RecordingError(f"{p}:{n}: format: expected a header with format {FORMAT!r}")
    if header.get("version") != VERSION:
        raise RecordingError(f"{p}:{n}: version: expected {VERSION}, got "
                             f"{header.get('version')!r}")
    dt = _num(p, n, "dt", header.get("dt"))
    if dt <= 0:
        raise RecordingError(f"{p}:{n}: dt: must be > 0")
    if "scenario" in header and not isinstance(header["scenario"], str):
        raise RecordingError(f"{p}:{n}: scenario: expected a scenario name, got "
                             f"{header['scenario']!r}")
    episodes = header.get("episodes")
    if episodes is not None and (not is_int(episodes) or episodes < 0):
        raise RecordingError(f"{p}:{n}: episodes: expected an integer >= 0, got {episodes!r}")
    return dt


def _check_durations(p: str, n_header: int, dt: float, out: list[Intervention]) -> None:
    """``handback_s`` = samples · dt on every line. Two or more lines that all disagree with
    the header's ``dt`` but agree with one another on another one mean the header is wrong:
    that is reported, at the header's line, not as a wrong line 2. (One line alone cannot
    tell a wrong header from a wrong ``handback_s``: the line is reported.)"""
    steps = [len(iv["reference_position"]) for iv in out]
    bad = [i for i, iv in enumerate(out) if abs(iv["handback_s"] - steps[i] * dt) > dt / 2]
    if not bad:
        return
    sampled = float(np.median([iv["handback_s"] / k for iv, k in zip(out, steps)]))
    if len(bad) == len(out) >= 2 and sampled > 0 and all(
            abs(iv["handback_s"] - k * sampled) <= sampled / 2 for iv, k in zip(out, steps)):
        raise RecordingError(f"{p}:{n_header}: dt: the header says {dt} s, the interventions "
                             f"are sampled at {sampled:.6g} s (handback_s / samples of every "
                             "line)")
    iv = out[bad[0]]
    raise RecordingError(f"{p}:{iv['line']}: handback_s: {iv['handback_s']} s does not match "
                         f"{steps[bad[0]]} samples at dt = {dt} s")


def load_recording(path: str | Path, dt: float | None = None, *, durations: bool = True
                   ) -> tuple[dict[str, Any], list[Intervention]]:
    """Read and validate a recording. Returns ``(header, interventions)``.

    The header is checked first; every line after it. ``dt``: the sampling interval the
    recording will be replayed at (the scenario's): the header's ``dt`` is compared with it
    before any line, and every line's ``handback_s`` is checked against it. ``durations=False``
    leaves that check to the caller (:class:`RecordedHuman` does it at reset, once it knows
    the scenario). A binary, UTF-16, unreadable or missing file, and a directory, raise
    :class:`RecordingError` naming the file."""
    p = str(path)
    text = _read_text(p)
    lines = [(i + 1, ln) for i, ln in enumerate(text.splitlines()) if ln.strip()]
    if not lines:
        raise RecordingError(f"{p}: empty file (expected a header line)")
    rows = []
    for n, ln in lines:
        try:
            rows.append((n, json.loads(ln)))
        except json.JSONDecodeError as err:
            raise RecordingError(f"{p}:{n}: not valid JSON: {err.msg}") from None
    n_header, header = rows[0]
    header_dt = _check_header(p, n_header, header)
    if dt is not None:
        _check_dt(p, n_header, header_dt, dt)
    dt = header_dt
    episodes = header.get("episodes")
    out: list[Intervention] = []
    last: dict[tuple[int, str], float] = {}
    for n, row in rows[1:]:
        if not isinstance(row, dict):
            raise RecordingError(f"{p}:{n}: expected an object, got {type(row).__name__}")
        missing = [f for f in FIELDS if f not in row]
        if missing:
            raise RecordingError(f"{p}:{n}: missing field(s) {', '.join(missing)}")
        check_keys(row, FIELDS, f"{p}:{n}", error=RecordingError, noun="field", tail="")
        ep = row["episode"]
        if not is_int(ep) or ep < 0:
            raise RecordingError(f"{p}:{n}: episode: expected an integer >= 0, got {ep!r}")
        if episodes is not None and ep >= episodes:
            raise RecordingError(f"{p}:{n}: episode: {ep}, but the header says the run had "
                                 f"{episodes} episode(s)")
        robot = row["robot"]
        if not isinstance(robot, str) or not _ROBOT.match(robot):
            raise RecordingError(f"{p}:{n}: robot: expected robot_<i>, got {robot!r}")
        iv = Intervention(episode=ep, robot=robot, line=n)
        for f in ("time_s", "onset_to_takeover_s", "handback_s"):
            iv[f] = _num(p, n, f, row[f])
        iv["reference_position"] = _series(p, n, "reference_position", row["reference_position"])
        iv["reference_velocity"] = _series(p, n, "reference_velocity", row["reference_velocity"])
        steps = len(iv["reference_position"])
        if len(iv["reference_velocity"]) != steps:
            raise RecordingError(f"{p}:{n}: reference_velocity: {len(iv['reference_velocity'])} "
                                 f"samples, reference_position has {steps}")
        key = (ep, robot)
        if key in last and iv["time_s"] < last[key]:
            raise RecordingError(f"{p}:{n}: time_s: {iv['time_s']} s is before the end of the "
                                 f"previous intervention of {robot} ({last[key]} s): times must "
                                 "increase")
        if iv["onset_to_takeover_s"] > iv["time_s"] + 1e-9:
            raise RecordingError(f"{p}:{n}: onset_to_takeover_s: longer than time_s")
        last[key] = iv["time_s"] + iv["handback_s"]
        out.append(iv)
    if durations:
        _check_durations(p, n_header, dt, out)
    return header, out


def _check_dt(p: str, n_header: int, header_dt: float, dt: float, scenario: str = "") -> None:
    """The header's ``dt`` is the replay's (checked before the lines are)."""
    if abs(header_dt - dt) > 1e-12:
        name = f" {scenario!r}" if scenario else ""
        raise RecordingError(f"{p}:{n_header}: dt: recorded at {header_dt} s, the scenario"
                             f"{name} samples at {dt} s")


def save_recording(path: str | Path, scenario: str, dt: float,
                   interventions: list[dict[str, Any]], episodes: int | None = None) -> None:
    """Write a recording atomically (:func:`~hmrcs_marl.fileio.atomic_write`). ``episodes``:
    how many episodes the recording run had (kept in the header, so a replay knows an
    episode without interventions from one that was never recorded). The caller checks the
    path first (:func:`~hmrcs_marl.fileio.check_output`)."""
    header = {"format": FORMAT, "version": VERSION, "scenario": scenario, "dt": dt,
              "fields": FIELDS}
    if episodes is not None:
        header["episodes"] = int(episodes)
    lines = [json.dumps(header)]
    for iv in interventions:
        lines.append(json.dumps({
            "episode": int(iv["episode"]), "robot": iv["robot"], "time_s": float(iv["time_s"]),
            "onset_to_takeover_s": float(iv["onset_to_takeover_s"]),
            "handback_s": float(iv["handback_s"]),
            "reference_position": np.asarray(iv["reference_position"]).tolist(),
            "reference_velocity": np.asarray(iv["reference_velocity"]).tolist(),
        }))
    atomic_write(path, "\n".join(lines) + "\n")


def input_files(operator: Any) -> list[Path]:
    """The files a human model reads: the recordings it replays and the knowledge base it
    wraps, found through its wrappers (``.human``, ``.model``, ``.models``). Give them to
    :class:`InterventionRecorder` as ``protect``, so a run never records onto its input."""
    files: list[Path] = []
    stack, seen = [operator], set()
    while stack:
        op = stack.pop()
        if op is None or id(op) in seen:
            continue
        seen.add(id(op))
        if isinstance(op, RecordedHuman):
            files.append(Path(op.path))
        store_path = getattr(getattr(op, "store", None), "path", None)
        if isinstance(store_path, str) and store_path != ":memory:":
            files.append(Path(store_path))
        stack += [getattr(op, "human", None), getattr(op, "model", None),
                  *(getattr(op, "models", None) or [])]
    return files


class InterventionRecorder:
    """Collects every human (HT) intervention of a run, as the env saw it (world 0).

    The output is checked when the recorder is made, before any episode
    (:func:`~hmrcs_marl.fileio.check_output`): a directory, a missing folder, an existing
    knowledge base or one of ``protect`` (the run's inputs, e.g. the recording being
    replayed) is refused; another existing file is replaced only with ``force``. The
    recorder's own later saves (at every episode end) replace its own output.

    Raises:
        OutputError: the output path must not be written.
    """

    def __init__(self, path: str | Path, scenario: Any, *, force: bool = False,
                 protect: Iterable[str | Path] = ()):
        self.path = check_output(path, force=force, protect=protect, what="recording")
        self.scenario = scenario
        self.interventions: list[dict[str, Any]] = []
        self.episode = -1
        self.open: dict[int, dict[str, Any]] = {}

    def reset(self) -> None:
        self._close_all()
        self.episode += 1

    def step(self, t: float, human: np.ndarray, started: np.ndarray, wait: np.ndarray,
             ref_pos: np.ndarray, ref_vel: np.ndarray) -> None:
        """``human``, ``started``: [R] bool; ``wait``: [R]; refs [R, 2] (world 0)."""
        for r in np.flatnonzero(human):
            if started[r] or r not in self.open:
                self.open[r] = {"episode": self.episode, "robot": f"robot_{r}", "time_s": t,
                                "onset_to_takeover_s": float(wait[r]) if started[r] else 0.0,
                                "reference_position": [], "reference_velocity": []}
            self.open[r]["reference_position"].append(ref_pos[r].tolist())
            self.open[r]["reference_velocity"].append(ref_vel[r].tolist())
        for r in [r for r in self.open if not human[r]]:
            self._close(r)

    def _close(self, r: int) -> None:
        iv = self.open.pop(r)
        iv["handback_s"] = len(iv["reference_position"]) * self.scenario.dt
        self.interventions.append(iv)

    def _close_all(self) -> None:
        for r in sorted(self.open):
            self._close(r)

    def save(self) -> None:
        self._close_all()
        ordered = sorted(self.interventions, key=lambda iv: (iv["episode"], iv["time_s"],
                                                             iv["robot"]))
        save_recording(self.path, self.scenario.name, self.scenario.dt, ordered,
                       episodes=self.episode + 1)


class RecordedHuman(HumanModel):
    """Replays a recording (see the module docstring). ``RecordedHuman("run.jsonl")``."""

    name = "recorded"

    def __init__(self, path: str | Path):
        self.path = str(path)
        # the durations are checked at reset, after the header's dt against the scenario's
        self.header, self.recording = load_recording(path, durations=False)
        self._checked_dt: float | None = None
        self.episode = -1
        #: episodes the recording run had: the header's count (files before it: the last
        #: episode with an intervention)
        self.recorded_episodes = self.header.get("episodes")
        if self.recorded_episodes is None:
            self.recorded_episodes = 1 + max((iv["episode"] for iv in self.recording),
                                             default=-1)

    def reset(self, scenario, num_worlds, num_robots, seeds) -> None:
        super().reset(scenario, num_worlds, num_robots, seeds)
        if num_worlds != 1:
            raise ValueError("RecordedHuman replays one world at a time (num_worlds = 1)")
        if self._checked_dt != scenario.dt:  # the header first, then every line's duration
            _check_dt(self.path, 1, self.header["dt"], scenario.dt, scenario.name)
            _check_durations(self.path, 1, scenario.dt, self.recording)
            self._checked_dt = scenario.dt
        for iv in self.recording:
            if int(_ROBOT.match(iv["robot"]).group(1)) >= num_robots:
                raise RecordingError(f"{self.path}:{iv['line']}: robot: unknown robot "
                                     f"{iv['robot']!r} (scenario has robot_0..robot_"
                                     f"{num_robots - 1})")
        recorded_in = self.header.get("scenario")
        if self.episode < 0 and recorded_in is not None and recorded_in != scenario.name:
            warnings.warn(f"{self.path}:1: scenario: recorded in {recorded_in!r}, replayed in "
                          f"{scenario.name!r}", RecordingWarning, stacklevel=2)
        self.episode += 1
        if self.episode >= self.recorded_episodes:
            warnings.warn(f"{self.path}: episode {self.episode}: no recorded intervention (the "
                          f"recording holds {self.recorded_episodes} episode(s)); nobody takes "
                          "a robot over", RecordingWarning, stacklevel=2)
        # this episode's interventions per robot, padded: [R, K] and [R, K, T, 2]
        per_robot = [[iv for iv in self.recording if iv["episode"] == self.episode
                      and iv["robot"] == f"robot_{r}"] for r in range(num_robots)]
        k = max(1, max(len(q) for q in per_robot))
        t = max([1] + [len(iv["reference_position"]) for q in per_robot for iv in q])
        self.count = np.array([len(q) for q in per_robot])  # [R]
        self.wait = np.full((num_robots, k), np.inf)
        self.length = np.zeros((num_robots, k), dtype=np.int64)
        self.ref_pos = np.zeros((num_robots, k, t, 2))
        self.ref_vel = np.zeros((num_robots, k, t, 2))
        for r, q in enumerate(per_robot):
            for i, iv in enumerate(q):
                n = len(iv["reference_position"])
                self.wait[r, i], self.length[r, i] = iv["onset_to_takeover_s"], n
                self.ref_pos[r, i, :n] = iv["reference_position"]
                self.ref_vel[r, i, :n] = iv["reference_velocity"]
        self.next = np.zeros(num_robots, dtype=np.int64)  # next intervention per robot
        self.current = np.zeros(num_robots, dtype=np.int64)  # the one being replayed
        self.sample = np.zeros(num_robots, dtype=np.int64)  # next sample of it
        self.clock = DistressClock((1, num_robots))
        self.driving = np.zeros((1, num_robots), dtype=bool)
        self.exhausted = np.zeros((1, num_robots), dtype=bool)
        # warn once if this episode has nothing (not again past the recorded episodes)
        self._warned_empty = self.count.sum() > 0 or self.episode >= self.recorded_episodes

    def _warn_nothing_for(self, asking: np.ndarray, t: float) -> None:
        """A robot asks for help in an episode the recording holds no intervention for:
        the replay is "no human at all" here, which a seed mismatch often explains."""
        held = sorted({iv["episode"] for iv in self.recording})
        robot = int(np.flatnonzero(asking)[0])
        warnings.warn(f"{self.path}: episode {self.episode}: robot_{robot} is in distress at "
                      f"t = {t:.2f} s, and the recording holds no intervention for this episode "
                      f"(it holds some for episode(s) {held or 'none'}): nobody takes a robot "
                      "over", RecordingWarning, stacklevel=3)
        self._warned_empty = True

    def initial_info(self) -> dict[str, np.ndarray]:
        """``recording_exhausted`` (False after the reset)."""
        return {"recording_exhausted": self.exhausted.copy()}

    def step(self, s) -> OperatorCommand:
        robots = np.arange(self.num_robots)
        t = s.time[:, None]
        asking = (s.in_distress & s.alive)[0] & ~self.driving[0]  # [R]
        elapsed = self.clock.elapsed(t, s.in_distress & ~self.driving)[0]
        left = self.next < self.count
        if not self._warned_empty and asking.any():
            self._warn_nothing_for(asking, float(s.time[0]))
        self.exhausted[0] |= asking & ~left
        due = self.wait[robots, np.minimum(self.next, self.wait.shape[1] - 1)]
        start = asking & left & (elapsed >= due - 1e-9)
        self.current = np.where(start, self.next, self.current)
        self.sample = np.where(start, 0, self.sample)
        self.next = self.next + start
        playing = (self.driving[0] | start) & s.alive[0]
        playing &= self.sample < self.length[robots, self.current]  # ran out: hand back
        k = np.minimum(self.sample, self.ref_pos.shape[2] - 1)
        ref_pos = np.where(playing[:, None], self.ref_pos[robots, self.current, k], 0.0)[None]
        ref_vel = np.where(playing[:, None], self.ref_vel[robots, self.current, k], 0.0)[None]
        self.sample = self.sample + playing
        driving = playing[None]
        self.clock.update(t, s.in_distress, driving, self.driving)
        self.driving = driving
        status = np.where(driving, HUMAN, np.where(s.in_distress, DECIDING, IDLE))
        return OperatorCommand(status=status.astype(np.int8), reference_position=ref_pos,
                               reference_velocity=ref_vel,
                               info={"recording_exhausted": self.exhausted.copy()})
