"""A free TCP port on 127.0.0.1 (the HIL server's, a benchmark's or a test's service)."""

from __future__ import annotations

import socket


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]
