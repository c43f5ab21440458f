"""The episode metrics (paper Table 2 primitives): their definition, the per-robot counters
batched over ``[worlds, robots]``, and the decision-waiting-time clock.

:data:`METRICS` is the one definition of the metrics: each one's name, unit, how an episode's
total combines its robots, and what it means. :data:`METRIC_KEYS` (their names, in order) is
derived from it. ``eval/`` turns the counters into Table 2 rows; the env reports them in
``infos``.

Decision waiting time: a robot waits from the first step it is in distress and not driven by
the operator (:class:`DistressClock`). A take-over ends the wait (``waiting_s`` sums those
waits). A wait that nothing ends — no take-over before the episode ends or the robot stops
(terminated) — also counts, up to that end, in ``waiting_s`` and on its own in
``unanswered_distress_s``. A distress that ends by itself, with no take-over, is no wait.
(The open wait is updated with the other counters, in
:func:`hmrcs_marl._kernels.update_counters`, from :class:`DistressClock`'s onsets.)
"""

from __future__ import annotations

from typing import NamedTuple

import numba
import numpy as np

__all__ = ["Metric", "METRICS", "METRIC_KEYS", "AGGREGATES", "EpisodeCounters",
           "DistressClock", "distress_clock"]

#: How an episode's total combines its robots' values. ``rate``: the total of ``rate_of``
#: per second of episode. ``min``/``max``/``mean`` give None if any robot has None.
AGGREGATES = ("sum", "min", "mean", "max", "rate")


class Metric(NamedTuple):
    """One metric: ``name`` (the key in ``--json`` and infos), ``unit``, ``aggregate`` (one
    of :data:`AGGREGATES`), ``description``, and for a ``rate`` the metric it counts."""

    name: str
    unit: str
    aggregate: str
    description: str
    rate_of: str | None = None


#: The metrics of one robot (and of one episode's total), in ``hmrcs eval --json`` order.
METRICS: tuple[Metric, ...] = (
    Metric("switches", "", "sum", "priority-order (mode) changes"),
    Metric("switch_hz", "Hz", "rate", "mode changes per second of episode",
           rate_of="switches"),
    Metric("interventions", "", "sum", "human take-overs (HT)"),
    Metric("reloads", "", "sum", "knowledge-base reloads (KT)"),
    Metric("failed_reloads", "", "sum", "reloads aborted back to the human"),
    Metric("waiting_s", "s", "sum", "decision waiting time, distress onset to take-over; a "
           "wait no take-over ends counts up to the episode's (or robot's) end"),
    Metric("unanswered_distress_s", "s", "sum", "the part of waiting_s no take-over ended"),
    Metric("collisions", "", "sum", "steps a robot came into collision"),
    Metric("min_obstacle_distance", "m", "min", "closest true distance to an obstacle"),
    Metric("mean_tracking_error", "m", "mean", "mean true task tracking error"),
    Metric("max_tracking_error", "m", "max", "largest true task tracking error"),
    Metric("time_to_target", "s", "max", "first time within 0.5 m of the target (None: "
           "never)"),
)
assert all(m.aggregate in AGGREGATES for m in METRICS)

#: The metric names, in order (derived from :data:`METRICS`).
METRIC_KEYS: tuple[str, ...] = tuple(m.name for m in METRICS)

_jit = numba.njit(cache=True, nogil=True)


@_jit
def distress_clock(t, in_distress, takes, under_control, since,
                   wait):  # pragma: no cover - compiled (tested against numpy)
    """:class:`DistressClock`'s step, in place: a robot waits from the first step it is in
    distress and not taken over (``since [WR]``, NaN when not waiting); ``wait [WR]``
    receives the waiting time of each new take-over (``takes`` and not ``under_control``
    before), NaN elsewhere. ``t [W]``. Reference (numpy)::

        onset = where(isnan(since), t, since)
        wait = where(takes & ~under_control, t − onset, nan)
        since = where(in_distress & ~takes, onset, nan)
    """
    R = since.size // t.size
    for i in range(since.size):
        tw = t[i // R]
        onset = tw if np.isnan(since[i]) else since[i]  # onset now if not waiting yet
        wait[i] = tw - onset if takes[i] and not under_control[i] else np.nan
        since[i] = onset if in_distress[i] and not takes[i] else np.nan


class DistressClock:
    """Decision waiting time bookkeeping, shared by the env, the recorder and the replay.

    A robot starts waiting at the first step it is in distress and not driven by the operator;
    a take-over ends the wait.
    """

    def __init__(self, shape: tuple[int, int]):
        self.since = np.full(shape, np.nan)  # [W, R] wait onset, NaN when not waiting

    def elapsed(self, t: np.ndarray, waiting: np.ndarray) -> np.ndarray:
        """Seconds waited so far at time ``t`` ``[W, 1]`` (0 at onset; NaN when not waiting)."""
        since = np.where(waiting & np.isnan(self.since), t, self.since)
        return np.where(waiting, t - since, np.nan)

    def update(self, t: np.ndarray, in_distress: np.ndarray, takes: np.ndarray,
               under_control: np.ndarray) -> np.ndarray:
        """Advance one step; returns the waiting time of each new take-over (NaN elsewhere)."""
        # waiting: in distress and not taken over; a new take-over (taken over now, not
        # before) ends the wait and reports it. One compiled pass over [W, R].
        wait = np.empty(self.since.shape)
        distress_clock(np.asarray(t, dtype=float)[:, 0], in_distress.reshape(-1),
                       takes.reshape(-1), under_control.reshape(-1), self.since.reshape(-1),
                       wait.reshape(-1))
        return wait


class CommandCounters(NamedTuple):
    """The counters the operator's answer adds to
    (:func:`hmrcs_marl._kernels.apply_command`), ``[W, R]`` each."""

    switches: np.ndarray  # mode changes
    interventions: np.ndarray  # take-overs by the human (HT)
    reloads: np.ndarray  # take-overs by the knowledge base (KT)
    failed_reloads: np.ndarray  # reloads the knowledge base aborted
    takeover_waiting_s: np.ndarray  # Σ decision waits a take-over ended (s)


class StepCounters(NamedTuple):
    """The counters the engine's bookkeeping after a step adds to
    (:func:`hmrcs_marl._kernels.after_step`), ``[W, R]`` each."""

    collisions: np.ndarray
    tracking_error_sum: np.ndarray  # Σ ‖e‖ (m)
    max_tracking_error: np.ndarray  # max ‖e‖ (m)
    steps: np.ndarray  # steps alive
    time_to_target: np.ndarray  # first arrival within 0.5 m of the target (s; NaN: none)
    unanswered_distress_s: np.ndarray  # the decision wait no take-over ended (s)


class EpisodeCounters:
    """Counters for W worlds × R robots, reset per world."""

    def __init__(self, num_worlds: int, num_robots: int):
        shape = (num_worlds, num_robots)
        self.shape = shape
        self.switches = np.zeros(shape, dtype=np.int64)
        self.interventions = np.zeros(shape, dtype=np.int64)
        self.reloads = np.zeros(shape, dtype=np.int64)
        self.failed_reloads = np.zeros(shape, dtype=np.int64)
        self.takeover_waiting_s = np.zeros(shape)  # Σ waits a take-over ended
        self.unanswered_distress_s = np.zeros(shape)  # the wait no take-over ended
        self.waits: list[list[list[float]]] = [[[] for _ in range(num_robots)]
                                               for _ in range(num_worlds)]
        self.collisions = np.zeros(shape, dtype=np.int64)
        self.min_obstacle_distance = np.full(shape, np.inf)
        self.tracking_error_sum = np.zeros(shape)
        self.max_tracking_error = np.zeros(shape)
        self.steps = np.zeros(shape, dtype=np.int64)
        self.time_to_target = np.full(shape, np.nan)
        # the same arrays, bundled as the step's kernels take them (written in place)
        self.on_command = CommandCounters(self.switches, self.interventions, self.reloads,
                                          self.failed_reloads, self.takeover_waiting_s)
        self.after_step = StepCounters(self.collisions, self.tracking_error_sum,
                                       self.max_tracking_error, self.steps, self.time_to_target,
                                       self.unanswered_distress_s)

    @property
    def waiting_s(self) -> np.ndarray:
        """``[W, R]`` decision waiting time: the take-overs' waits plus the unanswered one."""
        return self.takeover_waiting_s + self.unanswered_distress_s

    def reset(self, worlds: np.ndarray) -> None:
        for name in ("switches", "interventions", "reloads", "failed_reloads",
                     "takeover_waiting_s", "unanswered_distress_s", "collisions",
                     "tracking_error_sum", "max_tracking_error", "steps"):
            getattr(self, name)[worlds] = 0
        self.min_obstacle_distance[worlds] = np.inf
        self.time_to_target[worlds] = np.nan
        for w in np.atleast_1d(worlds):
            self.waits[w] = [[] for _ in range(self.shape[1])]

    def robot_metrics(self, w: int, r: int, dt: float) -> dict[str, float | int | None]:
        """One robot's metrics (``METRIC_KEYS``) for world ``w``."""
        steps = int(self.steps[w, r])
        duration = steps * dt
        ttt = self.time_to_target[w, r]
        return {
            "switches": int(self.switches[w, r]),
            # switches per second of episode
            "switch_hz": float(self.switches[w, r] / duration) if duration > 0 else 0.0,
            "interventions": int(self.interventions[w, r]),
            "reloads": int(self.reloads[w, r]),
            "failed_reloads": int(self.failed_reloads[w, r]),
            "waiting_s": float(self.takeover_waiting_s[w, r] + self.unanswered_distress_s[w, r]),
            "unanswered_distress_s": float(self.unanswered_distress_s[w, r]),
            "collisions": int(self.collisions[w, r]),
            "min_obstacle_distance": float(self.min_obstacle_distance[w, r]),
            "mean_tracking_error": float(self.tracking_error_sum[w, r] / max(steps, 1)),
            "max_tracking_error": float(self.max_tracking_error[w, r]),
            "time_to_target": None if np.isnan(ttt) else float(ttt),
        }
