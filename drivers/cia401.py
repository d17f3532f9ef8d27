"""`cia401`: the gripper's solenoid valve on a CANopen digital I/O module (CiA 401).

The valve is one bit of output byte 0x6200:1, sent by RPDO1 (event-driven, at once);
the jaw switch, where one is wired, one bit of input byte 0x6000:1, received by TPDO1
on each SYNC (the motion driver on the same bus sends it). configure() checks the
device type (profile 401), sets the producer heartbeat and writes the PDO mapping,
reading each value back; activate() starts the node. A module whose heartbeat is not
heard for `heartbeat_timeout_ms` (default 3 × `heartbeat_ms`) is a fault of read().
Without a feedback input the jaws are taken to follow the valve after `switch_time_s`.
Once active, its frames are taken off the bus by the control loop in read()
(`receive: loop`, the default; `thread`: canopen's listener thread, as while
commissioning), as in `canopen402`.
"""

from __future__ import annotations

import time

from drivers.base import GripperDriver, GripperState
from drivers.canopen_sdo import Commissioner, FrameIntake, check_receive, open_network
from drivers.errors import DriverConfigError, DriverNotAvailable


class Cia401Valve(GripperDriver):
    def __init__(self, interface: str = "socketcan", channel: str = "can0",
                 bitrate: int = 1_000_000, node_id: int = 10, eds: str = "",
                 output_bit: int = 0, feedback_bit: int | None = None,
                 switch_time_s: float = 0.035, heartbeat_ms: int = 100,
                 heartbeat_timeout_ms: int | None = None,
                 sdo_timeout_s: float = 0.3, stale_s: float = 0.1, base_dir: str | None = None,
                 bus_options: dict | None = None, receive: str = "loop",
                 frames_per_tick: int = 16):
        super().__init__()
        try:
            import canopen  # noqa: F401
        except ImportError as e:
            raise DriverNotAvailable(f"cia401: needs python-can and canopen ({e})") from None
        if not (isinstance(node_id, int) and 1 <= node_id <= 127):
            raise DriverConfigError(f"cia401: node_id must be 1..127, not {node_id!r}")
        for name, b in (("output_bit", output_bit), ("feedback_bit", feedback_bit)):
            if b is not None and not (isinstance(b, int) and 0 <= b <= 7):
                raise DriverConfigError(f"cia401: {name} must be 0..7, not {b!r}")
        from pathlib import Path

        p = Path(eds)
        if eds and not p.is_absolute() and base_dir:
            p = Path(base_dir) / p
        if not eds or not p.is_file():
            raise DriverConfigError(f"cia401: no EDS/DCF file {p if eds else '(eds not set)'}")
        self.eds = str(p)
        check_receive("cia401", receive, frames_per_tick)
        self.receive, self.frames_per_tick = receive, frames_per_tick
        self.intake: FrameIntake | None = None
        self.bus_args = {"interface": interface, "channel": channel, "bitrate": bitrate,
                         **(bus_options or {})}
        self.node_id = node_id
        self.mask = 1 << output_bit
        self.fb_mask = None if feedback_bit is None else 1 << feedback_bit
        self.switch_s = float(switch_time_s)
        if not (isinstance(heartbeat_ms, int) and 1 <= heartbeat_ms <= 65535):
            raise DriverConfigError(f"cia401: heartbeat_ms must be 1..65535 ms, not "
                                    f"{heartbeat_ms!r}")
        self.heartbeat_ms = heartbeat_ms
        self.hb_timeout_s = (heartbeat_timeout_ms or 3 * heartbeat_ms) / 1000.0
        self._hb_seen = 0.0      # the module's last heartbeat (or the activation)
        self.sdo_timeout_s = sdo_timeout_s
        self.stale_s = stale_s
        self.network = None
        self.node = None
        self._state = GripperState(has_feedback=feedback_bit is not None)
        self._inputs: tuple[float, int] | None = None
        self._out = 0
        self._cmd = False
        self._t_switch = -1e9
        self._next_refresh = 0.0
        self._valve_fault: str | None = None

    def on_configure(self) -> None:
        import can
        import canopen

        net = self.network = open_network(self.bus_args, "cia401", [self.node_id])
        self.intake = FrameIntake(net, self.receive, self.frames_per_tick)
        sdo = self.sdo = Commissioner("cia401")
        self.commissioned = sdo.done
        try:
            node = canopen.RemoteNode(self.node_id, canopen.import_od(self.eds, self.node_id))
            node.sdo.RESPONSE_TIMEOUT = self.sdo_timeout_s
            net.add_node(node)
            self.node = node
            node.nmt.send_command(0x80)
            dev = sdo.read(node, 0x1000, 0, "<I")
            if dev & 0xFFFF != 401:
                raise DriverConfigError(f"cia401 node {self.node_id}: device type "
                                        f"0x{dev:08X} is not a CiA 401 I/O module")
            sdo.write_verified(node, 0x1017, 0, "<H", self.heartbeat_ms)
            nid = self.node_id
            # the valve at once (event-driven), the inputs on each SYNC
            sdo.write_pdo(node, 0x1400, 0x1600, 0x200 + nid, [(0x6200, 1, 8)], 255)
            sdo.write_pdo(node, 0x1800, 0x1A00, 0x180 + nid, [(0x6000, 1, 8)], 1)
            net.subscribe(0x180 + nid, self._on_tpdo)
            net.subscribe(0x700 + nid, self._on_heartbeat)
        except BaseException:
            net.disconnect()
            self.network = None
            raise
        self._rpdo = can.Message(arbitration_id=0x200 + self.node_id, data=bytearray(1),
                                 is_extended_id=False)

    def _on_heartbeat(self, can_id, data, timestamp) -> None:
        self._hb_seen = time.monotonic()

    def _on_tpdo(self, can_id, data, timestamp) -> None:
        if data:
            self._inputs = (time.monotonic(), data[0])

    def on_activate(self) -> None:
        self.node.nmt.state = "OPERATIONAL"
        self._hb_seen = max(self._hb_seen, time.monotonic())
        self.intake.to_loop()

    def on_deactivate(self) -> None:
        """The valve is left as it is (a held wire is not dropped by a stop)."""

    def on_cleanup(self) -> None:
        if self.network is not None:
            self.network.disconnect()
            self.network = None

    def write(self, t: float, close: bool) -> None:
        close = bool(close)
        if close != self._cmd:
            self._cmd, self._t_switch = close, t
        out = (self._out | self.mask) if close else (self._out & ~self.mask)
        now = time.monotonic()
        if out != self._out or now >= self._next_refresh:
            self._out = out
            self._next_refresh = now + 0.1
            self._rpdo.data[0] = out
            try:
                self.network.bus.send(self._rpdo)
                self._valve_fault = None
            except Exception as e:
                self._valve_fault = f"valve output not sent: {e}"

    def read(self, t: float) -> GripperState:
        """The valve as commanded, the jaws as their switch (or the switching time) has
        them, and the fault of this moment — the last send's, a receive's, a jaw switch
        not heard — which clears when its cause does."""
        s = self._state
        s.fault = self._valve_fault
        intake = self.intake
        if intake is not None and intake.in_loop:
            failed = intake.drain()
            if failed is not None:
                s.fault = f"I/O module's frames not received: {failed}"
        now = time.monotonic()
        if now - self._hb_seen > self.hb_timeout_s:
            # without a jaw switch nothing else would show that the valve's commands
            # reach no one (a module unplugged, powered off)
            s.fault = (f"I/O module's heartbeat not heard for "
                       f"{self.hb_timeout_s * 1e3:.0f} ms")
        s.t_s = t
        s.commanded_closed = self._cmd
        if self.fb_mask is not None:
            inp = self._inputs
            if inp is None or now - inp[0] > self.stale_s:
                s.fault = "jaw feedback: no input PDO from the I/O module"
            else:
                s.closed = bool(inp[1] & self.fb_mask)
        else:
            switched = t - self._t_switch >= self.switch_s
            s.closed = switched if self._cmd else not switched
        return s


__all__ = ["Cia401Valve"]
