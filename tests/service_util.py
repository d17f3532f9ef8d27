"""A `cellctl run` under test: a real uvicorn server and a real Zenoh session on free
127.0.0.1 ports, on a copy of the simulated cell's config in a temporary folder."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import httpx
import yaml
from ports import free_port

ROOT = Path(__file__).resolve().parent.parent
TOKENS = {"mes": "mes-token-0123456789", "solder": "solder-token-0123456789",
          "operator": "operator-token-0123456789", "viewer": "viewer-token-0123456789"}


def write_config(folder: Path, **overrides) -> Path:
    """config/sim.yaml with the recipes found where they are, and `overrides`
    (dotted keys) applied."""
    doc = yaml.safe_load((ROOT / "config" / "sim.yaml").read_text())
    doc["recipes_dir"] = str(ROOT / "config" / "recipes")
    for dotted, value in overrides.items():
        cur = doc
        *path, last = dotted.split(".")
        for k in path:
            cur = cur.setdefault(k, {})
        cur[last] = value
    folder.mkdir(parents=True, exist_ok=True)
    p = folder / "cell.yaml"
    p.write_text(yaml.safe_dump(doc, sort_keys=False))
    return p


class Service:
    def __init__(self, folder: Path, *args: str, cell: str = "cell1", tokens: bool = True,
                 env: dict[str, str] | None = None, **overrides):
        self.folder = folder
        self.api_port, self.zenoh_port = free_port(), free_port()
        overrides.setdefault("sim.service_vision", "truth")
        overrides.setdefault("cell.name", cell)
        overrides["api.port"] = self.api_port
        overrides["zenoh.listen"] = [f"tcp/127.0.0.1:{self.zenoh_port}"]
        self.config = write_config(folder, **overrides)
        self.data_dir = folder / "data"
        self.env = dict(os.environ)
        for k in [k for k in self.env if k.startswith("CELLCTL__")]:
            del self.env[k]
        if tokens:
            self.env.update({f"CELLCTL__API__TOKENS__{r.upper()}": t for r, t in TOKENS.items()})
        self.env.update(env or {})
        self.args = args
        self.proc: subprocess.Popen | None = None
        self.url = f"http://127.0.0.1:{self.api_port}/api/v1"
        self.zenoh_endpoint = f"tcp/127.0.0.1:{self.zenoh_port}"

    def start(self) -> Service:
        self.out = open(self.folder / "stdout.jsonl", "a")  # noqa: SIM115 (closed in stop)
        self.err = open(self.folder / "stderr.txt", "a")  # noqa: SIM115
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "cellctl.cli", "run", "--config", str(self.config),
             "--data-dir", str(self.data_dir), *self.args], env=self.env,
            stdout=self.out, stderr=self.err, stdin=subprocess.DEVNULL)
        return self

    def http(self, role: str | None = "viewer") -> httpx.Client:
        headers = {"Authorization": f"Bearer {TOKENS[role]}"} if role else {}
        return httpx.Client(base_url=self.url, headers=headers, timeout=10.0)

    def wait_ready(self, timeout_s: float = 60.0) -> list[int]:
        """Poll /ready until 200; the status codes seen on the way."""
        seen: list[int] = []
        t0 = time.monotonic()
        with httpx.Client(timeout=2.0) as c:
            while time.monotonic() - t0 < timeout_s:
                assert self.proc.poll() is None, self.stderr()
                try:
                    r = c.get(f"{self.url}/ready")
                except httpx.TransportError:
                    time.sleep(0.02)
                    continue
                seen.append(r.status_code)
                if r.status_code == 200:
                    return seen
                time.sleep(0.02)
        raise AssertionError(f"not ready in {timeout_s} s: {self.stderr()}")

    def wait_state(self, pred, timeout_s: float = 60.0, role: str = "viewer") -> dict:
        t0 = time.monotonic()
        with self.http(role) as c:
            while time.monotonic() - t0 < timeout_s:
                st = c.get("/status").json()
                if pred(st):
                    return st
                time.sleep(0.02)
        raise AssertionError(f"condition not met in {timeout_s} s; last status {st}")

    def lines(self) -> list[dict]:
        if not self.out.closed:
            self.out.flush()
        text = (self.folder / "stdout.jsonl").read_text()
        return [json.loads(x) for x in text.splitlines() if x.startswith("{")]

    def stderr(self) -> str:
        if not self.err.closed:
            self.err.flush()
        return (self.folder / "stderr.txt").read_text()[-3000:]

    def report(self) -> str:
        """What to read when a test of this service fails: its status, the warnings and
        errors it logged, the tail of its stderr."""
        try:
            with self.http() as c:
                status = c.get("/status").json()
        except Exception as e:  # the report must come out whatever state the service is in
            status = f"no status: {e}"
        told = [x for x in self.lines() if x.get("event") in ("warning", "error", "fault")
                or x.get("level") in ("warning", "error")]
        return f"status {status}\nlogged {told[-20:]}\nstderr {self.stderr()[-1500:]}"

    def stop(self, sig: int = signal.SIGTERM, timeout_s: float = 10.0) -> float:
        """Signal the service and wait; the seconds it took to exit."""
        t0 = time.monotonic()
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(sig)
            try:
                self.proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)
                raise
        dt = time.monotonic() - t0
        with contextlib.suppress(Exception):
            self.out.close()
            self.err.close()
        return dt
