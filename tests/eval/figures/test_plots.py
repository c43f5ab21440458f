"""The paper's figures from traces (``hmrcs plot``): each figure is drawn from the trace's own
numbers (read back from the matplotlib artists), every figure command writes its files, and bad
input is refused before any file is written.

The traces are real: short paper_sim episodes (30 s, long enough for robot_1's first
take-over) traced by the runner and read back with ``load_trace``, not arrays made up for the
test.
"""

import tempfile
from pathlib import Path

import numpy as np
import pytest
from helpers import ROOT
from helpers.cli import run

from hmrcs_marl import style
from hmrcs_marl.envs.trace import load_trace, save_trace
from hmrcs_marl.eval.figures import paper as plots
from hmrcs_marl.eval.figures.loss import lstm_loss_figure, read_td_loss, td_loss_figure
from hmrcs_marl.eval.runner import run_episode

STEPS = 600  # 30 s at 20 Hz: robot_1's first take-over is at about 22 s


def record(supervisor="fsa", human="ddm", seed=0, steps=STEPS, **overrides):
    """One real paper_sim episode, traced by the runner (``run_episode(record_trace=...)``)
    and read back from its file."""
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "trace.npz"
        run_episode("paper_sim", supervisor, human, seed, record_trace=path, max_cycles=steps,
                    **overrides)
        return load_trace(path)


@pytest.fixture(scope="module")
def fsa():
    return record("fsa")


@pytest.fixture(scope="module")
def scripted():
    return record("fsa", human="scripted")


def lines(fig, prefix):
    """``{suffix: Line2D}`` of the figure's lines whose gid starts with ``prefix:``."""
    out = {}
    for ax in fig.axes:
        for line in ax.get_lines():
            gid = line.get_gid() or ""
            if gid.startswith(prefix + ":"):
                out.setdefault(gid.split(":", 1)[1], []).append(line)
    return out


def test_the_short_episode_holds_a_take_over(fsa):
    # the figures below are tested on an episode with something to mark
    assert [e["robot"] for e in fsa.events_of("take_over")] == ["robot_1"]
    assert np.isfinite(fsa["ddm_evidence"][1:]).all()


def test_titles_name_scenario_supervisor_human_and_seed(fsa):
    label = plots.trace_label(fsa)
    assert label == "paper_sim, FSA + ddm, seed 0"
    other = fsa.with_header(supervisor="rlts:/x/best.pt", human="kb+ddm", seed=3)
    assert plots.trace_label(other) == "paper_sim, RLTS (best.pt) + ddm + KB, seed 3"
    fig = plots.trajectories(fsa)
    assert label in fig.axes[0].get_title()


def test_trajectories_draw_the_traced_paths_and_the_ht_segment(fsa):
    fig = plots.trajectories(fsa)
    paths, desired = lines(fig, "path"), lines(fig, "desired")
    for i, robot in enumerate(fsa.robots):
        np.testing.assert_array_equal(paths[robot][0].get_xydata(), fsa["position"][:, i])
        np.testing.assert_array_equal(desired[robot][0].get_xydata(),
                                      fsa["desired_position"][:, i])
    # the HT segment: exactly the path points of the steps driven in HT (and the point before)
    ht = fsa.mode_names.index("HT")
    seg = lines(fig, "HT")["robot_1"][0].get_xydata()
    on = np.isfinite(seg).all(axis=1)
    steps = np.flatnonzero(fsa["mode"][:, 1] == ht)
    assert set(np.flatnonzero(on)) == set(steps) | set(steps - 1)
    np.testing.assert_array_equal(seg[on], fsa["position"][on, 1])
    assert "robot_0" not in lines(fig, "HT")  # no take-over for the others
    assert not lines(fig, "estimated")  # exact positions: no estimate drawn
    legend = [t.get_text() for t in fig.axes[0].get_legend().get_texts()]
    assert {"robot_0", "desired path", "HT segment", "obstacle"} <= set(legend)
    assert fig.axes[0].get_xlabel() == "x (m)"


def test_the_estimate_and_the_true_error_are_drawn_under_sensing_noise():
    noisy = record("fsa", steps=100, uwb={"enabled": True})
    fig = plots.trajectories(noisy)
    est = lines(fig, "estimated")
    for i, robot in enumerate(noisy.robots):
        np.testing.assert_array_equal(est[robot][0].get_xydata(),
                                      noisy["estimated_position"][:, i])
    # the error figure: the decision information (estimated) and the true error beside it
    fig = plots.tracking_error(noisy)
    for i, robot in enumerate(noisy.robots):
        np.testing.assert_array_equal(lines(fig, "tracking")[robot][0].get_ydata(),
                                      noisy["tracking_error"][:, i])


def test_tracking_error_draws_decision_information_evidence_and_the_events(fsa):
    fig = plots.tracking_error(fsa)
    decision, evidence = lines(fig, "decision"), lines(fig, "evidence")
    for i, robot in enumerate(fsa.robots):
        np.testing.assert_array_equal(decision[robot][0].get_ydata(),
                                      fsa["decision_information"][:, i])
        np.testing.assert_array_equal(evidence[robot][0].get_xdata(), fsa.t)
        np.testing.assert_array_equal(evidence[robot][0].get_ydata(),
                                      fsa["ddm_evidence"][:, i])
    top, bottom = fig.axes[0], fig.axes[1]
    horizontal = {ln.get_label(): ln.get_ydata()[0] for ln in top.get_lines()
                  if len(set(ln.get_xdata())) == 1 or len(set(ln.get_ydata())) == 1}
    assert horizontal[f"alert level {fsa.header['alert_level']:g} m"] == fsa.header["alert_level"]
    take_over = fsa.events_of("take_over")[0]["t"]
    vertical = [ln for ln in top.get_lines() if ln.get_label() == "take-over (HT)"]
    assert vertical and vertical[0].get_xdata()[0] == take_over
    xi = fsa.header["ddm_threshold"]
    assert any(ln.get_ydata()[0] == xi and "threshold" in ln.get_label()
               for ln in bottom.get_lines())
    assert top.get_ylabel() == "decision information (m)"
    assert bottom.get_xlabel() == "time (s)"


def test_tracking_error_without_a_ddm_has_no_evidence_panel():
    scripted = record("fsa", human="scripted", steps=100)
    fig = plots.tracking_error(scripted)
    assert len(fig.axes) == 1 and not lines(fig, "evidence")


def test_obstacle_distance_is_the_nearest_detected_one(fsa):
    fig = plots.obstacle_distance(fsa)
    d = fsa["obstacle_distance"]  # [T, R, O], NaN where not detected
    for i, robot in enumerate(fsa.robots):
        y = lines(fig, "distance")[robot][0].get_ydata()
        seen = np.isfinite(d[:, i]).any(axis=1)
        assert np.isnan(y[~seen]).all()
        np.testing.assert_array_equal(y[seen], np.nanmin(d[seen, i], axis=1))
    assert any(ln.get_ydata()[0] == fsa.header["d_safe"] for ln in fig.axes[0].get_lines())


def test_modes_one_panel_per_robot_with_the_traced_modes(fsa):
    fig = plots.modes(fsa)
    assert len(fig.axes) == len(fsa.robots)
    for i, robot in enumerate(fsa.robots):
        line = lines(fig, "mode")[robot][0]
        np.testing.assert_array_equal(line.get_xdata(), fsa.t[1:])
        np.testing.assert_array_equal(line.get_ydata(), fsa["mode"][1:, i])
        ticks = [t.get_text() for t in fig.axes[i].get_yticklabels()]
        assert ticks == fsa.mode_names


def test_potential_field_is_eq_10_of_the_trace_scene(fsa):
    from hmrcs_marl.world import potential_field

    fig = plots.potential_field(fsa, resolution=50)
    image = next(im for ax in fig.axes for im in ax.get_images() if im.get_gid() == "potential")
    x0, x1, y0, y1 = image.get_extent()
    pot = fsa.header["scenario_config"]["potential"]
    # an independent point of the grid: the field there is eq 10 of the obstacles' distances
    xs, ys = np.linspace(x0, x1, 50), np.linspace(y0, y1, 50)
    row, col = 17, 23
    d = np.linalg.norm(fsa.obstacles - [xs[col], ys[row]], axis=1)
    want = potential_field(d[None], pot["gain"], pot["influence_radius"])[0]
    got = image.get_array()
    assert (got.filled(0.0)[row, col] == pytest.approx(want))
    assert got.mask.any() and not got.mask.all()  # zero beyond d_o, positive near obstacles
    # it peaks next to an obstacle
    peak = np.unravel_index(np.argmax(got.filled(0.0)), got.shape)
    assert np.linalg.norm(fsa.obstacles - [xs[peak[1]], ys[peak[0]]], axis=1).min() < 0.5


def test_snapshots_draw_the_trails_up_to_each_time(fsa):
    fig = plots.snapshots(fsa, [0, 10, 25])
    assert [ax.get_title() for ax in fig.axes[:3]] == ["(a) t = 0 s", "(b) t = 10 s",
                                                        "(c) t = 25 s"]
    trails = lines(fig, "trail")["robot_1"]
    for line, when in zip(trails, (0, 10, 25)):
        k = int(round(when / fsa.dt))
        np.testing.assert_array_equal(line.get_xydata(), fsa["position"][: k + 1, 1])
    # robot_1 is driven by the human at 25 s: its marker has the HT colour, its label says so
    from matplotlib.colors import to_rgba

    marker = lines(fig, "robot")["robot_1"][2]
    assert to_rgba(marker.get_color()) == to_rgba(style.MODE_COLOURS["HT"])
    texts = [t.get_text() for t in fig.axes[2].texts]
    assert any(t.startswith("r1: HT, human") for t in texts)
    with pytest.raises(ValueError, match="outside the episode"):
        plots.snapshots(fsa, [0, 99])


def test_two_traces_side_by_side(fsa, scripted):
    # (FSA + DDM beside RLTS + DDM + KB is drawn by the reproduction report's test)
    fig = plots.trajectories(fsa, scripted)
    assert len(fig.axes) == 2
    assert "FSA + scripted" in fig.axes[1].get_title()
    assert "FSA + ddm" in fig.axes[0].get_title()
    both = lines(fig, "path")["robot_0"]
    np.testing.assert_array_equal(both[1].get_xydata(), scripted["position"][:, 0])
    assert len(plots.modes(fsa, scripted).axes) == 2 * len(fsa.robots)
    # one trace with a DDM, one without: the evidence row is there, empty for the second
    fig = plots.tracking_error(fsa, scripted)
    assert len(fig.axes) == 4 and "no DDM evidence" in fig.axes[3].texts[0].get_text()
    with pytest.raises(ValueError, match="one trace or two"):
        plots.modes(fsa, scripted, fsa)


def test_the_same_trace_gives_the_same_files(fsa):
    for fmt in ("png", "svg"):
        a = style.figure_bytes(plots.modes(fsa), fmt)
        assert a == style.figure_bytes(plots.modes(fsa), fmt), fmt


def test_loss_figures_draw_their_numbers(tmp_path):
    runs = {3: [(0, 1.0, 1e-3), (1, 0.5, 1e-3), (2, 0.25, 1e-3)]}
    fig = lstm_loss_figure(runs, "kb.sqlite")
    (line,) = fig.axes[0].get_lines()
    assert list(line.get_ydata()) == [1.0, 0.5, 0.25] and fig.axes[0].get_yscale() == "log"
    csv = tmp_path / "td_loss.csv"
    csv.write_text("grad_step,td_loss\n1,4.0\n2,2.0\n3,1.0\n")
    fig = td_loss_figure(read_td_loss(csv), "run")
    td = next(ln for ln in fig.axes[0].get_lines() if ln.get_gid() == "td")
    assert list(td.get_ydata()) == [4.0, 2.0, 1.0]
    csv.write_text("grad_step,td_loss\n1,x\n")
    with pytest.raises(ValueError, match=r"td_loss.csv:2: td_loss"):
        read_td_loss(csv)
    with pytest.raises(ValueError, match="no LSTM training"):
        lstm_loss_figure({}, "empty.sqlite")


def test_figures_list_names_every_paper_figure():
    numbers = sorted(p for spec in plots.FIGURES for p in spec.paper)
    assert numbers == [2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 16]
    assert plots.figure_for(9).key == "obstacle_distance"
    with pytest.raises(ValueError, match="no figure 13"):
        plots.figure_for(13)


# ---------------------------------------------------------------------------- hmrcs plot
@pytest.fixture(scope="module")
def trace_files(fsa, scripted, tmp_path_factory):
    d = tmp_path_factory.mktemp("traces")
    return save_trace(d / "fsa.npz", fsa), save_trace(d / "scripted.npz", scripted)


def test_plot_all_writes_every_trace_figure(trace_files, tmp_path):
    code, text, err = run("plot", trace_files[0], "--out", tmp_path, "--snapshots", "0,10,25")
    assert code == 0, err
    want = [f"{s.stem}.png" for s in plots.FIGURES if s.source == "trace"]
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(want)
    for name in want:
        data = (tmp_path / name).read_bytes()
        assert data.startswith(b"\x89PNG") and len(data) > 5000
    assert text.split() == [str(tmp_path / n) for n in want]


def test_plot_two_traces_chosen_figures_svg_and_td_loss(trace_files, tmp_path):
    csv = tmp_path / "td_loss.csv"
    csv.write_text("grad_step,td_loss\n1,4.0\n2,2.0\n")
    out = tmp_path / "figs"
    code, _, err = run("plot", *trace_files, "--out", out, "--figures", "4,16,12", "--svg",
                       "--td-loss", csv, "--snapshots", "0,25")
    assert code == 0, err
    assert sorted(p.name for p in out.iterdir()) == sorted(
        f"{stem}{sfx}" for stem in ("fig3-4_trajectories", "fig12_td_loss",
                                    "fig16_snapshots", "fig16_snapshots_2")
        for sfx in (".png", ".svg"))
    assert (out / "fig3-4_trajectories.svg").read_text().lstrip().startswith("<?xml")


def test_plot_refuses_bad_input_before_writing(trace_files, tmp_path):
    out = tmp_path / "figs"
    for argv, message in (
            (("--figures", "13"), "no figure 13"),
            (("--figures", "two"), "expected 'all' or numbers"),
            (("--figures", "11"), "needs --kb"),
            (("--figures", "12"), "needs --td-loss"),
            (("--figures", "16", "--snapshots", "0,400"), "400 s is outside the episode")):
        code, text, err = run("plot", trace_files[0], "--out", out, *argv)
        assert code == 2 and text == "", argv
        assert message in err and err.startswith("hmrcs plot: error:"), err
        assert len(err.strip().splitlines()) == 1
        assert not out.exists()
    code, _, err = run("plot", *trace_files, trace_files[0], "--out", out)
    assert code == 2 and "one trace or two" in err and not out.exists()
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a zip")
    code, _, err = run("plot", bad, "--out", out)
    assert code == 2 and str(bad) in err


def test_plot_never_overwrites_without_force(trace_files, tmp_path):
    assert run("plot", trace_files[0], "--out", tmp_path, "--figures", "8")[0] == 0
    png = tmp_path / "fig8-10_modes.png"
    before = png.read_bytes()
    code, _, err = run("plot", trace_files[0], "--out", tmp_path, "--figures", "2,8")
    assert code == 2 and "--force" in err
    assert not (tmp_path / "fig2_potential_field.png").exists()  # checked before any drawing
    assert png.read_bytes() == before
    assert run("plot", trace_files[0], "--out", tmp_path, "--figures", "8", "--force")[0] == 0


def test_docs_list_every_figure_file():
    doc = (ROOT / "docs" / "figures.md").read_text()
    for spec in plots.FIGURES:
        assert f"`{spec.stem}.png`" in doc, spec.stem
        assert spec.numbers.replace("/", ", ") in doc, spec.numbers


# ---------------------------------------------------------------------- legibility
def _rgba(colour):
    from matplotlib.colors import to_rgba

    return to_rgba(colour)


def test_event_colours_are_their_own_not_a_robot_s_or_a_threshold_s(fsa):
    """Figs. 5/6: each event kind has its own colour and marker, none a robot's curve colour
    and none the alert / ±ξ lines' colour (the old hand-back was robot_0's green and −ξ's, the
    take-over the alert's red)."""
    colours = [_rgba(c) for c, _, _ in style.EVENT_STYLE.values()]
    markers = [m for _, m, _ in style.EVENT_STYLE.values()]
    assert len(set(colours)) == len(colours) and len(set(markers)) == len(markers)
    fig = plots.tracking_error(fsa)
    top, bottom = fig.axes[0], fig.axes[1]
    robots = {_rgba(ln.get_color()) for ax in (top, bottom) for ln in ax.get_lines()
              if (ln.get_gid() or "").split(":")[0] in ("decision", "evidence")}
    levels = {_rgba(ln.get_color()) for ax in (top, bottom) for ln in ax.get_lines()
              if "alert" in ln.get_label() or "ξ" in ln.get_label()}
    events = {_rgba(ln.get_color()) for ax in (top, bottom) for ln in ax.get_lines()
              if (ln.get_gid() or "").startswith("event")}
    assert robots and levels and events  # (the take-over of this episode is drawn)
    assert not events & robots and not events & levels and not levels & robots
    # the robot's name by the event is readable (not 6 pt)
    names = [t for t in top.texts if t.get_text() == "r1"]
    assert names and all(t.get_fontsize() >= 8 for t in names)
    legend = [t.get_text() for t in top.get_legend().get_texts()]
    assert "take-over (HT)" in legend


def test_the_start_and_target_legend_is_not_one_robot_s_colour(fsa):
    for fig in (plots.trajectories(fsa), plots.potential_field(fsa, resolution=40)):
        ax = fig.axes[0]
        handles, labels = ax.get_legend_handles_labels()
        for text in ("start", "target"):
            (handle,) = [h for h, lab in zip(handles, labels) if lab.startswith(text)]
            assert _rgba(handle.get_markerfacecolor()) == _rgba("white"), text
        # the points themselves are each robot's colour
        starts = [ln for ln in ax.get_lines() if (ln.get_gid() or "").startswith("starts:")]
        assert [_rgba(ln.get_color()) for ln in starts] == [
            _rgba(style.ROBOT_COLOURS[i]) for i in range(len(fsa.robots))]


def test_fig_2_draws_each_obstacle_s_influence_circle_visibly_above_the_field(fsa):
    fig = plots.potential_field(fsa, resolution=40)
    ax = fig.axes[0]
    image = next(im for im in ax.get_images() if im.get_gid() == "potential")
    circles = [p for p in ax.patches if p.get_gid() == "influence"]
    d_o = fsa.header["scenario_config"]["potential"]["influence_radius"]
    assert len(circles) == len(fsa.obstacles)
    for c in circles:
        assert c.get_radius() == d_o and c.get_zorder() > image.get_zorder()
        assert c.get_linewidth() >= 1.5 and not c.get_fill()
        # black: the field's colour map (viridis) never reaches it, nor does the white beyond
        assert _rgba(c.get_edgecolor()) == _rgba("black")


def test_mode_panels_are_lettered_as_the_paper_s(fsa):
    fig = plots.modes(fsa)
    titles = [ax.get_title().splitlines()[-1] for ax in fig.axes]
    assert titles == [f"({'abc'[i]}) {robot}" for i, robot in enumerate(fsa.robots)]
    assert fig.axes[0].get_title().splitlines()[0] == plots.trace_label(fsa)


def test_snapshot_labels_stay_inside_their_panels():
    """Fig. 16 over a whole episode: at its end the robots are at the right edge of the scene
    (the old labels, always right of the robot, ran past the axes in (d)-(f)); each label is
    drawn toward the middle of its panel, inside the axes."""
    fsa = record("fsa", human="scripted", steps=2000)
    times = plots.default_snapshot_times(fsa)
    fig = plots.snapshots(fsa, times)
    renderer = fig.canvas.get_renderer()
    fig.draw(renderer)
    for ax in fig.axes[:len(times)]:
        box = ax.get_window_extent(renderer)
        labels = [t for t in ax.texts if (t.get_gid() or "").startswith("label:")]
        assert len(labels) == len(fsa.robots)
        for t in labels:
            ext = t.get_window_extent(renderer)
            assert box.x0 <= ext.x0 and ext.x1 <= box.x1, (ax.get_title(), t.get_text())
            assert box.y0 <= ext.y0 and ext.y1 <= box.y1, (ax.get_title(), t.get_text())


def test_fig_11_names_the_knowledge_base_s_own_run(tmp_path):
    """The top-level lstm_loss_*.png and the report draw the same training with the same run
    number (the old top-level figure said "run 0" for the report's "run 1")."""
    from hmrcs_marl.eval.figures.loss import save_loss_curve

    rows = [(0, 1.0, 1e-3), (1, 0.5, 1e-3)]
    _, png = save_loss_curve(rows, tmp_path / "lstm_loss_fsa", "kb", run=3)
    fig = lstm_loss_figure({3: rows}, "kb")
    assert "run 3" in fig.axes[0].get_legend().get_texts()[0].get_text()
    assert png.read_bytes() == style.figure_bytes(fig)


def test_fig_12_without_its_run_s_config_says_so(tmp_path):
    from hmrcs_marl.eval.figures.loss import td_loss_title

    csv = tmp_path / "td_loss.csv"
    csv.write_text("grad_step,td_loss\n1,4.0\n")
    assert td_loss_title(csv) == f"training run {csv} (no readable train_config.json beside it)"
    (tmp_path / "train_config.json").write_text('{"scenario": "paper_sim", "human": "ddm", '
                                                '"seed": 7}')
    assert td_loss_title(csv) == "paper_sim, RLTS + ddm, seed 7"
    fig = td_loss_figure(read_td_loss(csv), td_loss_title(csv))
    assert fig.axes[0].get_title().splitlines()[0] == "paper_sim, RLTS + ddm, seed 7"


def test_fig_12_s_summary_says_what_the_curve_does():
    from hmrcs_marl.eval.figures.loss import td_loss_summary, td_loss_trend

    rising = np.concatenate([np.full(200, 6.0), np.full(200, 150.0)])
    k, first, last, peak, at = td_loss_trend(rising)
    assert (k, first, last, peak) == (2, 6.0, 150.0, 150.0) and at == 202  # steps 201-202
    text = td_loss_summary(rising)
    assert "rises from 6 to 150" in text and "does not fall and flatten" in text
    assert "falls from 150 to 6" in td_loss_summary(rising[::-1])
    assert "does not" not in td_loss_summary(rising[::-1])
