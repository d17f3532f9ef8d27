"""`cellctl run`: the service process that starts the control and vision processes,
runs production cable after cable, and stops the cell cleanly.

It talks to its children only through shared memory (cellctl.runtime.channels) and
watches them: a child that exits is seen within `WATCH_S` and stops the cell with
a named fault. SIGTERM or SIGINT: nothing new is started, the arm is brought to a
controlled stop (torque ramped to zero, drives disabled), and the service exits 0.
Every cable and every fault is one structured (JSON) line on stdout; a fault's
flight recorder (the last `loop.recorder_s` of cycles) is written beside it.
"""

from __future__ import annotations

import contextlib
import json
import os
import random
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from cellctl.config import CellConfig, load_config
from cellctl.errors import CellctlError
from cellctl.runtime.channels import (
    CYCLE_FIELDS,
    OUTCOMES,
    Channels,
    Command,
    CommandSender,
    EventKind,
    state_layout,
)
from cellctl.runtime.faults import FAULT_CODE, Fault
from cellctl.runtime.recorder import COLUMNS, to_structured
from cellctl.runtime.rt import keep_off_cpu, loop_cpu
from cellctl.runtime.supervision import Mode

WATCH_S = 0.02          # how often the children are looked at (≤ 100 ms to detect)
START_TIMEOUT_S = 60.0


class ServiceError(CellctlError):
    """The service could not start or lost a process."""


@dataclass
class CableRecord:
    cable_id: int
    seed: int
    outcome: str                     # done | rejected | stopped
    cycle_time_s: float | None
    regrasps: int
    realigns: int
    fault: str | None
    seated_truth: int
    n_wires: int
    late_1ms: int
    late_device: int = 0                    # cycles whose device data came late
    max_abs_torque_nm: tuple = (0.0, 0.0, 0.0)

    def as_json(self) -> dict:
        return {"event": "cable", **self.__dict__}


@dataclass(frozen=True)
class RuntimeEvent:
    cable_id: int
    t_s: float
    kind: str              # grasped | lost_grip | seated | escaped | realign | home | ...
    wire: str | None


@dataclass
class ServiceFault:
    fault: Fault
    recorder_file: str | None = None

    def as_json(self) -> dict:
        return {"event": "fault", "fault": self.fault.label, "t_s": round(self.fault.t_s, 4),
                "meaning": self.fault.meaning, "recorder_file": self.recorder_file}


@dataclass
class ServiceOptions:
    config_path: str | None = None
    cables: int | None = None
    first_seed: int | None = None
    data_dir: str = "cellctl-data"
    environ: dict[str, str] | None = None
    log: object = field(default=None)   # callable(dict) for each structured line


class CellService:
    def __init__(self, opts: ServiceOptions):
        self.opts = opts
        self.cfg: CellConfig = load_config(opts.config_path, opts.environ)
        self.recipe = self.cfg.load_recipe()
        self.n = len(self.recipe.wires)
        self.scenario = self.cfg.sim.scenario
        self.prefix = Channels.new_prefix()
        self.ch: Channels | None = None
        self.procs: dict[str, subprocess.Popen] = {}
        self.records: list[CableRecord] = []
        self.faults: list[ServiceFault] = []
        self.stop_requested = False
        self._state = np.zeros(state_layout(self.n).size)
        self._fault_seq = 0
        self._start_cid: int | None = None       # the START_CABLE not yet taken
        self._start_sent_mono = 0.0
        self._start_budget_s = self.cfg.production.cable_start_timeout_s
        self.log = opts.log or print_line
        seed0 = opts.first_seed
        self.first_seed = seed0 if seed0 is not None else random.randrange(1, 2**31)
        self.next_seed = self.first_seed

    # ---- start / stop -------------------------------------------------------------
    def start(self) -> None:
        cfg = self.cfg
        keep_off_cpu(loop_cpu(cfg.loop.cpu))   # the loop's core is the loop's alone
        stale = Channels.remove_stale()
        if stale:
            self.log({"event": "warning", "message": f"removed {len(stale)} shared-memory "
                      "segments of a service that died without cleaning up"})
        self.ch = Channels(self.prefix, self.n, cfg.sim.wire.segments + 1,
                           int(cfg.loop.recorder_s * cfg.loop.rate_hz), create=True)
        self.cmd_control = CommandSender(self.ch.cmd_control)
        self.cmd_vision = CommandSender(self.ch.cmd_vision)
        try:
            self._spawn()
            self._wait_ready()
        except BaseException:
            self.shutdown()
            raise
        self.log({"event": "started", "control_pid": self.procs["control"].pid,
                  "vision_pid": self.procs["vision"].pid, "first_seed": self.first_seed,
                  "sched_fifo": bool(self.state("rt_fifo")),
                  "memory_locked": bool(self.state("rt_locked")),
                  "cpu": int(self.state("rt_cpu")), "scenario": self.scenario,
                  "vision": self.cfg.sim.service_vision})

    def _spawn(self) -> None:
        """The children are plain interpreters (`python -m`), not forks of this one:
        nothing of the service's state, threads or locks is carried into them."""
        env = dict(os.environ)
        env.update(self.opts.environ or {})
        args = ["--prefix", self.prefix, "--scenario", self.scenario]
        if self.opts.config_path:
            args += ["--config", str(self.opts.config_path)]
        for name in ("vision", "control"):
            self.procs[name] = subprocess.Popen(
                [sys.executable, "-m", f"cellctl.runtime.{name}_process", *args], env=env,
                stdin=subprocess.DEVNULL)

    def _wait_ready(self) -> None:
        t0 = time.monotonic()
        while self._read_state()[self._off("ready")] < 0.5:
            dead = [n for n, p in self.procs.items() if p.poll() is not None]
            if dead:
                raise ServiceError(f"the {dead[0]} process exited while starting "
                                   f"(exit code {self.procs[dead[0]].returncode})")
            if time.monotonic() - t0 > START_TIMEOUT_S:
                raise ServiceError("the control process did not become ready in "
                                   f"{START_TIMEOUT_S:.0f} s")
            time.sleep(0.02)

    def alive(self, name: str) -> bool:
        p = self.procs.get(name)
        return p is not None and p.poll() is None

    def shutdown(self, timeout_s: float = 1.5) -> None:
        """Controlled stop, then both children exit; bounded in time."""
        deadline = time.monotonic() + timeout_s
        if self.ch is not None:
            if self.alive("control"):
                self.cmd_control.send(Command.SHUTDOWN)
                _join(self.procs["control"], deadline - time.monotonic())
            if self.alive("vision"):
                self.cmd_vision.send(Command.SHUTDOWN)
                _join(self.procs["vision"], max(0.05, deadline - time.monotonic()))
        for p in self.procs.values():
            if p.poll() is None:
                p.terminate()
                _join(p, 0.5)
            if p.poll() is None:
                p.kill()
                _join(p, 0.5)
        if self.ch is not None:
            self.collect()
        if self.ch is not None:
            self.ch.close()
            self.ch = None

    # ---- shared state -------------------------------------------------------------
    def _off(self, name: str) -> int:
        return self.ch.state.layout.offset(name)

    def _read_state(self) -> np.ndarray:
        self.ch.state.read_wait(self._state)
        return self._state

    def state(self, name: str) -> float:
        return float(self._read_state()[self._off(name)])

    def mode(self) -> Mode:
        return Mode(int(self.state("mode")))

    def send(self, kind: Command, arg: float = 0.0, to: str = "control",
             wait_s: float = 2.0) -> None:
        """A command, waited for until the child has acked it (control only). A
        command sent while a cable is still being begun is taken after it (the
        child acks in order), so the wait is longer by what the start may still take."""
        sender = self.cmd_control if to == "control" else self.cmd_vision
        cid = sender.send(kind, arg)
        if to != "control":
            return
        t0 = time.monotonic()
        if not self.cable_start_taken():
            wait_s += max(0.0, self._start_budget_s - (t0 - self._start_sent_mono))
        while not self._acked(cid):
            if time.monotonic() - t0 > wait_s or not self.alive("control"):
                raise ServiceError(f"the control process did not take {kind.name} "
                                   f"within {wait_s:.1f} s")
            time.sleep(0.002)

    def post(self, kind: Command, arg: float = 0.0) -> None:
        """A command to the control process, not waited for: where the caller must
        not block on a child that may be stuck (it is taken after what it is doing)."""
        self.cmd_control.send(kind, arg)

    def _acked(self, cid: int) -> bool:
        return self.state("cmd_ack") >= cid

    # ---- production -------------------------------------------------------------
    def start_cable(self) -> int:
        """The next cable, begun without waiting: the control process acks when it
        has begun it (`cable_start_taken`), and a start it has not taken within
        production.cable_start_timeout_s is `cable_start_overdue`. The seed given to it."""
        seed = self.next_seed
        self.next_seed += 1
        self._start_cid = self.cmd_control.send(Command.START_CABLE, seed)
        self._start_sent_mono = time.monotonic()
        return seed

    def cable_start_taken(self) -> bool:
        if self._start_cid is not None and self._acked(self._start_cid):
            self._start_cid = None
        return self._start_cid is None

    def cable_start_overdue(self) -> bool:
        return (not self.cable_start_taken()
                and time.monotonic() - self._start_sent_mono > self._start_budget_s)

    def watch(self, timeout_s: float) -> str | None:
        """Wait timeout_s, then look at the children; the name of one that died."""
        time.sleep(timeout_s)
        for name in self.procs:
            if not self.alive(name):
                return name
        return None

    def collect(self) -> tuple[list[CableRecord], list[ServiceFault]]:
        """New cable records and faults from shared memory."""
        if self.ch is None:
            return [], []
        new_rec = []
        for row in self.ch.cycles.read_new():
            d = dict(zip(CYCLE_FIELDS, row.tolist(), strict=True))
            f = Fault.decode(d["fault_code"], d["fault_arg"], d["t_end_s"])
            ct = d["cycle_time_s"]
            rec = CableRecord(int(d["cable_id"]), int(d["seed"]), OUTCOMES[int(d["outcome"])],
                              None if ct != ct else round(ct, 3), int(d["regrasps"]),
                              int(d["realigns"]), f.label if f else None,
                              int(d["seated_truth"]), int(d["n_wires"]), int(d["late_1ms"]),
                              int(d["late_device"]),
                              tuple(round(d[f"max_tau{j}"], 3) for j in range(3)))
            self.records.append(rec)
            new_rec.append(rec)
            self.log(rec.as_json())
        new_f = []
        st = self._read_state()
        seq = int(st[self._off("fault_seq")])
        if seq != self._fault_seq:
            self._fault_seq = seq
            f = Fault.decode(st[self._off("fault_code")], st[self._off("fault_arg")],
                             st[self._off("fault_t")])
            if f is not None and f.name == "stop_requested":
                # asked for, not a fault: no flight recorder to keep
                self.log({"event": "stop", "t_s": round(f.t_s, 4), "reason": f.meaning})
            elif f is not None:
                sf = ServiceFault(f, self._save_recorder(f))
                self.faults.append(sf)
                new_f.append(sf)
                self.log(sf.as_json())
        return new_rec, new_f

    def new_events(self) -> list[RuntimeEvent]:
        """The controller's decisions since the last call (grasped, seated, ...)."""
        if self.ch is None:
            return []
        colors = self.recipe.colors
        out = []
        for cable_id, t_s, kind, wire in self.ch.events.read_new():
            w = int(wire)
            out.append(RuntimeEvent(int(cable_id), float(t_s), EventKind(int(kind)).name.lower(),
                                    colors[w] if 0 <= w < len(colors) else None))
        return out

    def recorder(self) -> np.ndarray:
        """The flight recorder the control process copied out at its last fault."""
        blk = self.ch.recorder
        buf = np.zeros(blk.layout.size)
        blk.read_wait(buf)
        k = int(buf[0])
        raw = buf[1:1 + k * len(COLUMNS)].reshape(k, len(COLUMNS))
        return to_structured(raw)

    def _save_recorder(self, f: Fault) -> str | None:
        try:
            d = Path(self.opts.data_dir) / "faults"
            d.mkdir(parents=True, exist_ok=True)
            path = d / f"{time.strftime('%Y%m%dT%H%M%S')}_{f.label.replace(':', '_')}.npz"
            rec = self.recorder()
            f.recorder = rec
            np.savez_compressed(path, recorder=rec, fault=f.label, t_s=f.t_s)
            return str(path)
        except OSError as e:
            self.log({"event": "warning", "message": f"flight recorder not saved: {e}"})
            return None

    def produce(self) -> int:
        """Cable after cable until `cables` are done, a stop, or a cell fault.
        Returns the exit code: 0 after a requested stop or the last cable."""
        target = self.opts.cables
        started = 0
        cable_open = False
        while True:
            if self.stop_requested:
                return 0
            if not cable_open:
                if target is not None and started >= target:
                    return 0
                self.start_cable()
                started += 1
                cable_open = True
            dead = self.watch(WATCH_S)
            if dead is not None:
                return self._child_died(dead)
            if self.cable_start_overdue():
                raise ServiceError(f"the control process did not begin cable seed "
                                   f"{self.next_seed - 1} within {self._start_budget_s:g} s")
            recs, faults = self.collect()
            if recs:
                cable_open = False
            if any(not sf.fault.is_cable_fault for sf in faults):
                return 1

    def _child_died(self, name: str) -> int:
        code = self.procs[name].returncode
        fname = f"{name}_process_died"
        if name == "vision" and self.alive("control"):
            self.send(Command.STOP, FAULT_CODE[fname])
            t0 = time.monotonic()
            while self.mode() is not Mode.STOPPED and time.monotonic() - t0 < 2.0:
                time.sleep(0.005)
            self.collect()
        else:
            f = Fault(fname, time.monotonic(), detail=f"exit code {code}")
            sf = ServiceFault(f)
            self.faults.append(sf)
            self.log(sf.as_json())
        return 1


# sd-daemon(3) priority prefixes, read by the journal from a service's stdout
_PRIORITY = {"fault": "<3>", "error": "<3>", "warning": "<4>"}


def print_line(d: dict) -> None:
    """One structured line on stdout: the event first, then the UTC time. Under
    systemd (stdout is the journal) each line carries its priority, so `journalctl
    -p warning -u cellctl` shows faults and warnings."""
    now = time.time()
    stamp = time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime(now)) + f".{int(now % 1 * 1e3):03d}Z"
    line = json.dumps({"event": d.get("event"), "time": stamp, **d}, default=str)
    if os.environ.get("JOURNAL_STREAM"):
        line = _PRIORITY.get(str(d.get("event")), "<6>") + line
    print(line, flush=True)


def _join(p: subprocess.Popen, timeout_s: float) -> None:
    with contextlib.suppress(subprocess.TimeoutExpired):
        p.wait(max(0.0, timeout_s))


__all__ = ["CellService", "ServiceOptions", "print_line"]
