"""How every picture of a run looks, in one place: its colours and how a figure is saved.

Every picture reads this module: the paper's figures (:mod:`hmrcs_marl.eval.figures`), the
env's frames and videos (:mod:`hmrcs_marl.envs.rendering`), the operator console's page (the
server sends it :func:`page_mode_colours`), the sweep and bench plots and the scenario
pictures. It is in the core, so that every layer may read it (docs/design.md: core ←
human_models ← envs ← agents ← eval ← cli).

The colours (matplotlib colour names; :func:`matplotlib.colors.to_hex` gives a page's
``#rrggbb``):

=======================  ==================  ===============================================
name                     colours             what it marks
=======================  ==================  ===============================================
:data:`MODE_COLOURS`     MT blue, OT orange, a robot's task mode: the video's robot discs and
                         WT red, HT purple,  trail stretches, the console's discs, chips and
                         KT green            legend, the figures' HT / KT segments, shading
                                             and snapshot discs
:data:`NO_MODE_COLOUR`   grey                a robot without a mode (row 0, before its first
                                             step) or in a mode not listed
:data:`ROBOT_COLOURS`    cyan, brown, pink,  robot ``i`` in the figures (paths, curves,
                         olive, navy, gold,  trails, start and target); never a mode's colour
                         teal, magenta       nor the no-mode grey, so a robot's curve is
                                             never read as a mode
:data:`EVENT_STYLE`      the mode each event the take-over (HT's purple), reload (KT's
                         starts, black for a green), hand-back (MT's blue) and failed reload
                         failed reload       (black) lines and markers on the time plots
:data:`LEVEL_COLOUR`     orange              the levels a curve is judged by: the alert
                                             level, the DDM's ±ξ, d_safe (told apart by line
                                             style); drawn only on plots without modes
:data:`EVIDENCE_COLOURS` take-over's purple, the video's DDM evidence bar: toward take-over
                         hand-back's blue    (x > 0) and toward "robot fine" (x < 0)
:data:`TARGET_COLOUR`    gold                the targets in the video and the console (the
                                             figures draw each in its robot's colour)
:data:`SERIES_COLOURS`   matplotlib's tab10  one per compared thing (human model,
                                             supervisor, algorithm) in the sweep and bench
                                             plots, which show no modes or robots
=======================  ==================  ===============================================

:func:`save_figure` is the one way a figure becomes a file (or bytes in a buffer): at
:data:`FIGURE_DPI`, with no date or version in the metadata (the same figure gives the same
bytes), written atomically (:func:`hmrcs_marl.fileio.atomic_write`).
"""

from __future__ import annotations

import io
from pathlib import Path
from typing import Any, BinaryIO

from hmrcs_marl.fileio import atomic_write, check_output

__all__ = ["MODE_COLOURS", "NO_MODE_COLOUR", "ROBOT_COLOURS", "EVENT_STYLE", "LEVEL_COLOUR",
           "EVIDENCE_COLOURS", "TARGET_COLOUR", "SERIES_COLOURS", "FIGURE_DPI", "mode_colour",
           "robot_colour", "series_colour", "page_mode_colours", "figure_bytes", "save_figure"]

#: Each mode's colour (a mode not listed is :data:`NO_MODE_COLOUR`).
MODE_COLOURS = {"MT": "tab:blue", "OT": "tab:orange", "WT": "tab:red", "HT": "tab:purple",
                "KT": "tab:green"}
#: A robot without a mode (before its first step) or in a mode not in :data:`MODE_COLOURS`.
NO_MODE_COLOUR = "tab:gray"
#: Robot ``i``'s colour is ``ROBOT_COLOURS[i % 8]``; none is a mode's or the no-mode grey.
ROBOT_COLOURS = ("tab:cyan", "tab:brown", "tab:pink", "tab:olive", "navy", "gold", "teal",
                 "magenta")
#: Each event kind on the time plots: (colour, marker, legend text). The colour is that of the
#: mode the event starts (a failed reload starts none: black); none is a robot's or a level's.
EVENT_STYLE = {"take_over": (MODE_COLOURS["HT"], "v", "take-over (HT)"),
               "reload": (MODE_COLOURS["KT"], "D", "reload (KT)"),
               "failed_reload": ("black", "X", "failed reload"),
               "hand_back": (MODE_COLOURS["MT"], "^", "hand-back")}
#: The levels the curves are judged by: the alert level, the DDM's ±ξ, d_safe.
LEVEL_COLOUR = "tab:orange"
#: The DDM evidence bar's colour: ``(x > 0, toward take-over; x < 0, toward "robot fine")``.
EVIDENCE_COLOURS = (EVENT_STYLE["take_over"][0], EVENT_STYLE["hand_back"][0])
#: The robots' targets where robots are coloured by mode (the video, the console).
TARGET_COLOUR = "gold"
#: The sweep and bench plots' series (matplotlib's tab10, in its order): series ``i`` is
#: ``SERIES_COLOURS[i % 10]``.
SERIES_COLOURS = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown",
                  "tab:pink", "tab:gray", "tab:olive", "tab:cyan")
#: Dots per inch of every saved figure.
FIGURE_DPI = 110


def mode_colour(name: str | None) -> str:
    """The colour of the mode called ``name`` (None or ``""``: no mode yet)."""
    return MODE_COLOURS.get(name, NO_MODE_COLOUR) if name else NO_MODE_COLOUR


def robot_colour(i: int) -> str:
    """Robot ``i``'s colour in the figures (the list repeats past eight robots)."""
    return ROBOT_COLOURS[i % len(ROBOT_COLOURS)]


def series_colour(i: int) -> str:
    """Series ``i``'s colour in a sweep or bench plot (the list repeats past ten)."""
    return SERIES_COLOURS[i % len(SERIES_COLOURS)]


def page_colour(colour: str) -> str:
    """A matplotlib colour as ``#rrggbb``, for a web page."""
    # lazy: matplotlib stays off the hmrcs start-up (the CLI imports this module)
    from matplotlib.colors import to_hex

    return to_hex(colour)


def page_mode_colours(mode_names: list[str]) -> dict[str, str]:
    """``{mode: "#rrggbb"}`` for a web page, with ``""`` for a robot without a mode."""
    # lazy: matplotlib stays off the hmrcs start-up (the CLI imports this module)
    from matplotlib.colors import to_hex

    return {n: to_hex(mode_colour(n)) for n in mode_names} | {"": to_hex(mode_colour(None))}


def figure_bytes(fig: Any, fmt: str = "png", *, tight: bool = False) -> bytes:
    """``fig`` encoded as ``png`` or ``svg`` at :data:`FIGURE_DPI`: the same bytes for the same
    figure (no date or software version in the metadata, SVG ids from a fixed salt).
    ``tight`` crops the figure to what it draws (``bbox_inches="tight"``)."""
    import matplotlib  # lazy: matplotlib stays off the hmrcs start-up (the CLI imports this module)

    buf = io.BytesIO()
    metadata = {"Date": None, "Creator": None} if fmt == "svg" else {"Software": None}
    with matplotlib.rc_context({"svg.hashsalt": "hmrcs-marl"}):
        fig.savefig(buf, format=fmt, dpi=FIGURE_DPI, metadata=metadata,
                    bbox_inches="tight" if tight else None)
    return buf.getvalue()


def save_figure(fig: Any, target: str | Path | BinaryIO, *, fmt: str | None = None,
                force: bool = False, protect: tuple[str | Path, ...] = (), tight: bool = False,
                what: str = "figure", checked: bool = False) -> Path | None:
    """Write ``fig`` (:func:`figure_bytes`) to a file, atomically, or into a binary buffer.

    Args:
        target: a path (its suffix picks png or svg unless ``fmt``) or a writable buffer
            (png unless ``fmt``).
        force: :func:`~hmrcs_marl.fileio.check_output`'s, for a path.
        protect: likewise.
        what: likewise.
        tight: crop to what the figure draws.
        checked: the caller has already checked the path (every output before the first
            figure is drawn): write without checking it again.

    Returns:
        The path written, or None for a buffer.

    Raises:
        OutputError: the path must not be written (it exists and ``force`` is not given, …).
    """
    if not isinstance(target, (str, Path)):
        target.write(figure_bytes(fig, fmt or "png", tight=tight))
        return None
    path = Path(target)
    if not checked:
        check_output(path, force=force, protect=protect, what=what)
    atomic_write(path, figure_bytes(fig, fmt or path.suffix.lstrip(".") or "png", tight=tight))
    return path
