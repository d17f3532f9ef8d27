"""Stable JSON error bodies: {"error": {"code", "message", "details"}}."""

from __future__ import annotations

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException


class ApiError(Exception):
    def __init__(self, status: int, code: str, message: str, details: list | None = None,
                 headers: dict[str, str] | None = None):
        self.status, self.code, self.message = status, code, message
        self.details = details or []
        self.headers = headers
        super().__init__(message)


def body(code: str, message: str, details: list | None = None) -> dict:
    return {"error": {"code": code, "message": message, "details": details or []}}


def _field(loc) -> str:
    return ".".join(str(p) for p in loc)


def install(app: FastAPI) -> None:
    from cellctl.config import ConfigError
    from cellctl.supervisor import Refused

    @app.exception_handler(ApiError)
    async def _api(_req: Request, e: ApiError):
        headers = e.headers or ({"WWW-Authenticate": "Bearer"} if e.status == 401 else None)
        return JSONResponse(body(e.code, e.message, e.details), e.status, headers=headers)

    @app.exception_handler(Refused)
    async def _refused(_req: Request, e: Refused):
        return JSONResponse(body(e.code, str(e)), 409)

    @app.exception_handler(ConfigError)
    async def _config(_req: Request, e: ConfigError):
        details = [{"field": where, "message": msg} for where, msg in e.problems]
        return JSONResponse(body("invalid_config", "the config was not accepted; the "
                                 "running config is unchanged", details), 422)

    @app.exception_handler(RequestValidationError)
    async def _invalid(_req: Request, e: RequestValidationError):
        details = [{"field": _field(err["loc"]), "message": err["msg"]} for err in e.errors()]
        names = ", ".join(d["field"] for d in details)
        return JSONResponse(body("invalid_request", f"invalid: {names}", details), 422)

    @app.exception_handler(StarletteHTTPException)
    async def _http(_req: Request, e: StarletteHTTPException):
        code = {404: "not_found", 405: "method_not_allowed"}.get(e.status_code, "http_error")
        return JSONResponse(body(code, str(e.detail)), e.status_code)

    @app.exception_handler(TimeoutError)
    async def _timeout(_req: Request, _e: TimeoutError):
        return JSONResponse(body("busy", "the cell supervisor did not answer in time"), 503)
