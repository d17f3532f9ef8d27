"""What the routers are given (by `Depends(cell)`): the running service's parts."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Annotated

from fastapi import Depends, Request

from cellctl.api.auth import Authenticator
from cellctl.store import Store
from cellctl.supervisor import CellSupervisor


@dataclass
class ServiceSettings:
    config_path: str
    data_dir: str = "cellctl-data"
    environ: dict[str, str] | None = None
    first_seed: int | None = None
    tokens: dict[str, str] = field(default_factory=dict)
    auto_cables: int | None = None        # `cellctl run --cables N`: produce N, then exit
    log: object = print


@dataclass
class Cell:
    settings: ServiceSettings
    store: Store
    supervisor: CellSupervisor
    auth: Authenticator
    telemetry: object | None = None
    started_unix: float = 0.0


def cell(request: Request) -> Cell:
    return request.app.state.cell


CellDep = Annotated[Cell, Depends(cell)]
