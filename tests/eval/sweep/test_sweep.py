"""hmrcs sweep: the spec and its validation, the grid, a small run on paper_sim with its known
counts, equality with hmrcs eval, failures, the report's statistics and JSON, plots, exports
(read back by pandas, pyarrow and id-marl-eval). The backends and SIGKILL: test_sweep_backends."""

from __future__ import annotations

import csv
import json
import sqlite3
import sys

import numpy as np
import pytest
from helpers import ROOT
from helpers.scenes import write_text

from hmrcs_marl.cli.main import main
from hmrcs_marl.eval.sweep.backends import run_sweep
from hmrcs_marl.eval.sweep.export import export_rows, marl_eval_data
from hmrcs_marl.eval.sweep.plots import write_plots
from hmrcs_marl.eval.sweep.spec import (
    SPEC_KEYS,
    SweepError,
    expand_cells,
    grid_keys,
    load_sweep,
    spec_from_dict,
)
from hmrcs_marl.eval.sweep.statistics import _iqm, _poi, bootstrap_mean, build_report
from hmrcs_marl.eval.sweep.tasks import plan_tasks
from hmrcs_marl.metrics import METRIC_KEYS

# --------------------------------------------------------------------------- the spec


@pytest.mark.parametrize("body, fragments", [
    ('name = "x"\nseeds = "0-1"\ncolour = 1', ["[sweep]: unknown key(s) colour",
                                               "valid: name, seeds"]),
    ('seeds = "0-1"', ["sweep.name: missing"]),
    ('name = "a b"\nseeds = "0"', ["sweep.name", "'a b'"]),
    ('name = "x"\nseeds = "9-3"', ["sweep.seeds", "'9-3'"]),
    ('name = "x"\nseeds = [0, 0]', ["sweep.seeds: lists a seed twice"]),
    ('name = "x"\nseeds = "0"\nhuman = "dmd"', ["sweep.human: unknown model 'dmd'",
                                                "scripted, ddm"]),
    ('name = "x"\nseeds = "0"\nhuman = "recorded:run.jsonl"', ["replay a recording"]),
    ('name = "x"\nseeds = "0"\nsupervisor = "qlearn"', ["sweep.supervisor: unknown 'qlearn'",
                                                        "fsa | rlts[:CHECKPOINT]"]),
    ('name = "x"\nseeds = "0"\nsupervisor = "rlts:nope.pt"',
     ["sweep.supervisor 'rlts:nope.pt': no file", "nope.pt"]),
    ('name = "x"\nseeds = "0"\nscenario = "paper_simm"', ["sweep.scenario 'paper_simm'",
                                                          "paper_experiment, paper_sim"]),
    ('name = "x"\nseeds = "0"\nhuman = []', ["sweep.human: expected a name or a non-empty"]),
    ('name = "x"\nseeds = "0"\nkb_chains = 2', ["sweep.kb_chains: 2 chains for 1 seeds"]),
    ('name = "x"\nseeds = "0"\nkb_passes = 0', ["sweep.kb_passes: expected a positive"]),
    ('name = "x"\nseeds = "0"\n[sweep.grid]\n"human.ddm_nois" = [0.5]',
     ["unknown key 'human.ddm_nois'", "human.ddm_noise", "human.reaction_delay"]),
    ('name = "x"\nseeds = "0"\n[sweep.grid]\n"humans.ddm_noise" = [0.5]',
     ["unknown key 'humans.ddm_noise'", "a section of scenario, gains, safety"]),
    ('name = "x"\nseeds = "0"\n[sweep.grid]\n"safety.d_safe" = []', ["non-empty list"]),
    ('name = "x"\nseeds = "0"\n[sweep.grid]\n"safety.d_safe" = [1.5, 1.5]',
     ["lists a value twice"]),
    ('name = "x"\nseeds = "0"\n[sweep.grid]\n"safety.d_safe" = [-1.0]',
     ["safety.d_safe = -1.0", "paper_sim", "safety.d_safe"]),
    ('name = "x"\nseeds = "0"\n[sweep.grid]\n"safety.d_safe" = [2.5]',
     ["activation_radius: must exceed safety.d_safe"]),
    ('name = "x"\nseeds = "0"\n[[sweep.zip]]\n"safety.d_safe" = [1.5, 2.1]\n'
     '"safety.activation_radius" = [1.9]', ["sweep.zip[0]: the lists must have equal"]),
    ('name = "x"\nseeds = "0"\n[sweep.grid]\n"safety.d_safe" = [1.5]\n[[sweep.zip]]\n'
     '"safety.d_safe" = [1.6]', ["safety.d_safe appear in more than one"]),
])
def test_spec_errors_name_the_file_the_key_and_the_choices(tmp_path, body, fragments):
    path = write_text(tmp_path, "[sweep]\n" + body + "\n")
    with pytest.raises(SweepError) as err:
        load_sweep(path)
    assert str(err.value).startswith(str(path)), err.value
    for fragment in fragments:
        assert fragment in str(err.value), (fragment, str(err.value))


def test_spec_file_errors(tmp_path):
    with pytest.raises(SweepError, match="no such sweep file"):
        load_sweep(tmp_path / "missing.toml")
    with pytest.raises(SweepError, match="not valid TOML"):
        load_sweep(write_text(tmp_path, "[sweep\n"))
    with pytest.raises(SweepError, match="expected one \\[sweep\\] table, got unknown table"):
        load_sweep(write_text(tmp_path, '[sweep]\nname = "x"\nseeds = "0"\n[grid]\na = 1\n'))


def test_every_grid_key_is_a_scenario_field_and_the_shipped_sweeps_load():
    assert "human.ddm_noise" in grid_keys() and "safety.d_safe" in grid_keys()
    for f in ("human_models", "d_safe", "fleet_operators"):
        spec = load_sweep(ROOT / "sweeps" / f"{f}.toml")
        assert spec.name == f and len(plan_tasks(spec)) > 0


def test_grid_expands_as_documented():
    spec = spec_from_dict({"sweep": {
        "name": "g", "seeds": "0-4", "scenario": ["paper_sim", "paper_experiment"],
        "human": ["ddm", "ddm+kb"], "kb_chains": 2, "kb_passes": 2,
        "grid": {"human.ddm_noise": [0.5, 1.0]},
        "zip": [{"safety.d_safe": [1.5, 2.1], "safety.activation_radius": [1.9, 2.5]}]}})
    cells = expand_cells(spec)
    assert len(cells) == 2 * 1 * 2 * 2 * 2  # scenario x supervisor x human x grid x zip
    assert cells[0] == {"scenario": "paper_sim", "supervisor": "fsa", "human": "ddm",
                        "human.ddm_noise": 0.5, "safety.d_safe": 1.5,
                        "safety.activation_radius": 1.9}
    assert cells[1]["safety.d_safe"] == 2.1 and cells[1]["safety.activation_radius"] == 2.5
    assert cells[2]["human.ddm_noise"] == 1.0  # zip varies fastest, then the grid
    assert cells[4]["human"] == "ddm+kb" and cells[4]["kb_chains"] == 2
    assert cells[8]["scenario"] == "paper_experiment"
    tasks = plan_tasks(spec)
    plain = [t for t in tasks if t.params["human"] == "ddm"]
    kb = [t for t in tasks if t.params["human"] == "ddm+kb"]
    assert len(plain) == 8 * 5 and all(len(t.seeds) == 1 and t.passes == 1 for t in plain)
    # a knowledge-base cell: one task per chain, contiguous seeds, both passes in the task
    assert len(kb) == 8 * 2 and {t.seeds for t in kb} == {(0, 1, 2), (3, 4)}
    assert all(t.passes == 2 for t in kb)
    assert len({t.task_id for t in tasks}) == len(tasks)
    assert tuple(f for f in SPEC_KEYS) == ("name", "seeds", "scenario", "supervisor", "human",
                                           "kb_passes", "kb_chains", "grid", "zip")


def test_the_doc_page_lists_every_spec_key_and_store_table():
    text = (ROOT / "docs" / "sweeps.md").read_text()
    for key in SPEC_KEYS:
        assert f"`{key}`" in text, key
    for table in ("meta", "cells", "tasks", "episodes", "robot_metrics", "results"):
        assert f"`{table}`" in text, table
    for word in ("ray start --head", "--address", "REPORT_SEED", "scipy.stats.bootstrap",
                 "rliable", "kb_chains"):
        assert word in text, word


# --------------------------------------------------------------------------- a small run


@pytest.fixture(scope="module")
def paper_sweep(tmp_path_factory):
    """paper_sim, FSA, the scripted and the DDM human, seeds 0-1 (full episodes)."""
    root = tmp_path_factory.mktemp("paper")
    spec = write_text(root, '[sweep]\nname = "paper"\nseeds = "0-1"\nhuman = ["scripted", "ddm"]\n')
    out = root / "out"
    assert main(["sweep", "run", str(spec), "--out", str(out), "--backend", "serial",
                 "--quiet"]) == 0
    return spec, out


def test_fsa_scripted_needs_robot_1_twice_in_every_seed(paper_sweep):
    _, out = paper_sweep
    db = sqlite3.connect(out / "results.sqlite")
    rows = db.execute("SELECT seed, robot, interventions FROM results WHERE human = "
                      "'scripted' ORDER BY seed, robot").fetchall()
    assert rows == [(s, r, n) for s in (0, 1) for r, n in
                    (("robot_0", 0), ("robot_1", 2), ("robot_2", 0), ("total", 2))]
    rep = build_report(out)
    cell = next(c for c in rep["cells"] if c["params"]["human"] == "scripted")
    assert cell["robots"]["robot_1"]["interventions"] == {"mean": 2.0, "ci95": [2.0, 2.0],
                                                          "n": 2}


def test_a_cell_equals_hmrcs_eval_for_the_same_settings(paper_sweep, capsys):
    _, out = paper_sweep
    capsys.readouterr()
    assert main(["eval", "--human", "ddm", "--seeds", "0-1", "--json"]) == 0
    ev = json.loads(capsys.readouterr().out)
    db = sqlite3.connect(out / "results.sqlite")
    db.row_factory = sqlite3.Row
    for ep in ev["episodes"]:
        rows = {r["robot"]: dict(r) for r in db.execute(
            "SELECT * FROM results WHERE human = 'ddm' AND seed = ?", (ep["seed"],))}
        assert {k: rows["total"][k] for k in METRIC_KEYS} == ep["total"]
        for robot, metrics in ep["robots"].items():
            assert {k: rows[robot][k] for k in METRIC_KEYS} == metrics
        waits = db.execute("SELECT waits FROM episodes e JOIN cells c USING (cell_id) WHERE "
                           "c.human = 'ddm' AND seed = ?", (ep["seed"],)).fetchone()[0]
        assert json.loads(waits) == ep["waits"]


def test_rerun_skips_finished_tasks_and_a_new_grid_value_runs_only_its_cells(tmp_path):
    text = ('[sweep]\nname = "r"\nseeds = "0-1"\n[sweep.grid]\n"scenario.horizon" = [%s]\n')
    spec = write_text(tmp_path, text % "2.0")
    out = tmp_path / "out"
    first = run_sweep(load_sweep(spec), out, backend="serial", progress=False)
    assert (first.planned, first.skipped, first.ran) == (2, 0, 2)
    again = run_sweep(load_sweep(spec), out, backend="serial", progress=False)
    assert (again.skipped, again.ran) == (2, 0)
    spec = write_text(tmp_path, text % "2.0, 3.0")
    more = run_sweep(load_sweep(spec), out, backend="serial", progress=False)
    assert (more.planned, more.skipped, more.ran) == (4, 2, 2)
    db = sqlite3.connect(out / "results.sqlite")
    assert db.execute("SELECT COUNT(*) FROM episodes").fetchone()[0] == 4
    # another sweep's name is refused: a folder holds one sweep
    other = write_text(tmp_path, text.replace('"r"', '"q"') % "2.0", "other.toml")
    with pytest.raises(SweepError, match="holds the sweep 'r', not 'q'"):
        run_sweep(load_sweep(other), out, backend="serial", progress=False)


def test_rows_of_another_version_are_never_mixed(tmp_path):
    spec = write_text(tmp_path, '[sweep]\nname = "v"\nseeds = "0"\n[sweep.grid]\n'
                            '"scenario.horizon" = [2.0]\n')
    out = tmp_path / "out"
    run_sweep(load_sweep(spec), out, backend="serial", progress=False)
    db = sqlite3.connect(out / "results.sqlite")  # as if an older version had run the cell
    with db:
        db.execute("PRAGMA foreign_keys = OFF")
        for table in ("tasks", "episodes", "robot_metrics"):
            db.execute(f"UPDATE {table} SET task_id = 'old'")
        db.execute("UPDATE tasks SET version = '0.0.1'")
    db.close()
    with pytest.raises(SweepError, match="seed 0 was run by hmrcs-marl 0.0.1 .* never mixed"):
        run_sweep(load_sweep(spec), out, backend="serial", progress=False)


def test_a_failing_task_is_recorded_and_the_rest_completes(tmp_path, capsys):
    from hmrcs_marl.checkpoints import shipped_checkpoint

    bad = tmp_path / "bad.pt"
    bad.write_bytes(shipped_checkpoint().read_bytes())  # valid when the sweep is validated
    spec = write_text(tmp_path, '[sweep]\nname = "f"\nseeds = "0-1"\nsupervisor = ["fsa", '
                            '"rlts:bad.pt"]\n[sweep.grid]\n"scenario.horizon" = [2.0]\n')
    out = tmp_path / "out"
    loaded = load_sweep(spec)
    bad.write_bytes(b"not a checkpoint")  # then damaged: its tasks fail, the others run
    run = run_sweep(loaded, out, backend="serial", progress=False)
    assert (run.planned, run.failed) == (4, 2) and "bad.pt" in run.failures[0][1]
    assert main(["sweep", "run", str(spec), "--out", str(out), "--quiet"]) == 2
    assert "not a readable checkpoint" in capsys.readouterr().err  # rerun: refused at once
    db = sqlite3.connect(out / "results.sqlite")
    status = db.execute("SELECT c.supervisor, t.status, t.error, t.traceback FROM tasks t "
                        "JOIN cells c USING (cell_id) ORDER BY t.rowid").fetchall()
    assert [s[:2] for s in status] == [("fsa", "done")] * 2 + [("rlts:bad.pt", "failed")] * 2
    assert all(s[2] and "Traceback" in s[3] for s in status[2:])
    assert db.execute("SELECT COUNT(*) FROM episodes").fetchone()[0] == 2
    rep = build_report(out)
    assert (rep["tasks_total"], rep["tasks_done"], rep["tasks_failed"]) == (4, 2, 2)
    assert len(rep["cells"]) == 1 and len(rep["failures"]) == 2


# --------------------------------------------------------------------------- statistics


def test_the_interval_covers_the_known_mean_as_often_as_it_says():
    rng = np.random.default_rng(7)
    samples = rng.normal(loc=3.0, scale=2.0, size=(30, 200))  # 200 synthetic cells
    stats = bootstrap_mean(samples, np.random.default_rng(1), n_resamples=999)
    covered = np.mean([s["ci95"][0] <= 3.0 <= s["ci95"][1] for s in stats])
    assert 0.88 <= covered <= 0.99, covered
    assert all(s["ci95"][0] < s["mean"] < s["ci95"][1] for s in stats)
    # edge cases: a constant column, a column with missing values, a single value
    x = np.array([[2.0, 1.0, 5.0], [2.0, np.nan, np.nan], [2.0, 3.0, np.nan]])
    const, some, one = bootstrap_mean(x, np.random.default_rng(0), n_resamples=99)
    assert const == {"mean": 2.0, "ci95": [2.0, 2.0], "n": 3}
    assert some["mean"] == 2.0 and some["n"] == 2 and some["ci95"] is not None
    assert one == {"mean": 5.0, "ci95": None, "n": 1}


def test_the_vectorized_statistics_equal_rliables():
    from rliable import metrics as rm

    rng = np.random.default_rng(3)
    for _ in range(5):
        x = rng.integers(0, 5, size=(6, 3)).astype(float)
        y = rng.integers(0, 5, size=(6, 3)).astype(float)
        cols = [x[:, j] for j in range(3)]
        assert np.isclose(_iqm(*cols), rm.aggregate_iqm(x))
        both = cols + [y[:, j] for j in range(3)]
        assert np.isclose(_poi(3)(*both), rm.probability_of_improvement(x, y))


def test_report_json_contract_comparisons_and_determinism(paper_sweep, capsys):
    _, out = paper_sweep
    capsys.readouterr()
    assert main(["sweep", "report", str(out), "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert {"sweep", "tasks_total", "tasks_done", "tasks_failed", "cells"} <= set(rep)
    assert (rep["sweep"], rep["tasks_total"], rep["tasks_done"], rep["tasks_failed"]) == (
        "paper", 4, 4, 0)
    assert [c["params"] for c in rep["cells"]] == [
        {"scenario": "paper_sim", "supervisor": "fsa", "human": h} for h in ("scripted", "ddm")]
    for c in rep["cells"]:
        assert c["episodes"] == 2 and list(c["metrics"]) == list(METRIC_KEYS)
        assert set(c["robots"]) == {"robot_0", "robot_1", "robot_2"}
        for stat in [*c["metrics"].values(), *c["robots"]["robot_1"].values()]:
            assert set(stat) == {"mean", "ci95", "n"}
    ddm = rep["cells"][1]["metrics"]["waiting_s"]
    assert ddm["ci95"][0] <= ddm["mean"] <= ddm["ci95"][1]
    (cmp,) = rep["comparisons"]
    assert cmp["differs"] == "human" and cmp["episodes"] == 2
    a, b = (c["metrics"]["waiting_s"]["mean"] for c in rep["cells"])
    assert np.isclose(cmp["metrics"]["waiting_s"]["mean"], b - a)
    rl = rep["rliable"]["human"]["interventions"]
    assert set(rl["iqm"]) == {"scripted", "ddm"}
    # the profile: every episode has 2 interventions, so all lie above tau < 2, none above 2
    prof = rl["profile"]
    for tau, v in zip(prof["tau"], prof["scripted"]["value"]):
        assert v == (1.0 if tau < 2 else 0.0)
    assert build_report(out) == build_report(out)  # seeded: the same report every time
    assert main(["sweep", "report", str(out)]) == 0
    text = capsys.readouterr().out
    assert "paper_sim | fsa | scripted" in text and "robot_1: 2.00" in text


# --------------------------------------------------------------------------- plots, exports


def test_plots_have_a_bar_chart_and_a_line_per_condition(tmp_path):
    spec = write_text(tmp_path, '[sweep]\nname = "p"\nseeds = "0-1"\nhuman = ["scripted", '
                            '"ddm"]\n[sweep.grid]\n"scenario.horizon" = [2.0, 4.0]\n')
    out = tmp_path / "out"
    run_sweep(load_sweep(spec), out, backend="serial", progress=False)
    files = write_plots(build_report(out), tmp_path / "plots")
    assert [f.name for f in files] == ["interventions_per_cell.png",
                                       "metrics_vs_scenario_horizon.png", "profile_human.png"]
    for f in files:
        assert f.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and f.stat().st_size > 10_000
    # the command: existing plots are replaced only with --force
    assert main(["sweep", "report", str(out), "--plots", str(tmp_path / "plots")]) == 2
    assert main(["sweep", "report", str(out), "--plots", str(tmp_path / "plots"),
                 "--force"]) == 0
    assert main(["sweep", "report", str(out), "--plots"]) == 0  # DIR/plots
    assert sorted(p.name for p in (out / "plots").iterdir()) == sorted(f.name for f in files)


def test_exports_are_read_back_by_pandas_pyarrow_and_marl_eval(paper_sweep, tmp_path, capsys):
    import pyarrow.parquet as pq
    from marl_eval.utils.data_processing_utils import (
        create_matrices_for_rliable,
        data_process_pipeline,
    )

    _, out = paper_sweep
    rows = export_rows(out)
    assert len(rows) == 2 * 2 * 4  # cells x seeds x (3 robots + total)
    csv_file, pq_file, me_file = tmp_path / "r.csv", tmp_path / "r.parquet", tmp_path / "m.json"
    assert main(["sweep", "export", str(out), "--csv", str(csv_file)]) == 0
    assert main(["sweep", "export", str(out), "--parquet", str(pq_file)]) == 0
    assert main(["sweep", "export", str(out), "--marl-eval", str(me_file)]) == 0
    with open(csv_file) as f:
        back = list(csv.DictReader(f))
    assert len(back) == len(rows) and back[0]["robot"] == "robot_0"
    assert [int(r["interventions"]) for r in back if r["robot"] == "robot_1"] == [2, 2, 2, 2]
    table = pq.read_table(pq_file).to_pylist()
    assert table == rows
    assert main(["sweep", "export", str(out), "--parquet"]) == 0  # no FILE: DIR/results.parquet
    assert pq.read_table(out / "results.parquet").to_pylist() == rows
    # an existing export is replaced only with --force
    assert main(["sweep", "export", str(out), "--csv", str(csv_file)]) == 2
    assert "exists; pass --force" in capsys.readouterr().err
    assert main(["sweep", "export", str(out), "--csv", str(csv_file), "--force"]) == 0
    raw = json.loads(me_file.read_text())
    data, left_out = marl_eval_data(out)
    assert raw == data and "time_to_target" not in left_out  # both humans reach the target
    processed = data_process_pipeline(raw, ["interventions"])
    assert "extra" in processed, "marl-eval refused the file"
    assert processed["extra"]["algorithm_list"] == ["fsa/scripted", "fsa/ddm"]
    assert processed["extra"]["number_of_runs"] == 2
    run = processed["hmrcs"]["paper_sim"]["fsa/scripted"]["seed_1"]["absolute_metrics"]
    assert run["mean_interventions"] == 2.0
    matrices, _ = create_matrices_for_rliable(processed, "hmrcs", ["interventions"])
    assert matrices["mean_norm_interventions"]["fsa/scripted"].shape == (2, 1)


def test_cli_errors_are_one_line(tmp_path, capsys):
    spec = write_text(tmp_path, '[sweep]\nname = "e"\nseeds = "0"\nhuman = "nobody"\n')
    assert main(["sweep", "run", str(spec), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"hmrcs sweep: error: {spec}: sweep.human: unknown model 'nobody'")
    assert "\n" not in err and not (tmp_path / "o").exists()
    assert main(["sweep", "report", str(tmp_path / "nothing")]) == 2
    assert "no results store" in capsys.readouterr().err
    (tmp_path / "notastore").mkdir()
    (tmp_path / "notastore" / "results.sqlite").write_text("hello")
    assert main(["sweep", "report", str(tmp_path / "notastore")]) == 2
    assert "not a sweep results store" in capsys.readouterr().err
    ok = write_text(tmp_path, '[sweep]\nname = "e"\nseeds = "0"\n', "ok.toml")
    assert main(["sweep", "run", str(ok), "--out", str(tmp_path / "o"), "--workers", "0"]) == 2
    assert "--workers: expected a positive number" in capsys.readouterr().err
    assert main(["sweep", "export", str(tmp_path / "o")]) == 2
    assert "give one of --csv, --parquet, --marl-eval" in capsys.readouterr().err


def test_a_missing_extra_is_one_line_naming_the_pip_install(paper_sweep, tmp_path, capsys,
                                                            monkeypatch):
    spec, out = paper_sweep
    monkeypatch.setitem(sys.modules, "ray", None)  # as if not installed
    assert main(["sweep", "run", str(spec), "--out", str(tmp_path / "o"), "--backend",
                 "ray"]) == 2
    assert capsys.readouterr().err.strip() == (
        "hmrcs sweep: error: hmrcs sweep run --backend ray needs Ray: pip install "
        "'hmrcs-marl[ray]'")
    assert not (tmp_path / "o").exists()
    monkeypatch.setitem(sys.modules, "scipy", None)
    assert main(["sweep", "report", str(out)]) == 2
    assert "hmrcs sweep report needs SciPy: pip install 'hmrcs-marl[sweep]'" in (
        capsys.readouterr().err)
    monkeypatch.setitem(sys.modules, "pyarrow", None)
    assert main(["sweep", "export", str(out), "--parquet", str(tmp_path / "x.parquet")]) == 2
    assert "needs pyarrow: pip install 'hmrcs-marl[sweep]'" in capsys.readouterr().err
