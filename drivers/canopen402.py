"""`canopen402`: CiA 402 drives in cyclic synchronous torque mode (0x6060 = 10) over
python-can + canopen, on any python-can interface the config names (`socketcan` on
the cell, `remote` for hardware-in-the-loop, `virtual` in tests).

configure() — nothing is assumed, everything is read back:
  the bus is opened; every drive is put PRE-OPERATIONAL and must answer an SDO read of
  its device type (profile 402); each commissioning value (mode 10, producer
  heartbeat 0x1017, consumer heartbeat 0x1016 on the master's heartbeat, quick-stop
  option, max torque, the config's own `sdo:` values) is written over SDO and read
  back — a timeout, an abort or a different value fails configure naming the node,
  the object and the value; the PDO mapping (RPDO1: controlword + target torque;
  TPDO1: statusword + position + torque; TPDO2: velocity, all on SYNC) is written and
  read back entry by entry; the rated torque comes from the config or 0x6076.
activate() — NMT OPERATIONAL, then the CiA 402 state machine to OPERATION ENABLED
  (fault reset, shutdown, switch on, enable operation), each step checked in 0x6041.
write(t, tau) — each tick (or every `sync_period_s`): one RPDO per drive (controlword,
  torque in per mille of the rated torque), then SYNC, and the master's heartbeat every
  `master_heartbeat_ms`: the drives consume it, so a master that goes silent (the
  loop stalls, the process dies) stops them. Sent straight on the bus, no lock, no SDO.
read(t) — first the frames received since the last tick, taken off the bus by the loop
  itself (`receive: loop`, the default: at most `frames_per_tick`, never waiting; with
  `receive: thread` canopen's listener thread takes them, as it does always while
  commissioning, for SDO); then the newest TPDO values; their age is that of the
  SYNC they answer (the n-th TPDO of a drive answers the n-th SYNC: CAN keeps the
  order), and the position is carried forward over that age by the drive's velocity
  (at most `extrapolate_s`), so the loop's delay does not grow with the link's. A
  cycle whose TPDOs have not arrived yet is counted late, never waited for.
Faults, as named flags: a drive in FAULT (statusword bit 3), a drive that left
  OPERATION ENABLED, a heartbeat not seen for `heartbeat_timeout_ms`, an EMCY (decoded
  into a bounded log), a bus error (a send or a receive that failed), state older than
  `stale_s`.
  On any of them the driver itself sends QUICK STOP with zero torque to every drive
  from then on: never a stale torque left standing. deactivate() disables them.
"""

from __future__ import annotations

import collections
import contextlib
import struct
import time
from dataclasses import dataclass
from pathlib import Path

from drivers.axes import AxisUnits
from drivers.base import JointState, MotionDriver, MotionFault
from drivers.canopen_sdo import Commissioner, FrameIntake, check_receive, open_network
from drivers.errors import DriverConfigError, DriverNotAvailable

# CiA 402 controlwords and statusword states (mask, value)
CW_SHUTDOWN, CW_SWITCH_ON, CW_ENABLE, CW_QUICK_STOP, CW_DISABLE, CW_FAULT_RESET = (
    0x0006, 0x0007, 0x000F, 0x0002, 0x0000, 0x0080)
SW_STATES = {
    "NOT READY TO SWITCH ON": (0x4F, 0x00), "SWITCH ON DISABLED": (0x4F, 0x40),
    "READY TO SWITCH ON": (0x6F, 0x21), "SWITCHED ON": (0x6F, 0x23),
    "OPERATION ENABLED": (0x6F, 0x27), "QUICK STOP ACTIVE": (0x6F, 0x07),
    "FAULT REACTION ACTIVE": (0x4F, 0x0F), "FAULT": (0x4F, 0x08),
}
SW_FAULT = 0x0008
SW_OP_ENABLED_MASK, SW_OP_ENABLED = SW_STATES["OPERATION ENABLED"]
MODE_CST = 10
SYNC_RING = 512
# MotionFault's bits as ints, for read's per-tick checks
_DRIVE_FAULT, _HEARTBEAT_LOST = int(MotionFault.DRIVE_FAULT), int(MotionFault.HEARTBEAT_LOST)
_STATE_STALE, _EMERGENCY = int(MotionFault.STATE_STALE), int(MotionFault.EMERGENCY)
_DISABLED, _BAD_FRAME = int(MotionFault.DISABLED), int(MotionFault.BAD_FRAME)
# the flags that trip the drives (quick stop, then torque off); a stale state alone
# only stops the cell through the supervisor
_TRIPS = int(MotionFault.DRIVE_FAULT | MotionFault.HEARTBEAT_LOST | MotionFault.BUS_ERROR
             | MotionFault.EMERGENCY | MotionFault.DISABLED | MotionFault.BAD_FRAME)

# CiA 301/402 emergency error codes (the upper byte names the class)
EMCY_CLASSES = {
    0x00: "error reset / no error", 0x10: "generic error", 0x20: "current",
    0x21: "current, device input side", 0x22: "current inside the device",
    0x23: "current, device output side", 0x30: "voltage", 0x31: "mains voltage",
    0x32: "voltage inside the device", 0x33: "output voltage", 0x40: "temperature",
    0x41: "ambient temperature", 0x42: "device temperature", 0x50: "device hardware",
    0x60: "device software", 0x61: "internal software", 0x62: "user software",
    0x63: "data set", 0x70: "additional modules", 0x71: "motor", 0x73: "sensor",
    0x80: "monitoring", 0x81: "communication", 0x82: "protocol error",
    0x84: "velocity/speed", 0x86: "position / following error", 0x90: "external error",
    0xF0: "additional functions", 0xFF: "device specific",
}
EMCY_CODES = {
    0x2310: "continuous over-current", 0x2320: "short circuit", 0x3210: "DC link over-voltage",
    0x3220: "DC link under-voltage", 0x4310: "drive temperature too high",
    0x5441: "safe torque off input active", 0x7121: "motor blocked",
    0x7305: "incremental sensor 1 fault", 0x8110: "CAN overrun (frames lost)",
    0x8120: "CAN in error passive", 0x8130: "heartbeat or life guard error",
    0x8140: "recovered from bus off", 0x8611: "following error", 0x8612: "reference limit",
}


def describe_emcy(code: int) -> str:
    return EMCY_CODES.get(code) or EMCY_CLASSES.get(code >> 8) or \
        EMCY_CLASSES.get((code >> 12) << 4, "unknown")


def state_name(sw: int) -> str:
    for name, (mask, value) in SW_STATES.items():
        if sw & mask == value:
            return name
    return f"unknown (0x{sw:04X})"


@dataclass(frozen=True)
class Emergency:
    t_s: float
    node_id: int
    code: int
    register: int
    vendor: bytes

    @property
    def text(self) -> str:
        return f"node {self.node_id}: EMCY 0x{self.code:04X} {describe_emcy(self.code)}"


@dataclass(frozen=True)
class DriveAxis:
    node_id: int
    eds: str
    units: AxisUnits
    rated_torque_mnm: float | None
    max_torque_permille: int | None
    sdo: dict[tuple[int, int], int]

    OPTIONS = frozenset({"node_id", "eds", "rated_torque_mnm", "max_torque_permille", "sdo"})

    @classmethod
    def from_options(cls, i: int, d, base_dir: str | None) -> DriveAxis:
        where = f"canopen402 axes[{i}]"
        units = AxisUnits.from_options(where, d, extra=set(cls.OPTIONS))
        nid = d.get("node_id")
        if not (isinstance(nid, int) and 1 <= nid <= 127):
            raise DriverConfigError(f"{where}: node_id must be 1..127, not {nid!r}")
        eds = d.get("eds")
        if not isinstance(eds, str) or not eds:
            raise DriverConfigError(f"{where}: eds (the drive's EDS/DCF file) is needed")
        p = Path(eds)
        if not p.is_absolute() and base_dir:
            p = Path(base_dir) / p
        if not p.is_file():
            raise DriverConfigError(f"{where}: no EDS/DCF file {p}")
        rated = d.get("rated_torque_mnm")
        if rated is not None and not (isinstance(rated, int | float) and rated > 0):
            raise DriverConfigError(f"{where}: rated_torque_mnm must be positive, not {rated!r}")
        mx = d.get("max_torque_permille")
        if mx is not None and not (isinstance(mx, int) and 1 <= mx <= 65535):
            raise DriverConfigError(f"{where}: max_torque_permille must be 1..65535")
        sdo = {}
        for key, value in (d.get("sdo") or {}).items():
            sdo[_parse_od_key(where, key)] = value
        return cls(nid, str(p), units, rated, mx, sdo)


def _parse_od_key(where: str, key) -> tuple[int, int]:
    """'0x6072' or '0x1016:1' → (index, subindex)."""
    try:
        idx, _, sub = str(key).partition(":")
        return int(idx, 0), int(sub, 0) if sub else 0
    except ValueError:
        raise DriverConfigError(f"{where}: sdo key {key!r} is not INDEX or INDEX:SUB "
                                "(e.g. 0x6072 or 0x1016:1)") from None


# The cyclic frames' lengths, from the mapping commissioned (_map_pdos)
TPDO1_BYTES = 8      # statusword 16 + position 32 + actual torque 16 bits
TPDO2_BYTES = 4      # velocity 32 bits


class _DriveLink:
    """The bus side of one drive: its newest TPDO values, heartbeat and EMCYs, stored
    by the bus listener thread (one tuple assignment each: no lock needed)."""

    def __init__(self, axis: DriveAxis, emcy_log: collections.deque):
        self.axis = axis
        self.tpdo1: tuple[float, int, int, int] | None = None   # (t, statusword, pos, torque)
        self.tpdo2: tuple[float, int] | None = None             # (t, velocity)
        self.hb: tuple[float, int] | None = None                # (t, NMT state)
        self.emcy_log = emcy_log
        self.emcy_count = 0
        self.rx1 = 0
        self.late_cycles = 0      # SYNC cycles this drive left unanswered (_count_late)
        self.bad_frames = 0       # TPDOs of another length than their mapping's
        self.bad_frame: str | None = None   # the last one, for a person

    def rearm(self) -> None:
        """At (re-)activation, the explicit reset after a stop: the state from before
        the stop is not taken for the drive's (its statusword there is not OPERATION
        ENABLED: re-activated, the drives were reported DISABLED and stale at once and
        stopped again), and the EMCYs and bad frames already reported no longer count
        as faults (their log and text stay)."""
        self.tpdo1 = self.tpdo2 = None
        self.emcy_count = 0
        self.bad_frames = 0

    def on_tpdo1(self, can_id, data, timestamp) -> None:
        if len(data) != TPDO1_BYTES:
            self._bad(can_id, data, TPDO1_BYTES)
            return
        sw, pos, tq = struct.unpack_from("<Hih", data)
        self.tpdo1 = (time.monotonic(), sw, pos, tq)
        self.rx1 += 1

    def on_tpdo2(self, can_id, data, timestamp) -> None:
        if len(data) != TPDO2_BYTES:
            self._bad(can_id, data, TPDO2_BYTES)
            return
        self.tpdo2 = (time.monotonic(), struct.unpack_from("<i", data)[0])

    def _bad(self, can_id: int, data, want: int) -> None:
        """A TPDO whose length is not the mapping's: its values cannot be read as
        commissioned, so none are taken, and `read` reports BAD_FRAME."""
        self.bad_frames += 1
        self.bad_frame = (f"node {self.axis.node_id}: frame 0x{can_id:03X} of {len(data)} "
                          f"bytes where its commissioned mapping gives {want}")

    def on_heartbeat(self, can_id, data, timestamp) -> None:
        if data:
            self.hb = (time.monotonic(), data[0] & 0x7F)

    def on_emcy(self, can_id, data, timestamp) -> None:
        if len(data) >= 3:
            code, reg = struct.unpack_from("<HB", data)
            self.emcy_log.append(Emergency(time.monotonic(), self.axis.node_id, code, reg,
                                           bytes(data[3:8])))
            if code != 0:
                self.emcy_count += 1


class Canopen402(MotionDriver):
    def __init__(self, interface: str = "socketcan", channel: str = "can0",
                 bitrate: int = 1_000_000, axes: list | None = None,
                 heartbeat_ms: int = 50, heartbeat_timeout_ms: int | None = None,
                 master_node_id: int = 127, master_heartbeat_ms: int = 20,
                 master_heartbeat_timeout_ms: int | None = None, sdo_timeout_s: float = 0.3,
                 stale_s: float = 0.02, quick_stop_option: int = 2, emcy_log_size: int = 64,
                 sync_period_s: float | None = None, extrapolate_s: float = 0.02,
                 base_dir: str | None = None,
                 bus_options: dict | None = None, receive: str = "loop",
                 frames_per_tick: int = 16):
        super().__init__()
        try:
            import can  # noqa: F401
            import canopen  # noqa: F401
        except ImportError as e:
            raise DriverNotAvailable(f"canopen402: needs python-can and canopen ({e})") from None
        if not isinstance(axes, list) or len(axes) != self.n_axes:
            raise DriverConfigError(f"canopen402: `axes` must list {self.n_axes} drives")
        self.axes = [DriveAxis.from_options(i, a, base_dir) for i, a in enumerate(axes)]
        ids = [a.node_id for a in self.axes]
        if len(set(ids)) != len(ids) or master_node_id in ids:
            raise DriverConfigError(f"canopen402: node ids must be distinct and not the "
                                    f"master's ({master_node_id}): {ids}")
        for name, v in (("heartbeat_ms", heartbeat_ms), ("master_heartbeat_ms",
                                                         master_heartbeat_ms)):
            if not (isinstance(v, int) and 1 <= v <= 65535):
                raise DriverConfigError(f"canopen402: {name} must be 1..65535 ms, not {v!r}")
        if sync_period_s is not None and not (isinstance(sync_period_s, int | float)
                                              and 0.0 < sync_period_s <= 0.1):
            raise DriverConfigError(f"canopen402: sync_period_s must be in (0, 0.1] s, not "
                                    f"{sync_period_s!r}")
        self.sync_period_s = sync_period_s
        check_receive("canopen402", receive, frames_per_tick)
        self.receive, self.frames_per_tick = receive, frames_per_tick
        self.intake: FrameIntake | None = None
        self.last_bus_error: str | None = None
        self.extrapolate_s = float(extrapolate_s)
        self._next_sync = 0.0
        self.bus_args = {"interface": interface, "channel": channel, "bitrate": bitrate,
                         **(bus_options or {})}
        self.heartbeat_ms = heartbeat_ms
        self.hb_timeout_s = (heartbeat_timeout_ms or 3 * heartbeat_ms) / 1000.0
        self.master_id = master_node_id
        self.master_hb_s = master_heartbeat_ms / 1000.0
        self.master_hb_timeout_ms = master_heartbeat_timeout_ms or 5 * master_heartbeat_ms
        self.sdo_timeout_s = sdo_timeout_s
        self.stale_s = stale_s
        self.quick_stop_option = quick_stop_option
        self.emcy_log: collections.deque[Emergency] = collections.deque(maxlen=emcy_log_size)
        self.network = None
        self.nodes: list = []
        self.links = [_DriveLink(a, self.emcy_log) for a in self.axes]
        self._k = [a.units.joint_per_count() for a in self.axes]
        self._m = [a.units.motor_per_joint_torque() for a in self.axes]
        self._state = JointState()
        self.tripped: MotionFault = MotionFault.NONE   # latched: quick stop sent
        self.late_cycles = 0
        self._syncs = 0
        self.bus_errors = 0
        self.sdo = Commissioner("canopen402")
        self.rated_mnm: list[float] = [0.0] * self.n_axes   # from the config or 0x6076

    # ---- configure: commissioning with read-back -------------------------------------
    def on_configure(self) -> None:
        import canopen

        net = self.network = open_network(self.bus_args, "canopen402",
                                          [ax.node_id for ax in self.axes])
        self.intake = FrameIntake(net, self.receive, self.frames_per_tick)
        try:
            for ax, link in zip(self.axes, self.links, strict=True):
                node = canopen.RemoteNode(ax.node_id, canopen.import_od(ax.eds, ax.node_id))
                node.sdo.RESPONSE_TIMEOUT = self.sdo_timeout_s
                net.add_node(node)
                self.nodes.append(node)
                net.subscribe(0x700 + ax.node_id, link.on_heartbeat)
                net.subscribe(0x080 + ax.node_id, link.on_emcy)
            net.nmt.send_command(0x80)   # all nodes PRE-OPERATIONAL
            for node, ax in zip(self.nodes, self.axes, strict=True):
                self._commission(node, ax)
                self._map_pdos(node, ax)
            for ax, link in zip(self.axes, self.links, strict=True):
                net.subscribe(0x180 + ax.node_id, link.on_tpdo1)
                net.subscribe(0x280 + ax.node_id, link.on_tpdo2)
        except BaseException:
            self._close()
            raise
        self._build_frames()

    def _od_format(self, node, index: int, sub: int) -> str:
        obj = node.object_dictionary[index]
        if not hasattr(obj, "data_type"):
            obj = obj[sub]
        return {0x2: "<b", 0x3: "<h", 0x4: "<i", 0x5: "<B", 0x6: "<H", 0x7: "<I"}.get(
            obj.data_type, "<I")

    def _commission(self, node, ax: DriveAxis) -> None:
        dev = self.sdo.read(node, 0x1000, 0, "<I")
        if dev & 0xFFFF != 402:
            raise DriverConfigError(f"canopen402 node {node.id}: device type 0x{dev:08X} is "
                                    "not a CiA 402 drive")
        w = self.sdo.write_verified
        w(node, 0x6060, 0, "<b", MODE_CST)
        w(node, 0x605A, 0, "<h", self.quick_stop_option)
        w(node, 0x1017, 0, "<H", self.heartbeat_ms)
        w(node, 0x1016, 1, "<I", (self.master_id << 16) | self.master_hb_timeout_ms)
        if ax.max_torque_permille is not None:
            w(node, 0x6072, 0, "<H", ax.max_torque_permille)
        for (index, sub), value in ax.sdo.items():
            w(node, index, sub, self._od_format(node, index, sub), value)
        rated = ax.rated_torque_mnm
        if rated is None:
            rated = self.sdo.read(node, 0x6076, 0, "<I")
            if rated <= 0:
                raise DriverConfigError(f"canopen402 node {node.id}: 0x6076 (rated torque) is "
                                        "0: set rated_torque_mnm in the config")
        self.rated_mnm[self.axes.index(ax)] = float(rated)
        mode = self.sdo.read(node, 0x6061, 0, "<b")
        if mode != MODE_CST:
            raise DriverConfigError(f"canopen402 node {node.id}: 0x6061 shows mode {mode}, "
                                    f"not cyclic synchronous torque ({MODE_CST})")

    def _map_pdos(self, node, ax: DriveAxis) -> None:
        """RPDO1 ← controlword + target torque; TPDO1 → statusword + position + torque;
        TPDO2 → velocity; all synchronous (transmission type 1), each read back."""
        nid = ax.node_id
        sdo = self.sdo
        sdo.write_pdo(node, 0x1400, 0x1600, 0x200 + nid, [(0x6040, 0, 16), (0x6071, 0, 16)], 1)
        sdo.write_pdo(node, 0x1800, 0x1A00, 0x180 + nid,
                      [(0x6041, 0, 16), (0x6064, 0, 32), (0x6077, 0, 16)], 1)
        sdo.write_pdo(node, 0x1801, 0x1A01, 0x280 + nid, [(0x606C, 0, 32)], 1)

    def _build_frames(self) -> None:
        import can

        self._rpdo = [can.Message(arbitration_id=0x200 + a.node_id, data=bytearray(4),
                                  is_extended_id=False) for a in self.axes]
        self._sync = can.Message(arbitration_id=0x80, data=b"", is_extended_id=False)
        self._master_hb = can.Message(arbitration_id=0x700 + self.master_id, data=b"\x05",
                                      is_extended_id=False)
        self._next_hb = 0.0
        self._scale = [m * 1e6 / r for m, r in zip(self._m, self.rated_mnm, strict=True)]
        self._limit = [a.max_torque_permille or 32767 for a in self.axes]
        self._rx_at_sync = [0] * self.n_axes  # each drive's TPDO1 count at the last SYNC
        self._late_armed = False
        self._sync_t = [0.0] * SYNC_RING    # when each SYNC was sent (host monotonic)
        self._syncs = 0
        self._base = [0] * self.n_axes      # SYNC index of each drive's first TPDO1 − 1

    # ---- activate: the CiA 402 state machine -----------------------------------------
    def on_activate(self) -> None:
        net = self.network
        self.intake.to_thread()      # re-activated after a stop: SDO needs a bus reader
        net.nmt.send_command(0x01)   # all nodes OPERATIONAL
        self.tripped = MotionFault.NONE
        for link in self.links:
            link.rearm()
        for node in self.nodes:
            self._enable(node)
        self._cw = CW_ENABLE
        self._send_master_heartbeat(time.monotonic(), force=True)
        self._prime()

    def _prime(self, timeout_s: float = 1.0) -> None:
        """Cyclic communication works before the loop starts: SYNC with zero torque
        until every drive has answered with its TPDOs (so the first read is fresh)."""
        t0 = time.monotonic()
        while any(link.tpdo1 is None or link.tpdo2 is None for link in self.links):
            if time.monotonic() - t0 > timeout_s:
                silent = [ln.axis.node_id for ln in self.links
                          if ln.tpdo1 is None or ln.tpdo2 is None]
                bad = "".join(f"; {b}" for b in self.bad_frames)
                raise DriverConfigError(f"canopen402: node(s) {silent} send no TPDO on SYNC "
                                        f"within {timeout_s} s{bad}")
            self._send_all(self._cw, zero=True)
            self._send_master_heartbeat(time.monotonic())
            time.sleep(0.002)
        # every answer to the SYNCs sent so far is in: the n-th TPDO1 of a drive answers
        # SYNC number base + n from here on (CAN keeps the order)
        t_settle = time.monotonic() + 0.05
        while time.monotonic() < t_settle:      # the drives still hear the master
            self._send_master_heartbeat(time.monotonic())
            time.sleep(0.002)
        self._base = [self._syncs - ln.rx1 for ln in self.links]
        self._late_armed = False
        # the loop's reading of the bus starts before the last cycle, not after: the
        # listener thread stops at its next frame or its cycle (0.1 s), and the first
        # read came that much later (3.5-11 ms on the virtual bus; 1.4-2.9 ms now)
        self.intake.to_loop()
        self._one_fresh_cycle(timeout_s)

    def _one_fresh_cycle(self, timeout_s: float) -> None:
        """One more SYNC, answered by every drive, so that the loop's first read is
        fresh: after the settling above the newest state was 50 ms old, beyond a real
        cell's `stale_s` (10 ms), and the first tick stopped the cell as state_stale."""
        before = [ln.rx1 for ln in self.links]
        self._send_all(self._cw, zero=True)
        t0 = time.monotonic()
        while any(ln.rx1 == n for ln, n in zip(self.links, before, strict=True)):
            self.intake.drain()          # in the loop's mode, nobody else reads now
            if time.monotonic() - t0 > timeout_s:
                silent = [ln.axis.node_id for ln, n in zip(self.links, before, strict=True)
                          if ln.rx1 == n]
                raise DriverConfigError(f"canopen402: node(s) {silent} did not answer the "
                                        f"SYNC after enabling within {timeout_s} s")
            time.sleep(0.0005)

    def _enable(self, node, timeout_s: float = 1.0) -> None:
        def sw() -> int:
            return self.sdo.read(node, 0x6041, 0, "<H")

        def step(cw: int, want: str) -> None:
            node.sdo.download(0x6040, 0, struct.pack("<H", cw))
            t0 = time.monotonic()
            while state_name(sw()) != want:
                if time.monotonic() - t0 > timeout_s:
                    raise DriverConfigError(
                        f"canopen402 node {node.id}: controlword 0x{cw:04X} did not reach "
                        f"{want} (statusword 0x{sw():04X}: {state_name(sw())})")
                time.sleep(0.005)

        if sw() & SW_FAULT:
            step(CW_FAULT_RESET, "SWITCH ON DISABLED")
        elif state_name(sw()) == "QUICK STOP ACTIVE":
            # the quick stop of a stop before this reset, where the drive stays there
            # (quick-stop option 5-8, or its ramp not over): shutdown is no way out
            step(CW_DISABLE, "SWITCH ON DISABLED")
        step(CW_SHUTDOWN, "READY TO SWITCH ON")
        step(CW_SWITCH_ON, "SWITCHED ON")
        step(CW_ENABLE, "OPERATION ENABLED")

    def on_deactivate(self) -> None:
        """Torque off on every drive: zero torque, then SHUTDOWN (ready to switch on)."""
        self._send_all(CW_QUICK_STOP if self.tripped else CW_SHUTDOWN, zero=True)
        # the SDOs below need a bus reader; the thread started here (from the loop's
        # thread, so at its priority, on its core) runs only while the cell is stopped
        self.intake.to_thread()
        for node in self.nodes:
            # a drive that is gone cannot be told; its consumer heartbeat stops it
            with contextlib.suppress(Exception):
                node.sdo.download(0x6040, 0, struct.pack("<H", CW_SHUTDOWN))

    def on_cleanup(self) -> None:
        self._close()

    def _close(self) -> None:
        if self.network is not None:
            try:
                self.network.disconnect()
            finally:
                self.network = None
                self.nodes = []

    # ---- the cyclic part -------------------------------------------------------------
    def _send_master_heartbeat(self, now: float, force: bool = False) -> None:
        if force or now >= self._next_hb:
            self._next_hb = now + self.master_hb_s
            self.network.bus.send(self._master_hb)

    def _send_all(self, cw: int, zero: bool, tau=None) -> None:
        bus = self.network.bus
        for i, msg in enumerate(self._rpdo):
            if zero:
                pm = 0
            else:
                lim = self._limit[i]
                pm = round(tau[i] * self._scale[i])
                pm = lim if pm > lim else (-lim if pm < -lim else pm)
            struct.pack_into("<Hh", msg.data, 0, cw, pm)
            bus.send(msg)
        # the SYNC carries the time its answers are dated at (read); over HIL the
        # emulated cell's camera dates its frames of that cycle by it (a real bus
        # ignores a sent frame's timestamp)
        now = time.monotonic()
        self._sync.timestamp = now
        bus.send(self._sync)
        self._sync_t[self._syncs % SYNC_RING] = now
        self._syncs += 1

    def write(self, t: float, tau_nm) -> None:
        import can

        now = time.monotonic()
        if self.sync_period_s is not None:
            # SYNC (and the RPDOs before it) at sync_period_s, not every tick
            if now < self._next_sync:
                self._state.tau_nm = tuple(tau_nm)
                return
            self._next_sync = max(self._next_sync + self.sync_period_s, now)
        self._count_late()
        try:
            if self.tripped:
                self._send_all(CW_QUICK_STOP, zero=True)
            else:
                self._send_all(self._cw, zero=False, tau=tau_nm)
            self._send_master_heartbeat(now)
        except (can.CanError, OSError, RuntimeError):
            self.bus_errors += 1
            self.tripped |= MotionFault.BUS_ERROR
        self._state.tau_nm = tuple(tau_nm)

    def _count_late(self) -> None:
        """Before each SYNC: a drive that sent no TPDO since the previous SYNC came
        late this cycle (the loop uses its newest state meanwhile). Counted per SYNC
        cycle and drive, not per tick: with `sync_period_s` above the tick, the ticks
        between SYNCs have nothing new to wait for. A TPDO lost for good is counted
        once; a link that lags steadily shows in `JointState.age_s` instead."""
        seen = self._rx_at_sync               # updated in place: no allocation per SYNC
        for i, link in enumerate(self.links):
            if self._late_armed and link.rx1 == seen[i]:
                self.late_cycles += 1
                link.late_cycles += 1
            seen[i] = link.rx1
        self._late_armed = True              # the loop's first SYNC has no previous one

    def read(self, t: float) -> JointState:
        intake = self.intake
        if intake is not None and intake.in_loop:
            failed = intake.drain()
            if failed is not None:
                self.bus_errors += 1
                self.last_bus_error = failed
                self.tripped |= MotionFault.BUS_ERROR
        now = time.monotonic()
        s = self._state
        # plain ints in the loop: an IntFlag operation costs ~1 µs, an int's a few ns
        flags = int(self.tripped)
        q, qd = [0.0] * 3, [0.0] * 3
        oldest = now
        active = self.state.value == "active"
        for i, link in enumerate(self.links):
            p1, p2, hb = link.tpdo1, link.tpdo2, link.hb
            if link.bad_frames:
                flags |= _BAD_FRAME
            if p1 is None:
                flags |= _STATE_STALE
                continue
            t1, sw, pos, _tq = p1
            # the sample's time is that of the SYNC it answers; the state is carried
            # forward by the drive's own velocity over its age (the link's delay)
            k = self._base[i] + link.rx1 - 1
            t_sample = self._sync_t[k % SYNC_RING] if 0 <= self._syncs - k <= SYNC_RING else t1
            oldest = min(oldest, t_sample)
            q[i] = pos * self._k[i]
            if p2 is not None:
                qd[i] = p2[1] * self._k[i]
                # clamped, not dropped, beyond extrapolate_s: dropping it would step the
                # position back by qd·extrapolate_s the moment the link falls behind
                ahead = min(now - t_sample, self.extrapolate_s)
                if ahead > 0.0:
                    q[i] += qd[i] * ahead
            if sw & SW_FAULT:
                flags |= _DRIVE_FAULT
            elif active and sw & SW_OP_ENABLED_MASK != SW_OP_ENABLED:
                flags |= _DISABLED
            if hb is None or now - hb[0] > self.hb_timeout_s:
                flags |= _HEARTBEAT_LOST
            if link.emcy_count:
                flags |= _EMERGENCY
        s.t_s = t
        s.q, s.qd = tuple(q), tuple(qd)
        s.age_s = now - oldest
        if s.age_s > self.stale_s:
            flags |= _STATE_STALE
        s.late_cycles = self.late_cycles
        if flags != s.faults:
            s.faults = MotionFault(flags)
        if active and flags & _TRIPS and not self.tripped:
            # quick stop on every drive from now on (write sends it), then torque off
            self.tripped = s.faults
        return s

    @property
    def syncs_sent(self) -> int:
        """SYNCs sent since the frames were built (configure)."""
        return self._syncs

    @property
    def late_cycles_by_node(self) -> dict[int, int]:
        """The late cycles per drive (node id → count; their sum is `late_cycles`):
        one drive late alone is that drive or its wiring, all of them together the
        master's host or the bus."""
        return {link.axis.node_id: link.late_cycles for link in self.links}

    @property
    def bad_frames(self) -> list[str]:
        """The last frame of unexpected length per drive that met one, for a person."""
        return [link.bad_frame for link in self.links if link.bad_frame is not None]

    @property
    def commissioned(self) -> dict[int, dict[str, int]]:
        """What configure() wrote and read back, per node: {"0xIIII:S": value}."""
        return self.sdo.done

    # ---- for a person -----------------------------------------------------------------
    def emergencies(self) -> list[str]:
        return [e.text for e in self.emcy_log]


__all__ = ["Canopen402", "Emergency", "describe_emcy", "state_name"]
