"""The reproduction report's writer: the HTML embeds every figure it lists (base64 PNG that
decodes to the figure's bytes), the markdown links every figure to a file beside it, tables
keep their cells, and nothing is replaced without ``force``.

The report ``hmrcs reproduce`` writes (Table 2, Figs. 2–12 and 16) is tested in
tests/cli/test_commands.py on one seed.
"""

import base64
import html.parser
import re

import pytest

from hmrcs_marl.eval.figures.paper import new_figure
from hmrcs_marl.eval.reproduce.report import (
    FIGURE_DIR,
    Report,
    ReportFigure,
    Section,
    Table,
    write_report,
)
from hmrcs_marl.eval.reproduce.table2 import TABLE2_COLUMNS, TABLE2_ROWS, spread_table, table2
from hmrcs_marl.fileio import OutputError
from hmrcs_marl.style import figure_bytes


def png(n):
    fig = new_figure(2, 1.5)
    ax = fig.add_subplot(1, 1, 1)
    ax.plot(range(n + 2))
    ax.set_title(f"figure {n}")
    return figure_bytes(fig)


def report():
    return Report("A report", ["intro <text> & more"], [
        Section("Table", ["a | pipe"], tables=[Table(("metric", "paper", "ours"),
                                                     (("switches", "28", "224"),))]),
        Section("Figures", bullets=["one", "two"],
                figures=[ReportFigure("fig_a", "first figure", png(1)),
                         ReportFigure("fig_b", "second figure", png(2))]),
    ])


class Images(html.parser.HTMLParser):
    """The ``<img src>`` s and the table cells of an HTML page (a real HTML parser)."""

    def __init__(self):
        super().__init__()
        self.images, self.cells, self._cell = [], [], None

    def handle_starttag(self, tag, attrs):
        if tag == "img":
            self.images.append(dict(attrs)["src"])
        if tag in ("td", "th"):
            self._cell = ""

    def handle_data(self, data):
        if self._cell is not None:
            self._cell += data

    def handle_endtag(self, tag):
        if tag in ("td", "th"):
            self.cells.append(self._cell)
            self._cell = None


def test_html_embeds_every_figure_and_the_markdown_links_them(tmp_path):
    r = report()
    paths = write_report(r, tmp_path)
    assert [p.name for p in paths] == ["report.html", "report.md", "fig_a.png", "fig_b.png"]
    page = Images()
    page.feed((tmp_path / "report.html").read_text())
    assert [base64.b64decode(src.split(",", 1)[1]) for src in page.images] == [
        f.png for f in r.figures()]
    assert all(src.startswith("data:image/png;base64,") for src in page.images)
    assert page.cells == ["metric", "paper", "ours", "switches", "28", "224"]
    assert "intro &lt;text&gt; &amp; more" in (tmp_path / "report.html").read_text()
    md = (tmp_path / "report.md").read_text()
    links = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", md)
    assert links == [f"{FIGURE_DIR}/fig_a.png", f"{FIGURE_DIR}/fig_b.png"]
    for link, fig in zip(links, r.figures()):
        assert (tmp_path / link).read_bytes() == fig.png
    assert "| switches | 28 | 224 |" in md and "- one\n- two" in md


def test_nothing_is_replaced_without_force(tmp_path):
    write_report(report(), tmp_path)
    before = (tmp_path / "report.html").read_bytes()
    changed = report()
    changed.title = "Another"
    with pytest.raises(OutputError, match="--force"):
        write_report(changed, tmp_path)
    assert (tmp_path / "report.html").read_bytes() == before
    write_report(changed, tmp_path, force=True)
    assert b"Another" in (tmp_path / "report.html").read_bytes()


def test_bad_content_is_refused():
    with pytest.raises(ValueError, match="table row 0: 2 cells, expected 3"):
        Table(("a", "b", "c"), (("1", "2"),))
    with pytest.raises(ValueError, match="expected PNG bytes"):
        ReportFigure("x", "caption", b"GIF89a")
    with pytest.raises(ValueError, match="figure name 'a b'"):
        ReportFigure("a b", "caption", png(0))
    twice = Report("r", sections=[Section("s", figures=[ReportFigure("f", "1", png(0)),
                                                        ReportFigure("f", "2", png(1))])])
    with pytest.raises(ValueError, match="used twice: f"):
        write_report(twice, "/nonexistent/never/written")


def _result(values):
    """An ``evaluate`` result whose episodes have these totals (one dict per seed)."""
    keys = [k for _, k in TABLE2_ROWS]
    episodes = [{"total": {k: v.get(k, 0) for k in keys}} for v in values]
    summary = {k: sum(e["total"][k] for e in episodes) / len(episodes) for k in keys}
    return {"episodes": episodes, "summary": summary}


def test_table_2_and_the_spread_come_from_the_results():
    ours = [c for c in TABLE2_COLUMNS if not c.startswith("paper")]
    results = {c: _result([{"switches": 20, "waiting_s": 1.0}, {"switches": 24,
                                                               "waiting_s": 1.0}])
               for c in ours}
    rows = dict(table2(results))
    assert rows["number of task switches"][TABLE2_COLUMNS.index("paper FSA")] == "28"
    assert rows["number of task switches"][TABLE2_COLUMNS.index("FSA+ddm")] == "22"
    spread = dict(spread_table(results))
    assert spread["number of task switches"][0] == "22.00 ± 2.00 [20–24]"
    assert spread["decision waiting time (s)"][0] == "1.00 (every seed)"


def test_table_2_shows_a_dash_in_the_paper_columns_for_rows_the_paper_does_not_have():
    """The paper's Table 2 has five rows (switch frequency and count, HT, KT, waiting): its
    columns show those, and a dash — not a 0 — for failed reloads, collisions, the unanswered
    wait and the tracking error, this package's metrics."""
    from hmrcs_marl.eval.metrics import PAPER_TABLE2

    ours = [c for c in TABLE2_COLUMNS if not c.startswith("paper")]
    rows = dict(table2({c: _result([{}]) for c in ours}))
    for label, key in TABLE2_ROWS:
        for column in ("paper FSA", "paper RLTS"):
            cell = rows[label][TABLE2_COLUMNS.index(column)]
            paper = PAPER_TABLE2[column.split()[1]]
            assert cell == ("-" if key not in paper else str(paper[key])), (label, column)
    for label in ("failed reloads", "collisions", "mean tracking error (m)"):
        assert [rows[label][TABLE2_COLUMNS.index(c)] for c in ("paper FSA", "paper RLTS")] == [
            "-", "-"], label
    # ours keep their zeros
    assert rows["collisions"][TABLE2_COLUMNS.index("RLTS+ddm")] == "0"


def test_the_rlts_bullet_says_what_its_trace_shows_at_robot_1_s_traps(tmp_path):
    """The report's word on the RLTS's orders comes from its trace: the shipped RLTS holds OT
    at robot_1's first trap until the human takes over and never asks for help (WT), while
    robot_2 does for a moment at its own obstacle (t ≈ 30 s) — not "asks for help there"."""
    from hmrcs_marl.envs.trace import load_trace
    from hmrcs_marl.eval.reproduce.table2 import differences, wt_steps
    from hmrcs_marl.eval.runner import run_episode

    path = tmp_path / "rlts.npz"
    run_episode("paper_sim", "rlts", "ddm", 0, record_trace=path, max_cycles=700)  # 35 s
    trace = load_trace(path)
    k = trace.mode_names.index("WT")
    counts = {r: int((trace["mode"][1:, i] == k).sum()) for i, r in enumerate(trace.robots)}
    assert wt_steps(trace) == counts
    assert counts["robot_1"] == 0 and counts["robot_2"] > 0  # (what this episode holds)
    assert trace.events_of("take_over", "robot_1")
    ours = [c for c in TABLE2_COLUMNS if not c.startswith("paper")]
    results = {c: _result([{"switches": 22}]) for c in ours}
    for res in results.values():
        for ep in res["episodes"]:
            ep.update(robots={"robot_1": {"interventions": 1, "reloads": 1}}, waits={})
    (bullet,) = [b for b in differences(results, trace) if b.startswith("Task switches, RLTS")]
    assert "robot_1 is never in WT" in bullet and "asks for help there" not in bullet
    assert f"robot_2 {counts['robot_2']} steps" in bullet and "robot_0" not in bullet
    (plain,) = [b for b in differences(results) if b.startswith("Task switches, RLTS")]
    assert "WT" not in plain  # no trace, no claim about the orders
