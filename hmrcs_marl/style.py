"""The colours of the modes, one table for every picture of a run: the env's frames and
videos (:mod:`hmrcs_marl.envs.rendering`) and the operator console's page
(:mod:`hmrcs_marl.human_models.web.server`). In the core, so that every layer may read it
(docs/design.md: core ← human_models ← envs).

Colours are matplotlib colour names (``"tab:blue"``, …); ``matplotlib.colors.to_hex`` gives
the page's ``#rrggbb``.
"""

from __future__ import annotations

__all__ = ["MODE_COLOURS", "NO_MODE_COLOUR", "mode_colour"]

#: Each mode's colour (a mode not listed is :data:`NO_MODE_COLOUR`).
MODE_COLOURS = {"MT": "tab:blue", "OT": "tab:orange", "WT": "tab:red", "HT": "tab:purple",
                "KT": "tab:green"}
#: A robot without a mode (before its first step) or in a mode not in :data:`MODE_COLOURS`.
NO_MODE_COLOUR = "tab:gray"


def mode_colour(name: str | None) -> str:
    """The colour of the mode called ``name`` (None or ``""``: no mode yet)."""
    return MODE_COLOURS.get(name, NO_MODE_COLOUR) if name else NO_MODE_COLOUR
