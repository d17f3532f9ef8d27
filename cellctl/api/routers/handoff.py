"""The hand-off with the soldering machine (as IPC-HERMES-9852's BoardAvailable →
TransportFinished): the cell offers an aligned cable; the machine answers soldered
or rejected, and the line moves on."""

from fastapi import APIRouter

from cellctl.api.auth import HANDOFF, READ, need
from cellctl.api.context import CellDep
from cellctl.api.models import Soldered, SolderRejected

router = APIRouter(tags=["handoff"], prefix="/handoff")


@router.get("", dependencies=[need(READ)], summary="the cable ready for soldering, if any")
def offer(c: CellDep):
    st = c.supervisor.status()
    h = st["handoff"]
    return {"ready": h is not None, "state": st["state"],
            "cable_id": h["cable_id"] if h else None,
            "ready_unix": h["ready_unix"] if h else None,
            "order_id": (st["order"] or {}).get("order_id")}


@router.post("/soldered", dependencies=[need(HANDOFF)], summary="the cable was soldered")
def soldered(req: Soldered, c: CellDep):
    return c.supervisor.call("solder_result", cable_id=req.cable_id, soldered=True)


@router.post("/rejected", dependencies=[need(HANDOFF)], summary="the machine rejected the cable")
def rejected(req: SolderRejected, c: CellDep):
    return c.supervisor.call("solder_result", cable_id=req.cable_id, soldered=False,
                             reason=req.reason)
