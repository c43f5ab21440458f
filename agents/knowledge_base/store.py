"""The knowledge base's file: one SQLite database (stdlib ``sqlite3``) per knowledge base.

What one file holds
-------------------
* ``meta`` — ``format = hmrcs-knowledge-base`` and ``schema_version`` (this package writes and
  reads version :data:`SCHEMA_VERSION`);
* ``interventions`` — one row per memorized human intervention (robot, scenario, episode, time,
  decision waiting time, duration, hand-back rule, the situation frame and key, the Γ sequence
  of eq 16, the control, the world-frame references, the envelope, the LSTM's confidence, the
  *situation* it is an instance of — interventions whose keys match share one — and its
  *fingerprint*, unique: the same intervention of the same episode is stored once);
* ``lstm`` — one row per situation: its LSTM's weights, input/output normalisers and training
  state (``torch.save`` bytes, read back with ``weights_only=True``);
* ``training_loss`` — the loss of every epoch of every training run, with the situation it
  trained (the paper's Fig. 11).

Arrays are stored as float64 ``.npy`` bytes (``np.save``), read back by parsing the header and
the data (never unpickled). Every blob's size is checked, without reading it, before any is
read: a fixed-shape field (``origin``, ``heading``, ``key_error``) holds its few bytes, any
other array and an LSTM's state at most :data:`MAX_ARRAY_BYTES`; a larger one is a
:class:`KnowledgeBaseError` naming the file, the table and field, and the row.
:meth:`KnowledgeBaseStore.summaries` (``hmrcs kb list``) reads no blob at all.

Safety
------
The database runs in WAL mode with ``synchronous = FULL``, and every write is one transaction,
so a process killed at any point (SIGKILL included) leaves a file that opens with every
committed intervention in it (tested). Storing is idempotent: an intervention already stored
(same fingerprint: scenario, episode and its seed, robot, take-over time, dt and data vectors, see
:func:`fingerprint`) is not stored again, so a run killed before its LSTM was trained and run
again leaves one memory, then trained (tested).

Opening never writes to an existing file before it is identified through a read-only
(``mode=ro``) connection, so nothing is written to, or made beside, a file that is not a
knowledge base (a sweep's results store, any other file). It never creates tables in an
existing file: an empty file, a file that is not SQLite, an
SQLite file that is not a knowledge base, a corrupt file, one of a newer schema version, one
whose tables lack or add columns, or one holding a value of the wrong type (text in a REAL
column, …; one query per table) raises :class:`KnowledgeBaseError` naming the file (and the
table, column and row) and what was expected, and the file is left untouched. Opened for
writing, a file that cannot be written — read-only (no write bit, whoever runs: a read-only
file means "do not write it"), in a read-only folder (SQLite writes its ``-wal`` and ``-shm``
files beside it), locked by another writer — is refused at open, before any episode, by the
mode bits, the file system's read-only flag and a write probe; a write that fails later is a
:class:`KnowledgeBaseError` too. Opened read-only, a file on read-only media is read as
immutable (SQLite could not create the ``-shm`` file it reads a WAL database with).

Schema version 1 (files written before situations were introduced) had one LSTM for all
interventions; version 2 had no fingerprints. Opening an older file for writing upgrades it in
one transaction: a version-1 file's interventions and its LSTM become situation 0 (so they
replay as before), new situations are numbered from 1; every stored intervention gets its
fingerprint (copies stored twice by older versions keep theirs empty: nothing is deleted).
Opened read-only an older file is read as it is, unchanged.
"""

from __future__ import annotations

import hashlib
import io
import json
import math
import os
import re
import sqlite3
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from hmrcs_marl.fileio import SQLITE_MAGIC, check_output, read_npy_header
from hmrcs_marl.human_models.recorded import save_recording

__all__ = ["FORMAT", "SCHEMA_VERSION", "MAX_ARRAY_BYTES", "KnowledgeBaseError", "Memory",
           "Summary", "KnowledgeBaseStore", "export_recording", "fingerprint"]

FORMAT = "hmrcs-knowledge-base"
SCHEMA_VERSION = 3

#: The largest array blob (bytes) read from a knowledge base (a memory's arrays are
#: kilobytes): a larger one is a damaged file, refused before it is read. A fixed-shape field
#: (``origin``, ``heading``, ``key_error``) may hold only its own few bytes.
MAX_ARRAY_BYTES = 64 * 2**20
#: The largest ``.npy`` header (``np.save`` writes 128 bytes for these arrays).
_NPY_HEADER_MAX = 4096

_SCHEMA = """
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
    situation INTEGER NOT NULL DEFAULT 0,
    fingerprint TEXT
);
CREATE UNIQUE INDEX interventions_fingerprint ON interventions (fingerprint);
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



def _columns(schema: str) -> dict[str, dict[str, tuple[str, bool]]]:
    """``{table: {column: (declared type, NULL allowed)}}`` of a ``CREATE TABLE`` script."""
    tables: dict[str, dict[str, tuple[str, bool]]] = {}
    for name, body in re.findall(r"CREATE TABLE (\w+) \((.*?)\);", schema, re.S):
        cols = {}
        for item in re.split(r",(?![^()]*\))", body):  # commas outside parentheses
            words = item.split()
            if words[0] == "PRIMARY":  # a table constraint, not a column
                continue
            rest = " ".join(words[2:])
            cols[words[0]] = (words[1], "NOT NULL" not in rest and "PRIMARY KEY" not in rest)
        tables[name] = cols
    return tables


_COLUMNS = _columns(_SCHEMA)


def _columns_of_version(version: int) -> dict[str, dict[str, tuple[str, bool]]]:
    """The columns a file of schema ``version`` has (the older ones are frozen here)."""
    tables = {t: dict(cols) for t, cols in _COLUMNS.items()}
    if version < 3:
        del tables["interventions"]["fingerprint"]
    if version < 2:
        del tables["interventions"]["situation"]
        del tables["training_loss"]["situation"]
        lstm = tables["lstm"]
        tables["lstm"] = {"id": lstm.pop("situation"), **lstm}
    return tables


#: the SQLite storage classes (``typeof``) a declared type accepts
_STORAGE = {"REAL": ("real", "integer"), "INTEGER": ("integer",), "TEXT": ("text",),
            "BLOB": ("blob",)}

#: array fields of a memory and the shape each must have (``None`` = any length)
_ARRAYS = {
    "origin": (2,), "heading": (2,), "key_obstacles": (None, 2), "key_error": (2,),
    "gamma": (None, 5), "control": (None, 2), "reference_position": (None, 2),
    "reference_velocity": (None, 2), "path": (None, 2), "envelope_obstacles": (None, 2),
}


class KnowledgeBaseError(ValueError):
    """A knowledge-base file is invalid; the message names the file and what was expected."""


@dataclass
class Memory:
    """One memorized human intervention, in the situation frame (see
    :mod:`hmrcs_marl.agents.knowledge_base.agent`). Arrays are float64."""

    robot: str  #: agent name, ``robot_<i>``
    scenario: str  #: scenario name it was recorded in
    episode: int  #: episode index (0 = first reset) of the recording run
    time_s: float  #: episode time of the human's take-over (s)
    onset_to_takeover_s: float  #: decision waiting time (s)
    duration_s: float  #: take-over → hand-back (s) = number of controls · dt
    dt: float  #: sampling interval (s)
    handback: str  #: the hand-back rule the replay uses ("trap_cleared")
    origin: np.ndarray  #: [2] robot position at the take-over (world frame, m)
    heading: np.ndarray  #: [2] unit desired motion direction there (world frame)
    key_obstacles: np.ndarray  #: [k, 2] detected obstacles ahead, situation frame (m)
    key_error: np.ndarray  #: [2] tracking error ρ_md − p̂ there, situation frame (m)
    key_potential: float  #: eq 10 potential there
    gamma: np.ndarray  #: [n + l_s − 1, 5] Γ = (P_x, P_y, V_x, V_y, U), situation frame
    control: np.ndarray  #: [n, 2] the human's control velocity per step, situation frame
    reference_position: np.ndarray  #: [n, 2] ρ_hd per step, world frame (for export)
    reference_velocity: np.ndarray  #: [n, 2] ρ̇_hd per step, world frame (for export)
    path: np.ndarray  #: [m, 2] positions from onset to hand-back, situation frame (envelope)
    envelope_obstacles: np.ndarray  #: [j, 2] obstacles seen onset → hand-back, frame
    max_tracking_error: float  #: largest tracking error onset → hand-back (m)
    confidence: float = math.nan  #: the LSTM's confidence on this memory (NaN: untrained)
    situation: int = 0  #: the situation (one LSTM each) this intervention is an instance of
    id: int | None = None  #: row id in the file
    created_unix: float = field(default_factory=time.time)
    fingerprint: str | None = None  #: :func:`fingerprint` (set when stored)

    @property
    def steps(self) -> int:
        return int(self.control.shape[0])


def fingerprint(memory: Memory, seed: str | None = None) -> str:
    """What makes an intervention the same one: a SHA-256 of its scenario, episode, the
    episode's ``seed`` (its world's seed identity, where known), robot, take-over time, dt
    and data vectors (Γ, the control and the references, as float64 with their shapes). Two
    runs of the same seeded episode that hand the same robot to the human at the same time
    and record the same data give the same fingerprint; two worlds that happen to record the
    same data under other seeds do not."""
    identity = [memory.scenario, int(memory.episode), memory.robot,
                float(memory.time_s).hex(), float(memory.dt).hex()]
    if seed is not None:
        identity.append(seed)
    h = hashlib.sha256(json.dumps(identity).encode())
    for name in ("gamma", "control", "reference_position", "reference_velocity"):
        arr = np.ascontiguousarray(getattr(memory, name), dtype="<f8")
        h.update(repr(arr.shape).encode())
        h.update(arr.tobytes())
    return h.hexdigest()


def _to_blob(arr: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.save(buf, np.ascontiguousarray(arr, dtype="<f8"), allow_pickle=False)
    return buf.getvalue()


def _size_limit(name: str) -> int:
    """The most bytes the ``.npy`` blob of array field ``name`` may have: a fixed shape's
    exact data and the largest header, else :data:`MAX_ARRAY_BYTES`."""
    want = _ARRAYS[name]
    if all(w is not None for w in want):
        return _NPY_HEADER_MAX + 8 * math.prod(want)
    return MAX_ARRAY_BYTES


def _shape_text(name: str) -> str:
    """The shape of array field ``name``, as ``[n, 2]``."""
    return f"[{', '.join('n' if w is None else str(w) for w in _ARRAYS[name])}]"


def _expected(name: str) -> str:
    return f"a float64 array of shape {_shape_text(name)}"


def _check_size(path: str, row_id: int, name: str, size: int) -> None:
    """Refuse, before it is read, a blob larger than its field's shape allows."""
    limit = _size_limit(name)
    if size > limit:
        raise KnowledgeBaseError(
            f"{path}: interventions.{name} of intervention {row_id}: {size} bytes, expected "
            f"{_expected(name)} (at most {limit} bytes): the file is damaged; restore a copy "
            "or start a new knowledge base")


def _from_blob(path: str, row_id: int, name: str, blob: bytes) -> np.ndarray:
    """A stored array, parsed as float64 ``.npy`` bytes (never unpickled), of the field's
    shape and finite; any other bytes are a :class:`KnowledgeBaseError` naming the field."""
    where = f"{path}: interventions.{name} of intervention {row_id}"
    damaged = "the file is damaged; restore a copy or start a new knowledge base"
    _check_size(path, row_id, name, len(blob))
    try:
        shape, fortran, dtype, offset = read_npy_header(io.BytesIO(blob), _NPY_HEADER_MAX)
    except Exception:  # noqa: BLE001 - any header that does not parse is a damaged field
        raise KnowledgeBaseError(f"{where}: not a stored array (expected {_expected(name)} "
                                 f"in .npy bytes): {damaged}") from None
    if dtype != np.dtype("<f8"):
        raise KnowledgeBaseError(f"{where}: dtype {dtype}, expected {_expected(name)}: "
                                 f"{damaged}")
    want = _ARRAYS[name]
    if len(shape) != len(want) or any(w is not None and s != w for s, w in zip(shape, want)):
        raise KnowledgeBaseError(f"{where}: shape {list(shape)}, expected "
                                 f"{_shape_text(name)}")
    body = blob[offset:]
    if len(body) != 8 * math.prod(shape):
        raise KnowledgeBaseError(f"{where}: {len(body)} bytes of data for shape {shape} "
                                 f"({8 * math.prod(shape)} expected): {damaged}")
    arr = np.frombuffer(body, dtype="<f8").reshape(shape, order="F" if fortran else "C")
    arr = np.array(arr, dtype=np.float64)  # writable, native, C order
    if not np.isfinite(arr).all():
        raise KnowledgeBaseError(f"{where}: non-finite values")
    return arr


@dataclass(frozen=True)
class Summary:
    """One stored intervention without its arrays (``hmrcs kb list``): read without loading
    a blob (``key_obstacles`` is its length, from the blob's size)."""

    id: int
    robot: str
    scenario: str
    episode: int
    time_s: float
    onset_to_takeover_s: float
    duration_s: float
    situation: int
    confidence: float
    key_obstacles: int  #: the number of key obstacles


class KnowledgeBaseStore:
    """A knowledge-base file (see the module docstring).

    Args:
        path: the SQLite file; created (with its tables) if it does not exist. ``":memory:"``
            keeps the knowledge base in memory only.
        readonly: open an existing file without writing to it (``hmrcs kb list|show|export``).
        timeout: seconds to wait for another process's write to finish (SQLite's busy
            timeout) before a write is refused.

    Raises:
        KnowledgeBaseError: the file is not a valid knowledge base, or (``readonly=False``)
            cannot be written; the message names the file and the reason.
    """

    def __init__(self, path: str | Path, readonly: bool = False, *, timeout: float = 5.0):
        self.path = str(path)
        self.readonly = readonly
        memory = self.path == ":memory:"
        p = Path(self.path)
        exists = not memory and p.exists()
        if not memory:
            if p.is_dir():
                raise KnowledgeBaseError(f"{self.path}: is a directory, expected a "
                                         "knowledge-base file")
            if exists:
                self._check_header(p)
            elif readonly:
                raise KnowledgeBaseError(f"{self.path}: no such knowledge-base file")
            elif not p.parent.exists():
                raise KnowledgeBaseError(f"{self.path}: folder {p.parent} does not exist")
            if not readonly:
                self._check_writable(p, exists)
        mode = "ro" if readonly else ("rw" if exists else "rwc")
        uri = "file::memory:" if memory else f"{p.resolve().as_uri()}?mode={mode}"
        if readonly and exists and self._on_read_only_media(p):
            uri += "&immutable=1"  # nothing can change it, and SQLite could not make its -shm
        self.version = SCHEMA_VERSION
        if exists:  # identified read-only first: a file that is not ours is never written
            self.version = self._identify(p, timeout)
        try:
            self.conn = sqlite3.connect(uri, uri=True, isolation_level=None, timeout=timeout)
        except sqlite3.Error as err:
            raise KnowledgeBaseError(f"{self.path}: cannot open: {err}") from None
        try:
            if not readonly:
                self._prepare_writing(exists)
            if not exists:
                self._create()
            elif self.version < SCHEMA_VERSION and not readonly:
                self._upgrade()
        except sqlite3.DatabaseError as err:
            self.conn.close()
            raise KnowledgeBaseError(f"{self.path}: corrupt or not a knowledge base: {err}"
                                     ) from None
        except KnowledgeBaseError:
            self.conn.close()
            raise

    # ------------------------------------------------------------------ open / validate
    def _identify(self, p: Path, timeout: float) -> int:
        """Validate the file through a ``mode=ro`` connection (``immutable`` where no writer
        has a ``-wal`` or ``-journal`` beside it, so no file is made beside it either);
        returns its schema version."""
        file = p.resolve()
        uri = f"{file.as_uri()}?mode=ro"
        if not any(os.path.lexists(f"{file}{s}") for s in ("-wal", "-journal")):
            uri += "&immutable=1"
        try:
            self.conn = sqlite3.connect(uri, uri=True, isolation_level=None, timeout=timeout)
        except sqlite3.Error as err:
            raise KnowledgeBaseError(f"{self.path}: cannot open: {err}") from None
        try:
            return self._check_database()
        except sqlite3.DatabaseError as err:
            raise KnowledgeBaseError(f"{self.path}: corrupt or not a knowledge base: {err}"
                                     ) from None
        finally:
            self.conn.close()

    def _check_header(self, p: Path) -> None:
        try:
            with p.open("rb") as f:
                head = f.read(len(SQLITE_MAGIC))
        except OSError as err:
            raise KnowledgeBaseError(f"{self.path}: cannot read: {err.strerror}") from None
        if not head:
            raise KnowledgeBaseError(f"{self.path}: empty file, not a knowledge base "
                                     "(remove it to start a new one)")
        if head != SQLITE_MAGIC:
            raise KnowledgeBaseError(f"{self.path}: not a knowledge base (not an SQLite "
                                     "database)")

    @staticmethod
    def _on_read_only_media(p: Path) -> bool:
        """On a read-only file system with no ``-wal`` file: SQLite cannot create the
        ``-shm`` file a WAL database is read with, and nothing can change the file."""
        folder = p.parent if str(p.parent) else Path(".")
        return (bool(os.statvfs(folder).f_flag & os.ST_RDONLY)
                and not Path(f"{p}-wal").exists())

    def _check_writable(self, p: Path, exists: bool) -> None:
        """Refuse, before connecting, a file or folder that must not or cannot be written:
        no write bit for anyone (a read-only file means "do not write it", even to root, who
        could), or no write access for this process."""
        folder = p.parent if str(p.parent) else Path(".")
        if os.statvfs(folder).f_flag & os.ST_RDONLY:
            raise KnowledgeBaseError(f"{self.path}: on a read-only file system")
        if exists:
            mode = p.stat().st_mode
            if not mode & 0o222:
                raise KnowledgeBaseError(
                    f"{self.path}: read-only file (mode {mode & 0o777:o}): make it writable "
                    "(chmod u+w) to add to it, or open it read-only")
            if not os.access(p, os.W_OK):
                raise KnowledgeBaseError(f"{self.path}: no write permission for this user")
        if not folder.stat().st_mode & 0o222 or not os.access(folder, os.W_OK | os.X_OK):
            raise KnowledgeBaseError(
                f"{self.path}: folder {folder} is read-only: SQLite writes the knowledge "
                "base's -wal and -shm files beside it")

    def _prepare_writing(self, exists: bool) -> None:
        """WAL mode, full sync, and (an existing file) a write that is rolled back: whatever
        keeps this connection from writing (a read-only mount, another writer's lock held
        past ``timeout``) shows now, not in the middle of an episode."""
        try:
            if exists:
                self.conn.execute("BEGIN IMMEDIATE")
                try:
                    self.conn.execute("UPDATE meta SET value = value WHERE key = 'format'")
                finally:
                    self.conn.execute("ROLLBACK")
            self.conn.execute("PRAGMA journal_mode=WAL")
            self.conn.execute("PRAGMA synchronous=FULL")
        except sqlite3.OperationalError as err:
            raise KnowledgeBaseError(f"{self.path}: cannot write: {err}") from None

    def _check_database(self) -> int:
        tables = {r[0] for r in self.conn.execute(
            "SELECT name FROM sqlite_master WHERE type = 'table'")}
        if "meta" not in tables:
            raise KnowledgeBaseError(f"{self.path}: an SQLite database but not an hmrcs "
                                     "knowledge base (no meta table)")
        meta = dict(self.conn.execute("SELECT key, value FROM meta"))
        if meta.get("format") != FORMAT:
            raise KnowledgeBaseError(f"{self.path}: meta.format is {meta.get('format')!r}, "
                                     f"expected {FORMAT!r}")
        try:
            version = int(meta.get("schema_version", ""))
        except ValueError:
            raise KnowledgeBaseError(f"{self.path}: meta.schema_version: expected an integer, "
                                     f"got {meta.get('schema_version')!r}") from None
        if version > SCHEMA_VERSION:
            raise KnowledgeBaseError(
                f"{self.path}: schema version {version} is newer than this package reads "
                f"({SCHEMA_VERSION}); upgrade hmrcs-marl")
        if version < 1:
            raise KnowledgeBaseError(f"{self.path}: meta.schema_version {version} is invalid")
        missing = {"interventions", "lstm", "training_loss"} - tables
        if missing:
            raise KnowledgeBaseError(f"{self.path}: missing table(s) {', '.join(sorted(missing))}")
        check = self.conn.execute("PRAGMA quick_check").fetchone()[0]
        if check != "ok":
            raise KnowledgeBaseError(f"{self.path}: corrupt database ({check})")
        for table, columns in _columns_of_version(version).items():
            self._check_columns(table, columns, version)
        return version

    def _check_columns(self, table: str, columns: dict[str, tuple[str, bool]],
                       version: int) -> None:
        """The table has exactly these columns, and every value the storage class of its
        declared type (REAL: real or integer; NULL where allowed): one query."""
        have = [r[1] for r in self.conn.execute(f'PRAGMA table_info("{table}")')]
        missing = [c for c in columns if c not in have]
        if missing:
            raise KnowledgeBaseError(f"{self.path}: {table}: missing column(s) "
                                     f"{', '.join(missing)}")
        extra = [c for c in have if c not in columns]
        if extra:
            raise KnowledgeBaseError(f"{self.path}: {table}: unexpected column(s) "
                                     f"{', '.join(extra)} (schema version {version} has "
                                     f"{', '.join(columns)})")
        allowed = {c: _STORAGE[kind] + (("null",) if nullable else ())
                   for c, (kind, nullable) in columns.items()}
        where = " OR ".join(f'typeof("{c}") NOT IN ({", ".join(map(repr, a))})'
                            for c, a in allowed.items())
        types_sql = ", ".join(f'typeof("{c}")' for c in columns)
        row = self.conn.execute(f'SELECT rowid, {types_sql} FROM "{table}" WHERE {where} '
                                "LIMIT 1").fetchone()
        if row is None:
            return
        rowid, types = row[0], dict(zip(columns, row[1:]))
        col = next(c for c in columns if types[c] not in allowed[c])
        value = self.conn.execute(f'SELECT "{col}" FROM "{table}" WHERE rowid = ?',
                                  (rowid,)).fetchone()[0]
        shown = f"{len(value)} bytes" if isinstance(value, bytes) else repr(value)[:40]
        kind, nullable = columns[col]
        raise KnowledgeBaseError(
            f"{self.path}: {table} row {rowid}: {col}: expected {kind}"
            f"{' or NULL' if nullable else ''}, got {types[col]} {shown}")

    def _upgrade(self) -> None:
        """To the current schema, one transaction. 1 → 2: the interventions and the one LSTM
        of a version-1 file become situation 0. 2 → 3: every intervention gets its
        fingerprint (a copy stored twice keeps it empty: nothing is deleted), unique."""
        with self._transaction():
            if self.version < 2:
                self.conn.execute("ALTER TABLE interventions ADD COLUMN situation INTEGER NOT "
                                  "NULL DEFAULT 0")
                self.conn.execute("ALTER TABLE training_loss ADD COLUMN situation INTEGER NOT "
                                  "NULL DEFAULT 0")
                self.conn.execute("ALTER TABLE lstm RENAME TO lstm_v1")
                lstm = next(stmt for stmt in _SCHEMA.split(";") if "CREATE TABLE lstm" in stmt)
                self.conn.execute(lstm)
                self.conn.execute("INSERT INTO lstm SELECT 0, state, trained_on, runs, "
                                  "updated_unix FROM lstm_v1")
                self.conn.execute("DROP TABLE lstm_v1")
            self.conn.execute("ALTER TABLE interventions ADD COLUMN fingerprint TEXT")
            seen: set[str] = set()
            updates = []
            for m in self.memories():
                fp = fingerprint(m)
                if fp not in seen:
                    seen.add(fp)
                    updates.append((fp, m.id))
            self.conn.executemany("UPDATE interventions SET fingerprint = ? WHERE id = ?",
                                  updates)
            index = next(stmt for stmt in _SCHEMA.split(";") if "CREATE UNIQUE INDEX" in stmt)
            self.conn.execute(index)
            self.conn.execute("UPDATE meta SET value = ? WHERE key = 'schema_version'",
                              (str(SCHEMA_VERSION),))
        self.version = SCHEMA_VERSION

    def _create(self) -> None:
        with self._transaction():
            for stmt in _SCHEMA.strip().split(";"):
                if stmt.strip():
                    self.conn.execute(stmt)
            self.conn.executemany("INSERT INTO meta VALUES (?, ?)",
                                  [("format", FORMAT), ("schema_version", str(SCHEMA_VERSION))])

    def _transaction(self):
        if self.readonly:
            raise KnowledgeBaseError(f"{self.path}: opened read-only")
        return _Transaction(self.conn, self.path)

    # ------------------------------------------------------------------ interventions
    def add(self, memory: Memory) -> int:
        """Store one intervention (one transaction), unless it is stored already (the same
        :func:`fingerprint`); sets and returns ``memory.id`` (of the stored one) and
        ``memory.fingerprint``."""
        if memory.fingerprint is None:
            memory.fingerprint = fingerprint(memory)
        cols = ["robot", "scenario", "episode", "time_s", "onset_to_takeover_s", "duration_s",
                "dt", "handback", *_ARRAYS, "key_potential", "max_tracking_error",
                "confidence", "created_unix", "situation", "fingerprint"]
        vals = [memory.robot, memory.scenario, int(memory.episode), float(memory.time_s),
                float(memory.onset_to_takeover_s), float(memory.duration_s), float(memory.dt),
                memory.handback, *(_to_blob(getattr(memory, a)) for a in _ARRAYS),
                float(memory.key_potential), float(memory.max_tracking_error),
                None if math.isnan(memory.confidence) else float(memory.confidence),
                float(memory.created_unix), int(memory.situation), memory.fingerprint]
        with self._transaction():
            row = self.conn.execute("SELECT id FROM interventions WHERE fingerprint = ?",
                                    (memory.fingerprint,)).fetchone()
            if row is None:
                row = [self.conn.execute(
                    f"INSERT INTO interventions ({', '.join(cols)}) VALUES "
                    f"({', '.join('?' * len(cols))})", vals).lastrowid]
        memory.id = int(row[0])
        return memory.id

    def count(self) -> int:
        return int(self.conn.execute("SELECT COUNT(*) FROM interventions").fetchone()[0])

    def new_situation(self) -> int:
        """A situation number no stored intervention has (the next after the largest)."""
        if self.version < 2:
            return 1
        return int(self.conn.execute(
            "SELECT COALESCE(MAX(situation), 0) + 1 FROM interventions").fetchone()[0])

    def _check_sizes(self, ids: tuple[int, ...] = ()) -> None:
        """Every array blob's size (read without the blob) fits its field."""
        sizes = ", ".join(f'length("{a}")' for a in _ARRAYS)
        where = f" WHERE id IN ({', '.join('?' * len(ids))})" if ids else ""
        for rid, *lengths in self.conn.execute(
                f"SELECT id, {sizes} FROM interventions{where} ORDER BY id", ids):
            for name, n in zip(_ARRAYS, lengths):
                _check_size(self.path, rid, name, n)

    def summaries(self) -> list[Summary]:
        """Every stored intervention without its arrays, oldest first: no blob is read
        (``hmrcs kb list``)."""
        self._check_sizes()
        situation = "situation" if self.version >= 2 else "0"
        header = _NPY_HEADER_MAX
        rows = self.conn.execute(
            "SELECT id, robot, scenario, episode, time_s, onset_to_takeover_s, duration_s, "
            f"{situation}, confidence, length(key_obstacles) FROM interventions ORDER BY id")
        out = []
        for rid, *rest, size in rows:
            out.append(Summary(rid, *rest[:-1], math.nan if rest[-1] is None else rest[-1],
                               self._obstacle_count(rid, size, header)))
        return out

    def _obstacle_count(self, rid: int, size: int, header: int) -> int:
        """The rows of a ``key_obstacles`` blob, from its header (the first bytes only)."""
        (head,) = self.conn.execute(  # (substr: Connection.blobopen needs Python 3.11)
            "SELECT substr(key_obstacles, 1, ?) FROM interventions WHERE id = ?",
            (min(size, header), rid)).fetchone()
        try:
            shape, _, _, offset = read_npy_header(io.BytesIO(head), _NPY_HEADER_MAX)
        except Exception:  # noqa: BLE001 - the full check names the damage
            return _from_blob(self.path, rid, "key_obstacles", head).shape[0]
        if len(shape) != 2 or size - offset != 8 * math.prod(shape):
            raise KnowledgeBaseError(
                f"{self.path}: interventions.key_obstacles of intervention {rid}: {size} "
                f"bytes for shape {shape}: the file is damaged; restore a copy or start a new "
                "knowledge base")
        return int(shape[0])

    def memory(self, memory_id: int) -> Memory | None:
        """The stored intervention ``memory_id`` (validated), or ``None``."""
        self._check_sizes((int(memory_id),))
        found = self._memories(" WHERE id = ?", (int(memory_id),))
        return found[0] if found else None

    def ids(self) -> list[int]:
        """The stored interventions' ids, in order."""
        return [r[0] for r in self.conn.execute("SELECT id FROM interventions ORDER BY id")]

    def memories(self) -> list[Memory]:
        """Every stored intervention, oldest first (validated; each blob's size is checked
        before any is read)."""
        self._check_sizes()
        return self._memories("", ())

    def _memories(self, where: str, args: tuple[Any, ...]) -> list[Memory]:
        cur = self.conn.execute(f"SELECT * FROM interventions{where} ORDER BY id", args)
        names = [d[0] for d in cur.description]
        out = []
        for row in cur:
            rec = dict(zip(names, row))
            rid = rec["id"]
            for a in _ARRAYS:
                rec[a] = _from_blob(self.path, rid, a, rec[a])
            if rec["confidence"] is None:
                rec["confidence"] = math.nan
            out.append(Memory(**rec))
        return out

    # ------------------------------------------------------------------ LSTM
    def save_lstm(self, situation: int, state: bytes, trained_on: int, losses: list[float],
                  learning_rates: list[float], confidences: dict[int, float]) -> int:
        """Store one situation's LSTM after a training run, its loss curve and its memories'
        confidences, all in one transaction. Returns the run number."""
        with self._transaction():
            run = int(self.conn.execute(
                "SELECT COALESCE(MAX(run), 0) + 1 FROM training_loss").fetchone()[0])
            self.conn.execute(
                "INSERT OR REPLACE INTO lstm (situation, state, trained_on, runs, updated_unix) "
                "VALUES (?, ?, ?, ?, ?)", (int(situation), state, int(trained_on), run,
                                           time.time()))
            self.conn.executemany("INSERT INTO training_loss VALUES (?, ?, ?, ?, ?)",
                                  [(run, e, float(v), float(lr), int(situation))
                                   for e, (v, lr) in enumerate(zip(losses, learning_rates))])
            self.conn.executemany("UPDATE interventions SET confidence = ? WHERE id = ?",
                                  [(float(c), int(i)) for i, c in confidences.items()])
        return run

    def load_lstms(self) -> dict[int, tuple[bytes, int]]:
        """``{situation: (state bytes, number of memories it was trained on)}`` of the
        trained situations."""
        key = "situation" if self.version >= 2 else "0"
        for sit, size in self.conn.execute(f"SELECT {key}, length(state) FROM lstm"):
            if size > MAX_ARRAY_BYTES:  # checked before any state is read
                raise KnowledgeBaseError(
                    f"{self.path}: lstm.state of situation {sit}: {size} bytes, more than an "
                    f"LSTM's state may have ({MAX_ARRAY_BYTES}): the file is damaged; restore "
                    "a copy or start a new knowledge base")
        return {int(sit): (bytes(state), int(n)) for sit, state, n in self.conn.execute(
            f"SELECT {key}, state, trained_on FROM lstm ORDER BY 1")}

    def trained(self) -> dict[int, int]:
        """``{situation: number of memories its LSTM was trained on}``, reading no state."""
        key = "situation" if self.version >= 2 else "0"
        return {int(sit): int(n) for sit, n in self.conn.execute(
            f"SELECT {key}, trained_on FROM lstm ORDER BY 1")}

    def training_losses(self) -> dict[int, list[tuple[int, float, float]]]:
        """``{run: [(epoch, loss, learning_rate), ...]}``."""
        out: dict[int, list[tuple[int, float, float]]] = {}
        for run, epoch, loss, lr in self.conn.execute(
                "SELECT run, epoch, loss, learning_rate FROM training_loss ORDER BY run, epoch"):
            out.setdefault(int(run), []).append((int(epoch), float(loss), float(lr)))
        return out

    def training_situations(self) -> dict[int, int]:
        """``{run: the situation it trained}``."""
        key = "situation" if self.version >= 2 else "0"
        return {int(run): int(sit) for run, sit in self.conn.execute(
            f"SELECT DISTINCT run, {key} FROM training_loss ORDER BY run")}

    # ------------------------------------------------------------------ housekeeping
    def clear(self) -> int:
        """Forget everything (interventions, LSTM, losses) in one transaction; returns how
        many interventions were removed."""
        n = self.count()
        with self._transaction():
            for table in ("interventions", "lstm", "training_loss"):
                self.conn.execute(f"DELETE FROM {table}")
        return n

    def close(self) -> None:
        self.conn.close()

    def __enter__(self) -> KnowledgeBaseStore:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


class _Transaction:
    """``BEGIN IMMEDIATE`` … ``COMMIT`` (``ROLLBACK`` on error) on an autocommit connection.
    A write SQLite refuses (locked, read-only, disk full) is a :class:`KnowledgeBaseError`
    naming the file."""

    def __init__(self, conn: sqlite3.Connection, path: str):
        self.conn, self.path = conn, path

    def __enter__(self) -> sqlite3.Connection:
        try:
            self.conn.execute("BEGIN IMMEDIATE")
        except sqlite3.OperationalError as err:
            raise KnowledgeBaseError(f"{self.path}: cannot write: {err}") from None
        return self.conn

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            try:
                self.conn.execute("COMMIT")
                return
            except sqlite3.OperationalError as err:
                exc_type, exc = type(err), err
        if self.conn.in_transaction:
            self.conn.execute("ROLLBACK")
        if issubclass(exc_type, sqlite3.OperationalError):
            raise KnowledgeBaseError(f"{self.path}: cannot write: {exc}") from None


def export_recording(store: KnowledgeBaseStore, out: str | Path,
                     scenario: str | None = None, *, force: bool = False) -> int:
    """Write the stored interventions in the recorded-human format (JSON Lines v1, see
    :mod:`hmrcs_marl.human_models.recorded`), so a memory can be replayed with
    ``--human recorded:OUT``. Returns the number of interventions written.

    ``out`` is checked before anything is read (:func:`~hmrcs_marl.fileio.check_output`):
    never the knowledge base itself or another one, an existing file only with ``force``.
    It is written atomically. Episodes are renumbered in order of recording (a new episode
    starts where a robot's times go back).

    Raises:
        OutputError: ``out`` must not be written.
        KnowledgeBaseError: nothing to export, or several scenarios without ``scenario``.
    """
    protect = [] if store.path == ":memory:" else [
        store.path + suffix for suffix in ("", "-wal", "-shm", "-journal")]
    check_output(out, force=force, protect=protect, what="export")
    mems = store.memories()
    names = sorted({m.scenario for m in mems})
    if scenario is not None:
        mems = [m for m in mems if m.scenario == scenario]
        if not mems:
            raise KnowledgeBaseError(f"{store.path}: no interventions of scenario {scenario!r} "
                                     f"(stored: {', '.join(names) or 'none'})")
    elif len(names) > 1:
        raise KnowledgeBaseError(f"{store.path}: interventions of several scenarios "
                                 f"({', '.join(names)}); choose one with --scenario")
    if not mems:
        raise KnowledgeBaseError(f"{store.path}: no interventions to export")
    rows, episode, prev_episode = [], 0, mems[0].episode
    end: dict[str, float] = {}
    for m in mems:
        if m.episode != prev_episode or m.time_s < end.get(m.robot, -math.inf):
            episode += 1
            end = {}
        prev_episode = m.episode
        end[m.robot] = m.time_s + m.duration_s
        rows.append({"episode": episode, "robot": m.robot, "time_s": m.time_s,
                     "onset_to_takeover_s": m.onset_to_takeover_s, "handback_s": m.duration_s,
                     "reference_position": m.reference_position,
                     "reference_velocity": m.reference_velocity})
    save_recording(out, mems[0].scenario, mems[0].dt, rows, episodes=episode + 1)
    return len(rows)
