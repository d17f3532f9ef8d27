"""Bearer tokens with roles (mes, solder, operator, viewer), compared in constant time.

Tokens come from the environment (CELLCTL__API__TOKENS__<ROLE>, e.g. from systemd's
EnvironmentFile) or from a tokens file of `role=token` lines; never from a committed
file. Reading needs any role; each state-changing route names the roles it allows.
"""

from __future__ import annotations

import hmac
import ipaddress
import os
import stat
from pathlib import Path
from typing import Annotated

from fastapi import Depends, Request
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

from cellctl.api.errors import ApiError
from cellctl.errors import CellctlError

ROLES = ("mes", "solder", "operator", "viewer")
READ = frozenset(ROLES)
PRODUCTION = frozenset({"mes", "operator"})
HANDOFF = frozenset({"solder"})
OPERATE = frozenset({"operator"})
STOP = frozenset({"operator", "mes"})


class TokenError(CellctlError):
    """The tokens file cannot be used."""


def load_tokens_file(path: str | Path) -> dict[str, str]:
    """`role=token` lines (also `CELLCTL__API__TOKENS__ROLE=token`); # comments."""
    p = Path(path)
    try:
        mode = p.stat().st_mode
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise TokenError(f"tokens file {p}: {e}") from None
    if mode & (stat.S_IRWXG | stat.S_IRWXO):
        raise TokenError(f"tokens file {p}: readable by others (chmod 600 {p})")
    tokens: dict[str, str] = {}
    for n, raw in enumerate(text.splitlines(), 1):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        key, sep, value = line.partition("=")
        role = key.strip().lower().removeprefix("cellctl__api__tokens__")
        if not sep or role not in ROLES:
            raise TokenError(f"tokens file {p}, line {n}: expected role=token with a role "
                             f"of {', '.join(ROLES)}")
        value = value.strip()
        if len(value) < 16:
            raise TokenError(f"tokens file {p}, line {n}: the {role} token is shorter than "
                             "16 characters")
        tokens[role] = value
    return tokens


def write_tokens_file(path: str | Path) -> dict[str, str]:
    """A new tokens file with a random token per role (mode 600)."""
    import secrets

    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    tokens = {r: secrets.token_urlsafe(24) for r in ROLES}
    fd = os.open(p, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write("# cellctl API tokens: role=token (keep this file private)\n")
        f.writelines(f"{r}={t}\n" for r, t in tokens.items())
    return tokens


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


class Authenticator:
    def __init__(self, tokens: dict[str, str]):
        self._tokens = [(role, tok.encode()) for role, tok in tokens.items()]

    @property
    def roles(self) -> list[str]:
        return [r for r, _ in self._tokens]

    @property
    def configured(self) -> bool:
        return bool(self._tokens)

    def role_of(self, presented: str) -> str | None:
        got = presented.encode()
        role = None
        for r, tok in self._tokens:          # every token compared: no early exit
            if hmac.compare_digest(got, tok):
                role = r
        return role

    def check(self, presented: str | None, allowed: frozenset[str]) -> str:
        """The caller's role, or 401 (no or unknown token) / 403 (a role not allowed)."""
        if allowed is READ and not self.configured:
            return "anonymous"          # loopback only (the server refuses otherwise)
        if not presented:
            raise ApiError(401, "unauthorized", "a bearer token is required "
                           "(Authorization: Bearer <token>)")
        role = self.role_of(presented.strip())
        if role is None:
            raise ApiError(401, "unauthorized", "the token is not known")
        if role not in allowed:
            raise ApiError(403, "forbidden", f"the {role} role may not do this "
                           f"(allowed: {', '.join(sorted(allowed))})")
        return role


# In the OpenAPI document as a bearer scheme: /docs gets its "Authorize" button.
_bearer = HTTPBearer(auto_error=False, description="a token of role mes, solder, operator "
                     "or viewer")


def need(allowed: frozenset[str]):
    """A route dependency: the caller must hold one of `allowed`."""
    def dependency(request: Request,
                   cred: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)],
                   ) -> str:
        return request.app.state.cell.auth.check(cred.credentials if cred else None, allowed)
    return Depends(dependency)
