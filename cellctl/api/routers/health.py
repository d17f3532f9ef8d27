"""Liveness and readiness (open: for probes and load balancers)."""

from fastapi import APIRouter
from fastapi.responses import JSONResponse

from cellctl.api.context import CellDep

router = APIRouter(tags=["health"])


@router.get("/health", summary="the service is alive")
def health(c: CellDep):
    alive = c.supervisor.alive()
    return JSONResponse({"status": "ok" if alive else "supervisor stopped"},
                        200 if alive else 503)


@router.get("/ready", summary="the drives and the camera are up (503 until then)")
def ready(c: CellDep):
    st = c.supervisor.status()
    ok = bool(st.get("ready"))
    return JSONResponse({"ready": ok, "state": st.get("state"), "error": st.get("error")},
                        200 if ok else 503)
