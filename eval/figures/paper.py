"""The paper's figures from episode traces: one function per figure, each returning a matplotlib
:class:`~matplotlib.figure.Figure`.

A trace is one episode of one world (:mod:`hmrcs_marl.envs.trace`): ``trace.header`` (scenario,
supervisor, human, seed, obstacles, d_safe, …), ``trace.arrays`` (``[step, robot, …]``, row 0 =
the state after reset) and ``trace.events`` (take-over, hand-back, reload, …). Every function
takes one trace, or two for a side-by-side comparison (e.g. FSA + DDM beside RLTS + DDM + KB):
one column of axes per trace. Titles name the scenario, supervisor, human and seed; axes carry
units; every figure has a legend. Every colour (modes, robots, events, levels) is
:mod:`hmrcs_marl.style`'s, the one table the videos and the console read too, and a figure
becomes a file through :func:`hmrcs_marl.style.save_figure`.

========  ==========================  =====================================================
paper     function                    what it draws
========  ==========================  =====================================================
Fig. 2    :func:`potential_field`     the scene's potential field (eq 10), with the obstacles
Figs 3/4  :func:`trajectories`        true (and estimated) paths, desired paths, obstacles,
                                      d_safe circles, HT and KT segments
Figs 5/6  :func:`tracking_error`      decision information per robot with the alert level;
                                      the DDM evidence with its threshold ξ; take-over,
                                      hand-back and reload times
Figs 7/9  :func:`obstacle_distance`   distance to the nearest detected obstacle, d_safe line
Figs 8/10 :func:`modes`               each robot's mode (MT, OT, WT, HT, KT), one panel each
Fig. 16   :func:`snapshots`           the scene at chosen times: robots, trails, modes and the
                                      operator's state
========  ==========================  =====================================================

The loss curves (Figs. 11 and 12) come from a knowledge base and a training run, not a trace:
:mod:`hmrcs_marl.eval.figures.loss`. :data:`FIGURES` lists every figure once; ``hmrcs plot``
(:mod:`hmrcs_marl.cli.plot`), the report and docs/figures.md derive from it.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from hmrcs_marl.envs.trace import ARRAYS
from hmrcs_marl.style import (
    EVENT_STYLE,
    LEVEL_COLOUR,
    MODE_COLOURS,
    NO_MODE_COLOUR,
    mode_colour,
    robot_colour,
)
from hmrcs_marl.world import potential_field as eq10

__all__ = ["FIGURES", "FigureSpec", "new_figure", "trace_label", "potential_field",
           "trajectories", "tracking_error", "obstacle_distance", "modes", "snapshots",
           "snapshot_rows", "figure_for"]


# ---------------------------------------------------------------------------- helpers
def new_figure(width: float, height: float) -> Any:
    """A matplotlib Figure with its own Agg canvas (no pyplot: nothing global stays alive)."""
    # lazy: matplotlib stays off the hmrcs start-up (the parser reads FIGURES)
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height), dpi=100, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def trace_label(trace: Any) -> str:
    """``paper_sim, FSA + ddm + KB, seed 0``: the scenario, supervisor, human and seed (the
    world too when it is not world 0)."""
    h = trace.header
    sup = h.get("supervisor")
    if sup is None:
        sup = "no supervisor"
    else:
        name, _, file = str(sup).partition(":")
        sup = name.upper() + (f" ({Path(file).name})" if file else "")
    human = str(h.get("human"))
    if human.startswith("kb+"):
        human = f"{human[3:]} + KB"
    world = f", world {h['world']}" if h.get("world") not in (None, 0) else ""
    return f"{h.get('scenario', '?')}, {sup} + {human}, seed {h.get('seed')}{world}"


def _array(trace: Any, name: str) -> np.ndarray:
    """``trace.arrays[name]``, or a ValueError naming the missing array."""
    try:
        return np.asarray(trace.arrays[name])
    except KeyError:
        raise ValueError(f"trace {trace_label(trace)}: no array {name!r} (expected the arrays "
                         "of the trace format, see docs/traces.md)") from None


def _unit(name: str) -> str:
    """An array's unit, from the trace format (:data:`hmrcs_marl.envs.trace.ARRAYS`)."""
    return ARRAYS[name].unit or "dimensionless"


def _header(trace: Any, key: str) -> Any:
    try:
        return trace.header[key]
    except KeyError:
        raise ValueError(f"trace {trace_label(trace)}: header has no {key!r}") from None


def _check_traces(traces: Sequence[Any]) -> None:
    if not 1 <= len(traces) <= 2:
        raise ValueError(f"expected one trace or two (side by side), got {len(traces)}")


def _draw_obstacles(ax: Any, trace: Any, *, d_safe: bool = True, label: bool = True) -> None:
    """Obstacle bodies (filled) and their d_safe circles (dashed)."""
    # lazy: matplotlib stays off the hmrcs start-up (the parser reads FIGURES)
    from matplotlib.patches import Circle

    obstacles = np.asarray(_header(trace, "obstacles"), dtype=float).reshape(-1, 2)  # [O, 2]
    radius, safe = float(_header(trace, "obstacle_radius")), float(_header(trace, "d_safe"))
    for j, (x, y) in enumerate(obstacles):
        ax.add_patch(Circle((x, y), radius, color="dimgray", zorder=3,
                            label="obstacle" if label and j == 0 else None))
        if d_safe:
            ax.add_patch(Circle((x, y), safe, fill=False, ls="--", lw=0.8, color="gray",
                                zorder=2, label=f"d_safe = {safe:g} m" if label and j == 0
                                else None))


def _scene_limits(trace: Any, margin: float = 1.0) -> tuple[float, float, float, float]:
    """A box holding the obstacles' d_safe circles, starts, targets and every path point."""
    pts = [np.asarray(_header(trace, "obstacles"), dtype=float).reshape(-1, 2)]
    for key in ("position", "desired_position"):
        if key in trace.arrays:
            pts.append(np.asarray(trace.arrays[key], dtype=float).reshape(-1, 2))
    for key in ("starts", "targets"):
        if trace.header.get(key):
            pts.append(np.asarray(trace.header[key], dtype=float).reshape(-1, 2))
    p = np.concatenate(pts)
    p = p[np.isfinite(p).all(axis=1)]
    pad = float(trace.header.get("d_safe", 0.0)) + margin
    return p[:, 0].min() - pad, p[:, 0].max() + pad, p[:, 1].min() - pad, p[:, 1].max() + pad


def _mode_index(trace: Any, name: str) -> int:
    names = list(_header(trace, "mode_names"))
    return names.index(name) if name in names else -2  # -2: never equal to a mode


def _segment_mask(mode_rows: np.ndarray) -> np.ndarray:
    """Rows of the path points on steps in a mode: row k is the step from point k−1 to k."""
    pts = mode_rows.copy()
    pts[:-1] |= mode_rows[1:]
    return pts


def _masked(xy: np.ndarray, mask: np.ndarray) -> np.ndarray:
    out = np.array(xy, dtype=float)
    out[~mask] = np.nan
    return out


def _event_lines(ax: Any, trace: Any, shown: set[str], *, names: bool = True) -> None:
    """Vertical lines at the take-over, hand-back and reload times, each kind in its colour
    with its marker at the top of the axes (gid ``event:KIND``); with ``names`` the robot's
    name beside the marker."""
    for ev in trace.events:
        style = EVENT_STYLE.get(ev.get("kind"))
        if style is None:
            continue
        colour, marker, text = style
        first = text not in shown
        ax.axvline(ev["t"], color=colour, lw=1.2, ls=":", zorder=1, gid=f"event:{ev['kind']}")
        ax.plot([ev["t"]], [1.0], marker=marker, ms=7, color=colour, mec="white", mew=0.6,
                ls="none", transform=ax.get_xaxis_transform(), clip_on=False, zorder=6,
                label=text if first else None, gid=f"event_marker:{ev['kind']}")
        shown.add(text)
        if not names:
            continue
        ax.annotate(str(ev.get("robot", "")).replace("robot_", "r"), (ev["t"], 0.97),
                    xycoords=("data", "axes fraction"), fontsize=8, fontweight="bold",
                    color=colour, ha="left", va="top", xytext=(3, 0),
                    textcoords="offset points")


# ---------------------------------------------------------------------------- Fig. 2
def potential_field(trace: Any, *, resolution: int = 240) -> Any:
    """Fig. 2: the repulsive potential of eq 10 over the scene, with every obstacle known.

    The field is :func:`hmrcs_marl.world.potential_field` (the step's reference formula) on
    a grid over the scene, with the gain λ and influence radius d_o of the trace's scenario.
    Colour is on a log scale; white is U = 0 (farther than d_o from every obstacle).
    """
    # lazy: matplotlib stays off the hmrcs start-up (the parser reads FIGURES)
    from matplotlib.colors import LogNorm

    pot = _header(trace, "scenario_config").get("potential", {})
    gain, influence = float(pot.get("gain", 1.0)), float(pot.get("influence_radius", 2.2))
    obstacles = np.asarray(_header(trace, "obstacles"), dtype=float).reshape(-1, 2)  # [O, 2]
    x0, x1, y0, y1 = _scene_limits(trace)
    xs, ys = np.linspace(x0, x1, resolution), np.linspace(y0, y1, resolution)
    grid = np.stack(np.meshgrid(xs, ys), axis=-1)  # [Y, X, 2]
    distance = np.linalg.norm(grid[:, :, None, :] - obstacles[None, None], axis=-1)  # [Y, X, O]
    field = eq10(distance, gain, influence)  # [Y, X]
    fig = new_figure(7.5, 5.5)
    ax = fig.add_subplot(1, 1, 1)
    positive = field[field > 0]
    shown = np.ma.masked_less_equal(field, 0.0)
    norm = LogNorm(vmin=max(positive.min(), 1e-4), vmax=positive.max()) if positive.size else None
    image = ax.imshow(shown, origin="lower", extent=(x0, x1, y0, y1), cmap="viridis",
                      norm=norm, interpolation="nearest")
    image.set_gid("potential")
    fig.colorbar(image, ax=ax, label=f"potential U of eq 10 (λ = {gain:g}, log scale)")
    _draw_obstacles(ax, trace, d_safe=False)
    # lazy: matplotlib stays off the hmrcs start-up (the parser reads FIGURES)
    from matplotlib.patches import Circle

    for j, (x, y) in enumerate(obstacles):  # (black on the white beyond d_o and the dark edge)
        ax.add_patch(Circle((x, y), influence, fill=False, lw=1.6, color="black", ls="--",
                            zorder=4, gid="influence",
                            label=f"influence radius d_o = {influence:g} m" if j == 0 else None))
    _draw_starts_targets(ax, trace)
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.legend(loc="upper left", fontsize=7, framealpha=0.8)
    ax.set_title(f"Potential field (eq 10, paper Fig. 2)\n{trace_label(trace)}")
    return fig


def _draw_starts_targets(ax: Any, trace: Any) -> None:
    """Each robot's start (o) and target (*) in its colour; the legend's entries are the
    marker shapes in white (one entry for all robots: the colour is the robot's)."""
    for key, marker, text in (("starts", "o", "start"), ("targets", "*", "target")):
        pts = trace.header.get(key)
        if not pts:
            continue
        size = 9 if marker == "*" else 6
        p = np.asarray(pts, dtype=float).reshape(-1, 2)
        for i, (x, y) in enumerate(p):
            ax.plot([x], [y], marker=marker, ms=size, ls="none", color=robot_colour(i),
                    mec="black", mew=0.6, zorder=6, gid=f"{key}:{i}")
        ax.plot([], [], marker=marker, ms=size, ls="none", color="white", mec="black",
                mew=0.6, label=f"{text} (robot's colour)")


# ---------------------------------------------------------------------------- Figs 3/4
def trajectories(*traces: Any) -> Any:
    """Figs. 3/4: each robot's true path (and its estimate where sensing is noisy), its desired
    path, the obstacles with their d_safe circles, and the HT and KT segments.

    The path is ``position`` (line gid ``path:ROBOT``), the desired path
    ``desired_position`` (``desired:ROBOT``), the estimate ``estimated_position``
    (``estimated:ROBOT``, drawn only where it differs from the true path); the HT / KT
    segments (``HT:ROBOT``, ``KT:ROBOT``) are the path's points on steps in that mode.
    """
    _check_traces(traces)
    fig = new_figure(6.5 * len(traces), 6.0)
    for c, trace in enumerate(traces):
        ax = fig.add_subplot(1, len(traces), c + 1)
        pos, desired = _array(trace, "position"), _array(trace, "desired_position")  # [T, R, 2]
        est, mode = _array(trace, "estimated_position"), _array(trace, "mode")
        noisy = not np.allclose(est, pos, equal_nan=True)
        _draw_obstacles(ax, trace)
        robots = list(_header(trace, "robots"))
        for i, robot in enumerate(robots):
            colour = robot_colour(i)
            ax.plot(desired[:, i, 0], desired[:, i, 1], ls=(0, (1, 2)), lw=1.0, color=colour,
                    alpha=0.8, gid=f"desired:{robot}")
            ax.plot(pos[:, i, 0], pos[:, i, 1], lw=1.4, color=colour, label=robot,
                    gid=f"path:{robot}")
            if noisy:
                ax.plot(est[:, i, 0], est[:, i, 1], lw=0.6, ls="--", color=colour, alpha=0.7,
                        gid=f"estimated:{robot}")
            for name, width in (("HT", 6), ("KT", 6)):
                mask = _segment_mask(mode[:, i] == _mode_index(trace, name))
                if mask.any():
                    seg = _masked(pos[:, i], mask)
                    ax.plot(seg[:, 0], seg[:, 1], lw=width, alpha=0.45,
                            color=MODE_COLOURS[name], solid_capstyle="round",
                            gid=f"{name}:{robot}", zorder=1)
        _draw_starts_targets(ax, trace)
        _legend_extras(ax, noisy)
        x0, x1, y0, y1 = _scene_limits(trace)
        ax.set_xlim(x0, x1)
        ax.set_ylim(y0, y1)
        ax.set_aspect("equal")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.set_title(trace_label(trace), fontsize=10)
    fig.suptitle("Robot trajectories (paper Figs. 3/4)")
    return fig


def _legend_extras(ax: Any, noisy: bool) -> None:
    """The legend: the robots' paths plus one entry per line style and segment colour."""
    # lazy: matplotlib stays off the hmrcs start-up (the parser reads FIGURES)
    from matplotlib.lines import Line2D

    handles, labels = ax.get_legend_handles_labels()
    extra = [(Line2D([], [], color="black", ls=(0, (1, 2))), "desired path")]
    if noisy:
        extra.append((Line2D([], [], color="black", ls="--", lw=0.6), "estimated path"))
    extra += [(Line2D([], [], color=MODE_COLOURS[m], lw=6, alpha=0.45), f"{m} segment")
              for m in ("HT", "KT")]
    ax.legend(handles + [h for h, _ in extra], labels + [t for _, t in extra], fontsize=7,
              loc="best", framealpha=0.85)


# ---------------------------------------------------------------------------- Figs 5/6
def tracking_error(*traces: Any) -> Any:
    """Figs. 5/6: each robot's decision information (the task tracking error, m) over time with
    the alert level; below it, where the human is a DDM, its evidence with the threshold ±ξ;
    take-over, hand-back and reload times as vertical lines.

    Lines: ``decision:ROBOT`` (``decision_information``), ``tracking:ROBOT``
    (``tracking_error``, only where it differs), ``evidence:ROBOT`` (``ddm_evidence``).
    """
    _check_traces(traces)
    ddm = [np.isfinite(_array(tr, "ddm_evidence")).any() for tr in traces]
    rows = 2 if any(ddm) else 1
    fig = new_figure(6.5 * len(traces), 3.3 * rows + 0.6)
    axes = fig.subplots(rows, len(traces), squeeze=False, sharex="col")
    for c, trace in enumerate(traces):
        t = _array(trace, "t")
        info, err = _array(trace, "decision_information"), _array(trace, "tracking_error")
        differs = not np.allclose(info, err, equal_nan=True)
        ax = axes[0, c]
        shown: set[str] = set()
        for i, robot in enumerate(_header(trace, "robots")):
            ax.plot(t, info[:, i], color=robot_colour(i), lw=1.0, label=robot,
                    gid=f"decision:{robot}")
        for i, robot in enumerate(_header(trace, "robots") if differs else ()):
            ax.plot(t, err[:, i], color=robot_colour(i), lw=0.6, ls="--", alpha=0.7,
                    gid=f"tracking:{robot}", label="true tracking error" if i == 0 else None)
        alert = trace.header.get("alert_level")
        if alert is not None:
            ax.axhline(alert, color=LEVEL_COLOUR, ls="--", lw=1.2,
                       label=f"alert level {alert:g} m")
        _event_lines(ax, trace, shown)
        ax.set_ylabel(f"decision information ({_unit('decision_information')})")
        ax.set_title(trace_label(trace), fontsize=10)
        ax.legend(fontsize=7, loc="best", framealpha=0.85)
        ax.grid(True, alpha=0.3)
        if rows == 2:
            ax2 = axes[1, c]
            evidence = _array(trace, "ddm_evidence")
            if ddm[c]:
                # the robots' colours are in the panel above: this legend holds the thresholds,
                # in a band above +ξ kept free for it
                for i, robot in enumerate(_header(trace, "robots")):
                    ax2.plot(t, evidence[:, i], color=robot_colour(i), lw=1.0,
                             gid=f"evidence:{robot}")
                xi = trace.header.get("ddm_threshold")
                if xi is not None:
                    ax2.axhline(xi, color=LEVEL_COLOUR, ls="--", lw=1.2,
                                label=f"DDM threshold ξ = {xi:g} (take over)")
                    ax2.axhline(-xi, color=LEVEL_COLOUR, ls="-.", lw=1.2,
                                label="−ξ (robot judged fine)")
                    ax2.set_ylim(-1.15 * xi, 1.6 * xi)
                _event_lines(ax2, trace, set(shown), names=False)  # (named above)
                ax2.legend(fontsize=7, loc="upper right", ncol=2, framealpha=0.85)
            else:
                ax2.text(0.5, 0.5, f"human: {trace.header.get('human')} (no DDM evidence)",
                         transform=ax2.transAxes, ha="center", va="center")
            ax2.set_ylabel(f"DDM evidence x ({_unit('ddm_evidence')})")
            ax2.grid(True, alpha=0.3)
        axes[-1, c].set_xlabel("time (s)")
    fig.suptitle("Decision information and DDM evidence (paper Figs. 5/6)")
    return fig


# ---------------------------------------------------------------------------- Figs 7/9
def nearest_detected_distance(trace: Any) -> np.ndarray:
    """``[T, R]`` distance to the nearest detected obstacle (NaN while none is detected)."""
    d = _array(trace, "obstacle_distance")  # [T, R, O], NaN where not detected
    out = np.full(d.shape[:2], np.nan)
    seen = np.isfinite(d).any(axis=-1)
    out[seen] = np.nanmin(np.where(np.isfinite(d), d, np.inf), axis=-1)[seen]
    return out


def obstacle_distance(*traces: Any) -> Any:
    """Figs. 7/9: each robot's distance to its nearest detected obstacle over time (a gap while
    it has detected none), with the d_safe line and the collision distance.

    Lines: ``distance:ROBOT`` (the minimum over ``obstacle_distance``'s detected obstacles).
    """
    _check_traces(traces)
    fig = new_figure(6.5 * len(traces), 4.0)
    for c, trace in enumerate(traces):
        ax = fig.add_subplot(1, len(traces), c + 1)
        t, near = _array(trace, "t"), nearest_detected_distance(trace)
        for i, robot in enumerate(_header(trace, "robots")):
            ax.plot(t, near[:, i], color=robot_colour(i), lw=1.0, label=robot,
                    gid=f"distance:{robot}")
        safe = float(_header(trace, "d_safe"))
        ax.axhline(safe, color=LEVEL_COLOUR, ls="--", lw=1.0, label=f"d_safe = {safe:g} m")
        touch = float(trace.header.get("obstacle_radius", 0)) + float(
            trace.header.get("robot_radius", 0))
        if touch > 0:
            ax.axhline(touch, color="black", ls=":", lw=1.0,
                       label=f"collision ({touch:g} m, centre to centre)")
        ax.set_ylim(bottom=0)
        ax.set_xlabel("time (s)")
        ax.set_ylabel("distance to nearest detected obstacle (m)")
        ax.set_title(trace_label(trace), fontsize=10)
        ax.legend(fontsize=7, loc="best", framealpha=0.85)
        ax.grid(True, alpha=0.3)
    fig.suptitle("Distance to the detected obstacles (paper Figs. 7/9)")
    return fig


# ---------------------------------------------------------------------------- Figs 8/10
def modes(*traces: Any) -> Any:
    """Figs. 8/10: each robot's mode over time as a step plot, one panel per robot (rows) and
    one column per trace; the HT and KT stretches shaded in their colours.

    Lines: ``mode:ROBOT`` (``mode`` rows 1…T as indices into ``mode_names``; row k is the
    mode of the step ending at ``t[k]``, drawn as a step that ends there).
    """
    _check_traces(traces)
    robots = max(len(_header(tr, "robots")) for tr in traces)
    fig = new_figure(6.5 * len(traces), 1.7 * robots + 1.0)
    axes = fig.subplots(robots, len(traces), squeeze=False, sharex="col")
    for c, trace in enumerate(traces):
        names = list(_header(trace, "mode_names"))
        t, mode = _array(trace, "t"), _array(trace, "mode")
        for i, robot in enumerate(_header(trace, "robots")):
            ax = axes[i, c]
            ax.step(t[1:], mode[1:, i], where="pre", color=robot_colour(i), lw=1.2,
                    gid=f"mode:{robot}", label=f"{robot} mode")
            for name in ("HT", "KT"):
                on = mode[:, i] == _mode_index(trace, name)
                if on.any():
                    ax.fill_between(t, -0.5, len(names) - 0.5, where=on, step="pre",
                                    color=MODE_COLOURS[name], alpha=0.2, lw=0,
                                    label=f"{name} ({'human' if name == 'HT' else 'memory'})")
            ax.set_yticks(range(len(names)), names)
            ax.set_ylim(-0.5, len(names) - 0.5)
            ax.set_ylabel("mode")
            ax.grid(True, alpha=0.3)
            ax.legend(fontsize=7, loc="upper right", framealpha=0.85)
            panel = f"({chr(ord('a') + i)}) {robot}"  # the paper's (a) robot 1, (b) robot 2, ...
            ax.set_title(f"{trace_label(trace)}\n{panel}" if i == 0 else panel, fontsize=10)
        axes[-1, c].set_xlabel("time (s)")
    fig.suptitle("Task mode of each robot (paper Figs. 8/10)\nMT motion, OT obstacle, "
                 "WT waiting, HT human, KT knowledge-base reload", fontsize=10)
    return fig


# ---------------------------------------------------------------------------- Fig. 16
def snapshot_rows(trace: Any, times: Sequence[float]) -> list[int]:
    """The trace rows at ``times`` (s): the row nearest each time.

    Raises:
        ValueError: a time outside the episode, naming it and the episode's span.
    """
    t = _array(trace, "t")
    rows = []
    for when in times:
        if not t[0] - 1e-9 <= when <= t[-1] + 1e-9:
            raise ValueError(f"--snapshots: {when:g} s is outside the episode "
                             f"({t[0]:g}–{t[-1]:g} s) of {trace_label(trace)}")
        rows.append(int(np.argmin(np.abs(t - when))))
    return rows


def default_snapshot_times(trace: Any, count: int = 6) -> list[float]:
    """``count`` times evenly spread from the start to the end of the episode (s)."""
    t = _array(trace, "t")
    return [float(x) for x in np.round(np.linspace(t[0], t[-1], count), 2)]


def snapshots(trace: Any, times: Sequence[float] | None = None) -> Any:
    """Fig. 16: the scene at ``times`` (s), one panel each: obstacles with d_safe, each robot's
    trail so far, the robot coloured by its mode, and a label with its mode and the operator's
    state. ``times`` defaults to six evenly spread over the episode.

    Lines: ``trail:ROBOT`` (``position`` rows 0…k); markers ``robot:ROBOT`` at row k.
    """
    # lazy: matplotlib stays off the hmrcs start-up (the parser reads FIGURES)
    from matplotlib.patches import Patch

    times = default_snapshot_times(trace) if times is None else list(times)
    if not times:
        raise ValueError("--snapshots: expected at least one time (s)")
    rows = snapshot_rows(trace, times)
    cols = min(3, len(rows))
    nrows = -(-len(rows) // cols)
    fig = new_figure(4.6 * cols, 3.7 * nrows + 1.2)
    pos, mode = _array(trace, "position"), _array(trace, "mode")
    state = _array(trace, "operator_state")
    names, states = list(_header(trace, "mode_names")), list(_header(trace, "operator_states"))
    evidence = trace.arrays.get("ddm_evidence")
    x0, x1, y0, y1 = _scene_limits(trace)
    robots = list(_header(trace, "robots"))
    for n, (when, k) in enumerate(zip(times, rows)):
        ax = fig.add_subplot(nrows, cols, n + 1)
        _draw_obstacles(ax, trace, label=False)
        for i, robot in enumerate(robots):
            ax.plot(pos[: k + 1, i, 0], pos[: k + 1, i, 1], color=robot_colour(i), lw=1.0,
                    gid=f"trail:{robot}")
            m = names[mode[k, i]] if mode[k, i] >= 0 else "—"
            ax.plot([pos[k, i, 0]], [pos[k, i, 1]], "o", ms=9, mec=robot_colour(i), mew=2,
                    color=mode_colour(m), zorder=5, gid=f"robot:{robot}")
            op = states[state[k, i]] if 0 <= state[k, i] < len(states) else "?"
            text = f"r{i}: {m}, {op}"
            if evidence is not None and np.isfinite(evidence[k, i]):
                text += f", x={evidence[k, i]:+.1f}"
            # toward the middle of the panel, so a robot near an edge keeps its label inside;
            # above the robot for even robots, below for odd ones, so neighbours' labels part
            right, low = pos[k, i, 0] > (x0 + x1) / 2, i % 2 == 1
            ax.annotate(text, (pos[k, i, 0], pos[k, i, 1]),
                        xytext=(-7 if right else 7, -7 if low else 6),
                        textcoords="offset points", fontsize=7,
                        ha="right" if right else "left", va="top" if low else "baseline",
                        gid=f"label:{robot}",
                        bbox=dict(boxstyle="round,pad=0.2", fc="white", alpha=0.75, lw=0))
        ax.set_xlim(x0, x1)
        ax.set_ylim(y0, y1)
        ax.set_aspect("equal")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.set_title(f"({chr(ord('a') + n)}) t = {when:g} s", fontsize=10)
    handles = [Patch(color=MODE_COLOURS[m], label=f"robot in {m}") for m in names
               if m in MODE_COLOURS]
    if (mode[rows] < 0).any():  # (row 0: before the first step)
        handles.append(Patch(color=NO_MODE_COLOUR, label="robot without a mode yet"))
    handles += [Patch(color=robot_colour(i), label=f"{r} trail (r{i})")
                for i, r in enumerate(robots)]
    handles.append(Patch(fc="none", ec="gray", ls="--", label="obstacle, d_safe circle"))
    fig.legend(handles=handles, loc="lower center", ncol=min(len(handles), 6), fontsize=8)
    fig.suptitle(f"Snapshots (paper Fig. 16), {trace_label(trace)}\nlabel: robot: mode, "
                 f"operator state ({', '.join(states)})"
                 + (", DDM evidence x" if evidence is not None
                    and np.isfinite(evidence).any() else ""), fontsize=10)
    fig.get_layout_engine().set(rect=(0, 0.06, 1, 0.94), h_pad=0.12)  # (titles clear x labels)
    return fig


# ---------------------------------------------------------------------------- the list
@dataclass(frozen=True)
class FigureSpec:
    """One figure of the paper: its numbers, file stem, what it shows, how it is drawn.

    ``source``: ``trace`` (drawn from one trace or two), ``kb`` (the LSTM losses of a
    knowledge-base file), ``td`` (a training run's ``td_loss.csv``).
    """

    key: str
    paper: tuple[int, ...]
    what: str
    source: str
    draw: Callable[..., Any] | None = None

    @property
    def stem(self) -> str:
        """The file name without suffix: ``fig3-4_trajectories``."""
        return f"fig{'-'.join(str(p) for p in self.paper)}_{self.key}"

    @property
    def numbers(self) -> str:
        """``Fig. 2`` / ``Figs. 3/4``."""
        if len(self.paper) == 1:
            return f"Fig. {self.paper[0]}"
        return "Figs. " + "/".join(str(p) for p in self.paper)


#: Every figure, in the paper's order. The paper draws FSA in the first number of a pair
#: (Figs. 3, 5, 7, 8) and RLTS with memory in the second (4, 6, 9, 10); from one trace either
#: number selects the same figure, from two traces the figure shows both side by side.
FIGURES: tuple[FigureSpec, ...] = (
    FigureSpec("potential_field", (2,), "the scene's potential field (eq 10) as a heat map "
               "with the obstacles and their influence radius", "trace", potential_field),
    FigureSpec("trajectories", (3, 4), "each robot's path (true, and estimated under sensing "
               "noise), its desired path, the obstacles with their d_safe circles, and the HT "
               "and KT segments", "trace", trajectories),
    FigureSpec("tracking_error", (5, 6), "each robot's decision information (tracking error) "
               "over time with the alert level, the DDM evidence with its threshold, and the "
               "take-over / hand-back / reload times", "trace", tracking_error),
    FigureSpec("obstacle_distance", (7, 9), "each robot's distance to its nearest detected "
               "obstacle over time with the d_safe line", "trace", obstacle_distance),
    FigureSpec("modes", (8, 10), "each robot's mode (MT, OT, WT, HT, KT) over time as a step "
               "plot, one panel per robot", "trace", modes),
    FigureSpec("lstm_loss", (11,), "the LSTM knowledge base's training loss after a human "
               "intervention (from a knowledge-base file)", "kb"),
    FigureSpec("td_loss", (12,), "the RLTS's TD loss over its training (from a training "
               "run's td_loss.csv)", "td"),
    FigureSpec("snapshots", (16,), "the scene at chosen times, one panel each: robots, "
               "trails, modes and the operator's state", "trace", snapshots),
)


def figure_for(number: int) -> FigureSpec:
    """The figure with this paper number.

    Raises:
        ValueError: no such figure, listing the numbers there are.
    """
    for spec in FIGURES:
        if number in spec.paper:
            return spec
    known = ", ".join(str(p) for spec in FIGURES for p in spec.paper)
    raise ValueError(f"--figures: no figure {number} (figures: {known}, or all)")

