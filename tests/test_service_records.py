"""Records that are never lost: the service killed with SIGKILL mid-production, again
and again; every cycle the API ever reported is still there, unchanged, after the
restart, and the database is intact. CELLCTL_SIGKILL_ROUNDS sets the number of kills
(4 here; `CELLCTL_SIGKILL_ROUNDS=50 pytest tests/test_service_records.py` for the
figure in the README)."""

from __future__ import annotations

import os
import random
import signal
import sqlite3
import time
from pathlib import Path

from service_util import Service

ROUNDS = int(os.environ.get("CELLCTL_SIGKILL_ROUNDS", "4"))


def all_cycles(c) -> list[dict]:
    items, offset = [], 0
    while True:
        page = c.get("/cycles", params={"limit": 1000, "offset": offset}).json()
        items += page["items"]
        offset += len(page["items"])
        if offset >= page["total"] or not page["items"]:
            return items


def run_once(folder: Path, rng: random.Random, reported: dict[int, dict], k: int) -> None:
    s = Service(folder, "--first-seed", str(100 + 50 * k),
                **{"production.simulated_solder_s": 0.0})
    s.start()
    try:
        s.wait_ready()
        with s.http("viewer") as view, s.http("mes") as mes:
            for rec in all_cycles(view):      # what earlier rounds reported is still there
                if rec["id"] in reported:
                    assert rec == reported[rec["id"]]
            assert mes.post("/production/start",
                            json={"order_id": f"K-{k}", "count": 1000}).status_code == 202
            until = time.monotonic() + rng.uniform(3.0, 10.0)
            while time.monotonic() < until:
                for rec in all_cycles(view):
                    reported.setdefault(rec["id"], rec)
                time.sleep(rng.uniform(0.0, 0.2))
    finally:
        s.stop(signal.SIGKILL)


def test_sigkill_mid_production_loses_no_reported_cycle(tmp_path):
    rng = random.Random(7)
    reported: dict[int, dict] = {}
    for k in range(ROUNDS):
        run_once(tmp_path, rng, reported, k)
    final = Service(tmp_path, "--first-seed", "9000")
    final.start()
    try:
        final.wait_ready()
        with final.http("viewer") as view:
            now = {r["id"]: r for r in all_cycles(view)}
    finally:
        final.stop()
    missing = [i for i in reported if i not in now]
    changed = [i for i in reported if i in now and now[i] != reported[i]]
    assert not missing and not changed, (missing, changed)
    assert len(reported) >= 1                    # cycles were being reported at all
    assert any(r["outcome"] == "soldered" for r in reported.values())
    con = sqlite3.connect(tmp_path / "data" / "cellctl.sqlite3")
    assert con.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
    con.close()
    # no segment of a killed service is left in RAM once a new one has started
    assert not [p for p in Path("/dev/shm").glob("cellctl_*")
                if not _alive(int(p.name.split("_")[1]))]


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True
