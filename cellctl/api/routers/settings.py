"""The config (read; validated replacement while idle) and the recipes."""

import json
from pathlib import Path

import yaml
from fastapi import APIRouter, Request
from starlette.concurrency import run_in_threadpool

from cellctl.api.auth import OPERATE, READ, need
from cellctl.api.context import Cell, CellDep
from cellctl.api.errors import ApiError
from cellctl.api.models import RecipeSelect
from cellctl.config import load_recipe
from cellctl.supervisor import validate_config_text

router = APIRouter(tags=["config"])
MAX_CONFIG_BYTES = 1 << 20


def public_config(c: Cell) -> dict:
    """The running config, tokens left out (only which roles have one)."""
    cfg = c.supervisor.cfg
    d = cfg.model_dump(mode="json")
    d["api"]["tokens"] = sorted(c.auth.roles)
    return d


@router.get("/config", dependencies=[need(READ)], summary="the running config (no secrets)")
def get_config(c: CellDep):
    return public_config(c)


@router.put("/config", dependencies=[need(OPERATE)],
            summary="replace the config while idle: validated first, the runtime restarted")
async def put_config(request: Request, c: CellDep):
    raw = await request.body()
    if len(raw) > MAX_CONFIG_BYTES:
        raise ApiError(413, "too_large", f"a config is at most {MAX_CONFIG_BYTES} bytes")
    try:
        doc = json.loads(raw)
    except ValueError as e:
        raise ApiError(422, "invalid_request", f"the body is not JSON: {e}") from None
    return await run_in_threadpool(_replace, c, doc)


def _replace(c: Cell, doc) -> dict:
    if not isinstance(doc, dict):
        raise ApiError(422, "invalid_request", "the body must be a JSON object (a config)")
    if (doc.get("api") or {}).get("tokens"):
        raise ApiError(422, "invalid_config", "tokens are not set over the API",
                       [{"field": "api.tokens", "message": "set tokens in the environment "
                         "or the tokens file"}])
    doc.setdefault("api", {}).pop("tokens", None)
    path = c.settings.config_path
    candidate = validate_config_text(yaml.safe_dump(doc, sort_keys=False), path,
                                     c.settings.environ)
    try:
        return c.supervisor.call("reconfigure", timeout_s=120.0, new_config=candidate)
    finally:
        Path(candidate).unlink(missing_ok=True)


@router.get("/recipes", dependencies=[need(READ)], summary="the recipes the cell has")
def recipes(c: CellDep):
    cfg = c.supervisor.cfg
    folder = Path(cfg.source_dir) / cfg.recipes_dir
    out = []
    for p in sorted(folder.glob("*.yaml")):
        try:
            r = load_recipe(p)
            out.append({"name": p.stem, "description": r.description, "wires": r.colors})
        except Exception as e:  # a broken recipe file is listed with its error
            out.append({"name": p.stem, "error": str(e).splitlines()[0]})
    return {"active": cfg.recipe, "recipes": out}


@router.get("/recipes/active", dependencies=[need(READ)], summary="the active recipe")
def active(c: CellDep):
    cfg = c.supervisor.cfg
    r = cfg.load_recipe()
    return {"name": cfg.recipe, "description": r.description,
            "wires": [{"color": w.color, "groove_px": w.groove_px} for w in r.wires]}


@router.put("/recipes/active", dependencies=[need(OPERATE)],
            summary="make a recipe active while idle (the config's `recipe`)")
def set_active(req: RecipeSelect, c: CellDep):
    cfg = c.supervisor.cfg
    if not cfg.recipe_path(req.name).is_file():
        raise ApiError(422, "invalid_request", f"no recipe {req.name!r}",
                       [{"field": "body.name", "message": f"no recipe {req.name!r}"}])
    text = Path(c.settings.config_path).read_text(encoding="utf-8")
    doc = yaml.safe_load(text) or {}
    doc["recipe"] = req.name
    return _replace(c, doc)
