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
"""

from __future__ import annotations

import json
import math
import sqlite3
import time
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from hmrcs_marl.metrics import METRIC_KEYS

__all__ = ["SweepStore", "SCHEMA_VERSION", "FORMAT"]

FORMAT = "hmrcs-sweep-results"
SCHEMA_VERSION = 2  # 2: episodes.fleet (a store of schema 1 gains it when opened to write)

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


def _finite(v: Any) -> Any:
    return None if isinstance(v, float) and not math.isfinite(v) else v


class SweepStore:
    """A sweep's ``results.sqlite`` (see the module). ``readonly``: for the report and the
    exports; a file that is not a results store is refused naming it."""

    def __init__(self, path: str | Path, readonly: bool = False):
        from hmrcs_marl.eval.sweep import SweepError

        self.path = Path(path)
        if readonly and not self.path.is_file():
            raise SweepError(f"{self.path}: no results store (run hmrcs sweep run SPEC "
                             f"--out {self.path.parent} first)")
        uri = f"file:{self.path}?mode=ro" if readonly else f"file:{self.path}"
        self.db = sqlite3.connect(uri, uri=True, isolation_level=None, timeout=30)
        try:
            if not readonly:
                self.db.execute("PRAGMA journal_mode = WAL")
                self.db.execute("PRAGMA synchronous = FULL")
                self.db.executescript(_SCHEMA)
                if not self.meta("format"):
                    self._set({"format": FORMAT, "schema_version": str(SCHEMA_VERSION)})
                elif self.meta("schema_version") == "1":  # the fleet metrics' column
                    self.db.execute("ALTER TABLE episodes ADD COLUMN fleet TEXT")
                    self._set({"schema_version": str(SCHEMA_VERSION)})
            if self.meta("format") != FORMAT:
                raise SweepError(f"{self.path}: not a sweep results store (no "
                                 f"format = {FORMAT} in its meta table)")
            if int(self.meta("schema_version") or 0) > SCHEMA_VERSION:
                raise SweepError(f"{self.path}: results store schema "
                                 f"{self.meta('schema_version')} is newer than this "
                                 f"package's {SCHEMA_VERSION}")
        except sqlite3.DatabaseError as err:
            self.db.close()
            raise SweepError(f"{self.path}: not a sweep results store ({err})") from None
        except BaseException:
            self.db.close()
            raise

    def __enter__(self) -> SweepStore:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def close(self) -> None:
        self.db.close()

    # ------------------------------------------------------------------ meta
    def meta(self, key: str) -> str | None:
        try:
            row = self.db.execute("SELECT value FROM meta WHERE key = ?", (key,)).fetchone()
        except sqlite3.OperationalError:  # no meta table: not ours
            return None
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
        from hmrcs_marl.eval.sweep import SweepError, cell_id

        name = self.meta("sweep")
        if name is not None and name != spec.name:
            raise SweepError(f"{self.path}: holds the sweep {name!r}, not {spec.name!r}: "
                             "use another --out")
        planned = {t.task_id for t in tasks}
        for t in tasks:
            for (seed, other, version, sh) in self.db.execute(
                    "SELECT e.seed, t.task_id, t.version, t.scenario_hash FROM episodes e "
                    "JOIN tasks t USING (task_id) WHERE e.cell_id = ? AND e.seed IN "
                    f"({','.join('?' * len(t.seeds))})", (t.cell_id, *t.seeds)):
                if other not in planned:
                    raise SweepError(
                        f"{self.path}: the cell {json.dumps(t.params)} seed {seed} was run "
                        f"by hmrcs-marl {version} (scenario hash {sh}, or other kb_passes); "
                        f"this run is {t.version} (scenario hash {t.scenario_hash}): results "
                        "of another version or scenario are never mixed: use another --out")
        self.db.execute("BEGIN IMMEDIATE")
        self.db.executemany(
            "INSERT OR IGNORE INTO cells VALUES (?, ?, ?, ?, ?)",
            [(cell_id(c), json.dumps(c), c["scenario"], c["supervisor"], c["human"])
             for c in cells])
        self._set({"sweep": spec.name,
                   "spec": json.dumps(spec.to_dict() | {"source": spec.source}),
                   "planned": json.dumps([t.task_id for t in tasks])})
        self.db.execute("COMMIT")

    def done_task_ids(self) -> set[str]:
        return {r[0] for r in self.db.execute("SELECT task_id FROM tasks WHERE status = 'done'")}

    def commit(self, task: Any, result: dict[str, Any]) -> None:
        """Store one task's result in one transaction (replacing an earlier failure)."""
        failed = "error" in result
        wall = _finite(result.get("wall_s"))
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
            self.db.execute("ROLLBACK")
            raise

    # ------------------------------------------------------------------ reading
    def spec(self) -> dict[str, Any]:
        return json.loads(self.meta("spec") or "{}")

    def planned(self) -> list[str]:
        return json.loads(self.meta("planned") or "[]")

    def cells(self) -> dict[str, dict[str, Any]]:
        """``{cell_id: params}`` of every cell the store knows, in insertion order."""
        return {cid: json.loads(p) for cid, p in
                self.db.execute("SELECT cell_id, params FROM cells ORDER BY rowid")}

    def tasks(self) -> list[dict[str, Any]]:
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
        cur = self.db.execute(f"SELECT {cols} FROM {table} ORDER BY {order}")
        names = [d[0] for d in cur.description]
        return [dict(zip(names, row)) for row in cur]
