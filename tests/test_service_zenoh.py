"""Zenoh telemetry of two cells side by side, seen by one subscriber in this process
(real Zenoh sessions on 127.0.0.1, multicast scouting off)."""

from __future__ import annotations

import collections
import contextlib
import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import zenoh
from service_util import Service

from cellctl.telemetry import raise_this_thread, subscriber_config


@pytest.fixture(scope="module")
def cells(tmp_path_factory):
    a = Service(tmp_path_factory.mktemp("cellA"), "--first-seed", "3", cell="cellA")
    b = Service(tmp_path_factory.mktemp("cellB"), "--first-seed", "4", cell="cellB",
                **{"loop.cpu": 0})
    for s in (a, b):
        s.start()
    for s in (a, b):
        s.wait_ready()
    yield a, b
    for s in (a, b):
        s.stop()


def test_two_cells_side_by_side_to_one_subscriber(cells):
    a, b = cells
    got: dict[str, list] = collections.defaultdict(list)
    lock = threading.Lock()

    def on_sample(sample) -> None:
        with lock:
            got[str(sample.key_expr)].append((time.monotonic(),
                                              json.loads(sample.payload.to_string())))

    with zenoh.open(subscriber_config([a.zenoh_endpoint, b.zenoh_endpoint])) as session:
        sub = session.declare_subscriber("cellctl/line1/**", on_sample)
        t0 = time.monotonic()
        while not all(f"cellctl/line1/{c}/state" in got for c in ("cellA", "cellB")):
            assert time.monotonic() - t0 < 15, (dict(got).keys(), a.report(), b.report())
            time.sleep(0.05)
        for s, order in ((a, "ZA"), (b, "ZB")):
            with s.http("mes") as mes:
                assert mes.post("/production/start",
                                json={"order_id": order, "count": 1}).status_code == 202
        for s in (a, b):
            s.wait_state(lambda st: st["last_order"] is not None and st["order"] is None)
        with lock:
            got.clear()
        time.sleep(2.0)
        with lock:
            window = {k: list(v) for k, v in got.items()}
        replies = list(session.get("cellctl/line1/cellB/status", timeout=5.0))
        sub.undeclare()
    status = json.loads(replies[0].ok.payload.to_string())
    assert status["schema"] == 1 and status["cell"] == "cellB" and status["state"] == "idle"
    for cell, svc in (("cellA", a), ("cellB", b)):
        state = window.get(f"cellctl/line1/{cell}/state", [])
        control = window.get(f"cellctl/line1/{cell}/control", [])
        assert len(state) >= 0.7 * 50 * 2, (cell, len(state), svc.report())  # ≥ 50 Hz
        assert len(control) >= 0.7 * 100 * 2, (cell, len(control))  # control ≥ 100 Hz
        s = state[-1][1]
        assert s["schema"] == 1 and s["cell"] == cell and s["line"] == "line1"
        assert len(s["q"]) == 3 and s["state"] == "idle"
        c = control[-1][1]
        assert {"x_px", "x_o_px", "w", "a", "V", "tau_nm", "phase"} <= set(c)
        ticks = [p["tick"] for _, p in state]
        assert ticks == sorted(ticks)
        vision = window.get(f"cellctl/line1/{cell}/vision", [])
        assert vision and len(vision[-1][1]["wires"]) == 4
        w = vision[-1][1]["wires"][0]
        assert {"color", "visible", "confidence", "x", "y"} <= set(w) and 0 <= w["confidence"] <= 1


def test_events_and_cycles_are_published_as_they_happen(cells):
    a, _ = cells
    got: list[tuple[str, dict]] = []

    def on_sample(sample) -> None:
        got.append((str(sample.key_expr), json.loads(sample.payload.to_string())))

    with zenoh.open(subscriber_config([a.zenoh_endpoint])) as session:
        sub = session.declare_subscriber("cellctl/line1/cellA/*", on_sample)
        t0 = time.monotonic()
        while not any(k.endswith("/state") for k, _ in got):
            assert time.monotonic() - t0 < 15, a.report()
            time.sleep(0.05)
        with a.http("mes") as mes:
            assert mes.post("/production/start", json={"order_id": "ZE", "count": 1}
                            ).status_code == 202
        a.wait_state(lambda st: (st["last_order"] or {}).get("order_id") == "ZE"
                     and st["order"] is None)
        time.sleep(0.3)
        sub.undeclare()
    events = [p for k, p in got if k.endswith("/event")]
    cycles = [p for k, p in got if k.endswith("/cycle")]
    kinds = [e["kind"] for e in events]
    assert kinds.count("seated") >= 4 and "grasped" in kinds and "home" in kinds
    assert len(cycles) == 1 and cycles[0]["order_id"] == "ZE"
    assert cycles[0]["outcome"] == "soldered" and cycles[0]["schema"] == 1


ZENOH_RUNTIME_THREADS = ("app-", "net-", "acc-", "rx-", "tx-")   # zenoh's runtime names


def _fifo_permitted() -> bool:
    box: list[str | None] = []
    t = threading.Thread(target=lambda: box.append(raise_this_thread(1)))
    t.start()
    t.join()
    return box[0] is None


def test_the_cells_zenoh_threads_run_at_the_telemetry_priority(cells):
    """Zenoh's runtime threads inherit the scheduling of the thread that opened the
    session: the telemetry opens it from one at zenoh.sched_fifo_priority (10), so a
    sample is not held behind the vision process's scheduler slice."""
    a, _ = cells
    if not _fifo_permitted():
        pytest.skip("SCHED_FIFO is refused here: the service runs its telemetry at the "
                    "normal scheduler with a warning")
    threads = {}
    for tid in os.listdir(f"/proc/{a.proc.pid}/task"):
        with contextlib.suppress(FileNotFoundError):
            comm = Path(f"/proc/{a.proc.pid}/task/{tid}/comm").read_text().strip()
            if comm.startswith(ZENOH_RUNTIME_THREADS):
                threads[comm] = (os.sched_getscheduler(int(tid)),
                                 os.sched_getparam(int(tid)).sched_priority)
    assert {c.split("-")[0] for c in threads} >= {"app", "net", "acc", "rx", "tx"}, threads
    assert set(threads.values()) == {(os.SCHED_FIFO, 10)}, threads


def test_no_thread_of_the_service_runs_on_the_loops_core(cells):
    """Every thread of the service process (uvicorn's, Zenoh's, the supervisor's) is kept
    off the control loop's core, not only the one that started the control process: on
    a kernel without preemption their system calls there would delay the loop's
    wake-up."""
    a, _ = cells
    if (os.cpu_count() or 1) < 2:
        pytest.skip("one core: nowhere else to run")
    loop_core = (os.cpu_count() or 1) - 1          # cell A's loop.cpu: the default
    tids = [int(t) for t in os.listdir(f"/proc/{a.proc.pid}/task")]
    assert len(tids) > 5
    on_loop_core = []
    for tid in tids:
        with contextlib.suppress(ProcessLookupError):
            if loop_core in os.sched_getaffinity(tid):
                on_loop_core.append(Path(f"/proc/{a.proc.pid}/task/{tid}/comm").read_text())
    assert on_loop_core == []


def test_the_state_probe_measures_a_cell_from_its_own_process(cells):
    """`bench service`'s subscriber (cellctl/bench/state_probe.py): a process of its own
    that reports how old each `state` sample is, tick → subscriber. Each sample's
    three ages are ordered, so their medians are (once of two runs they were not: the
    sampler stamped its read before it made it, and a tick published in between
    looked newer than the read)."""
    a, _ = cells
    probe = subprocess.Popen([sys.executable, "-m", "cellctl.bench.state_probe",
                              a.zenoh_endpoint, "cellctl/line1/cellA/state", "10"],
                             stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    assert json.loads(probe.stdout.readline()) == {"event": "subscribed"}
    time.sleep(1.5)
    out, _ = probe.communicate(timeout=30)
    res = json.loads(out.strip().splitlines()[-1])
    assert res["samples"] >= 0.7 * 50 * 1.5, res          # state at ≥ 50 Hz
    # ages are positive and ordered: tick, then the sampler's read, then the put
    assert 0 < res["from_put"]["p50"] <= res["from_sampling"]["p50"] <= res["p50"], res
    assert res["p50"] < 1000, res
    assert res["sched_fifo_priority"] in (0, 10)


def test_line_network_example_configs_parse():
    """The documented router (TLS, ACL) and cell configs are valid Zenoh configs (its
    parser refuses unknown keys)."""
    from service_util import ROOT

    router = zenoh.Config.from_file(str(ROOT / "deploy" / "zenoh" / "zenohd.json5"))
    acl = json.loads(router.get_json("access_control"))
    assert acl["enabled"] and acl["default_permission"] == "deny"
    cell = zenoh.Config.from_file(str(ROOT / "deploy" / "zenoh" / "cell.json5"))
    assert json.loads(cell.get_json("mode")) == "client"
    assert json.loads(cell.get_json("scouting/multicast/enabled")) is False
