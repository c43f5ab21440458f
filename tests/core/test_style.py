"""hmrcs_marl.style is the one source of every picture's colours and of how a figure is saved:
mode and robot colours never coincide, and the paper's figures, the video frames and the
console page draw style's values (read back from what they drew, not from their code)."""

import io
import re
import tempfile
from pathlib import Path

import numpy as np
import pytest
from helpers import ROOT
from matplotlib.colors import to_hex, to_rgba

from hmrcs_marl import style
from hmrcs_marl.config import load_scenario
from hmrcs_marl.envs.rendering import Renderer
from hmrcs_marl.envs.trace import load_trace
from hmrcs_marl.eval.figures import paper
from hmrcs_marl.eval.runner import run_episode
from hmrcs_marl.fileio import OutputError
from hmrcs_marl.human_models.web.operator import scene_of
from hmrcs_marl.human_models.web.protocol import mode_colours

CONSOLE_JS = ROOT / "human_models/web/console/console.js"


@pytest.fixture(scope="module")
def trace():
    """paper_sim, FSA + DDM, 30 s: robot_1 is taken over at about 22 s."""
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "trace.npz"
        run_episode("paper_sim", "fsa", "ddm", 0, record_trace=path, max_cycles=600)
        return load_trace(path)


def hexes(colours):
    return {to_hex(c) for c in colours}


def test_no_robot_colour_is_a_mode_colour_nor_the_no_mode_grey():
    modes = hexes([*style.MODE_COLOURS.values(), style.NO_MODE_COLOUR])
    robots = hexes(style.ROBOT_COLOURS)
    assert len(modes) == len(style.MODE_COLOURS) + 1  # (each mode its own, grey apart)
    assert len(robots) == len(style.ROBOT_COLOURS)
    assert not modes & robots, modes & robots


def test_events_are_the_colour_of_the_mode_they_start_never_a_robot_s_or_a_level_s():
    events = {kind: to_hex(c) for kind, (c, _, _) in style.EVENT_STYLE.items()}
    assert events["take_over"] == to_hex(style.MODE_COLOURS["HT"])
    assert events["reload"] == to_hex(style.MODE_COLOURS["KT"])
    assert events["hand_back"] == to_hex(style.MODE_COLOURS["MT"])
    assert len(set(events.values())) == len(events)
    assert not set(events.values()) & hexes([*style.ROBOT_COLOURS, style.LEVEL_COLOUR])
    # the video's DDM evidence bar: toward take-over, toward "robot fine" (hand-back)
    assert [to_hex(c) for c in style.EVIDENCE_COLOURS] == [events["take_over"],
                                                           events["hand_back"]]


def test_the_paper_s_figures_draw_style_s_colours(trace):
    robots = list(trace.header["robots"])
    fig = paper.trajectories(trace)
    for line in fig.axes[0].get_lines():
        kind, _, robot = (line.get_gid() or "").partition(":")
        if kind in ("path", "desired"):
            assert to_hex(line.get_color()) == to_hex(style.robot_colour(robots.index(robot)))
        elif kind in style.MODE_COLOURS:  # the HT / KT segments
            assert to_hex(line.get_color()) == to_hex(style.MODE_COLOURS[kind])
    legend = {t.get_text(): h for t, h in zip(fig.axes[0].get_legend().get_texts(),
                                               fig.axes[0].get_legend().legend_handles)}
    assert to_hex(legend["HT segment"].get_color()) == to_hex(style.MODE_COLOURS["HT"])

    fig = paper.tracking_error(trace)
    seen = set()
    for line in fig.axes[0].get_lines():
        kind, _, name = (line.get_gid() or "").partition(":")
        if kind == "event":
            seen.add(name)
            assert to_hex(line.get_color()) == to_hex(style.EVENT_STYLE[name][0])
        elif kind == "decision":
            assert to_hex(line.get_color()) == to_hex(style.robot_colour(robots.index(name)))
    assert "take_over" in seen
    assert to_hex(style.LEVEL_COLOUR) in {to_hex(line.get_color())
                                          for line in fig.axes[0].get_lines()}

    fig = paper.snapshots(trace, [0.0, 25.0])
    names = list(trace.header["mode_names"])
    for n, k in enumerate(paper.snapshot_rows(trace, [0.0, 25.0])):
        for line in fig.axes[n].get_lines():
            kind, _, robot = (line.get_gid() or "").partition(":")
            if kind == "robot":
                m = trace["mode"][k, robots.index(robot)]
                assert to_hex(line.get_markerfacecolor()) == to_hex(
                    style.mode_colour(names[m] if m >= 0 else None))
                assert to_hex(line.get_markeredgecolor()) == to_hex(
                    style.robot_colour(robots.index(robot)))
    for text, patch in zip(fig.legends[0].get_texts(), fig.legends[0].legend_handles):
        label = text.get_text()
        want = (style.MODE_COLOURS[label.split()[-1]] if label.startswith("robot in ") else
                style.NO_MODE_COLOUR if "without a mode" in label else
                style.robot_colour(int(re.search(r"\(r(\d+)\)", label)[1]))
                if "trail" in label else None)
        if want is not None:
            assert to_hex(patch.get_facecolor()) == to_hex(want), label


def test_the_video_draws_style_s_colours(trace):
    names = list(trace.header["mode_names"])
    renderer = Renderer(trace)
    k = int(np.flatnonzero((trace["mode"] == names.index("HT")).any(axis=1))[0])
    renderer.draw(trace, k)
    legend = renderer.fig.legends[0]
    colours = {t.get_text(): to_hex(h.get_facecolor())
               for t, h in zip(legend.get_texts(), legend.legend_handles)
               if t.get_text().endswith(" mode")}
    assert colours == {f"{n} mode": to_hex(style.mode_colour(n)) for n in names}
    for r, disc in enumerate(renderer.discs):
        assert to_hex(disc.get_facecolor()) == to_hex(style.mode_colour(names[trace["mode"][k, r]]))
    renderer.draw(trace, 0)  # row 0: no mode yet, the grey
    assert {to_hex(d.get_facecolor()) for d in renderer.discs} == {to_hex(style.NO_MODE_COLOUR)}
    renderer.close()


def test_the_console_gets_style_s_colours_and_its_page_names_none_itself():
    names = ["MT", "OT", "WT", "HT", "KT"]
    assert mode_colours(names) == style.page_mode_colours(names)
    assert mode_colours(names)[""] == to_hex(style.NO_MODE_COLOUR)
    scene = scene_of(load_scenario("paper_sim"))  # what the page is sent
    assert scene["colours"] == style.page_mode_colours(names)
    assert scene["target_colour"] == to_hex(style.TARGET_COLOUR)
    # the page takes a mode's colour from the server only: no literal of a mode, robot or
    # event colour in its script
    literals = {to_hex(c) for c in re.findall(r"#[0-9a-fA-F]{6}\b", CONSOLE_JS.read_text())}
    ours = hexes([*style.MODE_COLOURS.values(), style.NO_MODE_COLOUR, *style.ROBOT_COLOURS,
                  *(c for c, _, _ in style.EVENT_STYLE.values())])
    assert not literals & ours, literals & ours


def test_save_figure_writes_the_same_bytes_atomically_and_refuses_an_existing_file(tmp_path):
    def draw():
        fig = paper.new_figure(2, 2)
        fig.add_subplot(1, 1, 1).plot([0, 1], [1, 0], color=style.robot_colour(0))
        return fig

    png = style.save_figure(draw(), tmp_path / "a.png")
    assert png == tmp_path / "a.png" and png.read_bytes().startswith(b"\x89PNG")
    buf = io.BytesIO()
    assert style.save_figure(draw(), buf) is None
    assert buf.getvalue() == png.read_bytes() == style.figure_bytes(draw())
    assert b"Software" not in png.read_bytes()  # (no matplotlib version in the bytes)
    with pytest.raises(OutputError, match="exists; pass --force"):
        style.save_figure(draw(), png)
    style.save_figure(draw(), png, force=True)
    svg = style.save_figure(draw(), tmp_path / "a.svg")
    assert svg.read_bytes() == style.figure_bytes(draw(), "svg")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.png", "a.svg"]  # no temp file
    assert to_rgba(style.series_colour(10)) == to_rgba(style.SERIES_COLOURS[0])
