"""hmrcs sweep on every backend: serial = process pool = Ray (a local instance started here,
loopback only), row for row, a knowledge-base chain included; a real SIGKILL of the driver
and of a worker loses at most the tasks in flight and never duplicates a row."""

from __future__ import annotations

import os
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import pytest
from helpers.procs import descendants

from hmrcs_marl.eval.sweep.backends import run_sweep
from hmrcs_marl.eval.sweep.spec import load_sweep

pytestmark = pytest.mark.slow

# 10 s episodes: robot_1's first take-over (at 11.4 s) is not reached; the 30 s kb cell
# memorizes it (an LSTM trained) and its second seed reloads it
SPEC = """[sweep]
name = "backends"
seeds = "0-1"
human = ["ddm", "ddm+kb"]
[[sweep.zip]]
"scenario.horizon" = [30.0]
"""


def _rows(out: Path) -> list[tuple]:
    db = sqlite3.connect(out / "results.sqlite")
    rows = db.execute("SELECT * FROM results ORDER BY cell_id, kb_pass, seed, robot").fetchall()
    waits = db.execute("SELECT cell_id, seed, kb_pass, waits, knowledge_base FROM episodes "
                       "ORDER BY cell_id, kb_pass, seed").fetchall()
    db.close()
    return rows + waits


@pytest.fixture(scope="module")
def ray_instance():
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False,
             _node_ip_address="127.0.0.1")
    yield ray
    ray.shutdown()


def test_serial_local_and_ray_store_the_same_rows(tmp_path, ray_instance):
    spec_file = tmp_path / "spec.toml"
    spec_file.write_text(SPEC)
    spec = load_sweep(spec_file)
    runs = {b: run_sweep(spec, tmp_path / b, backend=b, workers=2, progress=False)
            for b in ("serial", "local", "ray")}
    assert all(r.failed == 0 and r.ran == 3 for r in runs.values())  # 2 seeds + 1 chain
    rows = {b: _rows(tmp_path / b) for b in runs}
    assert len(rows["serial"]) == 4 * 4 + 4  # (2 + 2 kb) episodes x (3 robots + total)
    db = sqlite3.connect(tmp_path / "serial" / "results.sqlite")
    kb = db.execute("SELECT seed, interventions, reloads FROM results WHERE human = 'ddm+kb' "
                    "AND robot = 'robot_1' ORDER BY seed").fetchall()
    assert kb == [(0, 1, 0), (1, 0, 1)]  # seed 0 memorizes robot_1's trap, seed 1 reloads it
    assert rows["local"] == rows["serial"]
    assert rows["ray"] == rows["serial"]
    db = sqlite3.connect(tmp_path / "ray" / "results.sqlite")
    workers = {w for (w,) in db.execute("SELECT worker FROM tasks")}
    assert all(w.split(":")[1] != str(os.getpid()) for w in workers)  # ran in Ray workers


def _done(out: Path) -> int:
    try:
        db = sqlite3.connect(f"file:{out / 'results.sqlite'}?mode=ro", uri=True, timeout=5)
        n = db.execute("SELECT COUNT(*) FROM tasks WHERE status = 'done'").fetchone()[0]
        db.close()
        return n
    except sqlite3.Error:
        return 0


def _start(spec: Path, out: Path, workers: int) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "hmrcs_marl.cli", "sweep", "run", str(spec), "--out", str(out),
         "--workers", str(workers), "--quiet"], stdout=subprocess.PIPE,
        stderr=subprocess.PIPE, start_new_session=True)


def _wait_for(out: Path, n: int, proc: subprocess.Popen, limit: float = 60) -> None:
    t0 = time.monotonic()
    while _done(out) < n:
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() - t0 < limit, "no task finished"
        time.sleep(0.05)


def _kill_session(proc: subprocess.Popen) -> None:
    """Kill what is left of a run started by _start (its own session): orphaned workers."""
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass


def _pool_workers(driver: int) -> list[int]:
    """The process pool's workers: the children of the driver's forkserver."""
    for pid in descendants(driver):
        try:
            if b"forkserver" in Path(f"/proc/{pid}/cmdline").read_bytes():
                return [p for p in descendants(pid)]
        except OSError:
            continue
    return []


def test_sigkill_of_the_driver_then_of_a_worker_loses_nothing_finished(tmp_path):
    spec = tmp_path / "spec.toml"
    spec.write_text('[sweep]\nname = "kill"\nseeds = "0-11"\n[sweep.grid]\n'
                    '"scenario.horizon" = [10.0]\n')
    out = tmp_path / "out"
    proc = _start(spec, out, 1)
    try:
        _wait_for(out, 2, proc)
        os.kill(proc.pid, signal.SIGKILL)  # the driver, mid-sweep
        proc.wait()
    finally:
        _kill_session(proc)
    kept = _done(out)
    assert 2 <= kept < 12

    proc = _start(spec, out, 2)  # resume; then kill one of its pool's workers
    try:
        _wait_for(out, kept + 1, proc)
        workers = _pool_workers(proc.pid)
        assert workers, "no pool worker found"
        os.kill(workers[0], signal.SIGKILL)
        _, err = proc.communicate(timeout=120)
    finally:
        _kill_session(proc)
    assert proc.returncode == 1, err  # the killed worker's task is a failure, the rest ran
    assert b"the worker process died" in err and b"task(s) failed" in err
    db = sqlite3.connect(out / "results.sqlite")
    failed = db.execute("SELECT COUNT(*) FROM tasks WHERE status = 'failed'").fetchone()[0]
    assert 1 <= failed <= 2  # at most the tasks in flight (2 workers)
    resumed = run_sweep(load_sweep(spec), out, backend="serial", progress=False)
    assert resumed.failed == 0 and resumed.ran == failed
    assert db.execute("SELECT COUNT(*), COUNT(DISTINCT seed) FROM episodes").fetchone() == (
        12, 12)
    assert db.execute("SELECT COUNT(*) FROM robot_metrics").fetchone()[0] == 12 * 3
    assert db.execute("SELECT COUNT(*) FROM tasks WHERE status = 'done'").fetchone()[0] == 12
    db.close()
    clean = tmp_path / "clean"
    run_sweep(load_sweep(spec), clean, backend="serial", progress=False)
    assert _rows(out) == _rows(clean)  # every row bit for bit as an uninterrupted run's


def test_bench_sweep_quick_runs_every_backend(capsys):
    from hmrcs_marl.cli.main import main

    assert main(["bench", "sweep", "--quick"]) == 0
    out = capsys.readouterr().out
    for line in ("serial ", "local ", "ray-cold ", "ray-warm ", "local 2 workers / 1 worker:",
                 "same rows on every backend: True"):
        assert line in out, out
