"""The shared-memory channels of the service, one writer each (docs/design.md 4).

| channel | writer → readers | what |
|---|---|---|
| `cmd_control`, `cmd_vision` | service → a child | a command, its id rising; acked |
| `state` | control → all | tick, mode, joint state, controller diagnostics, timing, fault |
| `world` | control → vision | the simulated cell's geometry at each frame's exposure |
| `vision` | vision → control | the estimator's state after each frame |
| `events`, `cycles` | control → service | rings of decisions and of finished cables |
| `recorder` | control → service | the flight recorder, copied in when a fault happens |
| `timing` | control → bench | histograms: lateness, tick compute, period, 1 µs bins |
"""

from __future__ import annotations

import enum
import os
import secrets
from dataclasses import dataclass

import numpy as np

from cellctl.runtime.recorder import COLUMNS
from cellctl.runtime.shm import EventRing, Layout, SharedBlock

HIST_BINS = 20000  # 1 µs bins up to 20 ms; the last bin takes everything beyond


class Command(enum.IntEnum):
    NONE = 0
    START_CABLE = 1      # arg: seed
    STOP = 2             # controlled stop; arg: fault code (0: stop_requested)
    RESET = 3            # leave STOPPED: drives enabled, holding
    SHUTDOWN = 4         # stop and exit
    INJECT = 5           # sim: drive fault flags (arg: MotionFault bits)
    HOG = 6              # test: hog the control process' CPU for arg seconds
    SUSPEND = 7          # stop ticking (bench: the C loop's turn)
    RESUME = 8
    FREEZE = 9           # vision: stop delivering frames (arg 1) or resume (0)
    POISON = 10          # vision: publish a NaN estimate marked valid (test)
    FREERUN = 11         # vision: keep rendering the last view at the frame rate (bench)


class EventKind(enum.IntEnum):
    GRASPED = 1
    LOST_GRIP = 2
    SEATED = 3
    ESCAPED = 4
    REALIGN = 5
    HOME = 6
    FAULT = 7
    CLOSE_GRIPPER = 8


def command_layout() -> Layout:
    return Layout([("id", 1), ("kind", 1), ("arg", 1)])


def state_layout(n_wires: int) -> Layout:
    return Layout([
        ("ready", 1), ("pid", 1), ("origin", 1), ("tick", 1), ("t_s", 1), ("wall_s", 1),
        ("cable_id", 1), ("seed", 1), ("mode", 1), ("phase", 1), ("target", 1), ("grip", 1),
        ("q", 3), ("qd", 3), ("tau_nm", 3), ("x_px", 2), ("xo_px", 2), ("V", 1), ("late_us", 1),
        ("compute_us", 1), ("late_1ms", 1), ("missed_in_row", 1), ("frames", 1),
        ("w", n_wires), ("a", n_wires), ("cmd_ack", 1), ("fault_code", 1), ("fault_arg", 1),
        ("fault_t", 1), ("fault_seq", 1), ("rt_fifo", 1), ("rt_locked", 1), ("rt_cpu", 1),
        # the devices' commissioning in the control process (0 on the simulated cell):
        # configure (SDO with read-back, PDO mapping) and activate (CiA 402 state machine
        # to OPERATION ENABLED, first TPDOs in)
        ("configure_s", 1), ("activate_s", 1),
        # the loop's deadline grid (rt.Deadlines: t0 + k·period, CLOCK_MONOTONIC s; its
        # phase is kept for the life of the process), for a reference loop set off it
        ("deadline_t0_s", 1),
    ])


# Ticks of the gripper's image point kept for the vision process, which looks up where
# the gripper was at each frame's exposure. Over HIL on a busy host a frame reached the
# detector up to 89 ms after its exposure (median 22-39 ms); with 64 ticks kept, 4-22 %
# of the frames were older than the ring and were given the oldest point instead, off
# by the gripper's speed times the difference — the held wire's tip then looked far
# from the jaws and the controller let a carried wire go as lost.
RING = 512


def world_layout(n_wires: int, points_per_wire: int) -> Layout:
    return Layout([
        ("t_s", 1), ("cable_id", 1), ("seed", 1), ("frame", 1), ("tool_px", 2),
        ("gripper_closed", 1), ("held", 1), ("carrier", 1), ("carried_since", 1),
        ("gripper_px", 2),
        ("gripper_vel", 2), ("seated", n_wires), ("known", n_wires),
        ("lost_track", n_wires),
        ("tips_px", 2 * n_wires), ("tip_dirs", 2 * n_wires),
        ("points_m", 2 * n_wires * points_per_wire),
        ("ring_head", 1), ("ring", 3 * RING),
    ])


def vision_layout(n_wires: int) -> Layout:
    return Layout([
        ("frame", 1), ("t_capture", 1), ("cable_id", 1), ("heartbeat", 1), ("carrier", 1),
        ("offset", 2), ("offset_ok", 1), ("pos", 2 * n_wires), ("vel", 2 * n_wires),
        ("t_meas", n_wires), ("t_seen", n_wires), ("valid", n_wires),
        ("confidence", n_wires),     # the detector's, of the newest frame (telemetry)
        ("dir", 2 * n_wires),        # each wire's direction at its tip, last measured
        # a seated wire that may be out: sightings off its groove waiting to count
        ("doubt", n_wires),
    ])


def state_block(prefix: str, n_wires: int, create: bool = False,
                same_process: bool = False) -> SharedBlock:
    return SharedBlock(f"{prefix}_st", state_layout(n_wires), create, same_process)


def vision_block(prefix: str, n_wires: int, create: bool = False,
                 same_process: bool = False) -> SharedBlock:
    return SharedBlock(f"{prefix}_vi", vision_layout(n_wires), create, same_process)


def timing_block(prefix: str, create: bool = False, same_process: bool = False) -> SharedBlock:
    return SharedBlock(f"{prefix}_tm", Layout(
        [("late_hist", HIST_BINS), ("compute_hist", HIST_BINS), ("period_hist", HIST_BINS),
         ("work_hist", HIST_BINS), ("ticks", 1)]), create, same_process)


EVENT_WIDTH = 4      # cable_id, t_s, kind, wire
CYCLE_FIELDS = ("cable_id", "seed", "outcome", "cycle_time_s", "regrasps", "realigns",
                "fault_code", "fault_arg", "t_end_s", "seated_truth", "n_wires",
                "late_1ms", "vision_frames", "late_device", "max_tau0", "max_tau1",
                "max_tau2")
OUTCOMES = ("done", "rejected", "stopped")


@dataclass
class Channels:
    """Every channel of one service instance, by a shared name prefix."""

    prefix: str
    n_wires: int
    points_per_wire: int
    recorder_rows: int
    create: bool = False

    def __post_init__(self) -> None:
        p, n, c = self.prefix, self.n_wires, self.create
        self.cmd_control = SharedBlock(f"{p}_cc", command_layout(), c)
        self.cmd_vision = SharedBlock(f"{p}_cv", command_layout(), c)
        self.state = state_block(p, n, c)
        self.world = SharedBlock(f"{p}_wd", world_layout(n, self.points_per_wire), c)
        self.vision = vision_block(p, n, c)
        self.events = EventRing(f"{p}_ev", EVENT_WIDTH, 4096, c)
        self.cycles = EventRing(f"{p}_cy", len(CYCLE_FIELDS), 1024, c)
        self.recorder = SharedBlock(f"{p}_rc", Layout(
            [("count", 1), ("rows", self.recorder_rows * len(COLUMNS))]), c)
        self.timing = timing_block(p, c)

    @staticmethod
    def new_prefix() -> str:
        return f"cellctl_{os.getpid()}_{secrets.token_hex(3)}"

    @staticmethod
    def remove_stale(shm_dir: str = "/dev/shm") -> list[str]:
        """Segments of services that died without cleaning up (SIGKILL, power cut):
        their creator's pid is gone. Unlinked, so they do not pile up in RAM."""
        import re
        from pathlib import Path

        removed = []
        pat = re.compile(r"^cellctl_(\d+)_[0-9a-f]{6}_[a-z]{2}$")
        for p in Path(shm_dir).glob("cellctl_*"):
            m = pat.match(p.name)
            if m is None or _pid_alive(int(m.group(1))):
                continue
            try:
                p.unlink()
                removed.append(p.name)
            except OSError:
                pass
        return removed

    def all(self):
        return (self.cmd_control, self.cmd_vision, self.state, self.world, self.vision,
                self.events, self.cycles, self.recorder, self.timing)

    def close(self) -> None:
        for ch in self.all():
            ch.close()


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


class CommandSender:
    """The service's side of a command channel."""

    def __init__(self, block: SharedBlock):
        self.block = block
        self.last_id = 0

    def send(self, kind: Command, arg: float = 0.0) -> int:
        self.last_id += 1
        self.block.put(0, (float(self.last_id), float(kind), float(arg)))
        return self.last_id


class CommandReader:
    """A child's side: `poll()` gives (id, kind, arg) of a new command, else None.
    The check is one integer comparison when nothing is new."""

    def __init__(self, block: SharedBlock):
        self.block = block
        self._version = block.version()
        self._buf = np.zeros(block.layout.size)
        self._seen_id = 0

    def poll(self) -> tuple[int, Command, float] | None:
        v = self.block.version()
        if v == self._version or not self.block.read(self._buf):
            return None
        self._version = v
        cid = int(self._buf[0])
        if cid == self._seen_id:
            return None
        self._seen_id = cid
        return cid, Command(int(self._buf[1])), float(self._buf[2])


def child_args(name: str) -> tuple[str | None, str, str]:
    """The command line of a child process: (config, prefix, scenario)."""
    import argparse

    ap = argparse.ArgumentParser(prog=f"cellctl-{name}",
                                 description=f"the {name} process of `cellctl run`")
    ap.add_argument("--prefix", required=True, help="shared-memory name prefix")
    ap.add_argument("--scenario", default="random")
    ap.add_argument("--config", default=None)
    a = ap.parse_args()
    return a.config, a.prefix, a.scenario
