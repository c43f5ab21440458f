"""Every command a user can type runs: each ``hmrcs`` subcommand, the benchmarks in quick mode.

The heavy work is shared: one ``hmrcs reproduce`` on one seed gives the knowledge-base files
that the ``kb`` verbs then inspect, export and clear.
"""

import ast
import json
import sqlite3

import pytest
from helpers.cli import run

from hmrcs_marl.config import available_scenarios


@pytest.fixture(scope="module")
def reproduced(tmp_path_factory):
    """``hmrcs reproduce --seeds 0 --force`` into a folder that holds a stale loss curve."""
    out = tmp_path_factory.mktemp("reproduce")
    (out / "lstm_loss_fsa.csv").write_text("stale\n")
    code, text, err = run("reproduce", "--seeds", "0", "--out", out, "--force")
    assert code == 0, err
    return out, text, err


def test_scenarios_lists_the_shipped_files():
    code, text, _ = run("scenarios")
    assert code == 0 and text.split() == available_scenarios()


@pytest.mark.slow
def test_reproduce_on_one_seed_prints_table_2_and_writes_its_files(reproduced):
    out, text, _ = reproduced
    assert "Paper Table 2 on paper_sim" in text
    assert "human interventions (HT)" in text
    for label in ("fsa", "rlts"):
        assert (out / f"kb_{label}" / "kb_seed0.sqlite").is_file()
        assert (out / f"lstm_loss_{label}.png").stat().st_size > 1000
    assert (out / "lstm_loss_fsa.csv").read_text().startswith("epoch,loss,learning_rate")
    assert not list(out.rglob(".*.tmp"))  # atomic writes leave no temp file


@pytest.mark.slow
def test_reproduce_shows_a_progress_bar_per_configuration_on_stderr(reproduced):
    _, text, err = reproduced
    for config in ("FSA+scripted", "FSA+ddm", "RLTS+ddm", "FSA+ddm+KB", "RLTS+ddm+KB 2nd"):
        assert f"{config}: 100%" in err, config
    assert "1/1" in err and "%|" not in text  # the table on stdout stays clean


@pytest.mark.slow
def test_reproduce_never_overwrites_its_outputs_without_force(reproduced):
    out, _, _ = reproduced
    kb = out / "kb_fsa" / "kb_seed0.sqlite"
    before = kb.read_bytes(), (out / "lstm_loss_fsa.csv").read_text()
    code, text, err = run("reproduce", "--seeds", "0", "--out", out)
    assert code == 2 and text == ""
    assert "--force" in err and len(err.strip().splitlines()) == 1
    assert (kb.read_bytes(), (out / "lstm_loss_fsa.csv").read_text()) == before


@pytest.mark.slow
def test_reproduce_writes_the_report_with_table_2_and_every_figure(reproduced):
    import base64
    import re

    out, text, err = reproduced
    assert f"Reproduction report: {out / 'report.html'}" in text
    page = (out / "report.html").read_text()
    md = (out / "report.md").read_text()
    for doc in (page, md):
        assert "Table 2" in doc and "Per-seed spread" in doc and "differ from the paper" in doc
        assert "paper FSA" in doc and "RLTS+ddm+KB 2nd" in doc and "17.26" in doc
    links = re.findall(r"!\[[^\]]*\]\((report_figures/[^)]+\.png)\)", md)
    names = [link.split("/")[1][:-4] for link in links]
    assert names == ["fig2_potential_field", "fig3-4_trajectories", "fig5-6_tracking_error",
                     "fig7-9_obstacle_distance", "fig8-10_modes", "fig11_lstm_loss_fsa",
                     "fig11_lstm_loss_rlts", "fig16_snapshots"]
    embedded = re.findall(r'<img alt="[^"]*" src="data:image/png;base64,([^"]+)"', page)
    assert len(embedded) == len(links)  # self-contained: every figure inside the page
    for link, data in zip(links, embedded):
        assert base64.b64decode(data) == (out / link).read_bytes()
    assert "Fig. 12 (the RLTS's TD loss) is not drawn" in md  # and says why
    assert "report: paper_experiment RLTS + ddm + KB, seed 0 (Fig. 16)" in err
    assert "report: figure 8/8: fig16_snapshots" in err


@pytest.mark.slow
def test_the_report_traces_are_the_table_episodes(reproduced):
    from hmrcs_marl.envs.trace import load_trace

    out, text, _ = reproduced
    for folder, config, run_pass in (("paper_sim_fsa_ddm", "FSA+ddm", ""),
                                     ("paper_sim_rlts_ddm_kb", "RLTS+ddm+KB", ""),
                                     ("paper_sim_rlts_ddm_kb", "RLTS+ddm+KB 2nd", "_pass2")):
        trace = load_trace(out / "traces" / folder / f"trace_seed0{run_pass}.npz")
        line = next(ln for ln in text.splitlines() if ln.startswith(f"{config}: robot_1"))
        ((ht, kt),) = ast.literal_eval(line.split("per seed ")[1].split(";")[0])  # seed 0
        assert len(trace.events_of("take_over", "robot_1")) == ht
        assert len(trace.events_of("reload", "robot_1")) == kt
    exp = load_trace(out / "traces" / "paper_experiment_rlts_ddm_kb_seed0.npz")
    assert exp.header["scenario"] == "paper_experiment" and exp.header["human"] == "kb+ddm"
    assert exp.events_of("reload")  # the memory is reloaded in the experiment too


@pytest.mark.slow
def test_plot_draws_the_lstm_loss_of_a_reproduce_knowledge_base(reproduced, tmp_path):
    out = reproduced[0]
    code, text, err = run("plot", out / "traces" / "paper_sim_fsa_ddm" / "trace_seed0.npz",
                          "--out", tmp_path,
                          "--figures", "11", "--kb", out / "kb_fsa" / "kb_seed0.sqlite")
    assert code == 0, err
    assert text.split() == [str(tmp_path / "fig11_lstm_loss.png")]
    assert (tmp_path / "fig11_lstm_loss.png").stat().st_size > 5000


def test_reproduce_refuses_a_bad_td_loss_before_any_episode(tmp_path):
    bad = tmp_path / "td_loss.csv"
    bad.write_text("step,loss\n1,2\n")
    code, text, err = run("reproduce", "--seeds", "0", "--out", tmp_path / "out",
                          "--td-loss", bad)
    assert code == 2 and text == "" and "%|" not in err
    assert f"{bad}:1: expected the header 'grad_step,td_loss'" in err
    assert not (tmp_path / "out").exists()
    code, _, err = run("reproduce", "--no-report", "--td-loss", bad, "--out", tmp_path / "out")
    assert code == 2 and "--td-loss: only for the report" in err


@pytest.fixture
def kb_file(reproduced, tmp_path):
    """A copy of the FSA run's knowledge base (one HT memorized, one LSTM trained)."""
    src = sqlite3.connect(reproduced[0] / "kb_fsa" / "kb_seed0.sqlite")
    dst = sqlite3.connect(tmp_path / "kb.sqlite")
    src.backup(dst)
    src.close()
    dst.close()
    return tmp_path / "kb.sqlite"


@pytest.mark.slow
def test_kb_list_and_show(kb_file):
    code, text, err = run("kb", "list", kb_file)
    assert code == 0, err
    assert "1 intervention(s)" in text and "1 LSTM(s) trained" in text
    row = text.splitlines()[2].split()
    code, text, err = run("kb", "show", kb_file, row[0])
    assert code == 0, err
    shown = json.loads(text)
    assert shown["id"] == int(row[0]) and shown["robot"] == "robot_1"
    code, _, err = run("kb", "show", kb_file, "999")
    assert code == 2 and "no intervention 999" in err


@pytest.mark.slow
def test_kb_export_replays_and_never_overwrites_without_force(kb_file, tmp_path):
    target = tmp_path / "memory.jsonl"
    code, text, err = run("kb", "export", kb_file, target)
    assert code == 0, err
    assert "1 intervention(s)" in text and target.read_text().startswith("{")
    code, _, err = run("kb", "export", kb_file, target)
    assert code == 2 and "--force" in err
    assert run("kb", "export", kb_file, target, "--force")[0] == 0
    # never onto the knowledge base itself, --force or not
    before = kb_file.read_bytes()
    code, _, err = run("kb", "export", kb_file, kb_file, "--force")
    assert code == 2 and len(err.strip().splitlines()) == 1
    assert kb_file.read_bytes() == before
    assert run("kb", "list", kb_file)[0] == 0
    # the export replays as a recorded human
    code, text, err = run("eval", "--human", f"recorded:{target}", "--seeds", "0", "--json")
    assert code == 0, err
    assert json.loads(text)["episodes"][0]["robots"]["robot_1"]["interventions"] >= 1


@pytest.mark.slow
def test_kb_clear_needs_yes_then_empties(kb_file):
    code, _, err = run("kb", "clear", kb_file)
    assert code == 2 and "--yes" in err
    code, text, err = run("kb", "clear", kb_file, "--yes")
    assert code == 0, err
    assert "removed 1 intervention(s)" in text
    assert "0 intervention(s)" in run("kb", "list", kb_file)[1]


def test_train_a_few_steps_then_resume_and_refuse_an_existing_run(tmp_path):
    small = ["--num-worlds", "2", "--max-cycles", "20", "--eval-every", "0",
             "--hidden-dims", "16,16", "--learning-starts", "4", "--batch-size", "4", "--quiet"]
    code, text, err = run("train", "--out", tmp_path, "--steps", "6", *small)
    assert code == 0, err
    assert "checkpoint:" in text
    for name in ("checkpoint.pt", "td_loss.csv", "td_loss.png", "train_config.json"):
        assert (tmp_path / name).is_file(), name
    config = json.loads((tmp_path / "train_config.json").read_text())
    assert config["total_steps"] == 6 and config["dqn"]["hidden_dims"] == [16, 16]
    checkpoint = (tmp_path / "checkpoint.pt").read_bytes()
    code, _, err = run("train", "--out", tmp_path, "--steps", "6", *small)
    assert code == 2 and "--resume" in err and "--force" in err
    assert (tmp_path / "checkpoint.pt").read_bytes() == checkpoint
    assert run("train", "--out", tmp_path, "--steps", "8", "--resume", *small)[0] == 0
    assert run("train", "--out", tmp_path, "--steps", "6", "--force", *small)[0] == 0
    assert not list(tmp_path.glob(".*.tmp"))


def test_bench_env_quick():
    code, text, err = run("bench", "env", "--quick")
    assert code == 0, err
    assert "MPE simple_spread_v4" in text and "ratio hmrcs_v0 / MPE" in text
    assert "VMAS navigation" in text


def test_bench_vector_quick():
    code, text, err = run("bench", "vector", "--quick")
    assert code == 0, err
    assert "HMRCSVectorEnv" in text and "VMAS navigation" in text


def test_bench_dqn_quick():
    code, text, err = run("bench", "dqn", "--quick")
    assert code == 0, err
    assert "gradient steps/s" in text and "act() for all robots" in text


@pytest.mark.slow
def test_bench_train_quick():
    code, text, err = run("bench", "train", "--quick")
    assert code == 0, err
    assert "training from scratch" in text and "result vs FSA" in text


def test_bench_train_ppo_quick():
    code, text, err = run("bench", "train", "--algo", "ppo", "--quick")
    assert code == 0, err
    assert "training from scratch (PPO" in text and "result vs FSA" in text
    code, _, err = run("bench", "env", "--algo", "ppo", "--quick")
    assert code == 2 and "--algo: only with hmrcs bench train" in err


@pytest.mark.slow
def test_bench_kb_quick():
    code, text, err = run("bench", "kb", "--quick")
    assert code == 0, err
    for part in ("match among", "LSTM training", "reload control"):
        assert part in text, part


def test_bench_steps_must_be_positive():
    code, _, err = run("bench", "env", "--steps", "-3")
    assert code == 2 and "--steps" in err


@pytest.mark.parametrize("where", ["a file", "a folder under a file"])
def test_train_into_a_path_that_cannot_be_a_run_folder_is_one_line(tmp_path, where):
    blocker = tmp_path / "notes.txt"
    blocker.write_text("not a folder\n")
    out = blocker if where == "a file" else blocker / "run"
    code, _, err = run("train", "--out", out, "--steps", "2", "--quiet")
    assert code == 2
    assert err.startswith("hmrcs train: error: ") and len(err.strip().splitlines()) == 1
    assert str(blocker) in err
    assert blocker.read_text() == "not a folder\n"
