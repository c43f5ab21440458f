"""Matplotlib rendering of an HMRCS world (Agg canvas for ``rgb_array``)."""

from __future__ import annotations

import numpy as np

from hmrcs_marl.config import Scenario

MODE_COLOURS = {"MT": "tab:blue", "OT": "tab:orange", "WT": "tab:red", "HT": "tab:purple",
                "KT": "tab:green"}


class Renderer:
    """Draws obstacles with safety circles (newly detected ones grey until detected), robots
    coloured by mode, desired points and trails."""

    def __init__(self, scenario: Scenario, mode: str):
        import matplotlib

        if mode == "rgb_array":
            from matplotlib.backends.backend_agg import FigureCanvasAgg
            from matplotlib.figure import Figure

            self.fig = Figure(figsize=(6, 5), dpi=80)
            FigureCanvasAgg(self.fig)
        else:
            import matplotlib.pyplot as plt

            self.fig = plt.figure(figsize=(6, 5), dpi=80)
            self._interactive = matplotlib.get_backend().lower() != "agg"
        self.mode, self.scenario = mode, scenario
        self.ax = self.fig.add_subplot(1, 1, 1)
        pts = np.array([o.position for o in scenario.obstacles]
                       + [r.start for r in scenario.robots] + [r.target for r in scenario.robots])
        pad = scenario.safety.d_safe + 1.0
        self.limits = (pts[:, 0].min() - pad, pts[:, 0].max() + pad,
                       pts[:, 1].min() - pad, pts[:, 1].max() + pad)

    def draw(self, engine, trail: np.ndarray) -> np.ndarray | None:
        from matplotlib.patches import Circle

        sc, w, ax = self.scenario, engine.world, self.ax
        ax.clear()
        ax.set_xlim(*self.limits[:2])
        ax.set_ylim(*self.limits[2:])
        ax.set_aspect("equal")
        ax.set_title(f"{sc.name}  t = {w.time[0]:.2f} s")
        known = w.detected[0].any(axis=0)  # [O]: detected by any robot
        for j, (x, y) in enumerate(w.obstacles):
            colour = "black" if known[j] else "lightgrey"
            ax.add_patch(Circle((x, y), sc.safety.obstacle_radius, color=colour))
            ax.add_patch(Circle((x, y), sc.safety.d_safe, fill=False, ls="--", color=colour,
                                lw=0.8))
        names = sc.mode_names
        for r in range(w.num_robots):
            m = engine.prev_mode[0, r]
            colour = MODE_COLOURS.get(names[m] if m >= 0 else "MT", "tab:gray")
            ax.plot(trail[:, r, 0], trail[:, r, 1], color=colour, lw=0.8, alpha=0.6)
            ax.add_patch(Circle(tuple(w.position[0, r]), sc.safety.robot_radius, color=colour))
            ax.plot(*w.desired_position[0, r], marker="x", color=colour)
            ax.annotate(f"robot_{r} {names[m] if m >= 0 else ''}", w.position[0, r],
                        fontsize=7, xytext=(4, 4), textcoords="offset points")
        self.fig.canvas.draw()
        if self.mode == "rgb_array":
            buf = np.asarray(self.fig.canvas.buffer_rgba())
            return buf[..., :3].copy()
        if getattr(self, "_interactive", False):  # pragma: no cover - needs a display
            import matplotlib.pyplot as plt

            plt.pause(1e-3)
        return None

    def close(self) -> None:
        if self.mode != "rgb_array":
            import matplotlib.pyplot as plt

            plt.close(self.fig)
