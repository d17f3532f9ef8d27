"""Real-time set-up of the control process and its absolute-deadline clock.

`make_realtime()` asks for what docs/design.md 4 lists — SCHED_FIFO at the configured
priority, one CPU, locked memory, the smallest timer slack, shallow idle states
(PM QoS), the garbage collector frozen — and reports what it got: where the kernel
refuses (no root, no CAP_SYS_NICE, a container), the service runs on and says so in a
warning.

`Deadlines` wakes at t0 + k·period: `time.sleep` (clock_nanosleep on Linux) to
`spin_s` before the deadline, then a busy-wait on the monotonic clock, so the
kernel's wake-up latency is absorbed by the spin rather than added to the tick. After a
pause or a stall it skips whole periods, so the deadlines stay on one grid
(t0 mod period) for the life of the process: `bench loop --hil` sets a C reference loop
half a period off that grid, on the same core, in the same run.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import gc
import math
import os
import threading
import time
from dataclasses import dataclass, field

PR_SET_TIMERSLACK = 29
MCL_CURRENT, MCL_FUTURE = 1, 2


@dataclass
class RealtimeReport:
    fifo: bool = False
    priority: int = 0
    cpu: int | None = None
    memory_locked: bool = False
    timer_slack_ns: int | None = None
    cpu_dma_latency_us: int | None = None
    warnings: list[str] = field(default_factory=list)
    _qos_fd: int | None = None   # held open: the latency request lasts while it is open


def _libc():
    return ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)


def _request_cpu_latency(rep: RealtimeReport, us: int) -> None:
    """PM QoS: keep the cores out of deep idle states while the loop runs (what
    cyclictest does). On this KVM guest it stops the idle vCPU from halting, which
    halves the loop's compute time after each sleep (the caches stay warm)."""
    try:
        fd = os.open("/dev/cpu_dma_latency", os.O_WRONLY)
        os.write(fd, int(us).to_bytes(4, "little", signed=True))
    except OSError as e:
        rep.warnings.append(f"/dev/cpu_dma_latency refused ({e.strerror}): idle states "
                            "may slow the first instructions after each sleep")
        return
    rep._qos_fd = fd
    rep.cpu_dma_latency_us = int(us)


def make_realtime(priority: int, cpu: int | None,
                  cpu_dma_latency_us: int | None = 0) -> RealtimeReport:
    rep = RealtimeReport()
    if cpu_dma_latency_us is not None:
        _request_cpu_latency(rep, cpu_dma_latency_us)
    want_cpu = loop_cpu(cpu)
    try:
        os.sched_setaffinity(0, {want_cpu})
        rep.cpu = want_cpu
    except (OSError, ValueError) as e:
        rep.warnings.append(f"CPU affinity to core {want_cpu} refused: {e}")
    if priority > 0:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
            rep.fifo, rep.priority = True, priority
        except (OSError, AttributeError) as e:
            rep.warnings.append(f"SCHED_FIFO priority {priority} refused ({e}); running "
                                "under the normal scheduler: expect more jitter")
    libc = _libc()
    if libc.mlockall(MCL_CURRENT | MCL_FUTURE) == 0:
        rep.memory_locked = True
    else:
        rep.warnings.append(f"mlockall refused ({os.strerror(ctypes.get_errno())}): "
                            "page faults may delay ticks")
    if libc.prctl(PR_SET_TIMERSLACK, 1, 0, 0, 0) == 0:
        rep.timer_slack_ns = 1
    gc.collect()
    gc.freeze()      # what exists now is never scanned again
    gc.disable()     # the loop allocates little; the service collects between cables
    return rep


class Deadlines:
    def __init__(self, period_s: float, spin_s: float):
        self.period = period_s
        self.spin = spin_s
        self.k = 0
        self.t0 = time.monotonic()
        self.reanchors = 0
        self.pauses = 0       # reanchors asked for: a pause that is not a miss

    def reanchor(self) -> None:
        """Start afresh after a pause that is not a miss: the tick under way takes the
        grid's first deadline at or after now, so it has at least a whole period
        before the next (the first tick of a new cable does more than most)."""
        behind = time.monotonic() - (self.t0 + (self.k - 1) * self.period)
        self.t0 += math.ceil(behind / self.period) * self.period
        self.reanchors += 1
        self.pauses += 1

    def wait(self) -> float:
        """Sleep and spin to the next deadline; returns how late we woke (s)."""
        deadline = self.t0 + self.k * self.period
        self.k += 1
        now = time.monotonic()
        ahead = deadline - now - self.spin
        if ahead > 0:
            time.sleep(ahead)
        mono = time.monotonic
        while True:
            now = mono()
            if now >= deadline:
                break
        late = now - deadline
        if late > self.period:
            # A stall (the host's, or a tick that overran): skip the deadlines it missed
            # rather than run a burst of catch-up ticks — they would act on the same
            # state, and each would be counted late — so the next is within a period,
            # on the same grid.
            self.t0 += math.floor(late / self.period) * self.period
            self.reanchors += 1
        return late


def prioritize_io_threads(priority: int, loop_core: int) -> list[str]:
    """Every thread of this process but the calling one (the loop's): SCHED_FIFO at
    `priority` and off the loop's core. They are the drivers' bus receivers, started
    when the drivers were configured, before the loop's own set-up (which, per thread,
    they did not inherit): under the normal scheduler on a loaded core a TPDO waited
    there for milliseconds (over HIL the joint state was 20-60 ms old). They wake per
    frame and take tens of µs each, so at a few thousand frames a second they leave the
    detector its core (a babbling device could not: docs/runtime.md). Returns the
    warnings."""
    others = set(range(os.cpu_count() or 1)) - {loop_core}
    return fifo_threads(priority, others or None, skip_caller=True,
                        who="the drivers' bus threads")


def fifo_threads(priority: int, cpus: set[int] | None, skip_caller: bool,
                 who: str) -> list[str]:
    """SCHED_FIFO at `priority` (and, if given, affinity to `cpus`) for this process'
    threads — Linux schedules per thread, so a process' policy is set thread by thread;
    threads they start later inherit it. Returns the warnings (refused: none changed
    from there on)."""
    me = threading.get_native_id()
    try:
        tids = [int(t) for t in os.listdir("/proc/self/task")]
    except OSError as e:
        return [f"{who}: threads cannot be listed ({e})"]
    for tid in tids:
        if skip_caller and tid == me:
            continue
        try:
            if cpus:
                os.sched_setaffinity(tid, cpus)
            os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(priority))
        except ProcessLookupError:
            continue                     # the thread ended meanwhile
        except OSError as e:
            return [f"{who}: SCHED_FIFO priority {priority} refused ({e}); their frames "
                    "may wait behind other work"]
    return []


def loop_cpu(cpu: int | None) -> int:
    """The core the control process runs on: the configured one, else the last."""
    return (os.cpu_count() or 1) - 1 if cpu is None else cpu


def keep_off_cpu(cpu: int) -> bool:
    """Move this process off the control loop's core: every thread it has (Linux sets
    affinity per thread, and a thread started earlier — uvicorn's, Zenoh's — would
    stay free to run there), and so every thread they start later. On a kernel without
    preemption (this VM's: "Dynamic Preempt: none") a system call of another thread on
    that core delays the loop's wake-up until it returns. False where there is no
    other core or the kernel refuses."""
    others = set(range(os.cpu_count() or 1)) - {cpu}
    if not others:
        return False
    try:
        tids = [int(t) for t in os.listdir("/proc/self/task")]
    except OSError:
        tids = [0]
    for tid in tids:
        try:
            os.sched_setaffinity(tid, others)
        except ProcessLookupError:
            continue                     # the thread ended meanwhile
        except OSError:
            return False
    return True
