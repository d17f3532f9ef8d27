"""systemd: the unit passes `systemd-analyze verify`, the install script parses, and
the service speaks the notify protocol — READY=1 once the cell is up, WATCHDOG=1 only
while the control loop ticks."""

from __future__ import annotations

import contextlib
import os
import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from service_util import ROOT, Service

UNIT = ROOT / "deploy" / "cellctl.service"


@pytest.mark.skipif(shutil.which("systemd-analyze") is None,
                    reason="systemd-analyze is not installed on this machine")
def test_unit_passes_systemd_analyze_verify(tmp_path):
    # verify checks that ExecStart's program exists: point it at this checkout's
    unit = tmp_path / "cellctl.service"
    exe = Path(sys.executable).parent / "cellctl"
    unit.write_text(UNIT.read_text().replace("/opt/cellctl/venv/bin/cellctl", str(exe)))
    r = subprocess.run(["systemd-analyze", "verify", str(unit)], capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 0 and r.stderr.strip() == "", r.stderr
    text = UNIT.read_text()
    for needed in ("Type=notify", "WatchdogSec=", "Restart=on-failure", "NoNewPrivileges=yes",
                   "ProtectSystem=strict", "User=cellctl", "DevicePolicy=closed",
                   "EnvironmentFile=/etc/cellctl/cellctl.env", "LimitRTPRIO="):
        assert needed in text, needed


def test_install_script_and_env_example():
    assert subprocess.run(["bash", "-n", str(ROOT / "deploy" / "install.sh")]).returncode == 0
    env = (ROOT / "deploy" / "cellctl.env.example").read_text()
    for role in ("MES", "SOLDER", "OPERATOR", "VIEWER"):
        assert f"CELLCTL__API__TOKENS__{role}=" in env


def test_ready_then_watchdog_only_while_the_loop_ticks(tmp_path):
    sock_path = tmp_path / "notify.sock"
    rx = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    rx.bind(str(sock_path))
    rx.settimeout(0.1)
    s = Service(tmp_path, env={"NOTIFY_SOCKET": str(sock_path), "WATCHDOG_USEC": "300000"})
    s.start()

    def messages(seconds: float) -> list[str]:
        out, t_end = [], time.monotonic() + seconds
        while time.monotonic() < t_end:
            with contextlib.suppress(TimeoutError):
                out.append(rx.recv(4096).decode())
        return out

    try:
        first: list[str] = []
        t0 = time.monotonic()
        while not any("READY=1" in m for m in first):
            assert time.monotonic() - t0 < 60, first
            first += messages(0.2)
        assert s.wait_ready()[-1] == 200        # REST says ready once systemd was told
        assert sum(m == "WATCHDOG=1" for m in messages(1.0)) >= 3   # every ≤ 100 ms
        os.kill(control_pid(s), 19)             # SIGSTOP: the loop hangs
        messages(0.2)
        assert "WATCHDOG=1" not in messages(1.0)
        os.kill(control_pid(s), 18)             # SIGCONT
    finally:
        s.stop()
        rx.close()


def control_pid(s: Service) -> int:
    started = [x for x in s.lines() if x["event"] == "started"]
    return started[-1]["control_pid"]
