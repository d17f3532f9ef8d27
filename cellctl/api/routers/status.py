"""The cell's state: the supervisor's cycle and the control loop's newest tick."""

from fastapi import APIRouter

from cellctl.api.auth import READ, need
from cellctl.api.context import Cell, CellDep
from cellctl.api.errors import ApiError

router = APIRouter(tags=["status"], dependencies=[need(READ)])


@router.get("/status", summary="cell state, order, cable in work, hand-off, loop")
def status(c: CellDep):
    st = c.supervisor.status()
    view = c.supervisor.view
    st["loop"] = view.state() if view is not None else None
    return st


@router.get("/counters", summary="cables done and rejected, regrasps, realigns, OEE")
def counters(c: CellDep):
    return counters_of(c)


@router.get("/diagnostics/loop", summary="the control loop's lateness and compute time")
def loop_timing(c: CellDep, histogram: bool = False):
    view = c.supervisor.view
    t = view.timing(histogram) if view is not None else None
    if t is None:
        raise ApiError(503, "not_ready", "the control loop is not running")
    return t


def counters_of(c: Cell) -> dict:
    st = c.supervisor.status()
    total = c.store.counters()
    since = c.store.counters_since(c.started_unix)
    planned, down = st["planned_s"], st["down_s"]
    run = max(planned - down, 0.0)
    ideal = c.supervisor.cfg.production.ideal_cycle_s
    oee = {
        "availability": run / planned if planned > 0 else None,
        "performance": min(1.0, ideal * since["cables"] / run) if run > 0 else None,
        "quality": since["soldered"] / since["cables"] if since["cables"] else None,
        "planned_s": planned, "run_s": run, "ideal_cycle_s": ideal,
    }
    parts = [oee["availability"], oee["performance"], oee["quality"]]
    oee["oee"] = parts[0] * parts[1] * parts[2] if None not in parts else None
    order = st.get("order") or st.get("last_order")
    return {"total": total, "since_start": since, "oee_since_start": oee,
            "order": None if order is None else c.store.counters(order["order_id"])
            | {"order_id": order["order_id"]}}
