"""The hmrcs command line."""

import json
import re
import subprocess
import sys

import pytest
from helpers import ROOT
from helpers.scenes import write_toml

from hmrcs_marl.cli.main import main
from hmrcs_marl.metrics import METRIC_KEYS


def test_eval_json_has_the_documented_shape(capsys):
    assert main(["eval", "--scenario", "paper_sim", "--supervisor", "fsa", "--human",
                 "scripted", "--seeds", "0", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["scenario"] == "paper_sim" and out["supervisor"] == "fsa"
    assert out["human"] == "scripted"
    (ep,) = out["episodes"]
    assert ep["seed"] == 0
    required = {"switches", "switch_hz", "interventions", "reloads", "waiting_s", "collisions",
                "min_obstacle_distance", "mean_tracking_error", "max_tracking_error"}
    assert required <= set(ep["total"]) and set(ep["total"]) <= set(METRIC_KEYS)
    assert set(ep["robots"]) == {"robot_0", "robot_1", "robot_2"}
    assert required <= set(ep["robots"]["robot_1"])
    assert ep["robots"]["robot_1"]["interventions"] == 2
    assert out["summary"]["interventions"] == ep["total"]["interventions"]


def test_eval_table(capsys):
    assert main(["eval", "--seeds", "1"]) == 0
    text = capsys.readouterr().out
    assert "robot_1" in text and "interventions"[:13] in text


def test_bad_arguments_give_one_clear_line(capsys):
    assert main(["eval", "--seeds", "9-1"]) == 2
    assert "--seeds" in capsys.readouterr().err
    assert main(["eval", "--scenario", "nowhere", "--seeds", "0"]) == 2
    assert "unknown scenario 'nowhere'" in capsys.readouterr().err
    assert main(["eval", "--supervisor", "dqn", "--seeds", "0"]) == 2
    assert "supervisor" in capsys.readouterr().err


def test_console_script_is_installed():
    res = subprocess.run([sys.executable, "-m", "hmrcs_marl.cli", "scenarios"],
                         capture_output=True, text=True, check=True)
    assert res.stdout.split() == ["fleet_100", "paper_experiment", "paper_sim"]


def test_record_humans_then_replay_from_the_cli(tmp_path, capsys):
    rec = tmp_path / "ops.jsonl"
    assert main(["eval", "--human", "ddm", "--seeds", "0", "--json",
                 "--record-humans", str(rec)]) == 0
    first = json.loads(capsys.readouterr().out)
    assert main(["eval", "--human", f"recorded:{rec}", "--seeds", "0", "--json"]) == 0
    again = json.loads(capsys.readouterr().out)
    assert again["human"] == f"recorded:{rec}"
    assert again["episodes"][0]["robots"] == first["episodes"][0]["robots"]
    assert again["episodes"][0]["waits"] == first["episodes"][0]["waits"]


def test_a_bad_recording_is_one_clear_line(tmp_path, capsys):
    bad = tmp_path / "bad.jsonl"
    bad.write_text('{"format": "hmrcs-human-recording", "version": 9, "dt": 0.05}\n')
    assert main(["eval", "--human", f"recorded:{bad}", "--seeds", "0"]) == 2
    assert "bad.jsonl:1: version: expected 1" in capsys.readouterr().err


def _no_obstacles(tmp_path):
    from hmrcs_marl.config import load_scenario

    data = load_scenario("paper_sim").to_dict()
    data["obstacles"] = []
    data["scenario"]["name"] = "open_field"
    return write_toml(tmp_path / "open_field.toml", data)


def _strict_json(text):
    def refuse(token):
        raise AssertionError(f"not JSON: {token}")

    return json.loads(text, parse_constant=refuse)


def test_json_is_strict_without_obstacles(tmp_path, capsys):
    """No obstacle ever seen: the distance is missing (null), not the non-JSON Infinity."""
    scenario = _no_obstacles(tmp_path)
    assert main(["eval", "--scenario", str(scenario), "--seeds", "0", "--json"]) == 0
    out = _strict_json(capsys.readouterr().out)
    (ep,) = out["episodes"]
    assert ep["total"]["min_obstacle_distance"] is None
    assert all(r["min_obstacle_distance"] is None for r in ep["robots"].values())
    assert out["summary"]["min_obstacle_distance"] is None
    assert out["summary"]["mean_tracking_error"] is not None
    # the text table shows the missing distance as "-"
    assert main(["eval", "--scenario", str(scenario), "--seeds", "0"]) == 0
    mean_row = capsys.readouterr().out.splitlines()[-1].split()
    assert mean_row[2 + METRIC_KEYS.index("min_obstacle_distance")] == "-"


def test_python_api_result_is_strict_json(tmp_path):
    from hmrcs_marl.eval.runner import evaluate

    result = evaluate(str(_no_obstacles(tmp_path)), "fsa", "scripted", [0])
    json.dumps(result, allow_nan=False)  # raises on inf / nan
    assert result["episodes"][0]["total"]["min_obstacle_distance"] is None


def test_table_has_a_full_header_for_every_metric(capsys):
    assert main(["eval", "--seeds", "1"]) == 0
    lines = capsys.readouterr().out.splitlines()
    header = lines[1].split()
    assert header == ["seed", "robot", *METRIC_KEYS]
    rows = [line.split() for line in lines[2:]]
    assert {len(r) for r in rows} == {len(header)}
    assert rows[-1][:2] == ["mean", "total"]


def test_record_humans_never_overwrites_without_force(tmp_path, capsys):
    rec = tmp_path / "ops.jsonl"
    rec.write_text("keep me\n")
    assert main(["eval", "--human", "ddm", "--seeds", "0", "--record-humans", str(rec)]) == 2
    err = capsys.readouterr().err
    assert "--force" in err and len(err.strip().splitlines()) == 1
    assert rec.read_text() == "keep me\n"
    assert main(["eval", "--human", "ddm", "--seeds", "0", "--record-humans", str(rec),
                 "--force"]) == 0
    assert rec.read_text().startswith('{"format": "hmrcs-human-recording"')
    capsys.readouterr()
    # never onto the recording being replayed, --force or not
    before = rec.read_text()
    assert main(["eval", "--human", f"recorded:{rec}", "--seeds", "0", "--record-humans",
                 str(rec), "--force"]) == 2
    assert "input" in capsys.readouterr().err
    assert rec.read_text() == before


@pytest.mark.parametrize("where", ["a folder", "a missing folder"])
def test_record_humans_to_a_bad_path_is_one_clear_line(tmp_path, capsys, where):
    path = tmp_path if where == "a folder" else tmp_path / "nowhere" / "ops.jsonl"
    assert main(["eval", "--seeds", "0", "--record-humans", str(path)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("hmrcs eval: error: ") and len(err.strip().splitlines()) == 1
    assert str(path) in err


def test_an_unreadable_scenario_path_is_one_clear_line(tmp_path, capsys):
    assert main(["eval", "--scenario", str(tmp_path), "--seeds", "0"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("hmrcs eval: error: ") and len(err.strip().splitlines()) == 1


def test_train_help_shows_every_config_field_with_its_default(capsys):
    import dataclasses

    from hmrcs_marl.agents.dqn import DQNConfig
    from hmrcs_marl.agents.train import TrainConfig

    with pytest.raises(SystemExit) as done:
        main(["train", "--help"])
    assert done.value.code == 0
    text = " ".join(capsys.readouterr().out.split())  # argparse wraps lines
    options = text.split("options:", 1)[1]
    for cls in (TrainConfig, DQNConfig):
        for f in dataclasses.fields(cls):
            if f.name == "dqn":
                continue
            flag = "--" + f.name.replace("_", "-")
            default = f.default if f.default is not dataclasses.MISSING else f.default_factory()
            if isinstance(default, tuple):
                default = ",".join(str(x) for x in default)
            parts = re.split(re.escape(flag) + r"[ ,]", options, maxsplit=1)
            assert len(parts) == 2, flag
            after = parts[1]  # this flag's help, then the next ones
            shown = re.search(r"\(default: ([^)]*)\)", after).group(1)
            assert shown == str(default), (flag, shown, default)


def test_record_humans_never_onto_the_knowledge_base(tmp_path, capsys):
    kb = tmp_path / "kb.sqlite"
    assert main(["eval", "--human", "ddm", "--kb", str(kb), "--seeds", "0", "--record-humans",
                 str(kb), "--force"]) == 2
    err = capsys.readouterr().err
    assert "input" in err and len(err.strip().splitlines()) == 1
    assert not kb.exists()  # refused before the knowledge base was even opened


def test_record_humans_never_onto_the_scenario_file_or_the_checkpoint(tmp_path, capsys):
    # --force replaced the run's own scenario TOML or rlts checkpoint with JSON Lines
    import shutil

    from hmrcs_marl.checkpoints import shipped_checkpoint

    scenario = tmp_path / "short.toml"
    text = (ROOT / "hmrcs_marl/scenarios/paper_sim.toml").read_text()
    scenario.write_text(text.replace("horizon = 100.0", "horizon = 5.0", 1))
    ckpt = tmp_path / "mine.pt"
    shutil.copy(shipped_checkpoint(), ckpt)
    for target, extra in ((scenario, []), (ckpt, ["--supervisor", f"rlts:{ckpt}"])):
        before = target.read_bytes()
        code = main(["eval", "--scenario", str(scenario), "--seeds", "0", *extra,
                     "--record-humans", str(target), "--force"])
        assert code == 2
        assert "is the input file" in capsys.readouterr().err
        assert target.read_bytes() == before


@pytest.mark.parametrize("argv, said", [
    (["eval", "--seeds", "0-99999999999"], "at most 1000000 seeds"),  # was a MemoryError
    (["eval", "--supervisor", "rlts:", "--seeds", "0"], "checkpoint file after 'rlts:'"),
])
def test_careless_eval_arguments_are_one_line(capsys, argv, said):
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert said in err and "\n" not in err


def test_a_warning_is_one_line_on_stderr(tmp_path, capsys):
    # a RecordingWarning printed Python's two lines (source path, then the code line)
    rec = tmp_path / "r.jsonl"
    rec.write_text(json.dumps({"format": "hmrcs-human-recording", "version": 1,
                               "scenario": "other", "dt": 0.05, "fields": {}}) + "\n")
    assert main(["eval", "--seeds", "0", "--human", f"recorded:{rec}"]) == 0
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert err and all(ln.startswith("hmrcs eval: warning: ") for ln in err), err
    assert any("recorded in 'other'" in ln for ln in err)
