"""Emulated CANopen devices of the simulated cell: a CiA 402 torque drive per axis
and a CiA 401 digital I/O module for the gripper's valve, on canopen `LocalNode`s.

Each device serves SDO from its EDS (the same file the master commissions it with),
runs the CiA 402 state machine on its controlword, takes its RPDO (decoded by the
mapping the master wrote, since a LocalNode does not apply received PDOs itself) and
answers every SYNC with its TPDOs (a LocalNode has no SYNC-triggered TPDOs either: the
`SyncHub` produces them). A SYNC is one step of the plant: all drives take the torque
of their latest RPDO, the plant steps, all devices report. Heartbeat is produced at
0x1017; the master's heartbeat is consumed as 0x1016:1 says, and missing it puts the
drive in FAULT (EMCY 0x8130), as a real drive protects itself from a dead master.

Fault injection for tests and HIL: `inject_fault(code)` (FAULT + EMCY), `emcy_storm`,
`go_silent()` (no heartbeat, no PDO: a drive whose cable is cut), `refuse` (SDO writes
aborted), `misreport` (a value read back different), `break_mapping` (PDO mapping
writes ignored).
"""

from __future__ import annotations

import struct
import threading
import time
from typing import Protocol

from drivers.axes import AxisUnits

SW = {"SOD": 0x0040, "RTSO": 0x0021, "SO": 0x0023, "OE": 0x0027, "QSA": 0x0007,
      "FAULT": 0x0008}
SIGNED = {0x2, 0x3, 0x4}
FMT = {(8, False): "<B", (8, True): "<b", (16, False): "<H", (16, True): "<h",
       (32, False): "<I", (32, True): "<i"}


class Plant(Protocol):
    """What the drives move: torque per axis in, joint state out, one step per SYNC."""

    def apply(self, axis: int, tau: float) -> None: ...

    def begin_sync(self, t_sync: float) -> None: ...   # the SYNC's timestamp, before its steps

    def step(self) -> None: ...

    def joint(self, axis: int) -> tuple[float, float, float]: ...   # q, qd, tau applied


class InertiaPlant:
    """A rigid inertia with viscous damping per axis (for tests without MuJoCo)."""

    def __init__(self, n: int = 3, inertia: float = 0.05, damping: float = 0.05,
                 dt: float = 0.001):
        self.q, self.qd, self.tau = [0.0] * n, [0.0] * n, [0.0] * n
        self.inertia, self.damping, self.dt = inertia, damping, dt
        self.steps = 0

    def apply(self, axis: int, tau: float) -> None:
        self.tau[axis] = tau

    def begin_sync(self, t_sync: float) -> None:
        pass

    def step(self) -> None:
        for i in range(len(self.q)):
            self.qd[i] += (self.tau[i] - self.damping * self.qd[i]) / self.inertia * self.dt
            self.q[i] += self.qd[i] * self.dt
        self.steps += 1

    def joint(self, axis: int) -> tuple[float, float, float]:
        return self.q[axis], self.qd[axis], self.tau[axis]


class _Device:
    """A LocalNode with its PDOs served by the mapping the master wrote."""

    def __init__(self, network, node_id: int, eds: str):
        import canopen

        self.node = canopen.LocalNode(node_id, canopen.import_od(eds, node_id))
        network.add_node(self.node)
        self.network = network
        self.id = node_id
        self.refuse: set[tuple[int, int]] = set()
        self.misreport: dict[tuple[int, int], int] = {}
        self.mapping_broken = False
        self.silent = False
        self._live: dict[tuple[int, int], int] = {}
        # PDO mappings and communication parameters as the master last wrote them,
        # decoded once (a SYNC would otherwise decode every entry of every PDO again)
        self._pdo_cache: dict[int, object] = {}
        self.node.add_write_callback(self._on_sdo_write)
        self.node.add_read_callback(self._on_sdo_read)
        network.subscribe(0x200 + node_id, self._on_rpdo)
        od = self.node.object_dictionary
        self._tpdos = [(c, m) for c, m in ((0x1800, 0x1A00), (0x1801, 0x1A01)) if c in od]
        self.node.nmt.send_command(0x80)     # boot into PRE-OPERATIONAL

    # SDO
    def _on_sdo_write(self, index, subindex, od, data) -> None:
        from canopen.sdo.exceptions import SdoAbortedError

        if (index, subindex) in self.refuse:
            raise SdoAbortedError(0x06090030)           # value range exceeded
        if self.mapping_broken and (0x1600 <= index <= 0x17FF or 0x1A00 <= index <= 0x1BFF):
            raise SdoAbortedError(0x06040041)           # object cannot be mapped
        if 0x1400 <= index <= 0x1BFF:
            self._pdo_cache.clear()                     # decoded again at next use
        self.on_write(index, subindex, _decode(od, data))

    def _on_sdo_read(self, index, subindex, od):
        if (index, subindex) in self.misreport:
            return self.misreport[(index, subindex)]
        return self._live.get((index, subindex))

    def on_write(self, index: int, subindex: int, value: int) -> None:
        """A value written over SDO (or by a PDO)."""

    # PDO
    def _entries(self, mapping: int) -> list[tuple[int, int, str]]:
        """(index, subindex, struct format) of each mapped object."""
        got = self._pdo_cache.get(mapping)
        if got is None:
            n = struct.unpack("<B", self.node.get_data(mapping, 0))[0]
            got = []
            for k in range(1, n + 1):
                v = struct.unpack("<I", self.node.get_data(mapping, k))[0]
                index, sub, bits = v >> 16, (v >> 8) & 0xFF, v & 0xFF
                got.append((index, sub, FMT[(bits, self._od(index, sub).data_type in SIGNED)]))
            self._pdo_cache[mapping] = got
        return got

    def _comm(self, comm: int) -> tuple[int, int]:
        """(COB-ID word, transmission type) of a PDO."""
        got = self._pdo_cache.get(comm)
        if got is None:
            got = (struct.unpack("<I", self.node.get_data(comm, 1))[0],
                   struct.unpack("<B", self.node.get_data(comm, 2))[0])
            self._pdo_cache[comm] = got
        return got

    def _pdo_enabled(self, comm: int) -> bool:
        cob, trans = self._comm(comm)
        return not cob & 0x80000000 and 1 <= trans <= 240

    def _on_rpdo(self, can_id, data, timestamp) -> None:
        cob, _trans = self._comm(0x1400)
        if self.node.nmt.state != "OPERATIONAL" or cob & 0x80000000:
            return
        off = 0
        for index, sub, fmt in self._entries(0x1600):
            size = struct.calcsize(fmt)
            if off + size > len(data):
                return
            self.on_pdo(index, sub, struct.unpack_from(fmt, data, off)[0])
            off += size

    def on_pdo(self, index: int, subindex: int, value: int) -> None:
        """A value received by RPDO (applied at the next SYNC by a synchronous device)."""

    def produce(self) -> None:
        """The TPDOs of this SYNC, from the live values."""
        if self.silent or self.node.nmt.state != "OPERATIONAL":
            return
        live = self._live
        for comm, mapping in self._tpdos:
            if not self._pdo_enabled(comm):
                continue
            data = b"".join(struct.pack(fmt, live.get((index, sub), 0))
                            for index, sub, fmt in self._entries(mapping))
            self.network.send_message(self._comm(comm)[0] & 0x7FF, data)

    def _od(self, index: int, sub: int):
        obj = self.node.object_dictionary[index]
        return obj if hasattr(obj, "data_type") else obj[sub]

    def go_silent(self) -> None:
        """No heartbeat, no PDO from now on: a drive whose cable is cut."""
        self.silent = True
        self.node.nmt.stop_heartbeat()


def _decode(od, data: bytes) -> int:
    bits = len(data) * 8
    fmt = FMT.get((bits, od.data_type in SIGNED))
    return struct.unpack(fmt, data)[0] if fmt else 0


class EmulatedDrive(_Device):
    """A CiA 402 drive in cyclic synchronous torque mode, moving `plant` axis `axis`."""

    def __init__(self, network, node_id: int, eds: str, units: AxisUnits,
                 rated_torque_mnm: float, plant: Plant, axis: int, master_id: int = 127):
        super().__init__(network, node_id, eds)
        self.units, self.rated, self.plant, self.axis = units, rated_torque_mnm, plant, axis
        self.master_id = master_id
        self.state = "SOD"
        self.cw = 0
        self.pending_cw: int | None = None
        self.pending_torque = 0
        self.mode = 0
        self.max_pm = 3000
        self.error_code = 0
        self.qs_ticks = 0
        self.master_seen: float | None = None
        self.consumer_ms = 0
        self.emcys_sent = 0
        self._live[(0x6076, 0)] = int(rated_torque_mnm)
        network.subscribe(0x700 + master_id, self._on_master_heartbeat)
        self._refresh()

    def _on_master_heartbeat(self, can_id, data, timestamp) -> None:
        self.master_seen = time.monotonic()

    def on_write(self, index: int, subindex: int, value: int) -> None:
        if index == 0x6040:
            self._controlword(value)
        elif index == 0x6060:
            self.mode = value
        elif index == 0x6072:
            self.max_pm = value
        elif (index, subindex) == (0x1016, 1):
            self.consumer_ms = value & 0xFFFF
            self.master_seen = time.monotonic()
        self._refresh()

    def on_pdo(self, index: int, subindex: int, value: int) -> None:
        if index == 0x6040:
            self.pending_cw = value
        elif index == 0x6071:
            self.pending_torque = value

    def _controlword(self, cw: int) -> None:
        """The CiA 402 device control state machine (the transitions a master uses)."""
        s = self.state
        rising_reset = cw & 0x80 and not self.cw & 0x80
        self.cw = cw
        if s == "FAULT":
            if rising_reset:
                self.state, self.error_code = "SOD", 0
                self.node.emcy.reset()
            return
        if not cw & 0x2:                                  # disable voltage
            self.state = "SOD"
        elif not cw & 0x4:                                # quick stop
            if s == "OE":
                self.state, self.qs_ticks = "QSA", 0
            elif s in ("RTSO", "SO"):
                self.state = "SOD"
        elif cw & 0xF == 0x6:                              # shutdown
            if s in ("SOD", "SO", "OE"):
                self.state = "RTSO"
        elif cw & 0xF == 0x7:                              # switch on
            if s == "RTSO" or s == "OE":
                self.state = "SO"
        elif cw & 0xF == 0xF and s in ("SO", "QSA"):     # enable operation
            self.state = "OE"
        self._refresh()

    def fault(self, code: int) -> None:
        """Into FAULT: torque off, EMCY with the code."""
        self.state = "FAULT"
        self.error_code = code
        self.plant.apply(self.axis, 0.0)
        self._send_emcy(code)
        self._refresh()

    inject_fault = fault

    def emcy_storm(self, n: int, code: int = 0xFF01) -> None:
        """n emergency messages in a row (a drive with a loose connector, say)."""
        for _ in range(n):
            self._send_emcy(code)

    def _send_emcy(self, code: int) -> None:
        if not self.silent:
            self.node.emcy.send(code, 0x01)
            self.emcys_sent += 1

    # one SYNC
    def apply_sync(self) -> None:
        if self.pending_cw is not None and self.pending_cw != self.cw:
            self._controlword(self.pending_cw)
        if (self.consumer_ms and self.master_seen is not None and self.state != "FAULT"
                and time.monotonic() - self.master_seen > self.consumer_ms / 1000.0):
            self.fault(0x8130)                           # the master's heartbeat is gone
        tau = 0.0
        if self.state == "OE" and self.mode == 10:
            pm = max(-self.max_pm, min(self.max_pm, self.pending_torque))
            tau = pm * self.rated / 1e6 / self.units.motor_per_joint_torque()
        elif self.state == "QSA":
            self.qs_ticks += 1
            if self.qs_ticks > 10:
                self.state = "SOD"
        self.plant.apply(self.axis, tau)

    def produce(self) -> None:
        self._refresh()
        super().produce()

    def _refresh(self) -> None:
        q, qd, tau = self.plant.joint(self.axis)
        k = self.units.joint_per_count()
        live = self._live
        live[(0x6041, 0)] = SW[self.state]
        live[(0x6061, 0)] = self.mode
        live[(0x6064, 0)] = round(q / k)
        live[(0x606C, 0)] = round(qd / k)
        live[(0x6077, 0)] = round(tau * self.units.motor_per_joint_torque() * 1e6 / self.rated)
        live[(0x603F, 0)] = self.error_code


class EmulatedIO(_Device):
    """A CiA 401 module: output byte 0x6200:1 (by RPDO) drives `on_output(bits)`;
    input byte 0x6000:1 (by TPDO) reads `inputs()`."""

    def __init__(self, network, node_id: int, eds: str, on_output, inputs):
        super().__init__(network, node_id, eds)
        self.on_output, self.inputs = on_output, inputs
        self.outputs = 0

    def on_write(self, index: int, subindex: int, value: int) -> None:
        if (index, subindex) == (0x6200, 1):
            self.outputs = value
            self.on_output(value)

    def on_pdo(self, index: int, subindex: int, value: int) -> None:
        self.on_write(index, subindex, value)

    def produce(self) -> None:
        self._live[(0x6000, 1)] = self.inputs() & 0xFF
        super().produce()


class SyncHub:
    """One SYNC = one plant step: every drive takes its torque, the plant steps, every
    device reports. Subscribed once to 0x80 on the devices' network."""

    def __init__(self, network, plant: Plant, devices: list[_Device], substeps: int = 1):
        self.plant, self.devices = plant, devices
        self.substeps = substeps      # plant steps per SYNC (SYNC period / plant timestep)
        self.syncs = 0
        self.lock = threading.Lock()
        network.subscribe(0x80, self._on_sync)

    def _on_sync(self, can_id, data, timestamp) -> None:
        with self.lock:
            for d in self.devices:
                if isinstance(d, EmulatedDrive):
                    d.apply_sync()
            self.plant.begin_sync(timestamp)
            for _ in range(self.substeps):
                self.plant.step()
            self.syncs += 1
            for d in self.devices:
                d.produce()
