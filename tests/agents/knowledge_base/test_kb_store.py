"""The knowledge-base file: persistence across processes, crash safety, bad files, the CLI."""

from __future__ import annotations

import functools
import json
import math
import os
import re
import signal
import sqlite3
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest
from helpers.kb import MEMORY_SRC, memory

from hmrcs_marl.agents.knowledge_base.agent import KnowledgeBaseAgent
from hmrcs_marl.agents.knowledge_base.store import (
    SCHEMA_VERSION,
    KnowledgeBaseError,
    KnowledgeBaseStore,
    Memory,
    export_recording,
    fingerprint,
)
from hmrcs_marl.cli.main import main
from hmrcs_marl.human_models import load_recording, make_human


def _child(code: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-c", MEMORY_SRC + textwrap.dedent(code)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


# ---------------------------------------------------------------------- round trip
def test_round_trip_and_wal(tmp_path):
    path = tmp_path / "kb.sqlite"
    with KnowledgeBaseStore(path) as store:
        ids = [store.add(memory(i)) for i in range(3)]
        assert store.conn.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    with KnowledgeBaseStore(path, readonly=True) as store:
        back = store.memories()
    assert [m.id for m in back] == ids
    want = memory(1)
    got = back[1]
    for name in ("gamma", "control", "key_obstacles", "path", "reference_position"):
        np.testing.assert_array_equal(getattr(got, name), getattr(want, name))
    assert (got.robot, got.episode, got.time_s) == (want.robot, want.episode, want.time_s)
    assert np.isnan(got.confidence)


def test_a_second_process_starts_with_what_the_first_learned(tmp_path):
    """Process 1 memorizes and trains; process 2 (this one) loads the same LSTM."""
    path = tmp_path / "kb.sqlite"
    child = _child(f"""
        import json, numpy as np
        from hmrcs_marl.agents.knowledge_base.agent import KnowledgeBaseAgent
        from hmrcs_marl.agents.knowledge_base.situation import MemoryIndex
        from hmrcs_marl.human_models import make_human
        kb = KnowledgeBaseAgent(make_human("scripted"), store={str(path)!r},
                                config={{"epochs": 30}})
        m = memory(0)
        kb.store.add(m)
        kb.index = MemoryIndex([m])
        kb.train(0)
        print(json.dumps(kb.control(m.gamma[None, :6], 0).tolist()))
    """)
    out, err = child.communicate(timeout=300)
    assert child.returncode == 0, err
    kb = KnowledgeBaseAgent(make_human("scripted"), store=path, config={"epochs": 30})
    assert len(kb.index) == 1 and 0.0 <= kb.index.confidence[0] <= 1.0
    np.testing.assert_array_equal(kb.control(memory(0).gamma[None, :6], 0),
                                  np.array(json.loads(out)))
    kb.close()


# ---------------------------------------------------------------------- SIGKILL
@pytest.mark.slow
@pytest.mark.parametrize("delay", [0.0, 0.07, 0.31])
def test_sigkill_during_recording_and_training_loses_no_committed_intervention(tmp_path,
                                                                               delay):
    path = tmp_path / "kb.sqlite"
    child = _child(f"""
        from hmrcs_marl.agents.knowledge_base.agent import KnowledgeBaseAgent
        from hmrcs_marl.agents.knowledge_base.situation import MemoryIndex
        from hmrcs_marl.human_models import make_human
        kb = KnowledgeBaseAgent(make_human("scripted"), store={str(path)!r},
                                config={{"epochs": 3}})
        for i in range(100000):
            m = memory(i)
            kb.store.add(m)  # one transaction
            print("committed", m.id, flush=True)
            kb.index = MemoryIndex([*kb.index.memories, m])
            kb.train(0)  # writes the LSTM, its losses and the confidences: one transaction
    """)
    committed = []
    try:
        while len(committed) < 3:
            line = child.stdout.readline()
            assert line, child.stderr.read()
            committed.append(int(line.split()[1]))
        time.sleep(delay)
        os.kill(child.pid, signal.SIGKILL)
        child.wait(timeout=60)
        committed += [int(ln.split()[1]) for ln in child.stdout.read().splitlines()]
    finally:
        if child.poll() is None:
            child.kill()
    assert child.returncode == -signal.SIGKILL
    with KnowledgeBaseStore(path) as store:  # opens (and checks) after the crash
        ids = [m.id for m in store.memories()]
        assert store.conn.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
    assert set(committed) <= set(ids)
    kb = KnowledgeBaseAgent(make_human("scripted"), store=path)  # the LSTM loads too
    assert len(kb.index) == len(ids)
    kb.close()


@pytest.mark.slow
def test_sigkill_during_the_first_training_then_a_rerun_stores_the_intervention_once(tmp_path):
    """A run killed while its first LSTM trains has stored the intervention, not the LSTM.
    Run again on the same file, the same episode hands the same robot to the human: that
    intervention is the stored one (one memory, not two), and the LSTM is trained on it."""
    path = tmp_path / "kb.sqlite"
    run = textwrap.dedent(f"""
        import sys
        from hmrcs_marl.agents.knowledge_base.agent import KnowledgeBaseAgent
        from hmrcs_marl.eval.runner import evaluate
        from hmrcs_marl.human_models import make_human
        kb = KnowledgeBaseAgent(make_human("scripted"), store={str(path)!r},
                                config={{"epochs": int(sys.argv[1])}})
        evaluate("paper_sim", "fsa", kb, [0])
        kb.close()
    """)
    child = subprocess.Popen([sys.executable, "-c", run, "100000"], stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 600
        while True:  # the intervention committed, its LSTM not: training
            assert child.poll() is None, child.stderr.read()
            assert time.monotonic() < deadline
            if path.exists():
                try:
                    with KnowledgeBaseStore(path, readonly=True) as store:
                        if store.count() and not store.load_lstms():
                            break
                except (KnowledgeBaseError, sqlite3.Error):
                    pass  # being created
            time.sleep(0.05)
        os.kill(child.pid, signal.SIGKILL)
        child.wait(timeout=60)
    finally:
        if child.poll() is None:
            child.kill()
    assert child.returncode == -signal.SIGKILL
    with KnowledgeBaseStore(path, readonly=True) as store:
        (killed,) = store.memories()
        assert math.isnan(killed.confidence) and store.load_lstms() == {}
    again = subprocess.run([sys.executable, "-c", run, "20"], capture_output=True, text=True,
                           timeout=900)
    assert again.returncode == 0, again.stderr
    with KnowledgeBaseStore(path, readonly=True) as store:
        mems = store.memories()
        lstms = store.load_lstms()
    same = [m for m in mems if (m.robot, m.episode, m.time_s) == (killed.robot, killed.episode,
                                                                   killed.time_s)]
    assert [m.id for m in same] == [killed.id]  # one memory, the one stored before the kill
    assert len({(m.robot, m.episode, m.time_s) for m in mems}) == len(mems)
    assert all(0.0 <= m.confidence <= 1.0 for m in mems)  # every memory trained on
    assert killed.situation in lstms


# ---------------------------------------------------------------------- bad files
def _unchanged(path, action):
    before = path.read_bytes()
    with pytest.raises(KnowledgeBaseError) as err:
        action()
    assert path.read_bytes() == before
    return str(err.value)


def test_not_a_knowledge_base_is_never_overwritten(tmp_path):
    empty = tmp_path / "empty.sqlite"
    empty.write_bytes(b"")
    assert "empty file" in _unchanged(empty, lambda: KnowledgeBaseStore(empty))
    text = tmp_path / "notes.txt"
    text.write_text("my precious notes\n")
    msg = _unchanged(text, lambda: KnowledgeBaseStore(text))
    assert "notes.txt" in msg and "not an SQLite database" in msg
    other = tmp_path / "other.sqlite"
    con = sqlite3.connect(other)
    con.execute("CREATE TABLE t (x)")
    con.commit()
    con.close()
    assert "not an hmrcs knowledge base" in _unchanged(other, lambda: KnowledgeBaseStore(other))
    with pytest.raises(KnowledgeBaseError, match="is a directory"):
        KnowledgeBaseStore(tmp_path)
    with pytest.raises(KnowledgeBaseError, match="does not exist"):
        KnowledgeBaseStore(tmp_path / "no" / "kb.sqlite")
    with pytest.raises(KnowledgeBaseError, match="no such knowledge-base file"):
        KnowledgeBaseStore(tmp_path / "missing.sqlite", readonly=True)


def test_newer_schema_version_is_refused(tmp_path):
    path = tmp_path / "kb.sqlite"
    with KnowledgeBaseStore(path) as store:
        store.add(memory(0))
        store.conn.execute("UPDATE meta SET value = ? WHERE key = 'schema_version'",
                           (str(SCHEMA_VERSION + 1),))
    msg = _unchanged(path, lambda: KnowledgeBaseStore(path))
    assert f"schema version {SCHEMA_VERSION + 1} is newer" in msg


# the schemas of older files, frozen as they were written
_SCHEMA_V2 = """
CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE interventions (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    robot TEXT NOT NULL,
    scenario TEXT NOT NULL,
    episode INTEGER NOT NULL,
    time_s REAL NOT NULL,
    onset_to_takeover_s REAL NOT NULL,
    duration_s REAL NOT NULL,
    dt REAL NOT NULL,
    handback TEXT NOT NULL,
    origin BLOB NOT NULL,
    heading BLOB NOT NULL,
    key_obstacles BLOB NOT NULL,
    key_error BLOB NOT NULL,
    key_potential REAL NOT NULL,
    gamma BLOB NOT NULL,
    control BLOB NOT NULL,
    reference_position BLOB NOT NULL,
    reference_velocity BLOB NOT NULL,
    path BLOB NOT NULL,
    envelope_obstacles BLOB NOT NULL,
    max_tracking_error REAL NOT NULL,
    confidence REAL,
    created_unix REAL NOT NULL,
    situation INTEGER NOT NULL DEFAULT 0
);
CREATE TABLE lstm (
    situation INTEGER PRIMARY KEY,
    state BLOB NOT NULL,
    trained_on INTEGER NOT NULL,
    runs INTEGER NOT NULL,
    updated_unix REAL NOT NULL
);
CREATE TABLE training_loss (
    run INTEGER NOT NULL,
    epoch INTEGER NOT NULL,
    loss REAL NOT NULL,
    learning_rate REAL NOT NULL,
    situation INTEGER NOT NULL DEFAULT 0,
    PRIMARY KEY (run, epoch)
);
"""
# version 1: one LSTM for every intervention, no situations
_SCHEMA_V1_CHANGES = [("    situation INTEGER NOT NULL DEFAULT 0\n", ""),
                      ("created_unix REAL NOT NULL,\n", "created_unix REAL NOT NULL\n"),
                      ("situation INTEGER PRIMARY KEY", "id INTEGER PRIMARY KEY CHECK (id = 1)"),
                      ("    learning_rate REAL NOT NULL,\n    situation INTEGER NOT NULL "
                       "DEFAULT 0,\n", "    learning_rate REAL NOT NULL,\n")]


def _old_file(path, version, copies=1):
    from hmrcs_marl.agents.knowledge_base import store as kb_store

    schema = _SCHEMA_V2
    if version == 1:
        for old, new in _SCHEMA_V1_CHANGES:
            assert old in schema
            schema = schema.replace(old, new)
    con = sqlite3.connect(path)
    con.executescript(schema)
    con.executemany("INSERT INTO meta VALUES (?, ?)",
                    [("format", "hmrcs-knowledge-base"), ("schema_version", str(version))])
    blobs = {a: kb_store._to_blob(getattr(memory(0), a)) for a in kb_store._ARRAYS}
    for _ in range(copies):  # older versions stored a rerun's intervention again
        con.execute(f"INSERT INTO interventions (robot, scenario, episode, time_s, "
                    f"onset_to_takeover_s, duration_s, dt, handback, {', '.join(blobs)}, "
                    f"key_potential, max_tracking_error, confidence, created_unix) VALUES "
                    f"('robot_0', 'paper_sim', 0, 10, 2.5, 2, 0.05, 'trap_cleared', "
                    f"{', '.join('?' * len(blobs))}, 0.01, 4.2, 0.9, 0)", list(blobs.values()))
    con.execute(f"INSERT INTO lstm VALUES ({1 if version == 1 else 0}, ?, 1, 1, 0)",
                (b"the one lstm",))
    if version == 1:
        con.execute("INSERT INTO training_loss VALUES (1, 0, 0.5, 0.001)")
    else:
        con.execute("INSERT INTO training_loss VALUES (1, 0, 0.5, 0.001, 0)")
    con.commit()
    con.close()


def _version_1_file(path):
    _old_file(path, 1)


def test_a_version_1_file_reads_as_situation_0_and_upgrades_in_place(tmp_path):
    path = tmp_path / "kb.sqlite"
    _version_1_file(path)
    before = path.read_bytes()
    with KnowledgeBaseStore(path, readonly=True) as store:  # read-only: read as is
        assert store.version == 1 and [m.situation for m in store.memories()] == [0]
        assert store.load_lstms() == {0: (b"the one lstm", 1)}
        assert store.training_situations() == {1: 0}
    assert path.read_bytes() == before
    with KnowledgeBaseStore(path) as store:  # for writing: upgraded, one transaction
        assert store.version == SCHEMA_VERSION == 3
        assert [m.situation for m in store.memories()] == [0]
        assert store.load_lstms() == {0: (b"the one lstm", 1)}
        assert store.new_situation() == 1
        m = memory(1)
        m.situation = 1
        store.add(m)
        store.save_lstm(1, b"lstm of situation 1", 1, [0.4], [0.001], {m.id: 0.8})
    with KnowledgeBaseStore(path) as store:
        assert dict(store.conn.execute("SELECT key, value FROM meta"))["schema_version"] == "3"
        assert [(m.situation, m.confidence) for m in store.memories()] == [(0, 0.9), (1, 0.8)]
        assert store.load_lstms() == {0: (b"the one lstm", 1), 1: (b"lstm of situation 1", 1)}
        assert store.training_situations() == {1: 0, 2: 1}
        assert store.new_situation() == 2


def test_a_version_2_file_gets_fingerprints_on_upgrade(tmp_path):
    """Version 2 had no fingerprints: opened for writing, every intervention gets its own
    (a copy a rerun stored twice keeps it empty: nothing is deleted), in one transaction;
    from then on the same intervention is stored once."""
    path = tmp_path / "kb.sqlite"
    _old_file(path, 2, copies=2)
    before = path.read_bytes()
    with KnowledgeBaseStore(path, readonly=True) as store:  # read-only: read as is
        assert store.version == 2 and [m.fingerprint for m in store.memories()] == [None] * 2
    assert path.read_bytes() == before
    with KnowledgeBaseStore(path) as store:
        assert store.version == SCHEMA_VERSION
        stored = store.memories()
        assert stored[0].fingerprint == fingerprint(stored[0]) and stored[1].fingerprint is None
        assert store.add(memory(0)) == 1 and store.count() == 2  # memory(0) is row 1
        assert store.add(memory(1)) == 3 and store.add(memory(1)) == 3
    with KnowledgeBaseStore(path) as store:
        assert store.count() == 3 and store.load_lstms() == {0: (b"the one lstm", 1)}


def test_corrupt_file_is_refused(tmp_path):
    path = tmp_path / "kb.sqlite"
    with KnowledgeBaseStore(path) as store:
        for i in range(20):
            store.add(memory(i))
    with sqlite3.connect(path) as con:
        con.execute("PRAGMA wal_checkpoint(TRUNCATE)")
    data = bytearray(path.read_bytes())
    page = 4096
    data[2 * page: 4 * page] = os.urandom(2 * page)  # garble two pages past the header
    path.write_bytes(bytes(data))
    msg = _unchanged(path, lambda: KnowledgeBaseStore(path).memories())
    assert "kb.sqlite" in msg and ("corrupt" in msg or "not a stored array" in msg)


def test_a_bad_field_names_the_intervention(tmp_path):
    path = tmp_path / "kb.sqlite"
    with KnowledgeBaseStore(path) as store:
        store.add(memory(0))
        store.conn.execute("UPDATE interventions SET control = ? WHERE id = 1",
                           (b"\x93NUMPY garbage",))
    with KnowledgeBaseStore(path) as store, pytest.raises(
            KnowledgeBaseError, match=r"interventions\.control of intervention 1: not a stored"):
        store.memories()


# ---------------------------------------------------------------------- CLI
def test_cli_list_show_export_clear(tmp_path, capsys):
    path = tmp_path / "kb.sqlite"
    with KnowledgeBaseStore(path) as store:
        for i in range(2):
            store.add(memory(i))
    assert main(["kb", "list", str(path)]) == 0
    out = capsys.readouterr().out
    assert "2 intervention(s)" in out and "robot_1" in out
    assert main(["kb", "show", str(path), "2"]) == 0
    shown = json.loads(capsys.readouterr().out)
    assert shown["id"] == 2 and shown["steps"] == 40
    assert main(["kb", "show", str(path), "7"]) == 2
    assert "no intervention 7" in capsys.readouterr().err
    rec = tmp_path / "memory.jsonl"
    assert main(["kb", "export", str(path), str(rec)]) == 0
    header, interventions = load_recording(rec)  # the recorded-human format, validated
    assert header["scenario"] == "paper_sim" and len(interventions) == 2
    np.testing.assert_array_equal(interventions[1]["reference_velocity"],
                                  memory(1).reference_velocity)
    assert main(["kb", "clear", str(path)]) == 2
    assert "without --yes" in capsys.readouterr().err
    assert main(["kb", "clear", str(path), "--yes"]) == 0
    with KnowledgeBaseStore(path) as store:
        assert store.count() == 0
    bad = tmp_path / "bad.sqlite"
    bad.write_text("x")
    assert main(["kb", "list", str(bad)]) == 2
    assert "not an SQLite database" in capsys.readouterr().err
    assert main(["eval", "--kb", str(bad), "--seeds", "0"]) == 2  # refused before running
    assert "bad.sqlite: not a knowledge base" in capsys.readouterr().err
    assert bad.read_text() == "x"


def test_export_refuses_mixed_scenarios(tmp_path):
    path = tmp_path / "kb.sqlite"
    with KnowledgeBaseStore(path) as store:
        store.add(memory(0))
        m = memory(1)
        m.scenario = "paper_experiment"
        store.add(m)
        with pytest.raises(KnowledgeBaseError, match="several scenarios"):
            export_recording(store, tmp_path / "x.jsonl")
        assert export_recording(store, tmp_path / "x.jsonl", "paper_experiment") == 1


def test_memory_dataclass_steps():
    m = memory(0, n=12)
    assert isinstance(m, Memory) and m.steps == 12 and m.gamma.shape == (17, 5)


# ---------------------------------------------------------------------- write access
def _a_kb(path, n=1):
    with KnowledgeBaseStore(path) as store:
        for i in range(n):
            store.add(memory(i))
    with sqlite3.connect(path) as con:  # all in the main file: byte comparisons hold
        con.execute("PRAGMA wal_checkpoint(TRUNCATE)")


def test_a_read_only_file_is_refused_when_opened_for_writing(tmp_path):
    """A user who made the file read-only (chmod 444) means "do not write it": refused at
    open, with the reason, even for root (who could write it)."""
    path = tmp_path / "kb.sqlite"
    _a_kb(path)
    path.chmod(0o444)
    try:
        msg = _unchanged(path, lambda: KnowledgeBaseStore(path))
        assert "kb.sqlite: read-only file" in msg and "readonly" not in msg
        with KnowledgeBaseStore(path, readonly=True) as store:  # reading it is fine
            assert store.count() == 1
    finally:
        path.chmod(0o644)


def test_a_read_only_folder_is_refused_when_opened_for_writing(tmp_path):
    """SQLite writes its -wal and -shm files beside the knowledge base."""
    folder = tmp_path / "ro"
    folder.mkdir()
    path = folder / "kb.sqlite"
    _a_kb(path)
    for name in ("kb.sqlite-wal", "kb.sqlite-shm"):
        (folder / name).unlink(missing_ok=True)
    folder.chmod(0o555)
    try:
        msg = _unchanged(path, lambda: KnowledgeBaseStore(path))
        assert f"folder {folder} is read-only" in msg
        with pytest.raises(KnowledgeBaseError, match="new.sqlite: .*read-only"):
            KnowledgeBaseStore(folder / "new.sqlite")
        assert not (folder / "new.sqlite").exists()
    finally:
        folder.chmod(0o755)


def test_a_knowledge_base_on_a_read_only_mount_is_refused_at_open(tmp_path):
    """A read-only file system (here a tmpfs remounted read-only in a private mount
    namespace) stops root too: refused at open, with the reason."""
    folder = tmp_path / "mnt"
    folder.mkdir()
    script = textwrap.dedent(f"""
        from hmrcs_marl.agents.knowledge_base.store import KnowledgeBaseError, KnowledgeBaseStore
        KnowledgeBaseStore({str(folder / "kb.sqlite")!r}).close()
        import subprocess
        subprocess.run(["mount", "-o", "remount,ro", {str(folder)!r}], check=True)
        with KnowledgeBaseStore({str(folder / "kb.sqlite")!r}, readonly=True) as store:
            assert store.count() == 0
        try:
            KnowledgeBaseStore({str(folder / "kb.sqlite")!r})
        except KnowledgeBaseError as err:
            print(err)
    """)
    res = subprocess.run(["unshare", "--mount", "sh", "-c",
                          f'mount -t tmpfs tmpfs "{folder}" && exec "$0" -c "$1"',
                          sys.executable, script], capture_output=True, text=True, timeout=120)
    if res.returncode != 0 and "mount" in res.stderr.split("Traceback")[0]:
        pytest.skip(f"no private mount namespace here: {res.stderr.strip()[:200]}")
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip() == f"{folder / 'kb.sqlite'}: on a read-only file system"


def test_a_file_another_process_is_writing_is_refused_at_open_not_mid_run(tmp_path):
    """The write probe at open: a file that cannot be written now (here: another process
    holds its write lock) is refused with the reason, as a KnowledgeBaseError; a write that
    fails later is one too, never a raw sqlite3 error."""
    path = tmp_path / "kb.sqlite"
    _a_kb(path)
    writer = KnowledgeBaseStore(path, timeout=0.1)
    other = sqlite3.connect(path, isolation_level=None)
    other.execute("BEGIN IMMEDIATE")
    try:
        with pytest.raises(KnowledgeBaseError, match=r"kb\.sqlite: cannot write: database is "
                                                     "locked"):
            KnowledgeBaseStore(path, timeout=0.1)
        with pytest.raises(KnowledgeBaseError, match=r"kb\.sqlite: cannot write: database is "
                                                     "locked"):
            writer.add(memory(5))
    finally:
        other.execute("ROLLBACK")
        other.close()
    assert writer.add(memory(5)) == 2  # the lock gone, it writes
    writer.close()


# ---------------------------------------------------------------------- column types
@pytest.mark.parametrize(("table", "update", "message"), [
    ("interventions", "SET time_s = 'abc' WHERE id = 2",
     r"interventions row 2: time_s: expected REAL, got text"),
    ("interventions", "SET episode = 1.5 WHERE id = 1",
     r"interventions row 1: episode: expected INTEGER, got real"),
    ("interventions", "SET control = 'x' WHERE id = 2",
     r"interventions row 2: control: expected BLOB, got text"),
    ("interventions", "SET robot = x'07' WHERE id = 1",  # (a number would become text)
     r"interventions row 1: robot: expected TEXT, got blob"),
    ("interventions", "SET confidence = 'high' WHERE id = 1",
     r"interventions row 1: confidence: expected REAL or NULL, got text"),
    ("training_loss", "SET loss = 'low'", r"training_loss row 1: loss: expected REAL, got text"),
    ("lstm", "SET trained_on = 'many'", r"lstm row 0: trained_on: expected INTEGER, got text"),
])
def test_a_value_of_the_wrong_type_is_refused_at_open(tmp_path, table, update, message):
    path = tmp_path / "kb.sqlite"
    with KnowledgeBaseStore(path) as store:
        for i in range(2):
            store.add(memory(i))
        store.save_lstm(0, b"weights", 2, [0.5], [1e-3], {1: 0.9})
    con = sqlite3.connect(path)
    con.execute(f"UPDATE {table} {update}")
    con.commit()
    con.execute("PRAGMA wal_checkpoint(TRUNCATE)")
    con.close()
    for readonly in (True, False):
        msg = _unchanged(path, functools.partial(KnowledgeBaseStore, path, readonly=readonly))
        assert re.search(r"kb\.sqlite: " + message, msg), msg


def test_eval_refuses_a_knowledge_base_with_text_in_a_real_column(tmp_path, capsys):
    """Accepted and written to before, then `kb list` failed with a format error."""
    path = tmp_path / "kb.sqlite"
    _a_kb(path)
    con = sqlite3.connect(path)
    con.execute("UPDATE interventions SET time_s = 'abc'")
    con.commit()
    con.execute("PRAGMA wal_checkpoint(TRUNCATE)")
    con.close()
    before = path.read_bytes()
    assert main(["eval", "--kb", str(path), "--seeds", "0"]) == 2  # refused before running
    assert ("kb.sqlite: interventions row 1: time_s: expected REAL, got text 'abc'"
            in capsys.readouterr().err)
    assert path.read_bytes() == before


def test_a_missing_column_is_refused_at_open(tmp_path):
    path = tmp_path / "kb.sqlite"
    _a_kb(path)
    con = sqlite3.connect(path)
    con.execute("ALTER TABLE interventions DROP COLUMN handback")
    con.commit()
    con.close()
    msg = _unchanged(path, lambda: KnowledgeBaseStore(path, readonly=True))
    assert "kb.sqlite: interventions: missing column(s) handback" in msg


def test_type_validation_takes_as_many_queries_for_ten_thousand_memories_as_for_one(
        tmp_path, monkeypatch):
    """One query per table, not one per row: opening a knowledge base of 10 000 memories
    runs the same SQL statements as opening one of a single memory (counted on every
    connection the store makes; no timer, which a loaded machine would make flaky)."""
    statements: list[str] = []
    connect = sqlite3.connect

    def counted(*args, **kw):
        con = connect(*args, **kw)
        con.set_trace_callback(statements.append)
        return con

    def opened(path) -> list[str]:
        statements.clear()
        with monkeypatch.context() as m:
            m.setattr(sqlite3, "connect", counted)
            with KnowledgeBaseStore(path, readonly=True) as store:
                n = store.count()
        return [n, *statements]

    path = tmp_path / "kb.sqlite"
    with KnowledgeBaseStore(path) as store:
        store.add(memory(0, n=5))
    one = opened(path)
    con = sqlite3.connect(path)
    cols = [r[1] for r in con.execute("PRAGMA table_info(interventions)")
            if r[1] not in ("id", "fingerprint")]
    for _ in range(14):  # copies of the one row (their fingerprints left empty)
        con.execute(f"INSERT INTO interventions ({', '.join(cols)}) SELECT {', '.join(cols)} "
                    "FROM interventions LIMIT 10000 - (SELECT COUNT(*) FROM interventions)")
    con.commit()
    con.close()
    many = opened(path)
    assert (one[0], many[0]) == (1, 10_000)
    assert many[1:] == one[1:] and len(one) > 3, (len(one), len(many))
