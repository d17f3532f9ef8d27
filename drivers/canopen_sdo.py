"""What the CANopen drivers share: opening the bus, and commissioning over SDO with
every value read back (python-can + canopen; imported only by drivers that use them).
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


def open_network(bus_args: dict, who: str):
    """A canopen Network on the python-can bus the config names; DeviceNotFound if the
    bus cannot be opened."""
    import can
    import canopen

    net = canopen.Network()
    net.NOTIFIER_CYCLE = 0.1        # a quick disconnect: the listener wakes every 0.1 s
    try:
        net.connect(**bus_args)
    except (can.CanError, OSError, ValueError, ImportError) as e:
        raise DeviceNotFound(f"{who}: cannot open the CAN bus {bus_args}: {e}") from None
    no_delay(net.bus)
    return net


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
