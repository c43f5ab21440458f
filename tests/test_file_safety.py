"""Nothing a user relies on is overwritten: output checks, atomic writes, bad recordings."""

from __future__ import annotations

import json
import os
import sqlite3
import warnings

import numpy as np
import pytest
from helpers.cli import run

from hmrcs_marl.agents.knowledge_base.store import KnowledgeBaseStore, Memory, export_recording
from hmrcs_marl.config import load_scenario
from hmrcs_marl.fileio import OutputError, atomic_write, check_output
from hmrcs_marl.human_models.recorded import (
    FIELDS,
    FORMAT,
    InterventionRecorder,
    RecordedHuman,
    RecordingError,
    input_files,
    load_recording,
    save_recording,
)

SC = load_scenario("paper_sim")


def _memory(i: int = 0, n: int = 20) -> Memory:
    t = np.arange(n + 5) * 0.05
    gamma = np.stack([0.6 * t, 0.1 * np.sin(t + i), np.full_like(t, 0.6),
                      0.1 * np.cos(t + i), np.full_like(t, 0.01)], axis=-1)
    control = gamma[5:, 2:4].copy()
    return Memory(robot="robot_1", scenario="paper_sim", episode=i, time_s=10.0 + i,
                  onset_to_takeover_s=2.5, duration_s=n * 0.05, dt=0.05,
                  handback="trap_cleared", origin=np.array([7.8, 7.7]),
                  heading=np.array([1.0, 0.0]), key_obstacles=np.array([[1.0, -1.5], [1.0, 1.5]]),
                  key_error=np.zeros(2), key_potential=0.01, gamma=gamma, control=control,
                  reference_position=gamma[5:, :2].copy(), reference_velocity=control.copy(),
                  path=gamma[:, :2].copy(), envelope_obstacles=np.array([[1.0, -1.5]]),
                  max_tracking_error=1.0)


def _kb(path) -> bytes:
    with KnowledgeBaseStore(path) as store:
        store.add(_memory(0))
    with sqlite3.connect(path) as con:  # everything in the main file, for byte comparisons
        con.execute("PRAGMA wal_checkpoint(TRUNCATE)")
    return path.read_bytes()


# ---------------------------------------------------------------------- check_output
def test_check_output_refuses_what_it_must(tmp_path):
    folder = tmp_path / "out"
    folder.mkdir()
    with pytest.raises(OutputError, match=r"out: is a directory, expected a file"):
        check_output(folder)
    with pytest.raises(OutputError, match=r"no such folder .*missing"):
        check_output(tmp_path / "missing" / "x.jsonl")
    kb = tmp_path / "kb.sqlite"
    _kb(kb)
    for force in (False, True):  # a knowledge base: never, whatever the flag
        with pytest.raises(OutputError, match=r"kb\.sqlite: .*never write onto an existing "
                                              r"knowledge base"):
            check_output(kb, force=force)
    notes = tmp_path / "notes.jsonl"
    notes.write_text("mine\n")
    with pytest.raises(OutputError, match=r"notes\.jsonl: .*exists; pass --force to replace "
                                          r"it$"):
        check_output(notes)
    assert check_output(notes, force=True) == notes
    for force in (False, True):  # the input: never
        with pytest.raises(OutputError, match=r"is the input file"):
            check_output(notes, force=force, protect=[notes])
        with pytest.raises(OutputError, match=r"is the input file"):
            check_output(tmp_path / "." / "notes.jsonl", force=force, protect=[notes])
    link = tmp_path / "link.jsonl"
    link.symlink_to(notes)
    with pytest.raises(OutputError, match=r"is the input file"):
        check_output(link, force=True, protect=[notes])
    assert check_output(tmp_path / "new.jsonl", protect=[notes]) == tmp_path / "new.jsonl"
    assert notes.read_text() == "mine\n"


def test_atomic_write_replaces_in_one_step_with_the_usual_mode(tmp_path):
    path = tmp_path / "out.txt"
    atomic_write(path, "first\n")
    atomic_write(path, b"second\n")
    assert path.read_bytes() == b"second\n"
    mask = os.umask(0)
    os.umask(mask)
    assert path.stat().st_mode & 0o777 == 0o666 & ~mask
    assert [p.name for p in tmp_path.iterdir()] == ["out.txt"]
    with pytest.raises(TypeError):  # a failure leaves the old file and no temp file
        atomic_write(path, 42)  # type: ignore[arg-type]
    assert path.read_bytes() == b"second\n"
    assert [p.name for p in tmp_path.iterdir()] == ["out.txt"]


# ---------------------------------------------------------------------- kb export
def test_export_never_overwrites_the_knowledge_base_or_an_existing_file(tmp_path):
    kb = tmp_path / "kb.sqlite"
    before = _kb(kb)
    other = tmp_path / "other.sqlite"
    other_bytes = _kb(other)
    with KnowledgeBaseStore(kb, readonly=True) as store:
        for target, force in ((kb, False), (kb, True), (other, True)):
            with pytest.raises(OutputError, match="knowledge base"):
                export_recording(store, target, force=force)
        with pytest.raises(OutputError, match="is a directory"):
            export_recording(store, tmp_path)
        with pytest.raises(OutputError, match="no such folder"):
            export_recording(store, tmp_path / "nowhere" / "x.jsonl")
        out = tmp_path / "memory.jsonl"
        out.write_text("keep me\n")
        with pytest.raises(OutputError, match="pass --force"):
            export_recording(store, out)
        assert out.read_text() == "keep me\n"
        assert export_recording(store, out, force=True) == 1
    assert kb.read_bytes() == before and other.read_bytes() == other_bytes
    header, rows = load_recording(out)
    assert header["scenario"] == "paper_sim" and len(rows) == 1


def test_cli_kb_export_onto_itself_fails_and_keeps_the_file(tmp_path, capsys):
    from hmrcs_marl.cli.main import main

    kb = tmp_path / "kb.sqlite"
    before = _kb(kb)
    assert main(["kb", "export", str(kb), str(kb)]) == 2
    assert "never write onto an existing knowledge base" in capsys.readouterr().err
    assert kb.read_bytes() == before
    with KnowledgeBaseStore(kb, readonly=True) as store:
        assert store.count() == 1


# ---------------------------------------------------------------------- --record-humans
def test_recorder_checks_its_output_before_any_episode(tmp_path):
    with pytest.raises(OutputError, match="is a directory"):
        InterventionRecorder(tmp_path, SC)
    with pytest.raises(OutputError, match="no such folder"):
        InterventionRecorder(tmp_path / "no" / "run.jsonl", SC)
    kb = tmp_path / "kb.sqlite"
    before = _kb(kb)
    with pytest.raises(OutputError, match="never write onto an existing knowledge base"):
        InterventionRecorder(kb, SC, force=True)
    assert kb.read_bytes() == before
    old = tmp_path / "old.jsonl"
    old.write_text("an earlier run\n")
    with pytest.raises(OutputError, match="pass --force"):
        InterventionRecorder(old, SC)
    with pytest.raises(OutputError, match="is the input file"):
        InterventionRecorder(old, SC, force=True, protect=[old])
    assert old.read_text() == "an earlier run\n"
    rec = InterventionRecorder(old, SC, force=True)  # replaced only when asked
    rec.reset()
    rec.save()
    rec.save()  # its own later saves replace its own output
    assert load_recording(old)[1] == []


def test_the_replayed_recording_is_an_input_the_recorder_never_writes(tmp_path):
    from hmrcs_marl.agents.knowledge_base.agent import KnowledgeBaseAgent
    from hmrcs_marl.human_models.operators import SharedOperator

    path = _recording(tmp_path)
    before = path.read_bytes()
    kb = tmp_path / "kb.sqlite"
    replay = KnowledgeBaseAgent(SharedOperator(RecordedHuman(path)), store=kb)
    assert set(input_files(replay)) == {path, kb}
    with pytest.raises(OutputError, match="is the input file"):
        InterventionRecorder(path, SC, force=True, protect=input_files(replay))
    replay.close()
    assert path.read_bytes() == before


def test_evaluate_with_a_bad_record_path_fails_before_running(tmp_path):
    from hmrcs_marl.eval.runner import evaluate

    with pytest.raises(OutputError, match="is a directory"):
        evaluate("paper_sim", "fsa", "scripted", [0], record_humans=tmp_path)


# ---------------------------------------------------------------------- recordings
def _recording(tmp_path, dt=0.05, lines=None, header=None, name="run.jsonl"):
    path = tmp_path / name
    head = {"format": FORMAT, "version": 1, "scenario": "paper_sim", "dt": dt, "fields": FIELDS}
    head.update(header or {})
    rows = lines if lines is not None else [
        {"episode": 0, "robot": "robot_1", "time_s": 20.0, "onset_to_takeover_s": 5.0,
         "handback_s": 10 * 0.05, "reference_position": [[1.0, 2.0]] * 10,
         "reference_velocity": [[0.1, 0.0]] * 10}]
    path.write_text("".join(json.dumps(r) + "\n" for r in [head, *rows]))
    return path


def test_a_binary_or_utf16_recording_is_named(tmp_path):
    good = _recording(tmp_path)
    utf16 = tmp_path / "utf16.jsonl"
    utf16.write_bytes(good.read_text().encode("utf-16"))
    with pytest.raises(RecordingError, match=r"utf16\.jsonl: not a UTF-8 text file"):
        RecordedHuman(utf16)
    binary = tmp_path / "model.pt"
    binary.write_bytes(bytes(range(256)) * 4)
    with pytest.raises(RecordingError, match=r"model\.pt: not a UTF-8 text file"):
        load_recording(binary)
    bom = tmp_path / "bom.jsonl"  # a UTF-8 byte-order mark is still UTF-8 text
    bom.write_bytes(b"\xef\xbb\xbf" + good.read_bytes())
    assert len(load_recording(bom)[1]) == 1


def test_a_directory_or_missing_recording_is_one_clear_error(tmp_path):
    with pytest.raises(RecordingError, match=r": is a directory, expected a recording file"):
        RecordedHuman(tmp_path)
    with pytest.raises(RecordingError, match=r"none\.jsonl: cannot read recording: No such"):
        RecordedHuman(tmp_path / "none.jsonl")


def test_a_header_dt_that_disagrees_is_reported_as_the_header(tmp_path):
    """Recorded at 0.05 s, header edited to 0.1 s: the header is wrong, not line 2."""
    path = _recording(tmp_path, dt=0.1, lines=[
        {"episode": 0, "robot": f"robot_{r}", "time_s": 20.0, "onset_to_takeover_s": 5.0,
         "handback_s": n * 0.05, "reference_position": [[1.0, 2.0]] * n,
         "reference_velocity": [[0.1, 0.0]] * n} for r, n in ((1, 10), (2, 7))])
    # without a scenario, two lines that agree with each other show the header is wrong
    with pytest.raises(RecordingError, match=r"run\.jsonl:1: dt: the header says 0\.1 s, the "
                                             r"interventions are sampled at 0\.05 s"):
        load_recording(path)
    # replayed, the header is compared with the scenario first, before any line's duration
    with pytest.raises(RecordingError, match=r"run\.jsonl:1: dt: recorded at 0\.1 s, the "
                                             r"scenario 'paper_sim' samples at 0\.05 s"):
        RecordedHuman(path).reset(SC, 1, 3, [np.random.SeedSequence(0)])
    with pytest.raises(RecordingError, match=r"run\.jsonl:1: dt: recorded at 0\.1 s"):
        load_recording(path, dt=SC.dt)
    # one line alone: was reported as 'run1.jsonl:2: handback_s: ... at dt = 0.1 s'
    one = _recording(tmp_path, dt=0.1, name="run1.jsonl", lines=[
        {"episode": 0, "robot": "robot_1", "time_s": 20.0, "onset_to_takeover_s": 5.0,
         "handback_s": 6.0, "reference_position": [[1.0, 2.0]] * 120,
         "reference_velocity": [[0.1, 0.0]] * 120}])
    with pytest.raises(RecordingError, match=r"run1\.jsonl:1: dt: recorded at 0\.1 s"):
        RecordedHuman(one).reset(SC, 1, 3, [np.random.SeedSequence(0)])
    # a consistent recording at another dt than the scenario's: file:1:dt at reset
    other = _recording(tmp_path, dt=0.1, name="slow.jsonl", lines=[
        {"episode": 0, "robot": "robot_1", "time_s": 20.0, "onset_to_takeover_s": 5.0,
         "handback_s": 10 * 0.1, "reference_position": [[1.0, 2.0]] * 10,
         "reference_velocity": [[0.1, 0.0]] * 10}])
    human = RecordedHuman(other)
    with pytest.raises(RecordingError, match=r"slow\.jsonl:1: dt: recorded at 0\.1 s"):
        human.reset(SC, 1, 3, [np.random.SeedSequence(0)])


def _reset(human, episodes=1):
    for _ in range(episodes):
        human.reset(SC, 1, 3, [np.random.SeedSequence(0)])


def test_a_recording_of_another_scenario_warns(tmp_path):
    path = _recording(tmp_path, header={"scenario": "paper_experiment"})
    with pytest.warns(UserWarning, match=r"run\.jsonl:1: scenario: recorded in "
                                         r"'paper_experiment', replayed in 'paper_sim'"):
        _reset(RecordedHuman(path))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        _reset(RecordedHuman(_recording(tmp_path, name="same.jsonl")))


def test_replaying_more_episodes_than_recorded_warns(tmp_path):
    human = RecordedHuman(_recording(tmp_path))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        _reset(human)  # episode 0 is in the file
    with pytest.warns(UserWarning, match=r"run\.jsonl: episode 1: no recorded intervention"):
        _reset(human)
    empty = RecordedHuman(_recording(tmp_path, lines=[], name="empty.jsonl"))
    with pytest.warns(UserWarning, match=r"empty\.jsonl: episode 0: no recorded intervention"):
        _reset(empty)


def test_a_recorded_episode_without_interventions_is_not_a_warning(tmp_path):
    """The recorder writes how many episodes it saw: an episode nobody had to help in is
    part of the recording."""
    path = tmp_path / "run.jsonl"
    rec = InterventionRecorder(path, SC)
    for _ in range(2):
        rec.reset()
    rec.save()
    header, rows = load_recording(path)
    assert header["episodes"] == 2 and rows == []
    human = RecordedHuman(path)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        _reset(human, 2)
    with pytest.warns(UserWarning, match=r"episode 2: no recorded intervention .* 2 "
                                         r"episode\(s\)"):
        _reset(human)


def test_save_recording_still_writes_a_valid_file(tmp_path):
    path = tmp_path / "x.jsonl"
    save_recording(path, "paper_sim", 0.05, [])
    assert load_recording(path)[0]["dt"] == 0.05


def test_a_robot_in_distress_in_an_episode_the_recording_holds_nothing_for_warns(tmp_path):
    # the file holds one intervention, for episode 5 of 6; replaying episode 0 was "no human
    # at all" without a word
    from hmrcs_marl.agents.fsa import FSASupervisor
    from hmrcs_marl.envs import hmrcs_v0
    from hmrcs_marl.human_models.recorded import RecordingWarning

    line = {"episode": 5, "robot": "robot_1", "time_s": 20.0, "onset_to_takeover_s": 5.0,
            "handback_s": 10 * 0.05, "reference_position": [[1.0, 2.0]] * 10,
            "reference_velocity": [[0.1, 0.0]] * 10}
    path = _recording(tmp_path, lines=[line], header={"episodes": 6})
    env = hmrcs_v0.parallel_env(human=RecordedHuman(path), max_cycles=700)
    fsa = FSASupervisor(env.scenario)
    obs, infos = env.reset(seed=0)
    with pytest.warns(RecordingWarning, match=r"run\.jsonl: episode 0: robot_\d is in distress"
                                              r".*holds some for episode\(s\) \[5\]") as caught:
        while env.agents:
            obs, _, _, _, infos = env.step(fsa.act(obs, infos))
    assert len([w for w in caught if issubclass(w.category, RecordingWarning)]) == 1  # once


# ---------------------------------------------------------------------- checkpoints
def _not_checkpoints(tmp_path) -> dict[str, object]:
    """Files that are no checkpoint: text, a plain pickle, torch files holding objects."""
    import pickle

    import torch

    files = {"text": tmp_path / "notes.pt", "pickle": tmp_path / "pickled.pt",
             "objects": tmp_path / "objects.pt", "numpy": tmp_path / "numpy.pt"}
    files["text"].write_text("step,loss\n0,1.0\n")
    files["pickle"].write_bytes(pickle.dumps({"format": "hmrcs-rlts-checkpoint"}))
    torch.save({"format": "hmrcs-ppo-supervisor", "hook": pickle.PicklingError},
               files["objects"])
    torch.save({"format": "hmrcs-rlts-checkpoint", "epsilon": np.zeros(3)}, files["numpy"])
    return files


@pytest.mark.parametrize("kind", ["rlts", "ppo"])
def test_a_file_that_is_no_checkpoint_is_named_without_torchs_unsafe_advice(tmp_path, kind):
    for what, path in _not_checkpoints(tmp_path).items():
        code, out, err = run("eval", "--supervisor", f"{kind}:{path}", "--seeds", "0")
        assert code == 2 and out == "", what
        assert err.startswith(f"hmrcs eval: error: {path}: not a readable ") and err.count(
            "\n") == 1, err
        assert "weights_only" not in err and "allow_pickle" not in err, err


@pytest.mark.parametrize("state, message", [
    ({}, "missing field 'obs_dim'"),
    ({"obs_dim": "21"}, "obs_dim: expected a positive integer, got '21'"),
    ({"hidden_dims": [64, 0]}, "hidden_dims: expected a list of positive integers"),
    ({"decision_interval": 0}, "decision_interval: expected a positive integer, got 0"),
    ({"actor": {}}, "actor.obs_normalizer._mean: expected a tensor of shape [1, 21]"),
    ({"obs_dim": 10**9, "hidden_dims": [10**9]}, "obs_dim: the supervisor was made for "
                                                 "1000000000, the env has 21"),
    ({"observation": {"layout": "hex", "nearest_obstacles": 8, "nearest_robots": 4}},
     "observation: expected a table of [observation] fields"),
    ({"observation": {"layout": "nearest"}}, "observation: expected a table of [observation]"),
])
def test_a_ppo_supervisor_with_a_bad_field_is_one_line_naming_file_and_field(tmp_path, state,
                                                                            message):
    import torch

    from hmrcs_marl.checkpoints import shipped_checkpoint

    good = torch.load(shipped_checkpoint("ppo_paper_sim.pt"), map_location="cpu",
                      weights_only=True)
    bad = {**good, **state} if state else {"format": good["format"]}
    path = tmp_path / "supervisor.pt"
    torch.save(bad, path)
    code, out, err = run("eval", "--supervisor", f"ppo:{path}", "--seeds", "0")
    assert code == 2 and err.startswith(f"hmrcs eval: error: {path}: {message}"), err
    assert err.count("\n") == 1 and "weights_only" not in err, err
