"""Production for the MES (a job as in OPC 40001-3: an order id and a count) and the
software stop."""

from fastapi import APIRouter

from cellctl.api.auth import PRODUCTION, READ, STOP, need
from cellctl.api.context import CellDep
from cellctl.api.models import ProductionStart, ProductionStop, StopRequest

router = APIRouter(tags=["production"])


@router.get("/production", dependencies=[need(READ)], summary="the order in work")
def production(c: CellDep):
    st = c.supervisor.status()
    return {"state": st["state"], "order": st["order"], "last_order": st["last_order"]}


@router.post("/production/start", status_code=202, dependencies=[need(PRODUCTION)],
             summary="start an order: cable after cable until `count` are done")
def start(req: ProductionStart, c: CellDep):
    return c.supervisor.call("start_production", order_id=req.order_id, count=req.count,
                             recipe=req.recipe)


@router.post("/production/stop", status_code=202, dependencies=[need(PRODUCTION)],
             summary="end the order: graceful (finish the cable) or immediate (controlled stop)")
def stop_production(req: ProductionStop, c: CellDep):
    return c.supervisor.call("stop_production", mode=req.mode)


@router.post("/stop", status_code=202, dependencies=[need(STOP)],
             summary="a software stop now (not a safety function: the e-stop is hardwired)")
def stop(req: StopRequest, c: CellDep):
    return c.supervisor.call("stop", reason=req.reason)
