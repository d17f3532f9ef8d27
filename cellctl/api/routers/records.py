"""Cycle records (paged, filtered by time, order and outcome) and faults (active and
history) with their reset. Everything listed here is committed to the store."""

from typing import Literal

from fastapi import APIRouter, Query

from cellctl.api.auth import OPERATE, READ, need
from cellctl.api.context import CellDep
from cellctl.api.errors import ApiError
from cellctl.api.models import ORDER_ID

router = APIRouter(tags=["records"])


@router.get("/cycles", dependencies=[need(READ)], summary="cycle records, oldest first")
def cycles(c: CellDep,
           since: float | None = Query(None, description="finished at or after (Unix s)"),
           until: float | None = Query(None, description="finished before (Unix s)"),
           order_id: str | None = Query(None, pattern=ORDER_ID),
           outcome: Literal["soldered", "rejected", "aborted"] | None = None,
           limit: int = Query(50, ge=1, le=1000), offset: int = Query(0, ge=0)):
    total, items = c.store.cycles(since=since, until=until, order_id=order_id,
                                  outcome=outcome, limit=limit, offset=offset)
    return {"total": total, "limit": limit, "offset": offset, "items": items}


@router.get("/cycles/{cycle_id}", dependencies=[need(READ)], summary="one cycle record")
def cycle(cycle_id: int, c: CellDep):
    rec = c.store.cycle(cycle_id)
    if rec is None:
        raise ApiError(404, "not_found", f"no cycle {cycle_id}")
    return rec


@router.get("/faults", dependencies=[need(READ)], summary="active faults and history")
def faults(c: CellDep, limit: int = Query(50, ge=1, le=1000),
           offset: int = Query(0, ge=0)):
    _, active = c.store.faults(active=True, limit=1000)
    total, history = c.store.faults(limit=limit, offset=offset)
    return {"active": active, "cell_fault": c.supervisor.status()["active_fault"],
            "history": {"total": total, "limit": limit, "offset": offset, "items": history}}


@router.post("/faults/reset", dependencies=[need(OPERATE)],
             summary="clear the fault or stop; the cell is left idle (no motion starts)")
def reset(c: CellDep):
    return c.supervisor.call("reset", timeout_s=60.0)
