"""`cellctl run`: the REST server (uvicorn) whose lifespan runs the cell."""

from __future__ import annotations

import signal
import socket
import sys

import uvicorn

from cellctl.api.app import create_app
from cellctl.api.auth import is_loopback
from cellctl.api.context import ServiceSettings


class ServeError(Exception):
    pass


def listen(host: str, port: int) -> socket.socket:
    """The listening socket, bound before anything starts: a port in use is one clear
    line, not a half-started cell."""
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    # proto named: asyncio sets TCP_NODELAY on accepted connections only for sockets
    # whose proto is IPPROTO_TCP; without it every response waits ~40 ms for a delayed ACK
    sock = socket.socket(family, socket.SOCK_STREAM, socket.IPPROTO_TCP)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        sock.bind((host, port))
    except OSError as e:
        sock.close()
        raise ServeError(f"cannot listen on {host}:{port}: {e.strerror or e}") from None
    sock.set_inheritable(False)
    return sock


def serve(s: ServiceSettings, host: str, port: int, summary: dict | None = None) -> int:
    if not is_loopback(host) and not s.tokens:
        print(f"cellctl run: refusing to listen on {host} with no API tokens configured "
              "(set CELLCTL__API__TOKENS__<ROLE> or api.tokens_file, or bind 127.0.0.1)",
              file=sys.stderr)
        return 2
    try:
        sock = listen(host, port)
    except ServeError as e:
        print(f"cellctl run: {e}", file=sys.stderr)
        return 1
    outcome: dict = {}
    server: uvicorn.Server | None = None

    def on_done(status: dict) -> None:
        outcome["status"] = status
        if server is not None:
            server.should_exit = True

    app = create_app(s, on_done, summary)
    server = uvicorn.Server(uvicorn.Config(app, log_config=None, log_level="warning",
                                           access_log=False, lifespan="on",
                                           timeout_graceful_shutdown=1))
    # uvicorn re-raises the signal it stopped on once it is done; these handlers take it
    # so that a SIGTERM ends the service with exit code 0 after the controlled stop.
    old = {sig: signal.signal(sig, lambda *_: None) for sig in (signal.SIGTERM, signal.SIGINT)}
    try:
        server.run(sockets=[sock])
    finally:
        for sig, h in old.items():
            signal.signal(sig, h)
        sock.close()
    st = outcome.get("status")
    if st is None:
        return 0 if server.started else 1
    last = st.get("last_order") or {}
    return 0 if last.get("end_reason") == "completed" else 1
