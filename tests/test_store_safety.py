"""The sweep results store and the knowledge base never write a file that is not theirs (a
knowledge base given to hmrcs sweep run, a sweep store given to hmrcs kb, any other file:
refused, every byte unchanged); the sweep store's errors are one line naming the file; one
driver per results folder; a SIGKILLed driver leaves no process behind; the caps on a
sweep's cells and on a knowledge base's blobs; the grid's duplicate, unknown-choice and
checkpoint values. Real SQLite files and real processes."""

from __future__ import annotations

import hashlib
import os
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from helpers import ROOT
from helpers.cli import run
from helpers.kb import memory
from helpers.procs import descendants, traced_peak
from helpers.scenes import write_text

from hmrcs_marl.agents.knowledge_base.store import (
    MAX_ARRAY_BYTES,
    KnowledgeBaseError,
    KnowledgeBaseStore,
)
from hmrcs_marl.eval.sweep.backends import LOCK_FILE, run_sweep
from hmrcs_marl.eval.sweep.spec import MAX_CELLS, SweepError, load_sweep
from hmrcs_marl.eval.sweep.store import SweepStore

TINY = '[sweep]\nname = "tiny"\nseeds = "0-1"\n[sweep.grid]\n"scenario.horizon" = [1.0]\n'


def _digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _one_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


def _spec(tmp_path: Path, text: str = TINY, name: str = "spec.toml") -> Path:
    return write_text(tmp_path, text, name)


def _kb(path: Path) -> Path:
    with KnowledgeBaseStore(path) as store:
        store.add(memory(0))
    with sqlite3.connect(path) as con:  # all in the main file: the bytes are the data
        con.execute("PRAGMA wal_checkpoint(TRUNCATE)")
    return path


def _sweep_store(tmp_path: Path) -> Path:
    out = tmp_path / "done"
    run_sweep(load_sweep(_spec(tmp_path)), out, backend="serial", progress=False)
    return out / "results.sqlite"


def _foreign(tmp_path: Path, kind: str) -> Path:
    """A file that is not a results store: a knowledge base, another SQLite, text, empty."""
    path = tmp_path / f"{kind}.file"
    if kind == "kb":
        _kb(path)
    elif kind == "sqlite":
        with sqlite3.connect(path) as con:
            con.execute("CREATE TABLE meta (key TEXT, value TEXT)")
            con.execute("INSERT INTO meta VALUES ('format', 'mine')")
        con.close()
    elif kind == "text":
        path.write_text("my precious notes\n")
    else:
        path.write_bytes(b"")
    return path


# --------------------------------------------------------------------------- 1. identify first


@pytest.mark.parametrize("kind, link", [("kb", False), ("kb", True), ("sqlite", False),
                                        ("text", False), ("empty", False)])
def test_sweep_run_refuses_a_file_that_is_not_a_results_store_unchanged(tmp_path, kind, link):
    target = _foreign(tmp_path, kind)
    out = tmp_path / "out"
    out.mkdir()
    store = out / "results.sqlite"
    if link:
        store.symlink_to(target)
    else:
        os.link(target, store)  # the same file: its bytes are checked below
    before = _digest(target)
    code, _, err = run("sweep", "run", _spec(tmp_path), "--out", out, "--backend", "serial",
                       "--quiet")
    line = _one_line(err)
    assert code == 2 and str(store) in line and "use another --out" in line, line
    assert "not a sweep results store" in line or "not an SQLite database" in line, line
    assert _digest(target) == before
    assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith(target.name)) == [
        target.name]  # no -wal, -shm or journal beside it
    for cmd in (("sweep", "report", out), ("sweep", "export", out, "--csv", tmp_path / "x")):
        code, _, err = run(*cmd)
        assert code == 2 and str(store) in _one_line(err)
        assert _digest(target) == before


@pytest.mark.parametrize("kind", ["sweep", "sqlite", "text"])
def test_kb_commands_refuse_a_sweep_store_or_any_other_file_unchanged(tmp_path, kind):
    path = _sweep_store(tmp_path) if kind == "sweep" else _foreign(tmp_path, kind)
    before = _digest(path)
    siblings = sorted(p.name for p in path.parent.iterdir())
    for cmd in (("list", path), ("show", path, "1"), ("export", path, tmp_path / "m.jsonl"),
                ("clear", path, "--yes")):
        code, _, err = run("kb", *cmd)
        assert code == 2 and str(path) in _one_line(err), (cmd, err)
        assert _digest(path) == before, cmd
        assert sorted(p.name for p in path.parent.iterdir()) == siblings, cmd
    with pytest.raises(KnowledgeBaseError):
        KnowledgeBaseStore(path)  # hmrcs eval --kb's open
    assert _digest(path) == before


# --------------------------------------------------------------------------- 2. one line


def _corrupt(path: Path) -> None:
    """Garble an interior page of a store (every row in the main file first)."""
    with sqlite3.connect(path) as con:
        con.execute("PRAGMA wal_checkpoint(TRUNCATE)")
    con.close()
    data = bytearray(path.read_bytes())
    page = 4096
    assert len(data) >= 4 * page
    data[2 * page:3 * page] = b"\xa5" * page
    path.write_bytes(bytes(data))


def test_a_corrupt_results_store_is_one_line_naming_it(tmp_path):
    spec = _spec(tmp_path, TINY.replace('"0-1"', '"0-5"'))
    out = tmp_path / "out"
    run_sweep(load_sweep(spec), out, backend="serial", progress=False)
    store = out / "results.sqlite"
    _corrupt(store)
    before = _digest(store)
    for cmd in (("sweep", "run", spec, "--out", out, "--backend", "serial", "--quiet"),
                ("sweep", "report", out)):
        code, _, err = run(*cmd)
        line = _one_line(err)
        assert code == 2 and str(store) in line and "corrupt" in line, line
        assert "restore a copy" in line
    assert _digest(store) == before


def test_a_read_only_folder_with_tasks_to_run_is_refused_before_anything_runs(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    out.chmod(0o555)
    try:
        code, _, err = run("sweep", "run", _spec(tmp_path), "--out", out, "--backend",
                           "serial", "--quiet")
    finally:
        out.chmod(0o755)
    line = _one_line(err)
    assert code == 2 and str(out) in line and "read-only" in line and "--out" in line, line
    assert list(out.iterdir()) == []


@pytest.mark.parametrize("what", ["file", "folder"])
def test_a_finished_read_only_store_is_reported_without_a_write(tmp_path, what):
    store = _sweep_store(tmp_path)
    spec = _spec(tmp_path)
    before = _digest(store)
    names = sorted(p.name for p in store.parent.iterdir())
    target = store if what == "file" else store.parent
    mode = target.stat().st_mode
    target.chmod(0o444 if what == "file" else 0o555)
    try:
        code, out, err = run("sweep", "run", spec, "--out", store.parent, "--quiet")
        assert code == 0, err
        assert "2/2 tasks done (0 run now, 2 already there)" in out
        assert "read-only" in err and "nothing written" in err
        # the same store with a task still to run: refused, naming the file
        more = _spec(tmp_path, TINY.replace('"0-1"', '"0-2"'), "more.toml")
        code, _, err = run("sweep", "run", more, "--out", store.parent, "--quiet")
        line = _one_line(err)
        assert code == 2 and str(store) in line and "1 of 3 task(s)" in line, line
    finally:
        target.chmod(mode)
    assert _digest(store) == before
    assert sorted(p.name for p in store.parent.iterdir()) == names


def _start(spec: Path, out: Path, *flags: str) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "hmrcs_marl.cli", "sweep", "run", str(spec), "--out", str(out),
         "--quiet", *flags], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
        start_new_session=True)


def _wait(what, proc: subprocess.Popen, limit: float = 60.0):
    t0 = time.monotonic()
    while not (got := what()):
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() - t0 < limit, "timed out"
        time.sleep(0.05)
    return got


def _kill(proc: subprocess.Popen) -> None:
    """Whatever is left of a run started by _start (its own session)."""
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
    proc.wait()


def _lock_pid(out: Path) -> int | None:
    try:
        text = (out / LOCK_FILE).read_text().strip()
    except OSError:
        return None
    return int(text) if text.isdigit() else None


def test_a_second_driver_on_a_folder_is_refused_at_start_with_the_first_ones_pid(tmp_path):
    spec = _spec(tmp_path, TINY.replace('"0-1"', '"0-199"').replace("1.0", "10.0"))
    out = tmp_path / "out"
    first = _start(spec, out, "--backend", "serial")
    try:
        pid = _wait(lambda: _lock_pid(out) == first.pid and (out / "results.sqlite").exists()
                    and first.pid, first)
        code, _, err = run("sweep", "run", spec, "--out", out, "--backend", "serial",
                           "--quiet")
        line = _one_line(err)
        assert code == 2 and f"pid {pid}" in line and str(out) in line, line
        os.kill(first.pid, signal.SIGKILL)  # the lock dies with it
        first.wait()
    finally:
        _kill(first)
    small = _spec(tmp_path, TINY.replace('"0-1"', '"0"').replace("1.0", "10.0"), "s.toml")
    code, _, err = run("sweep", "run", small, "--out", out, "--backend", "serial", "--quiet")
    assert code == 0 or "holds the sweep" in err, err  # not refused by the lock
    assert "another hmrcs sweep run" not in err


def test_a_duplicate_row_is_one_line_naming_the_store(tmp_path):
    spec = load_sweep(_spec(tmp_path))
    out = tmp_path / "out"
    run_sweep(spec, out, backend="serial", progress=False)
    from hmrcs_marl.eval.sweep.tasks import plan_tasks, run_task

    task = plan_tasks(spec)[0]
    result = run_task(task.to_dict())
    with SweepStore(out / "results.sqlite") as store, pytest.raises(SweepError) as err:
        store.commit(task, result)  # as a second driver's row would
    msg = str(err.value)
    assert str(out / "results.sqlite") in msg and "UNIQUE constraint" in msg
    assert "another hmrcs sweep run" in msg and "\n" not in msg


# --------------------------------------------------------------------------- 3. no orphans


def _running(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (OSError, IndexError):
        return False
    return state not in ("Z", "X")


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_a_sigkilled_driver_leaves_no_worker_or_forkserver_behind(tmp_path):
    spec = _spec(tmp_path, TINY.replace('"0-1"', '"0-49"').replace("1.0", "10.0"))
    out = tmp_path / "out"
    driver = _start(spec, out, "--workers", "2")
    try:
        def pool():  # the forkserver and its two workers (and the resource tracker)
            procs = descendants(driver.pid)
            workers = [p for p in procs if b"forkserver" in _cmdline(p)]
            return procs if len(workers) >= 3 else None

        procs = _wait(pool, driver)
        os.kill(driver.pid, signal.SIGKILL)
        driver.wait()
        t0 = time.monotonic()
        while [p for p in procs if _running(p)] and time.monotonic() - t0 < 20:
            time.sleep(0.1)
        assert [p for p in procs if _running(p)] == [], "left running after the driver died"
    finally:
        _kill(driver)


def _cmdline(pid: int) -> bytes:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes()
    except OSError:
        return b""


# --------------------------------------------------------------------------- 4. caps


def test_a_grid_past_the_cell_limit_is_refused_at_once_naming_the_count(tmp_path):
    values = ", ".join(f"{10 + i}.0" for i in range(1000))
    spec = _spec(tmp_path, f'[sweep]\nname = "big"\nseeds = "0"\n[sweep.grid]\n'
                           f'"scenario.horizon" = [{values}]\n"human.speed" = [{values}]\n')
    with pytest.raises(SweepError) as err:
        load_sweep(spec)
    msg = str(err.value)
    assert str(spec) in msg and "1000000 cells" in msg and f"limit of {MAX_CELLS}" in msg


def test_the_cell_limit_is_the_one_docs_sweeps_md_gives():
    doc = (ROOT / "docs" / "sweeps.md").read_text()
    assert f"**{MAX_CELLS:,} cells** (`MAX_CELLS`".replace(",", " ") in doc


def _set_blob(path: Path, column: str, sql: str, *args) -> None:
    with sqlite3.connect(path) as con:
        con.execute(f"UPDATE interventions SET {column} = {sql} WHERE id = 1", args)
    con.close()


def test_a_huge_blob_is_refused_by_its_size_before_it_is_read(tmp_path):
    path = _kb(tmp_path / "kb.sqlite")
    size = MAX_ARRAY_BYTES // 4  # far more than an origin's 2 numbers
    _set_blob(path, "origin", f"zeroblob({size})")
    with KnowledgeBaseStore(path, readonly=True) as store:
        with traced_peak() as peak:
            with pytest.raises(KnowledgeBaseError) as err:
                store.memories()
        assert peak.bytes < size // 4  # never read into memory
        msg = str(err.value)
        assert str(path) in msg and "interventions.origin of intervention 1" in msg
        assert f"{size} bytes" in msg and "allow_pickle" not in msg
        with traced_peak() as peak:
            with pytest.raises(KnowledgeBaseError, match="origin of intervention 1"):
                store.summaries()  # hmrcs kb list: the same line, and no blob read
    assert peak.bytes < size // 4


def test_kb_commands_on_a_huge_blob_are_one_line_naming_the_file_field_and_row(tmp_path):
    path = _kb(tmp_path / "kb.sqlite")
    _set_blob(path, "origin", f"zeroblob({MAX_ARRAY_BYTES // 4})")
    for cmd in (("list", path), ("show", path, "1"), ("export", path, tmp_path / "m.jsonl")):
        code, _, err = run("kb", *cmd)
        line = _one_line(err)
        assert code == 2 and str(path) in line, line
        assert "interventions.origin of intervention 1" in line and "allow_pickle" not in line


def test_list_reads_no_blob_and_a_huge_variable_length_blob_is_refused_by_size(tmp_path):
    import io

    path = _kb(tmp_path / "kb.sqlite")
    rows = MAX_ARRAY_BYTES // 32  # a valid [n, 2] path of MAX_ARRAY_BYTES / 2
    buf = io.BytesIO()
    np.save(buf, np.zeros((rows, 2)), allow_pickle=False)
    _set_blob(path, "path", "?", buf.getvalue())
    del buf
    with KnowledgeBaseStore(path, readonly=True) as store:
        with traced_peak() as peak:
            listed = store.summaries()
        assert [(s.id, s.robot, s.key_obstacles) for s in listed] == [(1, "robot_0", 2)]
        assert peak.bytes < rows  # far less than the blob's 16 * rows bytes
        assert store.memory(1).path.shape == (rows, 2)
    _set_blob(path, "path", f"zeroblob({MAX_ARRAY_BYTES + 1})")
    with KnowledgeBaseStore(path, readonly=True) as store, pytest.raises(
            KnowledgeBaseError, match=r"interventions\.path of intervention 1: \d+ bytes"):
        store.memory(1)


def test_hmrcs_kb_list_reads_no_blob(tmp_path):
    """The command, not only the store: ``kb list`` over an intervention whose path blob is
    large (and valid) allocates far less than the blob; ``kb show`` still reads it."""
    import io


    path = _kb(tmp_path / "kb.sqlite")
    rows = MAX_ARRAY_BYTES // 32
    buf = io.BytesIO()
    np.save(buf, np.zeros((rows, 2)), allow_pickle=False)
    _set_blob(path, "path", "?", buf.getvalue())
    del buf
    run("kb", "list", tmp_path / "none.sqlite")  # (its imports are not what is measured)
    with traced_peak() as peak:
        code, out, err = run("kb", "list", path)
    assert code == 0, err
    assert "1 intervention(s)" in out and "robot_0" in out
    assert peak.bytes < rows, peak.bytes  # far less than the blob's 16 * rows bytes
    code, out, err = run("kb", "show", path, "1")
    assert code == 0 and f'"path_points": {rows}' in out, (code, err)


def test_a_pickled_array_is_refused_without_numpys_allow_pickle_advice(tmp_path):
    import io

    path = _kb(tmp_path / "kb.sqlite")
    buf = io.BytesIO()
    np.save(buf, np.array([object(), None], dtype=object)[1:], allow_pickle=True)
    _set_blob(path, "origin", "?", buf.getvalue())
    with KnowledgeBaseStore(path, readonly=True) as store, pytest.raises(
            KnowledgeBaseError) as err:
        store.memories()
    msg = str(err.value)
    assert "interventions.origin of intervention 1" in msg and "dtype object" in msg
    assert "pickle" not in msg.removeprefix(str(path))  # numpy's advice is not relayed


def test_memories_still_round_trip_after_the_size_checks(tmp_path):
    path = _kb(tmp_path / "kb.sqlite")
    with KnowledgeBaseStore(path, readonly=True) as store:
        (m,) = store.memories()
        one = store.memory(1)
        assert store.memory(2) is None and store.ids() == [1]
    want = memory(0)
    for name in ("origin", "gamma", "control", "key_obstacles", "path"):
        np.testing.assert_array_equal(getattr(m, name), getattr(want, name))
        np.testing.assert_array_equal(getattr(one, name), getattr(want, name))
    m.origin[0] = 1.0  # writable, as np.load's arrays were


# --------------------------------------------------------------------------- 5. grid values


@pytest.mark.parametrize("grid, fragments", [
    ('"scenario.horizon" = [2, 2.0]', ["sweep.grid.scenario.horizon", "2 and 2.0",
                                       "lists a value twice"]),
    ('"human.model" = ["ddm", "alien"]', ["sweep.grid.human.model", "'alien'",
                                          "scripted, ddm"]),
])
def test_duplicate_and_unknown_choice_grid_values_are_refused(tmp_path, grid, fragments):
    spec = _spec(tmp_path, f'[sweep]\nname = "g"\nseeds = "0"\n[sweep.grid]\n{grid}\n')
    with pytest.raises(SweepError) as err:
        load_sweep(spec)
    msg = str(err.value)
    assert msg.startswith(str(spec)) and all(f in msg for f in fragments), msg


def test_a_supervisor_file_that_is_not_a_checkpoint_is_refused_at_validation(tmp_path):
    pytest.importorskip("torch")
    (tmp_path / "notes.pt").write_text("not a checkpoint")
    spec = _spec(tmp_path, '[sweep]\nname = "c"\nseeds = "0"\nsupervisor = "rlts:notes.pt"\n')
    with pytest.raises(SweepError) as err:
        load_sweep(spec)
    msg = str(err.value)
    assert msg.startswith(f"{spec}: sweep.supervisor 'rlts:notes.pt'") and "notes.pt" in msg
    assert "not a readable checkpoint" in msg


def test_an_lstm_state_past_the_limit_is_refused_by_its_size(tmp_path):
    path = tmp_path / "kb.sqlite"
    with KnowledgeBaseStore(path) as store:
        store.add(memory(0))
        store.save_lstm(1, b"state", 1, [0.5], [0.01], {})
        store.conn.execute(f"UPDATE lstm SET state = zeroblob({MAX_ARRAY_BYTES + 1})")
    with KnowledgeBaseStore(path, readonly=True) as store:
        assert store.trained() == {1: 1}  # hmrcs kb list's count: no state read
        with traced_peak() as peak:
            with pytest.raises(KnowledgeBaseError) as err:
                store.load_lstms()
    msg = str(err.value)
    assert msg.startswith(f"{path}: lstm.state of situation 1: {MAX_ARRAY_BYTES + 1} bytes")
    assert peak.bytes < MAX_ARRAY_BYTES // 8


def test_a_ppo_file_that_is_not_a_ppo_supervisor_is_refused_at_validation(tmp_path):
    pytest.importorskip("rsl_rl")
    from hmrcs_marl.checkpoints import shipped_checkpoint

    (tmp_path / "rlts.pt").write_bytes(shipped_checkpoint().read_bytes())  # an RLTS file
    spec = _spec(tmp_path, '[sweep]\nname = "c"\nseeds = "0"\nsupervisor = "ppo:rlts.pt"\n')
    with pytest.raises(SweepError) as err:
        load_sweep(spec)
    msg = str(err.value)
    assert msg.startswith(f"{spec}: sweep.supervisor 'ppo:rlts.pt' (scenario 'paper_sim'): ")
    assert f"{tmp_path / 'rlts.pt'}: format: not an hmrcs-ppo-supervisor file" in msg
