"""What the CANopen drivers share: opening the bus, who takes frames off it, and
commissioning over SDO with every value read back (python-can + canopen; imported
only by drivers that use them).
"""

from __future__ import annotations

import contextlib
import socket
import struct

from drivers.errors import DeviceNotFound, DriverConfigError


def no_delay(bus) -> None:
    """Over python-can-remote (a WebSocket), send each small frame at once: without
    TCP_NODELAY, Nagle's algorithm meets delayed ACKs and holds frames for ~40 ms."""
    sock = getattr(bus, "socket", None)
    if isinstance(sock, socket.socket):
        with contextlib.suppress(OSError):
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)


# Interfaces whose receive filters act outside this process: socketcan's in the kernel,
# python-can-remote's in the server. Elsewhere python-can may filter in software, and
# then a `recv(0)` that meets a frame filtered out returns None with more queued —
# the loop would take that for an empty bus and fall behind (FrameIntake.drain).
FILTERED_OUTSIDE = ("socketcan", "remote")


def node_filters(node_ids) -> list[dict]:
    """python-can receive filters for every frame of these nodes (any function code,
    the node id in the low 7 bits: TPDOs, SDO answers, heartbeat, EMCY) and nothing
    else: the bus reader never wakes for another device's frames or another master's
    — over HIL that was half of what it took (the I/O module's driver received every
    drive's TPDOs, at ~25 µs a frame over python-can-remote)."""
    return [{"can_id": int(n), "can_mask": 0x7F, "extended": False} for n in node_ids]


def open_network(bus_args: dict, who: str, node_ids=()):
    """A canopen Network on the python-can bus the config names — where the interface
    filters outside this process, receiving only the frames of `node_ids` (unless the
    config's bus options give `can_filters`); DeviceNotFound if the bus cannot be
    opened."""
    import can
    import canopen

    net = canopen.Network()
    net.NOTIFIER_CYCLE = 0.1        # a quick disconnect: the listener wakes every 0.1 s
    if node_ids and "can_filters" not in bus_args and bus_args.get("interface") in FILTERED_OUTSIDE:
        bus_args = {**bus_args, "can_filters": node_filters(node_ids)}
    try:
        net.connect(**bus_args)
    except (can.CanError, OSError, ValueError, ImportError) as e:
        raise DeviceNotFound(f"{who}: cannot open the CAN bus {bus_args}: {e}") from None
    no_delay(net.bus)
    return net


RECEIVE_MODES = ("loop", "thread")


def check_receive(who: str, receive: str, frames_per_tick: int) -> None:
    if receive not in RECEIVE_MODES:
        raise DriverConfigError(f"{who}: receive must be one of {list(RECEIVE_MODES)}, "
                                f"not {receive!r}")
    if not (isinstance(frames_per_tick, int) and 1 <= frames_per_tick <= 1024):
        raise DriverConfigError(f"{who}: frames_per_tick must be 1..1024, not "
                                f"{frames_per_tick!r}")


class FrameIntake:
    """Who takes the received frames off the bus and hands them to canopen (its
    `Network.notify`, which calls the drivers' subscriptions).

    While a driver commissions, canopen's listener thread does: its SDO client waits
    for answers that only a reader of the bus delivers. Once the driver is active and
    `receive` is "loop", the control loop does it itself, at most `frames_per_tick`
    frames each tick (in the driver's `read`): the loop's process then has no bus thread
    to share the interpreter with. With a listener thread, the loop waited for the
    interpreter lock whenever the thread on the other core held it — and the whole time
    the host stalled that core meanwhile: over HIL its period jitter p99 went above 1.5x
    the C loop's beside it in 4 of 11 runs, read in the loop in none (docs/hil.md).
    `recv(0)` never waits for a frame; a burst beyond `frames_per_tick` stays queued for
    the next tick, which the state's age shows."""

    def __init__(self, net, receive: str, frames_per_tick: int):
        self.net = net
        self.receive = receive
        self.frames_per_tick = frames_per_tick
        self.in_loop = False

    def to_loop(self) -> None:
        """From now on the control loop reads the bus (`drain`)."""
        if self.receive == "loop" and not self.in_loop:
            if self.net.notifier is not None:
                self.net.notifier.stop(1.0)
            self.in_loop = True

    def to_thread(self) -> None:
        """A listener thread reads the bus again (for SDO: re-activation)."""
        import can

        if self.in_loop:
            net = self.net
            net.notifier = can.Notifier(net.bus, net.listeners, net.NOTIFIER_CYCLE)
            self.in_loop = False

    def drain(self) -> str | None:
        """The frames received since the last tick, to their subscribers; the error
        text if the bus failed."""
        if not self.in_loop:
            return None
        bus, notify = self.net.bus, self.net.notify
        for _ in range(self.frames_per_tick):
            try:
                msg = bus.recv(0.0)
            except Exception as e:       # any interface's failure to read (websocket too)
                return f"{type(e).__name__}: {e}"
            if msg is None:
                break
            notify(msg.arbitration_id, msg.data, msg.timestamp)
        return None


class Commissioner:
    """SDO for one driver: reads that name node and object when they fail, writes that
    are read back, and what was commissioned (`done[node][\"0xIIII:S\"] = value`)."""

    def __init__(self, who: str):
        self.who = who
        self.done: dict[int, dict[str, int]] = {}

    def read(self, node, index: int, sub: int, fmt: str) -> int:
        from canopen.sdo.exceptions import SdoAbortedError, SdoCommunicationError

        where = f"{self.who} node {node.id}"
        try:
            data = node.sdo.upload(index, sub)
        except SdoCommunicationError as e:
            raise DeviceNotFound(f"{where}: no answer reading 0x{index:04X}:{sub} "
                                 f"({e})") from None
        except SdoAbortedError as e:
            raise DriverConfigError(f"{where}: reading 0x{index:04X}:{sub} aborted: "
                                    f"{e}") from None
        size = struct.calcsize(fmt)
        if len(data) < size:
            raise DriverConfigError(f"{where}: 0x{index:04X}:{sub} gave {len(data)} bytes, "
                                    f"expected {size}")
        return struct.unpack_from(fmt, data)[0]

    def write_verified(self, node, index: int, sub: int, fmt: str, value: int) -> None:
        """Write one commissioning value and read it back; any difference fails."""
        from canopen.sdo.exceptions import SdoAbortedError, SdoCommunicationError

        what = f"{self.who} node {node.id}: 0x{index:04X}:{sub} = {value}"
        try:
            node.sdo.download(index, sub, struct.pack(fmt, value))
        except SdoCommunicationError as e:
            raise DriverConfigError(f"{what}: no answer ({e})") from None
        except SdoAbortedError as e:
            raise DriverConfigError(f"{what}: refused by the drive ({e})") from None
        except struct.error as e:
            raise DriverConfigError(f"{what}: does not fit the object ({e})") from None
        got = self.read(node, index, sub, fmt)
        if got != value:
            raise DriverConfigError(f"{what}: read back {got}")
        self.done.setdefault(node.id, {})[f"0x{index:04X}:{sub}"] = value

    def write_pdo(self, node, comm: int, mapping: int, cob: int, entries, trans: int) -> None:
        """A PDO's mapping (entries: (index, subindex, bits)), written as CiA 301 asks
        (disabled, emptied, filled, counted, enabled), then read back entry by entry."""
        from canopen.sdo.exceptions import SdoAbortedError, SdoCommunicationError

        what = f"{self.who} node {node.id}: PDO 0x{mapping:04X}"
        words = [(i << 16) | (s << 8) | b for i, s, b in entries]
        steps = [(comm, 1, "<I", cob | 0x80000000), (comm, 2, "<B", trans),
                 (mapping, 0, "<B", 0)]
        steps += [(mapping, k, "<I", w) for k, w in enumerate(words, 1)]
        steps += [(mapping, 0, "<B", len(entries)), (comm, 1, "<I", cob)]
        for index, sub, fmt, value in steps:
            try:
                node.sdo.download(index, sub, struct.pack(fmt, value))
            except (SdoCommunicationError, SdoAbortedError) as e:
                raise DriverConfigError(f"{what}: writing 0x{index:04X}:{sub} = 0x{value:X} "
                                        f"failed: {e}") from None
        got = [self.read(node, mapping, k, "<I") for k in range(1, len(entries) + 1)]
        n = self.read(node, mapping, 0, "<B")
        cob_back = self.read(node, comm, 1, "<I") & 0x9FFFFFFF
        trans_back = self.read(node, comm, 2, "<B")
        if n != len(entries) or got != words or cob_back != cob or trans_back != trans:
            raise DriverConfigError(
                f"{what}: the mapping did not verify (wrote {len(entries)} entries "
                f"{[hex(v) for v in words]} at COB-ID 0x{cob:X}, transmission type {trans}; "
                f"read back {n} {[hex(v) for v in got]} at 0x{cob_back:X}, type {trans_back})")
