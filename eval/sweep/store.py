"""The results store of a sweep: one SQLite file, ``OUT/results.sqlite`` (stdlib ``sqlite3``).

Any SQLite client reads it (``sqlite3 OUT/results.sqlite 'SELECT * FROM results'``, pandas'
``read_sql``). Tables (the metric columns are :data:`hmrcs_marl.metrics.METRIC_KEYS`, one
column each, values as ``hmrcs eval --json`` gives them: integers, reals, NULL for a missing
number):

* ``meta`` (``key``, ``value``) — ``format = hmrcs-sweep-results``, ``schema_version``,
  ``sweep`` (its name: a folder holds one sweep), ``spec`` (the last run's spec, JSON),
  ``planned`` (the last run's task ids, JSON);
* ``cells`` (``cell_id``, ``params`` JSON, ``scenario``, ``supervisor``, ``human``);
* ``tasks`` (``task_id``, ``cell_id``, ``seeds`` JSON, ``passes``, ``version``,
  ``scenario_hash``, ``status`` = done | failed, ``error``, ``traceback``, ``wall_s``,
  ``worker``, ``finished_at``);
* ``episodes`` — one row per (``cell_id``, ``seed``, ``kb_pass``): the ``task_id``, each
  metric's per-episode total (``total`` of ``hmrcs eval --json``), ``waits``,
  ``knowledge_base`` and ``fleet`` (JSON; the operator pool's metrics where the scenario has
  ``[operators]``);
* ``robot_metrics`` — one row per (``cell_id``, ``seed``, ``kb_pass``, ``robot``): the
  ``task_id`` and each metric of that robot;
* the view ``results`` — ``robot_metrics`` and ``episodes`` (as ``robot = 'total'``) with each
  cell's ``scenario``, ``supervisor``, ``human`` and ``params``.

Only the driver writes. A task's result is one transaction (its task row, its episodes and
their robots), in WAL mode with ``synchronous = FULL``: a driver killed at any point leaves
every committed task and no part of another; the primary keys make a duplicate row
impossible.

Nothing is written to a file before it is identified, read-only (``mode=ro``): an existing
``results.sqlite`` (or the file a symlink of that name points to) that is not SQLite, not a
results store (a knowledge base, any other database), of a newer schema or corrupt
(``PRAGMA quick_check``) is refused, naming it, with every byte unchanged. A new store is made
in a temporary file beside it and linked into place complete (never over an existing file).
A store that must not or cannot be written (no write bit, no write access, a read-only file
system or folder: SQLite writes its ``-wal`` and ``-shm`` beside it) is opened read-only
(:attr:`SweepStore.writable` is false): the driver reports a finished one and refuses one
with tasks to run. Any SQLite error later is a :class:`~hmrcs_marl.eval.sweep.spec.SweepError`
naming the file and what to do.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import sqlite3
import tempfile
import time
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

from hmrcs_marl.eval.sweep.spec import SweepError, cell_id
from hmrcs_marl.fileio import SQLITE_MAGIC
from hmrcs_marl.metrics import METRIC_KEYS

__all__ = ["SweepStore", "SCHEMA_VERSION", "FORMAT"]

FORMAT = "hmrcs-sweep-results"
SCHEMA_VERSION = 2  # 2: episodes.fleet (a store of schema 1 gains it when opened to write)

_CORRUPT = ("the file is damaged: restore a copy, or move it aside and run hmrcs sweep run "
            "again to start over")

_METRIC_COLS = ", ".join(f'"{k}"' for k in METRIC_KEYS)
_SCHEMA = f"""
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS cells (cell_id TEXT PRIMARY KEY, params TEXT NOT NULL,
    scenario TEXT NOT NULL, supervisor TEXT NOT NULL, human TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS tasks (task_id TEXT PRIMARY KEY, cell_id TEXT NOT NULL
    REFERENCES cells, seeds TEXT NOT NULL, passes INTEGER NOT NULL, version TEXT NOT NULL,
    scenario_hash TEXT NOT NULL, status TEXT NOT NULL CHECK (status IN ('done', 'failed')),
    error TEXT, traceback TEXT, wall_s REAL, worker TEXT, finished_at REAL NOT NULL);
CREATE TABLE IF NOT EXISTS episodes (cell_id TEXT NOT NULL REFERENCES cells,
    seed INTEGER NOT NULL, kb_pass INTEGER NOT NULL, task_id TEXT NOT NULL REFERENCES tasks,
    {_METRIC_COLS}, waits TEXT NOT NULL, knowledge_base TEXT, fleet TEXT,
    PRIMARY KEY (cell_id, seed, kb_pass));
CREATE TABLE IF NOT EXISTS robot_metrics (cell_id TEXT NOT NULL REFERENCES cells,
    seed INTEGER NOT NULL, kb_pass INTEGER NOT NULL, robot TEXT NOT NULL,
    task_id TEXT NOT NULL REFERENCES tasks, {_METRIC_COLS},
    PRIMARY KEY (cell_id, seed, kb_pass, robot));
CREATE VIEW IF NOT EXISTS results AS
    SELECT c.scenario, c.supervisor, c.human, c.params, r.cell_id, r.seed, r.kb_pass,
           r.robot, r.task_id, {", ".join(f'r."{k}"' for k in METRIC_KEYS)}
    FROM robot_metrics r JOIN cells c USING (cell_id)
    UNION ALL
    SELECT c.scenario, c.supervisor, c.human, c.params, e.cell_id, e.seed, e.kb_pass,
           'total', e.task_id, {", ".join(f'e."{k}"' for k in METRIC_KEYS)}
    FROM episodes e JOIN cells c USING (cell_id);
"""


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def folder_read_only(folder: Path) -> str | None:
    """Why SQLite cannot write files in ``folder`` (a store's ``-wal`` and ``-shm`` files
    are beside it); ``None``: it can. No write bit counts, even for root."""
    if os.statvfs(folder).f_flag & os.ST_RDONLY:
        return f"{folder} is on a read-only file system"
    if not folder.stat().st_mode & 0o222 or not os.access(folder, os.W_OK | os.X_OK):
        return (f"the folder {folder} is read-only (SQLite writes the store's -wal and -shm "
                "files beside it)")
    return None


def _finite(v: Any) -> Any:
    return None if isinstance(v, float) and not math.isfinite(v) else v


class SweepStore:
    """A sweep's ``results.sqlite`` (see the module). ``readonly``: for the report and the
    exports; a file that is not a results store is refused naming it, unchanged. Opened to
    write, a store that cannot be written is opened read-only (``writable`` false)."""

    def __init__(self, path: str | Path, readonly: bool = False):
        self.path = Path(path)
        self.writable = False
        if self.path.is_dir():
            raise SweepError(f"{self.path}: is a folder, expected a results store file")
        if readonly and not self.path.is_file():
            raise SweepError(f"{self.path}: no results store (run hmrcs sweep run SPEC "
                             f"--out {self.path.parent} first)")
        if not readonly and not os.path.lexists(self.path):
            reason = folder_read_only(self.path.parent)
            if reason is not None:
                raise SweepError(f"{self.path}: cannot create the results store: {reason}: "
                                 "make it writable, or use another --out")
            self._create()
        self._identify()  # read-only: nothing is written to a file that is not ours
        if readonly or self.read_only_reason() is not None:
            self.db = self._connect("ro")
            return
        self.db = self._connect("rw")
        self.writable = True
        try:
            with self._sql():
                self.db.execute("PRAGMA journal_mode = WAL")
                self.db.execute("PRAGMA synchronous = FULL")
                if self.meta("schema_version") == "1":  # the fleet metrics' column
                    self.db.execute("ALTER TABLE episodes ADD COLUMN fleet TEXT")
                    self._set({"schema_version": str(SCHEMA_VERSION)})
        except BaseException:
            self.db.close()
            raise

    # ------------------------------------------------------------------ opening
    def _connect(self, mode: str) -> sqlite3.Connection:
        file = self.path.resolve()
        uri = f"{file.as_uri()}?mode={mode}"
        if mode == "ro" and not any(os.path.lexists(f"{file}{s}") for s in ("-wal", "-journal")):
            uri += "&immutable=1"  # no writer: read without making a -wal and -shm beside it
        try:
            return sqlite3.connect(uri, uri=True, isolation_level=None, timeout=30)
        except sqlite3.Error as err:
            raise SweepError(f"{self.path}: cannot open: {err}") from None

    def _create(self) -> None:
        """A new store: its schema in a temporary file beside it, then linked into place
        (never over an existing file: another store made meanwhile is kept)."""
        folder = self.path.parent
        try:
            fd, tmp = tempfile.mkstemp(prefix=".results-", suffix=".sqlite.tmp", dir=folder)
        except OSError as err:
            raise SweepError(f"{self.path}: cannot create the results store in {folder}: "
                             f"{err.strerror or err}: make the folder writable or use another "
                             "--out") from None
        os.close(fd)
        try:
            db = sqlite3.connect(tmp, isolation_level=None)
            try:
                db.execute("PRAGMA journal_mode = WAL")
                db.executescript(_SCHEMA)
                db.executemany("INSERT INTO meta VALUES (?, ?)",
                               [("format", FORMAT), ("schema_version", str(SCHEMA_VERSION))])
                db.execute("PRAGMA wal_checkpoint(TRUNCATE)")
            finally:
                db.close()
            os.chmod(tmp, 0o666 & ~_umask())
            try:
                os.link(tmp, self.path)
            except FileExistsError:  # made meanwhile: identified as any existing file
                pass
            except OSError:  # no hard links here: a file made with O_EXCL, then renamed over
                os.close(os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_EXCL))  # (ours)
                os.replace(tmp, self.path)
        except FileExistsError:  # made meanwhile (after the failed link): kept, identified
            pass
        except (sqlite3.Error, OSError) as err:
            raise SweepError(f"{self.path}: cannot create the results store: "
                             f"{getattr(err, 'strerror', None) or err}: make the folder "
                             "writable or use another --out") from None
        finally:
            for f in (tmp, f"{tmp}-wal", f"{tmp}-shm"):
                if os.path.lexists(f):
                    os.unlink(f)

    def _identify(self) -> None:
        """The file is a results store of a schema this package reads, and not corrupt; read
        through a ``mode=ro`` connection, so a file that is not ours is never written."""
        other = "use another --out (or move the file aside)"
        try:
            with self.path.open("rb") as f:
                head = f.read(len(SQLITE_MAGIC))
        except OSError as err:
            raise SweepError(f"{self.path}: cannot read: {err.strerror or err}") from None
        if not head:
            raise SweepError(f"{self.path}: an empty file, not a sweep results store: {other}")
        if head != SQLITE_MAGIC:
            raise SweepError(f"{self.path}: not an SQLite database, so not a sweep results "
                             f"store: {other}")
        db = self._connect("ro")
        try:
            tables = {r[0] for r in db.execute("SELECT name FROM sqlite_master")}
            meta = dict(db.execute("SELECT key, value FROM meta")) if "meta" in tables else {}
            if meta.get("format") != FORMAT:
                what = ("no meta table" if "meta" not in tables else
                        f"meta.format is {meta.get('format')!r}")
                raise SweepError(f"{self.path}: an SQLite database but not a sweep results "
                                 f"store ({what}, expected {FORMAT!r}): {other}")
            version = meta.get("schema_version", "")
            if not version.isdigit() or int(version) > SCHEMA_VERSION:
                raise SweepError(f"{self.path}: results store schema {version!r} is not one "
                                 f"this package reads (1 to {SCHEMA_VERSION}): upgrade "
                                 "hmrcs-marl or use another --out")
            missing = {"cells", "tasks", "episodes", "robot_metrics", "results"} - tables
            if missing:
                raise SweepError(f"{self.path}: results store without its "
                                 f"{', '.join(sorted(missing))}: {other}")
            check = db.execute("PRAGMA quick_check").fetchone()[0]
            if check != "ok":
                raise SweepError(f"{self.path}: corrupt results store ({check.splitlines()[0]})"
                                 f": {_CORRUPT}")
        except sqlite3.DatabaseError as err:
            raise SweepError(f"{self.path}: cannot read it as a sweep results store ({err}): "
                             f"{_CORRUPT if 'malformed' in str(err) else other}") from None
        finally:
            db.close()

    def read_only_reason(self) -> str | None:
        """Why this store must not or cannot be written (``None``: it can): no write bit (a
        read-only file means "do not write it", even to root), no write access, a read-only
        file system or folder (SQLite writes the ``-wal`` and ``-shm`` files beside it)."""
        file = self.path.resolve()
        mode = file.stat().st_mode
        if not mode & 0o222 or not os.access(file, os.W_OK):
            return f"the file is read-only (mode {mode & 0o777:o})"
        return folder_read_only(file.parent)

    @contextlib.contextmanager
    def _sql(self) -> Iterator[None]:
        """Any SQLite error inside: a SweepError naming the file and what to do."""
        try:
            yield
        except sqlite3.Error as err:
            raise self._error(err) from None

    def _error(self, err: sqlite3.Error) -> ValueError:
        text = str(err)
        if isinstance(err, sqlite3.IntegrityError):
            what = ("a row of this task is stored already: is another hmrcs sweep run writing "
                    "this folder? run one driver per folder")
        elif "readonly" in text or "read-only" in text:
            what = ("the store or its folder is read-only: make both writable (chmod u+w), or "
                    "use another --out")
        elif "locked" in text or "busy" in text:
            what = "another process holds the store: wait for it, then run again"
        elif "full" in text:
            what = "the disk is full: free space, then run again (finished tasks are kept)"
        elif "malformed" in text or not isinstance(err, sqlite3.OperationalError):
            what = _CORRUPT
        else:
            what = "check the file and its folder, then run again"
        return SweepError(f"{self.path}: {text}: {what}")

    def __enter__(self) -> SweepStore:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def close(self) -> None:
        self.db.close()

    # ------------------------------------------------------------------ meta
    def meta(self, key: str) -> str | None:
        with self._sql():
            row = self.db.execute("SELECT value FROM meta WHERE key = ?", (key,)).fetchone()
        return None if row is None else row[0]

    def _set(self, items: dict[str, str]) -> None:
        self.db.executemany("INSERT OR REPLACE INTO meta VALUES (?, ?)", items.items())

    # ------------------------------------------------------------------ writing
    def begin(self, spec: Any, cells: list[dict[str, Any]], tasks: list[Any]) -> None:
        """Record the run's spec, cells and planned tasks. Refuses another sweep's folder
        and rows of this sweep's cells made by another task (another package version,
        scenario or ``kb_passes``): they are never mixed silently.

        Raises:
            SweepError: naming the store, the cell and the seed.
        """
        self.check(spec, tasks)
        with self._sql():
            self.db.execute("BEGIN IMMEDIATE")
            try:
                self.db.executemany(
                    "INSERT OR IGNORE INTO cells VALUES (?, ?, ?, ?, ?)",
                    [(cell_id(c), json.dumps(c), c["scenario"], c["supervisor"], c["human"])
                     for c in cells])
                self._set(self._run_meta(spec, tasks))
                self.db.execute("COMMIT")
            except BaseException:
                if self.db.in_transaction:
                    self.db.execute("ROLLBACK")
                raise

    def check(self, spec: Any, tasks: list[Any]) -> None:
        """Refuse (reading only) another sweep's folder and rows of this sweep's cells made
        by another task: the checks of :meth:`begin`."""
        name = self.meta("sweep")
        if name is not None and name != spec.name:
            raise SweepError(f"{self.path}: holds the sweep {name!r}, not {spec.name!r}: "
                             "use another --out")
        planned = {t.task_id for t in tasks}
        with self._sql():
            for t in tasks:
                for (seed, other, version, sh) in self.db.execute(
                        "SELECT e.seed, t.task_id, t.version, t.scenario_hash FROM episodes e "
                        "JOIN tasks t USING (task_id) WHERE e.cell_id = ? AND e.seed IN "
                        f"({','.join('?' * len(t.seeds))})", (t.cell_id, *t.seeds)):
                    if other not in planned:
                        raise SweepError(
                            f"{self.path}: the cell {json.dumps(t.params)} seed {seed} was "
                            f"run by hmrcs-marl {version} (scenario hash {sh}, or other "
                            f"kb_passes); this run is {t.version} (scenario hash "
                            f"{t.scenario_hash}): results of another version or scenario are "
                            "never mixed: use another --out")

    @staticmethod
    def _run_meta(spec: Any, tasks: list[Any]) -> dict[str, str]:
        return {"sweep": spec.name,
                "spec": json.dumps(spec.to_dict() | {"source": spec.source}),
                "planned": json.dumps([t.task_id for t in tasks])}

    def recorded(self, spec: Any, tasks: list[Any]) -> bool:
        """Whether :meth:`begin` would change nothing: this run's spec and plan are the
        stored ones (their cells are then stored too)."""
        return all(self.meta(k) == v for k, v in self._run_meta(spec, tasks).items())

    def done_task_ids(self) -> set[str]:
        with self._sql():
            return {r[0] for r in
                    self.db.execute("SELECT task_id FROM tasks WHERE status = 'done'")}

    def commit(self, task: Any, result: dict[str, Any]) -> None:
        """Store one task's result in one transaction (replacing an earlier failure)."""
        failed = "error" in result
        wall = _finite(result.get("wall_s"))
        with self._sql():
            self._commit(task, result, failed, wall)

    def _commit(self, task: Any, result: dict[str, Any], failed: bool, wall: Any) -> None:
        self.db.execute("BEGIN IMMEDIATE")
        try:
            self.db.execute(
                "INSERT OR REPLACE INTO tasks VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                (task.task_id, task.cell_id, json.dumps(list(task.seeds)), task.passes,
                 task.version, task.scenario_hash, "failed" if failed else "done",
                 result.get("error"), result.get("traceback"), wall, result.get("worker"),
                 time.time()))
            if not failed:
                marks = ", ".join("?" * len(METRIC_KEYS))
                for ep in result["episodes"]:
                    key = (task.cell_id, ep["seed"], ep["kb_pass"])
                    self.db.execute(
                        f"INSERT INTO episodes VALUES (?, ?, ?, ?, {marks}, ?, ?, ?)",
                        (*key, task.task_id, *(ep["total"][k] for k in METRIC_KEYS),
                         json.dumps(ep["waits"]),
                         json.dumps(ep["knowledge_base"]) if "knowledge_base" in ep else None,
                         json.dumps(ep["fleet"]) if "fleet" in ep else None))
                    self.db.executemany(
                        f"INSERT INTO robot_metrics VALUES (?, ?, ?, ?, ?, {marks})",
                        [(*key, robot, task.task_id, *(row[k] for k in METRIC_KEYS))
                         for robot, row in ep["robots"].items()])
            self.db.execute("COMMIT")
        except BaseException:
            if self.db.in_transaction:
                self.db.execute("ROLLBACK")
            raise

    # ------------------------------------------------------------------ reading
    def spec(self) -> dict[str, Any]:
        return json.loads(self.meta("spec") or "{}")

    def planned(self) -> list[str]:
        return json.loads(self.meta("planned") or "[]")

    def cells(self) -> dict[str, dict[str, Any]]:
        """``{cell_id: params}`` of every cell the store knows, in insertion order."""
        with self._sql():
            return {cid: json.loads(p) for cid, p in
                    self.db.execute("SELECT cell_id, params FROM cells ORDER BY rowid")}

    def tasks(self) -> list[dict[str, Any]]:
        with self._sql():
            cur = self.db.execute("SELECT * FROM tasks ORDER BY rowid")
            names = [d[0] for d in cur.description]
            return [dict(zip(names, row)) for row in cur]

    def rows(self, table: str, columns: Iterable[str] = ()) -> list[dict[str, Any]]:
        """Every row of ``episodes``, ``robot_metrics`` or ``results``, as dicts, in cell,
        kb_pass, seed (, robot) order."""
        if table not in ("episodes", "robot_metrics", "results"):
            raise ValueError(f"unknown table {table!r}")
        order = "cell_id, kb_pass, seed" + (", robot" if table != "episodes" else "")
        cols = ", ".join(f'"{c}"' for c in columns) or "*"
        with self._sql():
            cur = self.db.execute(f"SELECT {cols} FROM {table} ORDER BY {order}")
            names = [d[0] for d in cur.description]
            return [dict(zip(names, row)) for row in cur]
