"""The cell service through its REST API: a real `cellctl run` (uvicorn, Zenoh, the
control and vision processes on the simulated cell), the soldering machine played
by the test over REST and reached by webhook."""

from __future__ import annotations

import contextlib
import http.server
import json
import os
import signal
import subprocess
import sys
import threading
import time

import pytest
from service_util import TOKENS, Service


class WebhookSink(http.server.ThreadingHTTPServer):
    """The soldering machine's end of the webhook: records each POST."""

    def __init__(self):
        self.received: list[dict] = []

        sink = self

        class Handler(http.server.BaseHTTPRequestHandler):
            def do_POST(self):
                n = int(self.headers.get("content-length", 0))
                sink.received.append(json.loads(self.rfile.read(n)))
                self.send_response(204)
                self.end_headers()

            def log_message(self, *a):
                pass

        super().__init__(("127.0.0.1", 0), Handler)
        self.thread = threading.Thread(target=self.serve_forever, daemon=True)
        self.thread.start()

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.server_address[1]}/cable-ready"


@pytest.fixture(scope="module")
def sink():
    s = WebhookSink()
    yield s
    s.shutdown()


@pytest.fixture(scope="module")
def svc(tmp_path_factory, sink):
    s = Service(tmp_path_factory.mktemp("svc"), "--first-seed", "1",
                **{"production.simulated_solder_s": None, "production.webhook_url": sink.url})
    s.start()
    s.ready_codes = s.wait_ready()
    yield s
    s.stop()


def test_ready_is_503_until_the_drives_and_camera_are_up(svc):
    codes = svc.ready_codes
    assert codes[-1] == 200
    assert 503 in codes and codes.index(200) == len(codes) - 1   # 503s, then ready
    with svc.http(None) as c:
        assert c.get("/health").json() == {"status": "ok"}


def test_every_state_changing_route_needs_a_token_and_the_right_role(svc):
    with svc.http(None) as anon:
        spec = anon.get(f"http://127.0.0.1:{svc.api_port}/openapi.json").json()
    writes = [(m, p.removeprefix("/api/v1")) for p, ops in spec["paths"].items()
              for m in ops if m in ("post", "put", "delete", "patch")]
    assert len(writes) >= 8
    with svc.http(None) as anon, svc.http("viewer") as viewer:
        for method, path in writes:
            r = anon.request(method, path, json={})
            assert r.status_code == 401, (method, path)
            assert r.json()["error"]["code"] == "unauthorized"
            bad = anon.request(method, path, json={},
                               headers={"Authorization": "Bearer not-a-known-token-at-all"})
            assert bad.status_code == 401
            r = viewer.request(method, path, json={})
            assert r.status_code == 403, (method, path)
            assert r.json()["error"]["code"] == "forbidden"
    with svc.http("solder") as solder:     # a role that exists but not for this route
        r = solder.post("/production/start", json={"order_id": "x", "count": 1})
        assert r.status_code == 403 and "solder" in r.json()["error"]["message"]
    with svc.http(None) as anon:            # reading needs a token too once tokens exist
        assert anon.get("/status").status_code == 401


def test_bad_bodies_are_422_naming_the_field_and_change_nothing(svc):
    with svc.http("mes") as mes:
        for body, field in (({"order_id": "o", "count": 0}, "body.count"),
                            ({"order_id": "bad id!", "count": 1}, "body.order_id"),
                            ({"order_id": "o", "count": 1, "speed": 3}, "body.speed"),
                            ({"count": 1}, "body.order_id")):
            r = mes.post("/production/start", json=body)
            assert r.status_code == 422, body
            err = r.json()["error"]
            assert err["code"] == "invalid_request"
            assert field in [d["field"] for d in err["details"]], err
        r = mes.post("/production/start", content=b"{not json", headers={
            "content-type": "application/json"})
        assert r.status_code == 422
        assert mes.get("/status").json()["state"] == "idle"
        assert mes.get("/cycles").json()["total"] == 0


def test_bad_config_update_is_rejected_with_the_field_and_nothing_changes(svc):
    with svc.http("operator") as op:
        before = op.get("/config").json()
        assert "mes" in before["api"]["tokens"] and TOKENS["mes"] not in json.dumps(before)
        text_before = svc.config.read_text()
        bad = json.loads(json.dumps(before))
        bad["loop"]["rate_hz"] = 5
        bad["api"].pop("tokens")
        r = op.put("/config", json=bad)
        assert r.status_code == 422
        assert any("loop.rate_hz" in d["field"] for d in r.json()["error"]["details"])
        r = op.put("/config", json={**bad, "api": {"tokens": {"mes": "x" * 20}}})
        assert r.status_code == 422
        assert op.get("/config").json() == before
        assert svc.config.read_text() == text_before
        assert op.put("/recipes/active", json={"name": "nope"}).status_code == 422
        assert op.get("/recipes").json()["active"] == "usb4"


def offered(svc, c, timeout_s=30.0) -> int:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        h = c.get("/handoff").json()
        if h["ready"]:
            return h["cable_id"]
        time.sleep(0.02)
    raise AssertionError(f"no cable offered in {timeout_s} s: {c.get('/status').json()}")


def test_mes_order_with_the_soldering_handoff_then_graceful_stop(svc, sink):
    with svc.http("mes") as mes, svc.http("solder") as solder, svc.http("viewer") as view:
        r = mes.post("/production/start", json={"order_id": "A-1", "count": 10})
        assert r.status_code == 202, r.text
        assert mes.post("/production/start", json={"order_id": "A-2", "count": 1}
                        ).status_code == 409          # one order at a time
        first = offered(svc, solder)
        assert solder.post("/handoff/soldered", json={"cable_id": first + 7}).status_code == 409
        assert solder.post("/handoff/soldered", json={"cable_id": first}).status_code == 200
        second = offered(svc, solder)
        assert second == first + 1
        r = solder.post("/handoff/rejected", json={"cable_id": second,
                                                   "reason": "pad 3 not wetted"})
        assert r.status_code == 200
        third = offered(svc, solder)
        assert mes.post("/production/stop", json={"mode": "graceful"}).status_code == 202
        assert view.get("/status").json()["state"] == "wait_solder"   # the cable is finished
        assert solder.post("/handoff/soldered", json={"cable_id": third}).status_code == 200
        svc.wait_state(lambda s: s["state"] == "idle" and s["order"] is None)
        cycles = view.get("/cycles", params={"order_id": "A-1"}).json()
        assert cycles["total"] == 3
        assert [c["outcome"] for c in cycles["items"]] == ["soldered", "rejected", "soldered"]
        assert cycles["items"][1]["reason"] == "pad 3 not wetted"
        assert cycles["items"][1]["rejected_by"] == "solder"
        assert all(c["align_time_s"] > 0 for c in cycles["items"])
        page = view.get("/cycles", params={"limit": 1, "offset": 1}).json()
        assert page["total"] == 3 and page["items"][0]["cable_id"] == second
        rej = view.get("/cycles", params={"outcome": "rejected"}).json()
        assert rej["total"] == 1
        late = view.get("/cycles", params={"since": time.time() + 10}).json()
        assert late["total"] == 0
        assert view.get(f"/cycles/{cycles['items'][0]['id']}").json()["cable_id"] == first
        assert view.get("/cycles/99999").status_code == 404
        last = view.get("/production").json()["last_order"]
        assert last["order_id"] == "A-1" and last["end_reason"] == "stopped"
        counters = view.get("/counters").json()
        assert counters["order"]["soldered"] == 2 and counters["order"]["rejected"] == 1
        assert 0 < counters["oee_since_start"]["quality"] < 1
        metrics = view.get("/metrics").text
        assert 'cellctl_cables_total{cell="cell1",line="line1",outcome="soldered"} 2.0' in metrics
    t0 = time.monotonic()
    while len(sink.received) < 3 and time.monotonic() - t0 < 5:
        time.sleep(0.05)
    assert [w["cable_id"] for w in sink.received[:3]] == [first, second, third]
    assert sink.received[0]["event"] == "cable_ready" and sink.received[0]["order_id"] == "A-1"


def test_stop_then_reset_leaves_the_cell_idle(svc):
    with svc.http("operator") as op, svc.http("mes") as mes:
        assert op.post("/faults/reset").status_code == 409      # nothing to reset
        assert mes.post("/production/start", json={"order_id": "B-1", "count": 5}
                        ).status_code == 202
        svc.wait_state(lambda s: s["state"] == "aligning")
        assert op.post("/stop", json={"reason": "operator at the cell"}).status_code == 202
        st = svc.wait_state(lambda s: s["state"] == "stopped")
        assert st["order"] is None and st["last_order"]["end_reason"] == "stopped"
        r = op.post("/faults/reset")
        assert r.status_code == 200 and r.json()["state"] == "idle"
        time.sleep(0.3)                  # a reset never restarts motion by itself
        st = op.get("/status").json()
        assert st["state"] == "idle" and st["order"] is None
        aborted = op.get("/cycles", params={"order_id": "B-1"}).json()["items"]
        assert [c["outcome"] for c in aborted] == ["aborted"]


def test_a_valid_config_update_restarts_the_runtime_on_it(svc):
    with svc.http("operator") as op:
        cfg = op.get("/config").json()
        cfg["api"].pop("tokens")
        cfg["production"]["ideal_cycle_s"] = 4.2
        r = op.put("/config", json=cfg)
        assert r.status_code == 200, r.text
        assert op.get("/config").json()["production"]["ideal_cycle_s"] == 4.2
        assert svc.config.with_suffix(".yaml.bak").exists()
        assert op.get("/ready").status_code == 200


def test_the_listening_socket_gets_tcp_nodelay_connections():
    """asyncio sets TCP_NODELAY on accepted connections only when the listening socket's
    proto is IPPROTO_TCP; without it each response waited ~40 ms for a delayed ACK."""
    import socket

    from cellctl.api.server import listen

    s = listen("127.0.0.1", 0)
    try:
        assert s.proto == socket.IPPROTO_TCP
    finally:
        s.close()


def test_the_api_never_imports_the_controller():
    code = ("import sys, cellctl.api.app, cellctl.api.server; "
            "print(any(m.startswith('cellctl.control') for m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout.strip()
    assert out == "False"


def test_refuses_to_listen_beyond_loopback_without_tokens(tmp_path):
    s = Service(tmp_path, "--host", "0.0.0.0", tokens=False)
    s.start()
    assert s.proc.wait(30) == 2
    assert "refusing to listen on 0.0.0.0" in s.stderr()
    s.stop()


def test_sigterm_shuts_down_within_bounded_time(tmp_path):
    s = Service(tmp_path, "--cables", "3")
    s.start()
    s.wait_ready()
    s.wait_state(lambda st: st["state"] == "aligning")
    dt = s.stop(timeout_s=10)
    assert s.proc.returncode == 0 and dt < 3.0, (dt, s.stderr())
    assert s.lines()[-1]["event"] == "stopped"


def _pids(s: Service) -> dict[str, int]:
    """The newest runtime's children, from its `started` line."""
    started = [x for x in s.lines() if x.get("event") == "started"][-1]
    return {"control": started["control_pid"], "vision": started["vision_pid"]}


@pytest.fixture()
def slow_cell(tmp_path):
    s = Service(tmp_path, "--first-seed", "5", **{"production.cable_start_timeout_s": 6.0})
    s.start()
    s.wait_ready()
    yield s
    for pid in _pids(s).values():          # never leave a child stopped behind
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGCONT)
    s.stop()


def test_a_cable_begun_slowly_is_waited_for_and_one_never_begun_is_a_named_fault(slow_cell):
    """On a loaded machine the simulated cell took over 2 s to begin a cable (it builds
    the cable's world and waits for the vision process's scene); the supervisor gave
    up after 2 s with an exception that ended its thread, and the REST API went on
    answering `stopped` for a cell nobody drove. Now a slow start is waited for, and
    one the control process never takes is the cell fault `start_not_taken`."""
    s = slow_cell
    pids = _pids(s)
    with s.http("mes") as mes, s.http("operator") as op:
        os.kill(pids["vision"], signal.SIGSTOP)          # no scene for the new cable
        assert mes.post("/production/start", json={"order_id": "S-1", "count": 1}
                        ).status_code == 202
        time.sleep(3.0)
        os.kill(pids["vision"], signal.SIGCONT)
        st = s.wait_state(lambda st: st["order"] is None)
        assert st["last_order"]["end_reason"] == "completed", s.report()
        assert st["state"] == "idle" and op.get("/health").status_code == 200

        os.kill(pids["control"], signal.SIGSTOP)         # alive, and takes nothing
        assert mes.post("/production/start", json={"order_id": "S-2", "count": 1}
                        ).status_code == 202
        st = s.wait_state(lambda st: st["state"] == "fault", timeout_s=20.0)
        assert st["active_fault"]["name"] == "start_not_taken", st
        assert st["last_order"]["end_reason"] == "fault:start_not_taken"
        assert op.get("/health").status_code == 200      # the supervision goes on
        os.kill(pids["control"], signal.SIGCONT)
        names = [f["name"] for f in op.get("/faults").json()["history"]["items"]]
        assert "start_not_taken" in names
        time.sleep(1.0)                  # the control process takes the stop it was sent
        r = op.post("/faults/reset")
        assert r.status_code == 200 and r.json()["state"] == "idle", r.text
        assert mes.post("/production/start", json={"order_id": "S-3", "count": 1}
                        ).status_code == 202
        st = s.wait_state(lambda st: st["order"] is None)
        assert st["last_order"]["end_reason"] == "completed", s.report()
