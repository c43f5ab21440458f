"""Where a sweep's tasks run, and a whole sweep: :func:`run_sweep`.

:func:`run_sweep` runs the tasks (:mod:`~hmrcs_marl.eval.sweep.tasks`) that the results store
(:mod:`~hmrcs_marl.eval.sweep.store`) does not hold yet — ``serial`` (in this process),
``local`` (a process pool) or ``ray`` (Ray core tasks, :func:`ray_init_kwargs`) — and commits
each result as it arrives (:class:`SweepRun` counts them). One driver runs on a results folder
at a time (a lock on ``OUT/.lock``, :data:`LOCK_FILE`); the local pool's workers and
forkserver end with the driver, however it ends (the forkserver preloads this module, whose
last lines tie it to the driver). The sweep file and its cells:
:mod:`~hmrcs_marl.eval.sweep.spec`.
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import ctypes
import math
import multiprocessing
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from tqdm import tqdm

from hmrcs_marl.eval.sweep.spec import KB_SUFFIX, SweepError, SweepSpec, expand_cells
from hmrcs_marl.eval.sweep.store import SweepStore, folder_read_only
from hmrcs_marl.eval.sweep.tasks import Task, plan_tasks, run_task
from hmrcs_marl.extras import require_extra

__all__ = ["BACKENDS", "LOCK_FILE", "WATCH_INTERVAL_S", "SweepRun", "run_sweep",
           "ray_init_kwargs"]

#: Where a sweep's tasks run: in this process, a local process pool, Ray core tasks.
BACKENDS = ("serial", "local", "ray")

#: The lock file of a results folder: one driver at a time (an exclusive ``flock``, released
#: by the kernel when the driver ends, however it ends), holding the driver's pid.
LOCK_FILE = ".lock"

#: How often (s) a pool worker checks that its driver and its forkserver are alive.
WATCH_INTERVAL_S = 0.5

#: Set in a driver's environment while it starts its process pool: the pool's forkserver (a
#: child of the driver that imports this module) then dies with the driver.
_DRIVER_ENV = "HMRCS_SWEEP_DRIVER"


# --------------------------------------------------------------------------- backends


def _lost(task: Task, why: str) -> dict[str, Any]:
    return {"task_id": task.task_id, "error": why, "traceback": "", "wall_s": math.nan,
            "worker": "?"}


def _serial(tasks: list[Task], workers: int, address: str | None
            ) -> Iterator[tuple[Task, dict[str, Any]]]:
    for t in tasks:
        yield t, run_task(t.to_dict())


def _die_with_parent() -> None:
    """Linux: this process is sent SIGKILL when its parent ends (``prctl(PR_SET_PDEATHSIG)``);
    elsewhere nothing (the worker's watcher thread still ends it)."""
    if not sys.platform.startswith("linux"):
        return
    try:
        ctypes.CDLL(None, use_errno=True).prctl(1, int(signal.SIGKILL), 0, 0, 0)
    except (OSError, AttributeError):  # pragma: no cover - no prctl in this libc
        pass


def _alive(pid: int) -> bool:
    """Whether process ``pid`` runs (a zombie, dead but not yet reaped, does not)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except FileNotFoundError:
        if Path("/proc/self/stat").exists():
            return False
    except OSError:
        pass
    else:
        return stat.rsplit(")", 1)[1].split()[0] not in ("Z", "X")
    try:  # no /proc
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        pass
    return True


def _watch(driver: int, parent: int) -> None:
    """A worker's watcher thread: end the worker once its driver or its parent (the
    forkserver) is gone, whatever killed them."""
    while os.getppid() == parent and _alive(driver):
        time.sleep(WATCH_INTERVAL_S)
    os._exit(1)


def _worker_init(driver: int) -> None:
    """A pool worker's initializer: it dies with its forkserver (PDEATHSIG) and, through a
    watcher thread, with the driver, however they die (a SIGKILL included)."""
    parent = os.getppid()
    _die_with_parent()
    if os.getppid() != parent or not _alive(driver):  # gone before PDEATHSIG was set
        os._exit(1)
    threading.Thread(target=_watch, args=(driver, parent), daemon=True,
                     name="hmrcs-sweep-watch").start()


@contextlib.contextmanager
def _forkserver_dies_with(driver: int) -> Iterator[None]:
    """While the pool starts: a forkserver this process starts dies with it (it imports this
    module, which then sets its PDEATHSIG, see the end of the module)."""
    before = os.environ.get(_DRIVER_ENV)
    os.environ[_DRIVER_ENV] = str(driver)
    try:
        yield
    finally:
        if before is None:
            os.environ.pop(_DRIVER_ENV, None)
        else:
            os.environ[_DRIVER_ENV] = before


def _local(tasks: list[Task], workers: int, address: str | None
           ) -> Iterator[tuple[Task, dict[str, Any]]]:
    """A process pool of ``workers`` processes (forkserver: the package is imported once
    and every worker forks from it). At most ``workers`` tasks are in flight, so a worker
    killed by a signal loses those: they are reported as failures and a new pool runs the
    rest. The workers and the forkserver end when the driver ends, however it ends."""
    ctx = multiprocessing.get_context("forkserver")
    ctx.set_forkserver_preload(["hmrcs_marl.eval.sweep.backends", "hmrcs_marl.eval.sweep.tasks",
                                "hmrcs_marl.eval.runner"])
    queue = list(reversed(tasks))
    while queue:
        with _forkserver_dies_with(os.getpid()), cf.ProcessPoolExecutor(
                max_workers=workers, mp_context=ctx, initializer=_worker_init,
                initargs=(os.getpid(),)) as pool:
            running: dict[cf.Future, Task] = {}
            broken = False
            while (queue or running) and not broken:
                while queue and len(running) < workers:
                    t = queue.pop()
                    running[pool.submit(run_task, t.to_dict())] = t
                done, _ = cf.wait(running, return_when=cf.FIRST_COMPLETED)
                for fut in done:
                    t = running.pop(fut)
                    try:
                        yield t, fut.result()
                    except cf.process.BrokenProcessPool:
                        broken = True
                        yield t, _lost(t, "the worker process died (killed by a signal?)")
            for t in running.values():  # a broken pool: the rest in flight are lost
                yield t, _lost(t, "the worker process died (killed by a signal?)")


def ray_init_kwargs(workers: int, address: str | None) -> dict[str, Any]:
    """``ray.init`` arguments: the cluster at ``address``, or a local instance of
    ``workers`` CPUs without the dashboard."""
    if address:
        return {"address": address, "log_to_driver": False}
    return {"num_cpus": workers, "include_dashboard": False, "log_to_driver": False}


def _ray(tasks: list[Task], workers: int, address: str | None
         ) -> Iterator[tuple[Task, dict[str, Any]]]:
    """Ray core tasks (one CPU each, no retries: a task is rerun by rerunning the sweep).
    Uses the Ray instance already initialised in this process, else ``ray.init`` on
    ``address`` (a cluster) or a local instance; shuts down only what it started. At most
    ``2 · workers`` tasks are in flight; each result travels back to the driver through
    Ray's object store, and the driver commits it."""
    require_extra("hmrcs sweep run --backend ray", "ray", ("ray",))
    import ray  # lazy: ray is the [ray] extra

    started = not ray.is_initialized()
    if started:
        ray.init(**ray_init_kwargs(workers, address))
    try:
        remote = ray.remote(num_cpus=1, max_retries=0)(run_task)
        queue = list(reversed(tasks))
        running: dict[Any, Task] = {}
        while queue or running:
            while queue and len(running) < 2 * workers:
                t = queue.pop()
                running[remote.remote(t.to_dict())] = t
            ready, _ = ray.wait(list(running), num_returns=1)
            for ref in ready:
                t = running.pop(ref)
                try:
                    yield t, ray.get(ref)
                except ray.exceptions.RayError as err:  # the worker died
                    yield t, _lost(t, f"Ray: {type(err).__name__}: {str(err)[:300]}")
    finally:
        if started:
            ray.shutdown()


_BACKEND_RUNNERS = {"serial": _serial, "local": _local, "ray": _ray}
assert tuple(_BACKEND_RUNNERS) == BACKENDS


# --------------------------------------------------------------------------- a whole sweep


@contextlib.contextmanager
def _driver_lock(out: Path) -> Iterator[None]:
    """One driver per results folder: an exclusive ``flock`` on ``OUT/.lock``, which holds the
    driver's pid; the kernel releases it when the driver ends, however it ends. A second
    driver is refused at once, naming the first one's pid. A read-only folder without the
    file is not locked (nothing can write there)."""
    import fcntl  # lazy: fcntl is POSIX-only (this module is imported on any OS)

    lock = out / LOCK_FILE
    try:
        if folder_read_only(out) is not None:  # no write bit: not even root makes the file
            raise PermissionError
        fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o666)
    except OSError:
        try:
            fd = os.open(lock, os.O_RDONLY)
        except OSError:
            yield
            return
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            pid = os.pread(fd, 32, 0).decode("ascii", "replace").strip() or "?"
            raise SweepError(f"{out}: another hmrcs sweep run (pid {pid}) is running on this "
                             f"results folder ({lock} is locked): wait for it to end, stop it "
                             f"(kill {pid}), or use another --out") from None
        mine = f"{os.getpid()}\n".encode()
        with contextlib.suppress(OSError):  # a read-only lock file: locked, pid not shown
            os.pwrite(fd, mine, 0)
            os.ftruncate(fd, len(mine))
        yield
    finally:
        os.close(fd)


@dataclass
class SweepRun:
    """What :func:`run_sweep` did: tasks planned, already stored, run, failed."""

    planned: int
    skipped: int
    ran: int = 0
    failed: int = 0
    failures: list[tuple[dict[str, Any], str]] = field(default_factory=list)
    wall_s: float = 0.0


def run_sweep(spec: SweepSpec, out: str | Path, backend: str = "local",
              workers: int | None = None, address: str | None = None,
              progress: bool = True, announce: Callable[[str], None] | None = None
              ) -> SweepRun:
    """Run the tasks of ``spec`` that ``out``'s results store does not hold yet.

    ``workers``: processes (local) or concurrent Ray tasks; default the machine's cores.
    ``progress``: a tqdm bar on stderr (tasks done / total, failures, ETA). ``announce``
    receives one line with the number of cells, episodes and tasks before anything runs.
    Each result is committed at once (one transaction); a failed task is stored with its
    error and retried by the next run.

    Raises:
        SweepError: an unknown backend, a bad ``workers``, or ``out`` holding another sweep
            (or this sweep's cells from another package version or scenario), a file that is
            not a results store or a corrupt one, a read-only store with tasks to run, or
            another driver on ``out`` (naming its pid). A read-only store with nothing to run
            is reported, not written.
    """
    if backend not in BACKENDS:
        raise SweepError(f"--backend: unknown {backend!r} (expected one of "
                         f"{', '.join(BACKENDS)})")
    workers = (os.cpu_count() or 1) if workers is None else workers
    if workers < 1:
        raise SweepError(f"--workers: expected a positive number, got {workers}")
    if address and backend != "ray":
        raise SweepError("--address: only with --backend ray")
    if backend == "ray":  # before the results folder is made
        require_extra("hmrcs sweep run --backend ray", "ray", ("ray",))
    cells = expand_cells(spec)
    tasks = plan_tasks(spec, cells)
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise SweepError(f"--out {out}: is a file, expected the results folder")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise SweepError(f"--out {out}: cannot create the results folder: "
                         f"{err.strerror or err}") from None
    t0 = time.perf_counter()
    with _driver_lock(out), SweepStore(out / "results.sqlite") as store:
        done = store.done_task_ids()
        todo = [t for t in tasks if t.task_id not in done]
        if store.writable and (todo or not store.recorded(spec, tasks)):
            store.begin(spec, cells, tasks)
        else:  # nothing to record (or nothing may be written): only read
            store.check(spec, tasks)
            if todo:
                raise SweepError(f"{store.path}: {store.read_only_reason()}, and "
                                 f"{len(todo)} of {len(tasks)} task(s) are still to run: make "
                                 "it writable (chmod u+w, and its folder), or use another "
                                 "--out")
        run = SweepRun(planned=len(tasks), skipped=len(tasks) - len(todo))
        episodes = len(cells) * len(spec.seeds)
        if announce is not None:
            kb = sum(c["human"].endswith(KB_SUFFIX) for c in cells)
            passes = f" x {spec.kb_passes} passes on {kb} knowledge-base cell(s)" if (
                kb and spec.kb_passes > 1) else ""
            ro = f" (read-only: {store.read_only_reason()}; nothing written)" if (
                not store.writable) else ""
            announce(f"{spec.name}: {len(cells)} cells x {len(spec.seeds)} seeds = {episodes} "
                     f"episodes{passes}; {len(tasks)} tasks, {run.skipped} already in {out}, "
                     f"{len(todo)} to run ({backend}, {workers} worker(s)){ro}")
        bar = None
        if progress:
            bar = tqdm(total=len(tasks), initial=run.skipped, desc=spec.name, unit="task",
                       file=sys.stderr)
        try:
            for task, result in _BACKEND_RUNNERS[backend](todo, workers, address):
                store.commit(task, result)
                run.ran += 1
                if "error" in result:
                    run.failed += 1
                    run.failures.append((task.params | {"seeds": list(task.seeds)},
                                         result["error"]))
                if bar is not None:
                    bar.set_postfix(failed=run.failed)
                    bar.update(1)
        finally:
            if bar is not None:
                bar.close()
    run.wall_s = time.perf_counter() - t0
    return run


if os.environ.get(_DRIVER_ENV) == str(os.getppid()):  # the forkserver of a sweep's pool
    _die_with_parent()
