"""The hmrcs command line."""

import json
import subprocess
import sys

from hmrcs_marl.cli import main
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
    assert res.stdout.split() == ["paper_experiment", "paper_sim"]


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
