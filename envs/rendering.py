"""Frames of an HMRCS episode, drawn from its trace (:mod:`hmrcs_marl.envs.trace`).

Everything a frame shows comes from a :class:`~hmrcs_marl.envs.trace.Trace` and a row ``k``,
so the env's ``render()`` (which reads its live trace) and ``hmrcs render TRACE --video FILE``
(which reads a file, without simulating again) draw the same pictures:

* the scene: obstacles (black once some robot has detected them, light grey before) with
  their d_safe circles (dashed), each robot as a disc in its mode's colour
  (:func:`hmrcs_marl.style.mode_colour`: the colours of the figures and the console) with its
  name, its trail so far coloured by the mode of each step, its desired point ρ_md
  (a cross, joined to the robot by a thin line: the tracking error) and, where positioning is
  noisy, its position estimate p̂ (a hollow circle);
* a legend of the modes and symbols;
* one status line per robot: its mode, the operator's state, the decision information
  against the alert level, and the DDM's evidence as a bar from −ξ to +ξ (take-over at +ξ)
  when the human is a DDM;
* a title with the scenario, supervisor, human and seed, and the time.

Artists are made once and updated per frame (no ``ax.clear()``): a frame of 800 × 640 pixels
costs one canvas draw.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from hmrcs_marl.style import EVIDENCE_COLOURS, TARGET_COLOUR, mode_colour

__all__ = ["Renderer", "FRAME_SIZE"]

#: ``(width, height)`` of an ``rgb_array`` frame in pixels (both multiples of 16, as video
#: encoders want them).
FRAME_SIZE = (800, 640)
_DPI = 100


def _row_colour(names: list[str], m: int) -> str:
    """The colour of mode index ``m`` of ``names`` (−1: no mode yet, row 0)."""
    return mode_colour(names[m] if m >= 0 else None)


class Renderer:
    """Draws frames of one trace (see the module docstring).

    Args:
        trace: the trace (its header fixes the scene; the rows come with :meth:`draw`).
        mode: ``"rgb_array"`` (an Agg canvas; :meth:`draw` returns ``[H, W, 3]`` uint8) or
            ``"human"`` (a pyplot window).
    """

    def __init__(self, trace: Any, mode: str = "rgb_array"):
        h = trace.header
        self._make_figure(mode)
        self.mode = mode
        self._read_header(h)
        self._draw_title(h)
        lo, hi = self._scene_limits(h)
        self._make_scene_axes(lo, hi)
        self._draw_obstacles(h)
        self._draw_targets(h)
        self._make_robot_artists(h["robot_radius"], lo, hi)
        self._draw_legend(h["d_safe"])
        self._make_status_lines()
        self._mark_dynamic()

    # ------------------------------------------------------------------ the artists
    def _make_figure(self, mode: str) -> None:
        """The figure: on an Agg canvas (``rgb_array``) or in a pyplot window (``human``)."""
        # lazy: matplotlib stays off the hmrcs start-up (video.py imports this module)
        import matplotlib
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure

        size = (FRAME_SIZE[0] / _DPI, FRAME_SIZE[1] / _DPI)
        if mode == "rgb_array":
            self.fig = Figure(figsize=size, dpi=_DPI)
            FigureCanvasAgg(self.fig)
        else:
            import matplotlib.pyplot as plt  # lazy: pyplot (a window) only for render_mode human

            self.fig = plt.figure(figsize=size, dpi=_DPI)
            self._interactive = matplotlib.get_backend().lower() != "agg"

    def _read_header(self, h: dict[str, Any]) -> None:
        """What every frame needs from the header: names, alert level, ξ, noisy positioning."""
        self.names = list(h["mode_names"])
        self.states = list(h["operator_states"])
        self.robots = list(h["robots"])
        self.alert, self.xi = h["alert_level"], h["ddm_threshold"]
        self.noisy = bool(h["scenario_config"].get("uwb", {}).get("enabled", False))

    def _draw_title(self, h: dict[str, Any]) -> None:
        """The figure's title: the scenario, supervisor, human and seed."""
        who = (f"{h['scenario']} · supervisor {h['supervisor'] or '-'} · human "
               f"{h['human'] or '-'} · seed {h['seed'] if h['seed'] is not None else '-'}")
        self.title = self.fig.suptitle(who, fontsize=10)

    @staticmethod
    def _scene_limits(h: dict[str, Any]) -> tuple[np.ndarray, np.ndarray]:
        """The scene's ``(lo, hi)`` corners, from the header alone, padded by d_safe + 0.5 m."""
        # the same for a live render and a file: obstacles, starts, targets and the motion
        # tasks' paths ρ_md(0) → ρ_md(horizon)
        obstacles = np.asarray(h["obstacles"], dtype=float).reshape(-1, 2)
        config = h["scenario_config"]
        offset = np.array([r["motion_offset"] for r in config["robots"]], dtype=float)
        velocity = np.array([r["motion_velocity"] for r in config["robots"]], dtype=float)
        pts = np.concatenate([obstacles, np.asarray(h["starts"]).reshape(-1, 2),
                              np.asarray(h["targets"]).reshape(-1, 2), offset.reshape(-1, 2),
                              (offset + velocity * config["scenario"]["horizon"]).reshape(-1, 2)])
        pad = h["d_safe"] + 0.5
        return pts.min(axis=0) - pad, pts.max(axis=0) + pad

    def _make_scene_axes(self, lo: np.ndarray, hi: np.ndarray) -> None:
        """The scene's axes (metres, equal aspect) with the time as their title."""
        ax = self.ax = self.fig.add_axes([0.07, 0.30, 0.62, 0.62])
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim(lo[1], hi[1])
        ax.set_aspect("equal", adjustable="box")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        self.time_text = ax.set_title("t = 0.00 s", fontsize=10)

    def _draw_obstacles(self, h: dict[str, Any]) -> None:
        """Each obstacle: its disc, its d_safe circle (dashed) and its name ``o<j>``."""
        from matplotlib.patches import Circle  # lazy: see _make_figure

        ax = self.ax
        obstacles = np.asarray(h["obstacles"], dtype=float).reshape(-1, 2)
        d_safe, r_obs = h["d_safe"], h["obstacle_radius"]
        self.obstacle_discs, self.safe_circles = [], []
        for j, (x, y) in enumerate(obstacles):
            self.obstacle_discs.append(ax.add_patch(Circle((x, y), r_obs, color="black")))
            self.safe_circles.append(ax.add_patch(Circle((x, y), d_safe, fill=False, ls="--",
                                                         lw=0.8, color="black")))
            ax.annotate(f"o{j + 1}", (x, y), xytext=(0, -12),
                        textcoords="offset points", ha="center", fontsize=6, color="dimgray")

    def _draw_targets(self, h: dict[str, Any]) -> None:
        """The robots' targets (stars)."""
        targets = np.asarray(h["targets"]).reshape(-1, 2)
        self.ax.plot(targets[:, 0], targets[:, 1], marker="*", color=TARGET_COLOUR,
                     mec="black", mew=0.5, ms=9, ls="")

    def _make_robot_artists(self, r_rob: float, lo: np.ndarray, hi: np.ndarray) -> None:
        """Per robot: trail, tracking-error line, ρ_md, estimate p̂, disc, name (set by draw)."""
        from matplotlib.collections import LineCollection  # lazy: see _make_figure
        from matplotlib.patches import Circle

        ax, R = self.ax, len(self.robots)
        self.trails = [ax.add_collection(LineCollection([], lw=1.2)) for _ in range(R)]
        self.links = [ax.plot([], [], color="black", lw=0.5, alpha=0.6)[0] for _ in range(R)]
        self.desired = [ax.plot([], [], marker="x", color="black", ms=6, ls="")[0]
                        for _ in range(R)]
        self.estimates = [ax.plot([], [], marker="o", mfc="none", mec="black", ms=5, ls="",
                                  mew=0.7)[0] for _ in range(R)]
        self.discs = [ax.add_patch(Circle((0, 0), max(r_rob, 0.012 * (hi - lo).max()),
                                          ec="black", lw=0.7, zorder=5)) for _ in range(R)]
        self.labels = [ax.annotate(name.replace("robot_", "r"), (0, 0), xytext=(5, 5),
                                   textcoords="offset points", fontsize=8, zorder=6)
                       for name in self.robots]

    def _draw_legend(self, d_safe: float) -> None:
        """The legend of the modes and symbols, right of the scene."""
        from matplotlib.lines import Line2D  # lazy: see _make_figure
        from matplotlib.patches import Patch

        handles = [Patch(color=mode_colour(n), label=f"{n} mode") for n in self.names]
        handles.append(Patch(color=mode_colour(None), label="no mode yet (t = 0)"))
        handles += [
            Line2D([], [], marker="x", color="black", ls="", label="desired point ρ_md"),
            Line2D([], [], color="black", lw=0.5, label="tracking error")]
        if self.noisy:
            handles.append(Line2D([], [], marker="o", mfc="none", mec="black", ls="",
                                  label="position estimate p̂"))
        handles += [
            Line2D([], [], color="gray", lw=1.2, label="trail (mode colours)"),
            Patch(color="black", label="obstacle (detected)"),
            Patch(color="lightgrey", label="obstacle (not yet)"),
            Line2D([], [], color="black", ls="--", lw=0.8, label=f"d_safe = {d_safe:g} m"),
            Line2D([], [], marker="*", color=TARGET_COLOUR, mec="black", ls="",
                   label="target"),
        ]
        self.fig.legend(handles=handles, loc="upper left", bbox_to_anchor=(0.72, 0.92),
                        fontsize=8, frameon=False)

    def _make_status_lines(self) -> None:
        """The status lines below the scene: the headings, then one row per robot."""
        st = self.status_ax = self.fig.add_axes([0.02, 0.02, 0.96, 0.20])
        st.set_xlim(0, 1)
        st.set_ylim(len(self.robots) + 0.2, -0.9)
        st.axis("off")
        xi_text = f"DDM evidence x (−ξ … +ξ = {self.xi:g} m: take-over)" if self.xi else \
            "DDM evidence (the human is not a DDM)"
        for x, text in ((0.0, "robot"), (0.075, "mode"), (0.13, "operator"),
                        (0.32, f"decision info (alert {self.alert:g} m)"), (0.55, xi_text)):
            st.text(x, -0.5, text, fontsize=8, weight="bold", va="center")
        self._bar = (0.55, 0.30)
        self.status = [self._status_row(r, name) for r, name in enumerate(self.robots)]

    def _status_row(self, r: int, name: str) -> dict[str, Any]:
        """Robot ``r``'s status line, with the evidence bar (−ξ … +ξ) when the human is a DDM."""
        from matplotlib.patches import Rectangle  # lazy: see _make_figure

        st = self.status_ax
        row = {"name": st.text(0.0, r + 0.2, name, fontsize=8, va="center"),
               "mode": st.text(0.075, r + 0.2, "", fontsize=8, va="center", weight="bold"),
               "state": st.text(0.13, r + 0.2, "", fontsize=8, va="center"),
               "info": st.text(0.32, r + 0.2, "", fontsize=8, va="center")}
        if self.xi:
            bar_x, bar_w = self._bar
            st.add_patch(Rectangle((bar_x, r - 0.1), bar_w, 0.6, fc="whitesmoke",
                                   ec="gray", lw=0.5))
            st.plot([bar_x + bar_w / 2] * 2, [r - 0.1, r + 0.5], color="gray", lw=0.5)
            row["bar"] = st.add_patch(Rectangle((bar_x + bar_w / 2, r - 0.1), 0, 0.6,
                                                fc=EVIDENCE_COLOURS[0]))
            row["value"] = st.text(bar_x + bar_w + 0.01, r + 0.2, "", fontsize=8,
                                   va="center")
        return row

    def _mark_dynamic(self) -> None:
        """The artists that change per frame (animated: blitted in ``rgb_array`` mode)."""
        # in rgb_array mode these are blitted over a background drawn once (axes, ticks,
        # legend, headings: most of the text)
        self._dynamic = [self.time_text, *self.obstacle_discs, *self.safe_circles,
                         *self.trails, *self.links, *self.desired, *self.estimates,
                         *self.discs, *self.labels,
                         *(a for row in self.status for k, a in row.items() if k != "name")]
        self._background = None
        if self.mode == "rgb_array":
            for a in self._dynamic:
                a.set_animated(True)

    def draw(self, trace: Any, k: int) -> np.ndarray | None:
        """Draw row ``k`` of ``trace``; the ``[H, W, 3]`` uint8 frame in ``rgb_array`` mode."""
        names = self.names
        pos, est, des = trace["position"], trace["estimated_position"], trace["desired_position"]
        mode = trace["mode"]
        self.time_text.set_text(f"t = {trace['t'][k]:.2f} s   (step {k})")
        known = ~np.isnan(trace["obstacle_distance"][k]).all(axis=0)  # [O]: seen by a robot
        for j, (disc, circle) in enumerate(zip(self.obstacle_discs, self.safe_circles)):
            colour = "black" if known[j] else "lightgrey"
            disc.set_color(colour)
            circle.set_edgecolor(colour)
        colours = [[_row_colour(names, m) for m in mode[1:k + 1, r]]
                   for r in range(len(self.robots))]
        for r in range(len(self.robots)):  # (R robots: a handful of artists each)
            p = pos[:k + 1, r]
            self.trails[r].set_segments(np.stack([p[:-1], p[1:]], axis=1))
            self.trails[r].set_color(colours[r])
            self.discs[r].set_center(tuple(pos[k, r]))
            self.discs[r].set_facecolor(_row_colour(names, mode[k, r]))
            self.labels[r].xy = tuple(pos[k, r])
            self.desired[r].set_data([des[k, r, 0]], [des[k, r, 1]])
            self.links[r].set_data([pos[k, r, 0], des[k, r, 0]], [pos[k, r, 1], des[k, r, 1]])
            if self.noisy:
                self.estimates[r].set_data([est[k, r, 0]], [est[k, r, 1]])
            row = self.status[r]
            m = mode[k, r]
            row["mode"].set_text(names[m] if m >= 0 else "–")
            row["mode"].set_color(_row_colour(names, m))
            state = self.states[trace["operator_state"][k, r]]
            flags = [f for f, on in (("distress", trace["in_distress"][k, r]),
                                     ("collided", trace["collided"][k, r])) if on]
            row["state"].set_text(state + (f" ({', '.join(flags)})" if flags else ""))
            e = trace["decision_information"][k, r]
            row["info"].set_text(f"{e:5.2f} m" + ("  ≥ alert" if e >= self.alert else ""))
            if self.xi:
                x = trace["ddm_evidence"][k, r]
                bar_x, bar_w = self._bar
                half = bar_w / 2
                frac = 0.0 if np.isnan(x) else float(np.clip(x / self.xi, -1, 1))
                row["bar"].set_x(bar_x + half + min(frac, 0) * half)
                row["bar"].set_width(abs(frac) * half)
                row["bar"].set_facecolor(EVIDENCE_COLOURS[0 if frac >= 0 else 1])
                row["value"].set_text("–" if np.isnan(x) else f"{x:+.2f}")
        if self.mode == "rgb_array":
            canvas = self.fig.canvas
            if self._background is None:
                canvas.draw()  # everything but the dynamic artists
                self._background = canvas.copy_from_bbox(self.fig.bbox)
            canvas.restore_region(self._background)
            for a in self._dynamic:
                self.fig.draw_artist(a)
            return np.asarray(canvas.buffer_rgba())[..., :3].copy()
        self.fig.canvas.draw()
        if getattr(self, "_interactive", False):  # pragma: no cover - needs a display
            import matplotlib.pyplot as plt  # lazy: pyplot (a window) only for render_mode human

            plt.pause(1e-3)
        return None

    def close(self) -> None:
        if self.mode != "rgb_array":
            import matplotlib.pyplot as plt  # lazy: pyplot (a window) only for render_mode human

            plt.close(self.fig)
