"""The cell supervisor: production cable after cable, outside the 1 kHz process.

    STARTING → IDLE ──start(order, count)──▶ WAIT_CABLE → ALIGNING → ALIGNED
                 ▲                                ▲                     │
                 │                                │        cable ready to the
                 │                             RELEASE ◀── WAIT_SOLDER ◀┘ soldering
                 │                      soldered / rejected            machine
      reset ─────┤
                 ├── FAULT    (a cell fault: controlled stop by the control process)
                 └── STOPPED  (an immediate stop: controlled stop); STOPPING between

One thread owns the runtime (cellctl.runtime.service.CellService), the record
store's writer and the state. Everyone else — REST handlers, the simulated
soldering machine, `cellctl run --cables` — asks through `call()`, which queues a
command and waits for the thread's answer, so no two threads ever drive the cell.
A cable's record is committed before the state moves on, so a cycle the API lists
is on disk. A reset clears a fault and leaves the cell IDLE: it never restarts
motion by itself.
"""

from __future__ import annotations

import concurrent.futures
import enum
import os
import queue
import tempfile
import threading
import time
import traceback
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

from cellctl.config import load_config
from cellctl.errors import CellctlError
from cellctl.handoff import Webhook
from cellctl.runtime.channels import Command
from cellctl.runtime.faults import CELL_FAULTS, FAULT_CODE
from cellctl.runtime.service import (
    CableRecord,
    CellService,
    RuntimeEvent,
    ServiceFault,
    ServiceOptions,
)
from cellctl.runtime.supervision import Mode
from cellctl.runtime.view import RuntimeView
from cellctl.sdnotify import notify, watchdog_period_s
from cellctl.store import CycleRecord, FaultRecord, Store

POLL_S = 0.01


class CellState(enum.StrEnum):
    STARTING = "starting"
    IDLE = "idle"
    WAIT_CABLE = "wait_cable"
    ALIGNING = "aligning"
    ALIGNED = "aligned"
    WAIT_SOLDER = "wait_solder"
    RELEASE = "release"
    STOPPING = "stopping"
    FAULT = "fault"
    STOPPED = "stopped"


PRODUCING = frozenset({CellState.WAIT_CABLE, CellState.ALIGNING, CellState.ALIGNED,
                       CellState.WAIT_SOLDER, CellState.RELEASE})
CABLE_IN_CELL = frozenset({CellState.ALIGNING, CellState.ALIGNED, CellState.WAIT_SOLDER})


class Refused(CellctlError):
    """A command the cell cannot take in its present state (REST: 409)."""

    def __init__(self, code: str, message: str):
        self.code = code
        super().__init__(message)


@dataclass
class Order:
    """A production job of the MES (OPC 40001-3's job: an order id and a count)."""

    order_id: str
    count: int
    recipe: str
    started_unix: float
    finished: int = 0
    soldered: int = 0
    rejected: int = 0
    aborted: int = 0
    stop_after_cable: bool = False
    ended_unix: float | None = None
    end_reason: str | None = None     # completed | stopped | fault:<label>


@dataclass
class CableInWork:
    cable_id: int                       # the cell's own serial, kept across restarts
    seed: int | None
    in_mono: float
    started_unix: float
    align_time_s: float | None = None
    regrasps: int = 0
    realigns: int = 0
    ready_unix: float | None = None


@dataclass
class SupervisorOptions:
    config_path: str | None = None
    environ: dict[str, str] | None = None
    data_dir: str = "cellctl-data"
    first_seed: int | None = None
    log: Callable[[dict], None] = print
    on_cycle: Callable[[dict], None] | None = None   # a committed cycle (telemetry)
    on_event: Callable[[dict], None] | None = None   # an event (telemetry)


@dataclass
class Availability:
    """OEE time base since the service started: planned = an order active."""

    planned_s: float = 0.0
    down_s: float = 0.0
    _last: float = field(default_factory=time.monotonic)

    def tick(self, planned: bool, down: bool) -> None:
        now = time.monotonic()
        dt, self._last = now - self._last, now
        if planned:
            self.planned_s += dt
            if down:
                self.down_s += dt


class CellSupervisor:
    def __init__(self, opts: SupervisorOptions, store: Store):
        self.opts = opts
        self.store = store
        self.cfg = load_config(opts.config_path, opts.environ)
        self.state = CellState.STARTING
        self.runtime: CellService | None = None
        self.view: RuntimeView | None = None
        self._old_views: list[RuntimeView] = []
        self.order: Order | None = None
        self.last_order: Order | None = None
        self.cable: CableInWork | None = None
        self.state_since = time.time()
        self.ready = False
        self.error: str | None = None          # why the runtime could not start
        self.dead_child: str | None = None
        self.active_fault: dict | None = None
        self.avail = Availability()
        self.events_seen = 0
        self._cmds: queue.Queue = queue.Queue()
        self._quit = threading.Event()
        self._lock = threading.Lock()
        self._status: dict = {}
        self._next_cable = self._last_cable_id() + 1
        self._wd_period = watchdog_period_s()
        self._wd_last_tick = -1
        self._wd_last_feed = 0.0
        self._last_error: str | None = None
        self.webhook = (Webhook(self.cfg.production.webhook_url,
                                self.cfg.production.webhook_timeout_s,
                                self.cfg.production.webhook_attempts, opts.log)
                        if self.cfg.production.webhook_url else None)
        self._thread = threading.Thread(target=self._run, name="cellctl-supervisor",
                                        daemon=True)

    # ---- any thread --------------------------------------------------------------
    def start(self) -> None:
        self._thread.start()

    def call(self, name: str, timeout_s: float = 10.0, **kw) -> dict:
        """Ask the supervisor's thread to do `name`; its answer, or Refused."""
        fut: concurrent.futures.Future = concurrent.futures.Future()
        self._cmds.put((name, kw, fut))
        return fut.result(timeout=timeout_s)

    def alive(self) -> bool:
        return self._thread.is_alive()

    def status(self) -> dict:
        with self._lock:
            return dict(self._status)

    def stop(self, timeout_s: float = 5.0) -> None:
        """End the thread: a controlled stop of the runtime, children gone."""
        self._quit.set()
        self._thread.join(timeout=timeout_s)
        if self.webhook is not None:
            self.webhook.close()
        for v in (*self._old_views, self.view):
            if v is not None:
                v.close()

    # ---- the supervisor's thread ----------------------------------------------------
    def _run(self) -> None:
        try:
            self._start_runtime()
            while not self._quit.is_set():
                try:
                    self._poll()
                except Exception as e:  # supervision must outlive any one poll's error
                    self._on_supervisor_error(e)
                self._publish_status()
                time.sleep(POLL_S)
        finally:
            self._shutdown_runtime()
            self._publish_status()

    def _poll(self) -> None:
        self._handle_commands()
        if self.runtime is not None:
            self._watch_runtime()
            self._step()
            self._feed_watchdog()

    def _on_supervisor_error(self, e: Exception) -> None:
        """An error no state of the cycle expects (a child that did not take a
        command, a bug): the cell stops with the fault named and its traceback
        logged, and waits for a reset, rather than the supervision ending while the
        REST API goes on answering for a cell nobody drives."""
        detail = f"{type(e).__name__}: {e}"
        if detail != self._last_error:       # an error that repeats is logged once
            self._last_error = detail
            self.opts.log({"event": "error", "message": f"supervisor: {detail}",
                           "traceback": traceback.format_exc()})
        if self.state is not CellState.FAULT:
            self._raise_cell_fault("supervisor_error", detail)

    def _raise_cell_fault(self, name: str, detail: str) -> None:
        """A cell fault the supervisor itself names (no flight recorder): recorded, a
        plain stop asked of a control process still there, the cell in FAULT."""
        meaning = CELL_FAULTS[name]
        self.store.add_fault(FaultRecord(name, name, meaning, detail, False, None,
                                         time.time()))
        if self.runtime is not None and self.runtime.alive("control"):
            self.runtime.post(Command.STOP)
        self._cell_fault(name, name, meaning, None)

    def _start_runtime(self) -> None:
        self._set_state(CellState.STARTING)
        self.ready = False
        notify("STATUS=starting the control and vision processes")
        rt = CellService(ServiceOptions(config_path=self.opts.config_path,
                                        first_seed=self.opts.first_seed,
                                        data_dir=self.opts.data_dir,
                                        environ=self.opts.environ, log=self.opts.log))
        try:
            rt.start()
        except CellctlError as e:
            self.error = str(e)
            self.opts.log({"event": "error", "message": f"the runtime did not start: {e}"})
            self._set_state(CellState.FAULT)
            self.active_fault = {"name": "startup", "label": "startup", "meaning": str(e)}
            return
        self.runtime = rt
        self.cfg = rt.cfg
        if self.view is not None:
            self._old_views.append(self.view)
        self.view = RuntimeView(rt.prefix, rt.recipe.colors)
        self.error = None
        self.dead_child = None
        self.ready = True
        self._set_state(CellState.IDLE)
        notify("READY=1\nSTATUS=idle: waiting for a production order")

    def _shutdown_runtime(self) -> None:
        rt, self.runtime = self.runtime, None
        self.ready = False
        if rt is None:
            return
        if self.cable is not None and self.state in CABLE_IN_CELL:
            rt.shutdown()
            self._drain(rt)
            if self.cable is not None:
                self._finish_cable("aborted", "service stopped", None)
        else:
            rt.shutdown()
        self._end_order("stopped")
        self._set_state(CellState.STOPPED)

    def _drain(self, rt: CellService) -> None:
        for ev in rt.new_events():
            self._on_event(ev)
        recs, _faults = rt.collect()
        for r in recs:
            self._on_cable_record(r)

    def _set_state(self, s: CellState) -> None:
        if s is not self.state:
            self.state = s
            self.state_since = time.time()
            self.opts.log({"event": "state", "state": s.value})

    # ---- commands -------------------------------------------------------------------
    def _handle_commands(self) -> None:
        while True:
            try:
                name, kw, fut = self._cmds.get_nowait()
            except queue.Empty:
                return
            try:
                result = getattr(self, f"_cmd_{name}")(**kw)
            except Exception as e:  # an answer for the caller, whatever went wrong
                fut.set_exception(e)
            else:
                self._publish_status()     # the caller sees what its command did
                fut.set_result(result)

    def _require(self, ok: bool, code: str, message: str) -> None:
        if not ok:
            raise Refused(code, message)

    def _cmd_start_production(self, order_id: str, count: int,
                              recipe: str | None = None) -> dict:
        self._require(self.state is CellState.IDLE, "not_idle",
                      f"production can start only when the cell is idle (it is {self.state})")
        active = self.runtime.recipe.name
        self._require(recipe in (None, active), "recipe_not_active",
                      f"order recipe {recipe!r} is not the active recipe {active!r}; "
                      "set it first (PUT /api/v1/recipes/active)")
        self.order = Order(order_id, count, active, time.time())
        self.opts.log({"event": "production", "action": "start", "order_id": order_id,
                       "count": count, "recipe": active})
        self._set_state(CellState.WAIT_CABLE)
        return self._order_json(self.order)

    def _cmd_stop_production(self, mode: str) -> dict:
        self._require(self.order is not None, "no_order", "no production order is running")
        if mode == "graceful":
            self.order.stop_after_cable = True
            if self.state is CellState.WAIT_CABLE:
                self._end_order("stopped")
                self._set_state(CellState.IDLE)
            return {"mode": mode, "state": self.state.value}
        return self._cmd_stop(reason="production stop (immediate)")

    def _cmd_stop(self, reason: str = "software stop") -> dict:
        """A controlled stop now: torque ramped to zero, drives disabled."""
        self._require(self.state not in (CellState.STARTING, CellState.STOPPED,
                                         CellState.FAULT), "not_running",
                      f"nothing to stop (the cell is {self.state})")
        self.runtime.send(Command.STOP, 0.0)
        self.opts.log({"event": "stop", "reason": reason})
        self._set_state(CellState.STOPPING)
        return {"state": self.state.value}

    def _cmd_reset(self) -> dict:
        self._require(self.state in (CellState.FAULT, CellState.STOPPED), "nothing_to_reset",
                      f"reset applies to a fault or a stop (the cell is {self.state})")
        n = self.store.reset_faults()
        self.active_fault = None
        if self.runtime is None or self.dead_child is not None:
            self._shutdown_runtime()
            self._start_runtime()
        else:
            self.runtime.send(Command.RESET)
            self._set_state(CellState.IDLE)
        self.opts.log({"event": "reset", "faults_cleared": n, "state": self.state.value})
        return {"state": self.state.value, "faults_cleared": n}

    def _cmd_solder_result(self, cable_id: int, soldered: bool, reason: str | None = None,
                           ) -> dict:
        self._require(self.state is CellState.WAIT_SOLDER and self.cable is not None,
                      "no_cable_ready", f"no cable is waiting for the soldering machine "
                      f"(the cell is {self.state})")
        self._require(cable_id == self.cable.cable_id, "wrong_cable",
                      f"cable {cable_id} is not the cable waiting ({self.cable.cable_id})")
        if soldered:
            rid = self._finish_cable("soldered", None, None)
        else:
            rid = self._finish_cable("rejected", reason or "rejected by the soldering machine",
                                     "solder")
        self._set_state(CellState.RELEASE)
        return {"cycle_id": rid, "cable_id": cable_id}

    def _cmd_reconfigure(self, new_config: str) -> dict:
        """Replace the config file by `new_config` (a validated file beside it) and
        restart the runtime on it; only while idle."""
        self._require(self.state in (CellState.IDLE, CellState.STOPPED, CellState.FAULT)
                      and self.order is None, "not_idle",
                      f"the config can change only while idle (the cell is {self.state})")
        target = Path(self.opts.config_path)
        backup = target.with_suffix(target.suffix + ".bak")
        backup.write_bytes(target.read_bytes())
        os.replace(new_config, target)
        self.opts.log({"event": "config", "action": "replaced", "path": str(target),
                       "backup": str(backup)})
        self._shutdown_runtime()
        self._start_runtime()
        return {"state": self.state.value, "recipe": self.cfg.recipe}

    # ---- what the runtime reports ---------------------------------------------------
    def _watch_runtime(self) -> None:
        rt = self.runtime
        for ev in rt.new_events():
            self._on_event(ev)
        recs, faults = rt.collect()
        for r in recs:
            self._on_cable_record(r)
        for sf in faults:
            self._on_fault(sf)
        if self.dead_child is None:
            for name in ("control", "vision"):
                if not rt.alive(name):
                    self._on_child_died(name)
                    break

    def _on_event(self, ev: RuntimeEvent) -> None:
        self.events_seen += 1
        cable = self.cable.cable_id if self.cable is not None else None
        order = self.order.order_id if self.order is not None else None
        self.store.add_event(order, cable, ev.kind, ev.wire, ev.t_s)
        if self.cable is not None:
            if ev.kind == "lost_grip":
                self.cable.regrasps += 1
            elif ev.kind == "escaped":
                self.cable.realigns += 1
        if self.opts.on_event is not None:
            self.opts.on_event({"order_id": order, "cable_id": cable, "kind": ev.kind,
                                "wire": ev.wire, "t_s": ev.t_s})

    def _on_cable_record(self, r: CableRecord) -> None:
        if self.cable is None or self.state not in (CellState.ALIGNING, CellState.STOPPING):
            return
        if r.outcome == "done" and self.state is CellState.ALIGNING:
            self.cable.align_time_s = r.cycle_time_s
            self._set_state(CellState.ALIGNED)
            self._offer_to_solder()
        elif r.outcome == "rejected":
            self._finish_cable("rejected", r.fault or "rejected", "cell")
            self._set_state(CellState.RELEASE)
        else:
            self._finish_cable("aborted", r.fault or "stopped", None)

    def _on_fault(self, sf: ServiceFault) -> None:
        f = sf.fault
        self.store.add_fault(FaultRecord(f.name, f.label, f.meaning, f.detail or None,
                                         f.is_cable_fault, sf.recorder_file, time.time()))
        if f.is_cable_fault:
            return
        self._cell_fault(f.name, f.label, f.meaning, sf.recorder_file)

    def _cell_fault(self, name: str, label: str, meaning: str, recorder: str | None) -> None:
        self.active_fault = {"name": name, "label": label, "meaning": meaning,
                             "recorder_file": recorder}
        if self.cable is not None:
            self._finish_cable("aborted", f"fault {label}", None)
        self._end_order(f"fault:{label}")
        self._set_state(CellState.FAULT)
        notify(f"STATUS=fault {label}: {meaning}")

    def _on_child_died(self, name: str) -> None:
        self.dead_child = name
        rt = self.runtime
        if name == "vision" and rt.alive("control"):
            # the control process stops the arm; its fault comes back with the recorder
            rt.send(Command.STOP, FAULT_CODE["vision_process_died"])
            self._set_state(CellState.STOPPING)
            return
        fault, detail = f"{name}_process_died", f"exit code {rt.procs[name].returncode}"
        self.opts.log({"event": "fault", "fault": fault, "meaning": CELL_FAULTS[fault],
                       "detail": detail})
        self._raise_cell_fault(fault, detail)       # no control process left to stop

    # ---- the production cycle ---------------------------------------------------------
    def _step(self) -> None:
        """One poll's worth of the cycle; states that need no waiting follow each other
        within the poll (release → next cable costs no poll periods)."""
        for _ in range(4):
            before = self.state
            self._step_once()
            if self.state is before:
                return

    def _step_once(self) -> None:
        s = self.state
        self.avail.tick(self.order is not None, s in (CellState.FAULT, CellState.STOPPED,
                                                     CellState.STOPPING))
        if s is CellState.WAIT_CABLE:
            self._take_cable()
        elif s in CABLE_IN_CELL:
            self._check_cable_begun()
            self._check_cycle_time()
            if s is CellState.WAIT_SOLDER:
                self._simulated_solder()
        elif s is CellState.RELEASE:
            self._release()
        elif s is CellState.STOPPING and self._runtime_stopped():
            if self.cable is not None:      # it was waiting for the soldering machine
                self._finish_cable("aborted", "stopped", None)
            self._end_order("stopped")
            self._set_state(CellState.STOPPED)

    def _runtime_stopped(self) -> bool:
        rt = self.runtime
        return not rt.alive("control") or rt.mode() is Mode.STOPPED

    def _take_cable(self) -> None:
        """The conveyor indexes a new cable into the fixture (on the simulated cell a
        new randomised cable), and the controller starts on it."""
        cable_id = self._next_cable
        self._next_cable += 1
        seed = self.runtime.start_cable()
        self.cable = CableInWork(cable_id, seed, time.monotonic(), time.time())
        self._set_state(CellState.ALIGNING)

    def _check_cable_begun(self) -> None:
        """A control process that never begins the cable it was given (alive, but
        stuck building the cable's world or waiting for the vision process) is a
        cell fault, not a cable that waits for the cycle timeout."""
        rt = self.runtime
        if self.state is not CellState.ALIGNING or not rt.cable_start_overdue():
            return
        self.opts.log({"event": "fault", "fault": "start_not_taken",
                       "meaning": CELL_FAULTS["start_not_taken"],
                       "detail": f"cable {self.cable.cable_id} seed {self.cable.seed}"})
        self._raise_cell_fault("start_not_taken", f"seed {self.cable.seed}")

    def _check_cycle_time(self) -> None:
        """Too long in the cell: a controlled stop whose fault (with the flight
        recorder) comes back from the control process like any other."""
        limit = self.cfg.production.cycle_timeout_s
        if time.monotonic() - self.cable.in_mono > limit:
            self.opts.log({"event": "warning", "message": f"cable {self.cable.cable_id} still "
                           f"{self.state.value} after {limit:g} s: stopping the cell"})
            self.runtime.send(Command.STOP, FAULT_CODE["cycle_timeout"])
            self._set_state(CellState.STOPPING)

    def _offer_to_solder(self) -> None:
        """ALIGNED: the soldering machine is told the cable is ready (HERMES'
        BoardAvailable); it answers soldered or rejected."""
        c = self.cable
        c.ready_unix = time.time()
        self._set_state(CellState.WAIT_SOLDER)
        offer = {"event": "cable_ready", "cell": self.cfg.cell.name, "line": self.cfg.cell.line,
                 "order_id": self.order.order_id if self.order else None,
                 "cable_id": c.cable_id, "recipe": self.runtime.recipe.name,
                 "ready_unix": c.ready_unix}
        if self.webhook is not None:
            self.webhook.offer(offer)

    def _simulated_solder(self) -> None:
        delay = self.cfg.production.simulated_solder_s
        if delay is not None and time.time() - self.cable.ready_unix >= delay:
            self._cmd_solder_result(self.cable.cable_id, True)

    def _release(self) -> None:
        """The cable has left; the next one, unless the order is complete or stopping."""
        o = self.order
        if o is None:
            self._set_state(CellState.IDLE)
        elif o.finished >= o.count:
            self._end_order("completed")
            self._set_state(CellState.IDLE)
        elif o.stop_after_cable:
            self._end_order("stopped")
            self._set_state(CellState.IDLE)
        else:
            self._set_state(CellState.WAIT_CABLE)

    def _finish_cable(self, outcome: str, reason: str | None, by: str | None) -> int:
        """The cable's record committed, then counted; returns the record's id."""
        c = self.cable
        now = time.time()
        rec = CycleRecord(self.order.order_id if self.order else "", c.cable_id, c.seed,
                          self.runtime.recipe.name if self.runtime else self.cfg.recipe,
                          outcome, reason, by, c.align_time_s, now - c.started_unix,
                          c.regrasps, c.realigns, c.started_unix, now)
        rid = self.store.add_cycle(rec)
        self.cable = None
        if self.order is not None:
            o = self.order
            o.finished += 1
            if outcome == "soldered":
                o.soldered += 1
            elif outcome == "rejected":
                o.rejected += 1
            else:
                o.aborted += 1
        d = {"id": rid, **asdict(rec)}
        self.opts.log({"event": "cycle", **d})
        if self.opts.on_cycle is not None:
            self.opts.on_cycle(d)
        return rid

    def _end_order(self, reason: str) -> None:
        o = self.order
        if o is None:
            return
        o.ended_unix = time.time()
        o.end_reason = reason
        self.last_order, self.order = o, None
        self.opts.log({"event": "production", "action": "end", "order_id": o.order_id,
                       "reason": reason, "finished": o.finished, "soldered": o.soldered})

    # ---- systemd watchdog -----------------------------------------------------------
    def _feed_watchdog(self) -> None:
        """WATCHDOG=1 only while the control loop's tick counter advances: a hung
        loop (or a hung supervisor) lets systemd restart the service."""
        if self._wd_period is None or self.view is None:
            return
        now = time.monotonic()
        if now - self._wd_last_feed < self._wd_period / 3:
            return
        st = self.view.state()
        if st is None or st["tick"] == self._wd_last_tick:
            return
        self._wd_last_tick = st["tick"]
        self._wd_last_feed = now
        notify("WATCHDOG=1")

    # ---- status ---------------------------------------------------------------------
    def _order_json(self, o: Order | None) -> dict | None:
        return None if o is None else asdict(o)

    def _publish_status(self) -> None:
        c = self.cable
        handoff = None
        if c is not None and self.state is CellState.WAIT_SOLDER:
            handoff = {"cable_id": c.cable_id, "ready_unix": c.ready_unix}
        st = {
            "cell": self.cfg.cell.name, "line": self.cfg.cell.line, "state": self.state.value,
            "state_since_unix": self.state_since, "ready": self.ready, "error": self.error,
            "recipe": self.runtime.recipe.name if self.runtime else self.cfg.recipe,
            "order": self._order_json(self.order),
            "last_order": self._order_json(self.last_order),
            "cable": None if c is None else {"cable_id": c.cable_id, "seed": c.seed,
                                             "in_cell_s": time.monotonic() - c.in_mono},
            "handoff": handoff, "active_fault": self.active_fault,
            "planned_s": self.avail.planned_s, "down_s": self.avail.down_s,
        }
        with self._lock:
            self._status = st

    def _last_cable_id(self) -> int:
        r = self.store.reader().execute("SELECT MAX(cable_id) FROM cycles").fetchone()
        return int(r[0] or 0)


def validate_config_text(text: str, config_path: str, environ: dict[str, str] | None = None,
                         ) -> str:
    """A candidate config written beside the running one (so its relative paths mean
    the same) and loaded as the service would; returns its path, or raises
    ConfigError naming every problem (the candidate is removed then)."""
    target = Path(config_path)
    fd, tmp = tempfile.mkstemp(prefix=".candidate-", suffix=".yaml", dir=target.parent)
    with os.fdopen(fd, "w") as f:
        f.write(text)
    try:
        load_config(tmp, environ)
    except BaseException:
        os.unlink(tmp)
        raise
    return tmp
