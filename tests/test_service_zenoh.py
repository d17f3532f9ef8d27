"""Zenoh telemetry of two cells side by side, seen by one subscriber in this process
(real Zenoh sessions on 127.0.0.1, multicast scouting off)."""

from __future__ import annotations

import collections
import json
import threading
import time

import pytest
import zenoh
from service_util import Service

from cellctl.telemetry import subscriber_config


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
            assert time.monotonic() - t0 < 15, dict(got).keys()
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
    for cell in ("cellA", "cellB"):
        state = window.get(f"cellctl/line1/{cell}/state", [])
        control = window.get(f"cellctl/line1/{cell}/control", [])
        assert len(state) >= 0.7 * 50 * 2, (cell, len(state))        # state ≥ 50 Hz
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
            assert time.monotonic() - t0 < 15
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
