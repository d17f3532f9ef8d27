"""Request bodies: validated by pydantic, so a bad body is a 422 naming the field and
changes nothing."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

ORDER_ID = r"^[A-Za-z0-9][A-Za-z0-9._:/-]{0,63}$"
NAME = r"^[A-Za-z0-9_-]{1,64}$"


class _Body(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)


class ProductionStart(_Body):
    order_id: str = Field(pattern=ORDER_ID, description="the MES order (job) id")
    count: int = Field(ge=1, le=1_000_000, description="cables to produce")
    recipe: str | None = Field(None, pattern=NAME,
                               description="must be the active recipe if given")


class ProductionStop(_Body):
    mode: Literal["graceful", "immediate"] = Field(
        "graceful", description="graceful: finish the cable in work; immediate: controlled stop")


class StopRequest(_Body):
    reason: str = Field("software stop", min_length=1, max_length=200)


class Soldered(_Body):
    cable_id: int = Field(ge=1, description="the cable the cell offered (GET /handoff)")


class SolderRejected(_Body):
    cable_id: int = Field(ge=1)
    reason: str = Field(min_length=1, max_length=200, description="why it was rejected")


class RecipeSelect(_Body):
    name: str = Field(pattern=NAME)
