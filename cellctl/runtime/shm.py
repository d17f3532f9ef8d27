"""Shared memory between the service's processes: latest value wins, no locks.

A `SharedBlock` is one `multiprocessing.shared_memory` segment holding a sequence
counter and named float64 fields. One process writes it, any number read it, as a
seqlock: the writer makes the counter odd, writes, makes it even; a reader copies
the fields and keeps the copy only if the counter was even and unchanged around the
copy. The writer never waits; a reader that meets a write in progress keeps its
previous copy (`read` returns False) instead of waiting (docs/design.md 4).

x86-64 keeps stores in program order, and numpy writes are plain stores, so the
counter's change is seen after the fields it guards. Integers travel as float64
(exact up to 2**53).
"""

from __future__ import annotations

import contextlib
from multiprocessing import resource_tracker, shared_memory

import numpy as np


class Layout:
    """Named float64 fields in order: name → (offset, size)."""

    def __init__(self, fields: list[tuple[str, int]]):
        self.slots: dict[str, tuple[int, int]] = {}
        off = 0
        for name, size in fields:
            if name in self.slots:
                raise ValueError(f"field {name!r} twice in a shared-memory layout")
            self.slots[name] = (off, size)
            off += size
        self.size = off

    def view(self, data: np.ndarray, name: str) -> np.ndarray:
        off, size = self.slots[name]
        return data[off:off + size]

    def offset(self, name: str) -> int:
        return self.slots[name][0]


class SharedBlock:
    HEADER = 8  # bytes: the uint64 sequence counter

    def __init__(self, name: str, layout: Layout, create: bool = False,
                 same_process: bool = False):
        self.layout = layout
        nbytes = self.HEADER + 8 * max(1, layout.size)
        self.name = name
        self._owner = create
        if create:
            with contextlib.suppress(FileNotFoundError):
                stale = shared_memory.SharedMemory(name=name)
                stale.close()
                stale.unlink()
            self.shm = shared_memory.SharedMemory(name=name, create=True, size=nbytes)
        else:
            self.shm = shared_memory.SharedMemory(name=name)
            # Only the creator unlinks. Python 3.11 registers every attach with this
            # process' resource tracker, which would unlink the segment at our exit —
            # unless the creator is this very process (a reader beside it), whose
            # registration must stay for its own unlink.
            if not same_process:
                with contextlib.suppress(Exception):
                    resource_tracker.unregister(self.shm._name, "shared_memory")
        buf = self.shm.buf
        self.seq = np.ndarray((1,), np.uint64, buffer=buf, offset=0)
        self.data = np.ndarray((max(1, layout.size),), np.float64, buffer=buf,
                               offset=self.HEADER)
        if create:
            self.seq[0] = 0
            self.data[:] = 0.0

    # ---- the writer ---------------------------------------------------------------
    def begin(self) -> None:
        self.seq[0] += 1          # odd: a write is in progress

    def end(self) -> None:
        self.seq[0] += 1          # even: consistent

    def put(self, offset: int, values) -> None:
        """One consistent write of `values` at `offset` (a slice of the fields)."""
        self.seq[0] += 1
        self.data[offset:offset + len(values)] = values
        self.seq[0] += 1

    # ---- readers ----------------------------------------------------------------
    def version(self) -> int:
        return int(self.seq[0])

    def read(self, dst: np.ndarray) -> bool:
        """Copy the fields into dst if a consistent copy can be had now."""
        s1 = int(self.seq[0])
        if s1 & 1:
            return False
        np.copyto(dst, self.data)
        return int(self.seq[0]) == s1

    def read_wait(self, dst: np.ndarray, tries: int = 1000) -> bool:
        """For readers that may retry (not the control loop)."""
        return any(self.read(dst) for _ in range(tries))

    def field(self, name: str) -> np.ndarray:
        """A live view of one field (for a single writer's in-place writes)."""
        return self.layout.view(self.data, name)

    def close(self) -> None:
        # numpy views hold the buffer; drop them before closing the mapping
        self.seq = self.data = None
        with contextlib.suppress(BufferError):
            self.shm.close()
        if self._owner:
            with contextlib.suppress(FileNotFoundError):
                self.shm.unlink()


class EventRing:
    """A single-writer ring of fixed-width float64 rows in shared memory. Rows are
    written before the count that covers them; a reader that falls a whole ring
    behind is told how many rows it lost."""

    def __init__(self, name: str, width: int, capacity: int, create: bool = False):
        self.width, self.capacity = width, capacity
        self.block = SharedBlock(name, Layout([("count", 1), ("rows", width * capacity)]),
                                 create)
        self._count = self.block.field("count")
        self._rows = self.block.field("rows").reshape(capacity, width)
        self.read_pos = 0
        self.lost = 0

    def append(self, row) -> None:
        n = int(self._count[0])
        self._rows[n % self.capacity] = row
        self._count[0] = n + 1

    def read_new(self) -> list[np.ndarray]:
        n = int(self._count[0])
        if n - self.read_pos > self.capacity:
            self.lost += n - self.read_pos - self.capacity
            self.read_pos = n - self.capacity
        out = [self._rows[i % self.capacity].copy() for i in range(self.read_pos, n)]
        self.read_pos = n
        return out

    def close(self) -> None:
        self._count = self._rows = None
        self.block.close()
