"""`cellctl sim SCENARIO --hil`: one cable through the service's code path for real
hardware, against the simulated cell served as devices by a child process.

The HIL server (`python -m sim_backend serve`) is started with this run's port and
camera block; the service runs with the config's device drivers (`canopen402` and
`cia401` over python-can-remote, the `shm` camera) — exactly what a real cell runs,
bar the bus interface; one cable is produced, then both stop. The JSON is that of
`cellctl sim` (docs/design.md 3.2): the world's events from the HIL server, the
controller's `home`/`fault`, the cycle record's figures, plus `hil` facts (late
device cycles, SYNCs served, frames rendered).
"""

from __future__ import annotations

import json
import os
import secrets
import signal
import subprocess
import sys
import tempfile
import time
from contextlib import contextmanager
from pathlib import Path

from cellctl.config import REPO_ROOT, load_config
from cellctl.netutil import free_port
from cellctl.runtime.service import CellService, ServiceOptions

HIL_CONFIG = REPO_ROOT / "config" / "hil.yaml"


def hil_environ(port: int, camera: str) -> dict[str, str]:
    url = f"ws://127.0.0.1:{port}/"
    return {"CELLCTL__HIL__PORT": str(port), "CELLCTL__HIL__CAMERA_SHM": camera,
            "CELLCTL__DRIVERS__MOTION__OPTIONS__CHANNEL": url,
            "CELLCTL__DRIVERS__GRIPPER__OPTIONS__CHANNEL": url,
            "CELLCTL__DRIVERS__CAMERA__OPTIONS__NAME": camera}


def start_server(config: str, scenario: str, seed: int, env: dict[str, str],
                 events_file: str, timeout_s: float = 60.0) -> subprocess.Popen:
    p = subprocess.Popen([sys.executable, "-m", "sim_backend", "serve", "--config", config,
                          "--scenario", scenario, "--seed", str(seed), "--events",
                          events_file], env={**os.environ, **env}, stdout=subprocess.PIPE,
                         stdin=subprocess.DEVNULL, text=True)
    t0 = time.monotonic()
    line = p.stdout.readline()
    if not line.startswith('{"event": "hil_ready"'):
        p.kill()
        raise RuntimeError(f"the HIL server did not start ({line.strip() or 'no output'})")
    if time.monotonic() - t0 > timeout_s:
        raise RuntimeError("the HIL server took too long to start")
    return p


@contextmanager
def hil_service(config: str, scenario: str, seed: int, log):
    """The HIL server as a child process and, started against it, the service with the
    config's device drivers for one cable: yields (service, its start-up time s — from
    spawning its processes to the control loop ready, commissioning included — the
    world's summary — filled with the server's events once both have stopped)."""
    port = free_port()
    camera = f"cellctl_hil_{os.getpid()}_{secrets.token_hex(2)}"
    env = hil_environ(port, camera)
    world: dict = {}
    with tempfile.TemporaryDirectory() as tmp:
        events_file = Path(tmp) / "events.json"
        server = start_server(config, scenario, seed, env, str(events_file))
        try:
            svc = CellService(ServiceOptions(config_path=config, environ={**os.environ, **env},
                                             cables=1, first_seed=seed, log=log,
                                             data_dir=tmp))
            t_start = time.perf_counter()
            svc.start()
            try:
                yield svc, time.perf_counter() - t_start, world
            finally:
                svc.shutdown()
        finally:
            server.send_signal(signal.SIGTERM)
            try:
                server.wait(10)
            except subprocess.TimeoutExpired:
                server.kill()
            if events_file.exists():      # written by the server as it stops
                world.update(json.loads(events_file.read_text()))


def commissioning(svc: CellService) -> dict[str, float]:
    """The devices' commissioning as the control process timed it: configure (every
    drive's and the I/O module's SDO values written and read back, PDO mappings) and
    activate (the CiA 402 state machine to OPERATION ENABLED, the first TPDOs in)."""
    conf, act = svc.state("configure_s"), svc.state("activate_s")
    return {"commissioning_s": round(conf + act, 3), "configure_s": round(conf, 3),
            "activate_s": round(act, 3)}


def run(scenario: str, seed: int = 0, config: str | None = None) -> dict:
    config = str(config or HIL_CONFIG)
    cfg = load_config(config)
    recipe = cfg.load_recipe()
    lines: list[dict] = []
    wall0 = time.perf_counter()
    with hil_service(config, scenario, seed, lines.append) as (svc, start_s, world):
        commissioned = commissioning(svc)
        svc.produce()
    rec = svc.records[0] if svc.records else None
    events = list(world.get("events", []))
    if rec is not None and rec.outcome == "done":
        events.append({"t": round(rec.cycle_time_s, 4), "kind": "home", "wire": None})
    fault = rec.fault if rec is not None else "no cable record"
    if fault:
        events.append({"t": world.get("sim_time_s"), "kind": "fault", "wire": None})
    events.sort(key=lambda e: e["t"] if e["t"] is not None else 1e9)
    seated = world.get("seated", [False] * len(recipe.wires))
    order = []
    for e in reversed([e for e in events if e["kind"] == "seated"]):
        if e["wire"] not in order:
            order.insert(0, e["wire"])
    grasps = sum(e["kind"] == "grasped" for e in events)
    success = bool(rec is not None and rec.outcome == "done" and all(seated))
    return {
        "scenario": scenario, "seed": seed, "recipe": recipe.name, "success": success,
        "aligned_order": [w for w in order if seated[recipe.colors.index(w)]],
        "events": events,
        "cycle_time_s": rec.cycle_time_s if rec is not None else None,
        "regrasps": max(0, grasps - len(recipe.wires)),
        "realigns": sum(e["kind"] == "escaped" for e in events),
        "max_abs_torque_nm": list(rec.max_abs_torque_nm) if rec else None,
        "sim_time_s": world.get("sim_time_s"), "wall_time_s": round(time.perf_counter() - wall0, 3),
        "vision": "pipeline", "disturbance": world.get("disturbance", ""), "fault": fault,
        "hil": {**commissioned, "service_start_s": round(start_s, 3),
                "syncs": world.get("syncs"),
                "frames": world.get("frames"),
                "late_device_cycles": rec.late_device if rec else None,
                "loop_late_1ms": rec.late_1ms if rec else None,
                "service_faults": [f.fault.label for f in svc.faults]},
    }
