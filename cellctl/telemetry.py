"""Telemetry over Zenoh under `cellctl/<line>/<cell>/<topic>`:

| key | what | when |
|---|---|---|
| `state` | cell state, joint state, loop counters | `zenoh.state_hz` (50 Hz) |
| `control` | x, x_o, w, a, target, phase, V, τ, timing | `zenoh.control_hz` (100 Hz), decimated |
| `vision` | each wire's estimated tip and whether it is seen (no images) | each new frame |
| `event` | the controller's decisions (grasped, seated, ...) | as they happen |
| `cycle` | a committed cycle record | as it happens |
| `status`, `config` | queryables: the supervisor's status, the running config | on query |

Every payload is JSON with `"schema": 1`. A sampler thread reads the runtime's shared
memory; a publisher thread puts what is queued. The queue is bounded: when it is full
a sample is dropped and counted (`dropped`), nobody waits — least of all the control
loop, which never sees any of this (docs/design.md 4).
"""

from __future__ import annotations

import atexit
import contextlib
import json
import os
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TypeVar

from cellctl.config import CellConfig

SCHEMA = 1
T = TypeVar("T")
TOPICS = ("state", "control", "vision", "event", "cycle")


def zenoh_config(cfg: CellConfig):
    """The session's config: the file named by zenoh.config_file (TLS, ACL, a router),
    else peer/client mode on the listed endpoints with scouting off."""
    import zenoh

    z = cfg.zenoh
    if z.config_file:
        from pathlib import Path

        p = Path(z.config_file)
        return zenoh.Config.from_file(str(p if p.is_absolute() else Path(cfg.source_dir) / p))
    return _session_config(z.mode, z.listen if z.mode == "peer" else None, z.connect,
                           z.multicast_scouting)


def subscriber_config(endpoints: list[str]):
    """A dashboard's (or a test's) session: a peer that listens nowhere and connects to
    each cell's endpoint, scouting off."""
    return _session_config("peer", [], endpoints, False)


def _session_config(mode: str, listen: list[str] | None, connect: list[str],
                    multicast: bool):
    import zenoh

    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    if listen is not None:
        conf.insert_json5("listen/endpoints", json.dumps(listen))
    conf.insert_json5("connect/endpoints", json.dumps(connect))
    conf.insert_json5("scouting/multicast/enabled", json.dumps(multicast))
    conf.insert_json5("scouting/gossip/enabled", "false")
    return conf


def _finite(v):
    """JSON has no NaN: a non-finite number is null."""
    if isinstance(v, float):
        return v if v == v and abs(v) != float("inf") else None
    if isinstance(v, list):
        return [_finite(x) for x in v]
    return v


def raise_this_thread(priority: int) -> str | None:
    """SCHED_FIFO at `priority` for the calling thread alone (Linux schedules threads);
    the reason where the kernel refuses, None where granted or not asked (0)."""
    if priority <= 0:
        return None
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (OSError, AttributeError) as e:
        return str(e)
    return None


def at_priority(priority: int, fn: Callable[[], T]) -> tuple[T, str | None]:
    """fn() run on a thread of its own at SCHED_FIFO `priority`, so that the threads it
    starts inherit that scheduling; its value and the reason a refusal gave."""
    box: dict = {}

    def run() -> None:
        box["refused"] = raise_this_thread(priority)
        try:
            box["value"] = fn()
        except BaseException as e:  # re-raised in the caller's thread
            box["error"] = e

    t = threading.Thread(target=run, name="cellctl-zenoh-open")
    t.start()
    t.join()
    if "error" in box:
        raise box["error"]
    return box["value"], box["refused"]


@dataclass
class _SampleCursor:
    """Where the sampler is: when each topic is next due, what it last published."""

    state_dt: float
    control_dt: float
    next_state: float = 0.0
    next_control: float = 0.0
    last_frame: int = -1
    last_tick: dict = field(default_factory=lambda: {"state": -1, "control": -1})


class Telemetry:
    def __init__(self, cfg: CellConfig, log: Callable[[dict], None] = print):
        import zenoh

        self.cfg = cfg
        self.log = log
        self.prefix = f"cellctl/{cfg.cell.line}/{cfg.cell.name}"
        self.dropped = 0
        self.published = dict.fromkeys(TOPICS, 0)
        self._q: queue.Queue = queue.Queue(maxsize=cfg.zenoh.queue)
        self._stop = threading.Event()
        self._sup = None
        self._closed = False
        prio = cfg.zenoh.sched_fifo_priority
        # Zenoh's runtime threads are spawned by the thread that opens the session and
        # inherit its scheduling: open it from one at the telemetry priority
        self.session, refused = at_priority(prio, lambda: zenoh.open(zenoh_config(cfg)))
        if refused:
            log({"event": "warning", "message": f"telemetry at the normal scheduler: "
                 f"SCHED_FIFO {prio} refused ({refused}); a sample may wait for the "
                 "vision process's slice"})
        # DROP (zenoh's default for put, said here): a congested link loses samples, it
        # never makes the publisher wait
        self._pubs = {t: self.session.declare_publisher(
            f"{self.prefix}/{t}", congestion_control=zenoh.CongestionControl.DROP)
            for t in TOPICS}
        self._queryables = [
            self.session.declare_queryable(f"{self.prefix}/status", self._on_status_query),
            self.session.declare_queryable(f"{self.prefix}/config", self._on_config_query),
        ]
        atexit.register(self.close)        # a session left open hangs the interpreter's exit
        self._threads = [threading.Thread(target=self._publish_loop, name="cellctl-zenoh-pub",
                                          daemon=True),
                         threading.Thread(target=self._sample_loop, name="cellctl-zenoh-sample",
                                          daemon=True)]
        for t in self._threads:
            t.start()

    @classmethod
    def from_config(cls, cfg: CellConfig, log: Callable[[dict], None] = print) -> Telemetry:
        return cls(cfg, log)

    def attach(self, supervisor) -> None:
        """The supervisor whose status, config and runtime view are published."""
        self._sup = supervisor

    # ---- producers: never block ----------------------------------------------------
    def offer(self, topic: str, payload: dict) -> bool:
        try:
            self._q.put_nowait((topic, payload))
            return True
        except queue.Full:
            self.dropped += 1
            return False

    def event(self, d: dict) -> None:
        self.offer("event", {**d, "t_unix": time.time()})

    def cycle(self, d: dict) -> None:
        self.offer("cycle", d)

    # ---- threads ---------------------------------------------------------------------
    def _publish_loop(self) -> None:
        raise_this_thread(self.cfg.zenoh.sched_fifo_priority)
        base = {"schema": SCHEMA, "line": self.cfg.cell.line, "cell": self.cfg.cell.name}
        while not self._stop.is_set():
            try:
                topic, payload = self._q.get(timeout=0.1)
            except queue.Empty:
                continue
            try:
                body = json.dumps({**base, **{k: _finite(v) for k, v in payload.items()},
                                   "put_mono_s": time.monotonic()}, allow_nan=False)
                self._pubs[topic].put(body)
                self.published[topic] += 1
            except Exception as e:  # a publishing error must not end telemetry
                self.log({"event": "warning", "message": f"zenoh {topic}: {e}"})

    def _sample_loop(self) -> None:
        raise_this_thread(self.cfg.zenoh.sched_fifo_priority)
        z = self.cfg.zenoh
        cursor = _SampleCursor(state_dt=1.0 / z.state_hz, control_dt=1.0 / z.control_hz)
        dt = min(cursor.state_dt, cursor.control_dt, 0.5 / self.cfg.camera.fps)
        last_error = None
        while not self._stop.wait(dt):
            try:
                self._sample_once(cursor)
            except Exception as e:  # a sampling error must not end telemetry
                if str(e) != last_error:         # one that repeats is logged once
                    last_error = str(e)
                    self.log({"event": "warning", "message": f"zenoh sampling: {e}"})

    def _sample_once(self, cur: _SampleCursor) -> None:
        sup = self._sup
        view = sup.view if sup is not None else None
        if view is None:
            return
        now = time.monotonic()
        if now >= cur.next_control:
            cur.next_control = max(cur.next_control + cur.control_dt, now)
            st = self._new_tick(view, cur.last_tick, "control")
            if st is not None:
                self.offer("control", {k: st[k] for k in (
                    "tick", "t_s", "wall_mono_s", "phase", "target", "x_px", "x_o_px",
                    "w", "a", "V", "tau_nm", "late_us", "compute_us")})
        if now >= cur.next_state:
            cur.next_state = max(cur.next_state + cur.state_dt, now)
            st = self._new_tick(view, cur.last_tick, "state")
            # stamped after the read, not with `now`: a sampler preempted in between
            # read a tick newer than `now`, and the sample looked older than its tick
            sampled_mono_s = time.monotonic()
            if st is not None:
                cell = sup.status()
                self.offer("state", {
                    "sampled_mono_s": sampled_mono_s, "state": cell.get("state"),
                    "ready": cell.get("ready"),
                    "cable_id": (cell.get("cable") or {}).get("cable_id"),
                    **{k: st[k] for k in ("tick", "t_s", "wall_mono_s", "mode", "q", "qd",
                                          "tau_nm", "gripper_closed", "late_1ms",
                                          "missed_in_row", "frames")}})
        vis = view.vision()
        if vis is not None and vis["frame"] != cur.last_frame:
            cur.last_frame = vis["frame"]
            self.offer("vision", vis)

    @staticmethod
    def _new_tick(view, last: dict, topic: str) -> dict | None:
        """The newest tick if it is not the one last published on `topic`: a sample
        describes a tick, so a loop that is not ticking (between simulated cables,
        or hung) publishes nothing rather than the same tick again."""
        st = view.state()
        if st is None or st["tick"] == last[topic]:
            return None
        last[topic] = st["tick"]
        return st

    # ---- queryables (zenoh's threads) ----------------------------------------------
    def _reply(self, query, payload: dict) -> None:
        body = json.dumps({"schema": SCHEMA, **payload}, default=str)
        query.reply(query.key_expr, body)

    def _on_status_query(self, query) -> None:
        sup = self._sup
        self._reply(query, sup.status() if sup is not None else {"state": "starting"})

    def _on_config_query(self, query) -> None:
        sup = self._sup
        cfg = sup.cfg if sup is not None else self.cfg
        d = cfg.model_dump(mode="json")
        d["api"]["tokens"] = sorted(d["api"]["tokens"])      # which roles, never the tokens
        self._reply(query, d)

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self._stop.set()
        for t in self._threads:
            t.join(timeout=1.0)
        for q in self._queryables:
            with contextlib.suppress(Exception):
                q.undeclare()
        for p in self._pubs.values():
            with contextlib.suppress(Exception):
                p.undeclare()
        with contextlib.suppress(Exception):
            self.session.close()
        atexit.unregister(self.close)
