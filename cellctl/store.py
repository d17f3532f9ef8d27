"""Cycle, event and fault records in SQLite, written so that none is lost.

One writer: the cell supervisor's thread owns the only writing connection; the
REST API reads through connections of its own (WAL lets readers run beside the
writer and never see half a record). Each record is one transaction, committed
with `synchronous=FULL` before the supervisor moves on — the API lists a cycle
only once it is in the file, so a cycle the API ever reported as finished
survives a SIGKILL or a power cut right after.
"""

from __future__ import annotations

import sqlite3
import threading
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from cellctl.errors import CellctlError

SCHEMA_VERSION = 1

_SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS cycles (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    order_id TEXT NOT NULL,
    cable_id INTEGER NOT NULL,
    seed INTEGER,
    recipe TEXT NOT NULL,
    outcome TEXT NOT NULL CHECK (outcome IN ('soldered', 'rejected', 'aborted')),
    reason TEXT,
    rejected_by TEXT,
    align_time_s REAL,
    cycle_time_s REAL NOT NULL,
    regrasps INTEGER NOT NULL,
    realigns INTEGER NOT NULL,
    started_unix REAL NOT NULL,
    finished_unix REAL NOT NULL
);
CREATE INDEX IF NOT EXISTS cycles_finished ON cycles (finished_unix);
CREATE INDEX IF NOT EXISTS cycles_order ON cycles (order_id);
CREATE TABLE IF NOT EXISTS events (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    order_id TEXT,
    cable_id INTEGER,
    kind TEXT NOT NULL,
    wire TEXT,
    t_s REAL,
    at_unix REAL NOT NULL
);
CREATE TABLE IF NOT EXISTS faults (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    name TEXT NOT NULL,
    label TEXT NOT NULL,
    meaning TEXT NOT NULL,
    detail TEXT,
    cable_fault INTEGER NOT NULL,
    recorder_file TEXT,
    raised_unix REAL NOT NULL,
    reset_unix REAL
);
"""


class StoreError(CellctlError):
    """The record store could not be opened or written."""


@dataclass(frozen=True)
class CycleRecord:
    order_id: str
    cable_id: int
    seed: int | None
    recipe: str
    outcome: str                 # soldered | rejected | aborted
    reason: str | None
    rejected_by: str | None      # cell | solder | None
    align_time_s: float | None   # first grasp → aligned (the controller's cycle)
    cycle_time_s: float          # cable in → cable out (the line's cycle)
    regrasps: int
    realigns: int
    started_unix: float
    finished_unix: float


@dataclass(frozen=True)
class FaultRecord:
    name: str
    label: str
    meaning: str
    detail: str | None
    cable_fault: bool
    recorder_file: str | None
    raised_unix: float


def _connect(path: Path, readonly: bool) -> sqlite3.Connection:
    uri = f"file:{path}?mode={'ro' if readonly else 'rwc'}"
    con = sqlite3.connect(uri, uri=True, timeout=5.0, check_same_thread=False,
                          isolation_level=None)
    con.row_factory = sqlite3.Row
    con.execute("PRAGMA busy_timeout = 5000")
    return con


class Store:
    """The writer side (one per service) and a source of reader connections."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._w = _connect(self.path, readonly=False)
            self._w.execute("PRAGMA journal_mode = WAL")
            self._w.execute("PRAGMA synchronous = FULL")
            self._w.executescript(_SCHEMA)
            self._w.execute("INSERT OR IGNORE INTO meta VALUES ('schema', ?)",
                            (str(SCHEMA_VERSION),))
        except sqlite3.DatabaseError as e:
            raise StoreError(f"record store {self.path}: {e}") from None
        self._lock = threading.Lock()      # the writer is used by one thread; this guards misuse
        self._local = threading.local()

    # ---- writes (the supervisor's thread) -------------------------------------------
    def _insert(self, table: str, row: dict[str, Any]) -> int:
        cols = ", ".join(row)
        marks = ", ".join("?" for _ in row)
        with self._lock:
            try:
                self._w.execute("BEGIN IMMEDIATE")
                cur = self._w.execute(f"INSERT INTO {table} ({cols}) VALUES ({marks})",
                                      tuple(row.values()))
                self._w.execute("COMMIT")
            except sqlite3.DatabaseError as e:
                if self._w.in_transaction:
                    self._w.execute("ROLLBACK")
                raise StoreError(f"record store {self.path}: {table} not written: {e}") from None
        return int(cur.lastrowid)

    def add_cycle(self, rec: CycleRecord) -> int:
        return self._insert("cycles", asdict(rec))

    def add_event(self, order_id: str | None, cable_id: int | None, kind: str,
                  wire: str | None, t_s: float | None) -> int:
        return self._insert("events", {"order_id": order_id, "cable_id": cable_id, "kind": kind,
                                       "wire": wire, "t_s": t_s, "at_unix": time.time()})

    def add_fault(self, rec: FaultRecord) -> int:
        d = asdict(rec)
        d["cable_fault"] = int(rec.cable_fault)
        return self._insert("faults", d)

    def reset_faults(self) -> int:
        """Every active cell fault marked reset; returns how many."""
        with self._lock:
            cur = self._w.execute("UPDATE faults SET reset_unix = ? WHERE reset_unix IS NULL "
                                  "AND cable_fault = 0", (time.time(),))
        return cur.rowcount

    # ---- reads (any thread) ------------------------------------------------------
    def reader(self) -> sqlite3.Connection:
        con = getattr(self._local, "con", None)
        if con is None:
            con = _connect(self.path, readonly=True)
            self._local.con = con
        return con

    def cycles(self, *, since: float | None = None, until: float | None = None,
               order_id: str | None = None, outcome: str | None = None, limit: int = 50,
               offset: int = 0) -> tuple[int, list[dict]]:
        where, args = [], []
        for cond, val in (("finished_unix >= ?", since), ("finished_unix < ?", until),
                          ("order_id = ?", order_id), ("outcome = ?", outcome)):
            if val is not None:
                where.append(cond)
                args.append(val)
        clause = f" WHERE {' AND '.join(where)}" if where else ""
        con = self.reader()
        total = con.execute(f"SELECT COUNT(*) FROM cycles{clause}", args).fetchone()[0]
        rows = con.execute(f"SELECT * FROM cycles{clause} ORDER BY id LIMIT ? OFFSET ?",
                           [*args, limit, offset]).fetchall()
        return int(total), [dict(r) for r in rows]

    def cycle(self, cycle_id: int) -> dict | None:
        r = self.reader().execute("SELECT * FROM cycles WHERE id = ?", (cycle_id,)).fetchone()
        return dict(r) if r else None

    def faults(self, *, active: bool | None = None, limit: int = 50,
               offset: int = 0) -> tuple[int, list[dict]]:
        clause = ""
        if active is True:
            clause = " WHERE reset_unix IS NULL AND cable_fault = 0"
        elif active is False:
            clause = " WHERE reset_unix IS NOT NULL OR cable_fault = 1"
        con = self.reader()
        total = con.execute(f"SELECT COUNT(*) FROM faults{clause}").fetchone()[0]
        rows = con.execute(f"SELECT * FROM faults{clause} ORDER BY id DESC LIMIT ? OFFSET ?",
                           (limit, offset)).fetchall()
        out = []
        for r in rows:
            d = dict(r)
            d["cable_fault"] = bool(d["cable_fault"])
            out.append(d)
        return int(total), out

    def counters(self, order_id: str | None = None) -> dict[str, int]:
        clause, args = ("WHERE order_id = ?", (order_id,)) if order_id else ("", ())
        r = self.reader().execute(
            "SELECT COUNT(*), "
            "COALESCE(SUM(outcome = 'soldered'), 0), COALESCE(SUM(outcome = 'rejected'), 0), "
            "COALESCE(SUM(outcome = 'aborted'), 0), COALESCE(SUM(regrasps), 0), "
            f"COALESCE(SUM(realigns), 0) FROM cycles {clause}", args).fetchone()
        return {"cables": r[0], "soldered": r[1], "rejected": r[2], "aborted": r[3],
                "regrasps": r[4], "realigns": r[5]}

    def counters_since(self, t_unix: float) -> dict[str, int]:
        r = self.reader().execute(
            "SELECT COUNT(*), COALESCE(SUM(outcome = 'soldered'), 0) FROM cycles "
            "WHERE finished_unix >= ?", (t_unix,)).fetchone()
        return {"cables": r[0], "soldered": r[1]}

    def integrity(self) -> str:
        return str(self.reader().execute("PRAGMA integrity_check").fetchone()[0])

    def close(self) -> None:
        with self._lock:
            self._w.close()
        con = getattr(self._local, "con", None)
        if con is not None:
            con.close()
