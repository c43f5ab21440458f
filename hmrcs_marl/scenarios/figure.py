"""A scene's map: paths, obstacles and traps, drawn with matplotlib (``hmrcs scenarios draw``).

:func:`draw_scene` draws any scenario: each robot's path (start → target, its motion task),
the obstacles at their true radius, and the traps of :func:`~hmrcs_marl.scenarios.find_traps`
in red with their ``d_safe`` circles. The right panel zooms on the first trap (a scene without
one gets the whole map only). The figure is written atomically (:mod:`hmrcs_marl.fileio`).

::

    hmrcs scenarios draw fleet_100 --out docs/img/fleet_100.png [--force]
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from hmrcs_marl.config import Scenario
from hmrcs_marl.scenarios.generate import find_traps
from hmrcs_marl.style import save_figure

__all__ = ["draw_scene"]

#: Half the side of the zoomed panel around the first trap (m).
ZOOM_HALF_SIDE = 6.0


def _draw(ax, sc: Scenario, traps: list[tuple[int, int, int]]) -> None:
    """One panel: paths, starts, obstacles (traps red, with their d_safe circles)."""
    # lazy: matplotlib stays off the hmrcs start-up (the CLI imports this module)
    from matplotlib.collections import LineCollection, PatchCollection
    from matplotlib.patches import Circle

    start = np.array([r.start for r in sc.robots])  # [R, 2]
    target = np.array([r.target for r in sc.robots])
    ax.add_collection(LineCollection(np.stack([start, target], 1), colors="tab:blue",
                                     linewidths=0.8, label="robot path (start → target)"))
    ax.plot(*start.T, "o", color="tab:blue", markersize=3, label="robot start")
    positions = np.array([o.position for o in sc.obstacles]).reshape(-1, 2)
    in_trap = np.zeros(len(positions), dtype=bool)
    in_trap[[i for i, j, _ in traps] + [j for i, j, _ in traps]] = True
    s = sc.safety
    for mask, color, label in ((~in_trap, "0.35", "obstacle"),
                               (in_trap, "tab:red", "trap obstacle (pair < 2·d_safe across "
                                                    "a path)")):
        ax.add_collection(PatchCollection(
            [Circle(p, s.obstacle_radius) for p in positions[mask]], facecolor=color,
            edgecolor=color, label=label))
    ax.add_collection(PatchCollection(
        [Circle(p, s.d_safe) for p in positions[in_trap]], facecolor="none",
        edgecolor="tab:red", linestyle="--", linewidth=0.6, label=f"d_safe = {s.d_safe:g} m"))
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")


def draw_scene(sc: Scenario, path: str | Path) -> None:
    """Draw ``sc`` to the PNG ``path`` (written atomically; the caller checks the path)."""
    # lazy: matplotlib stays off the hmrcs start-up (the CLI imports this module)
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.patches import Rectangle

    traps = find_traps(sc)
    panels = 2 if traps else 1
    fig = Figure(figsize=(15, 7) if traps else (10, 7), layout="constrained")
    FigureCanvasAgg(fig)  # its own canvas: no pyplot, nothing global stays alive
    axes = fig.subplots(1, panels, gridspec_kw={"width_ratios": [2.2, 1][:panels]},
                        squeeze=False)
    points = np.concatenate([[r.start for r in sc.robots], [r.target for r in sc.robots],
                             np.array([o.position for o in sc.obstacles]).reshape(-1, 2)])
    lo, hi = points.min(0) - 2.0, points.max(0) + 2.0
    ax = axes[0, 0]
    _draw(ax, sc, traps)
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_title(f"{sc.name}: {len(sc.robots)} robots, {len(sc.obstacles)} obstacles, "
                 f"{len(traps)} traps")
    if traps:
        i, j, r = traps[0]
        centre = (np.array(sc.obstacles[i].position) + np.array(sc.obstacles[j].position)) / 2
        zoom = axes[0, 1]
        _draw(zoom, sc, traps)
        zoom.set_xlim(centre[0] - ZOOM_HALF_SIDE, centre[0] + ZOOM_HALF_SIDE)
        zoom.set_ylim(centre[1] - ZOOM_HALF_SIDE, centre[1] + ZOOM_HALF_SIDE)
        gap = np.linalg.norm(np.subtract(sc.obstacles[i].position, sc.obstacles[j].position))
        zoom.set_title(f"zoom: the trap on robot_{r}'s path (y = {centre[1]:.3g} m)\n"
                       f"two obstacles {gap:.3g} m apart: their d_safe circles overlap")
        ax.add_patch(Rectangle(
            centre - ZOOM_HALF_SIDE, 2 * ZOOM_HALF_SIDE, 2 * ZOOM_HALF_SIDE, fill=False,
            edgecolor="black", linewidth=0.8))
    fig.legend(*ax.get_legend_handles_labels(), loc="outside lower center", ncol=5)
    save_figure(fig, path, checked=True)
