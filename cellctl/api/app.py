"""The FastAPI application and its lifespan (Opentrons robot-server's pattern): the
lifespan starts each resource — record store, cell supervisor (which starts the
control and vision processes), telemetry — and registers its clean-up on one
AsyncExitStack, so a failure half-way still cleans up what was started."""

from __future__ import annotations

import asyncio
import contextlib
import time
from pathlib import Path

from fastapi import FastAPI

from cellctl.api import errors
from cellctl.api.auth import Authenticator
from cellctl.api.context import Cell, ServiceSettings
from cellctl.api.routers import handoff, health, metrics, production, records, settings, status
from cellctl.store import Store
from cellctl.supervisor import CellSupervisor, SupervisorOptions

PREFIX = "/api/v1"


def create_app(s: ServiceSettings, on_done=None, summary: dict | None = None) -> FastAPI:
    """`on_done` is called when `auto_cables` have been produced (`cellctl run --cables`);
    `summary` is filled at shut-down with what this run did (the `stopped` line)."""

    @contextlib.asynccontextmanager
    async def lifespan(app: FastAPI):
        async with contextlib.AsyncExitStack() as stack:
            store = Store(Path(s.data_dir) / "cellctl.sqlite3")
            stack.callback(store.close)
            t_start = time.time()
            if summary is not None:       # runs after the supervisor has stopped
                stack.callback(lambda: summary.update(_run_summary(store, t_start)))
            telemetry = _telemetry(s, stack)
            sup = CellSupervisor(SupervisorOptions(
                config_path=s.config_path, environ=s.environ, data_dir=s.data_dir,
                first_seed=s.first_seed, log=s.log,
                on_cycle=telemetry.cycle if telemetry else None,
                on_event=telemetry.event if telemetry else None), store)
            cell = Cell(s, store, sup, Authenticator(s.tokens), telemetry, time.time())
            app.state.cell = cell
            sup.start()
            stack.callback(sup.stop)
            if telemetry is not None:
                telemetry.attach(sup)
            if s.auto_cables is not None:
                task = asyncio.create_task(_produce(cell, s.auto_cables, on_done))
                stack.callback(task.cancel)
            yield

    app = FastAPI(title="cellctl", version="1", lifespan=lifespan,
                  description="The wire-alignment cell of a USB-cable soldering line: "
                  "production for the MES, the hand-off with the soldering machine, records, "
                  "faults, config. Bearer tokens with roles mes, solder, operator, viewer.")
    errors.install(app)
    for r in (health, status, production, handoff, records, settings, metrics):
        app.include_router(r.router, prefix=PREFIX)
    return app


def _run_summary(store: Store, t_start: float) -> dict:
    """What `cellctl run` did, for its `stopped` line: cables that left the cell, those
    soldered, the faults raised (docs/design.md 3.8)."""
    since = store.counters_since(t_start)
    faults = store.reader().execute("SELECT label FROM faults WHERE raised_unix >= ? "
                                    "ORDER BY id", (t_start,)).fetchall()
    return {"cables": since["cables"], "done": since["soldered"],
            "faults": [r[0] for r in faults]}


def _telemetry(s: ServiceSettings, stack: contextlib.AsyncExitStack):
    from cellctl.config import load_config

    cfg = load_config(s.config_path, s.environ)
    if not cfg.zenoh.enabled:
        return None
    from cellctl.telemetry import Telemetry

    t = Telemetry.from_config(cfg, log=s.log)
    stack.callback(t.close)
    return t


async def _produce(cell: Cell, count: int, on_done) -> None:
    """`cellctl run --cables N`: one order of N cables once the cell is ready; then done."""
    sup = cell.supervisor
    while not sup.status().get("ready"):
        if sup.status().get("error") or not sup.alive():
            break
        await asyncio.sleep(0.05)
    else:
        order_id = time.strftime("cli-%Y%m%dT%H%M%S")
        await asyncio.to_thread(sup.call, "start_production", order_id=order_id, count=count)
        while sup.status().get("order") is not None:
            await asyncio.sleep(0.05)
    if on_done is not None:
        on_done(sup.status())
