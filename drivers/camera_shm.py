"""`shm` camera: frames another process writes into shared memory — the simulated
cell's camera in hardware-in-the-loop (`python -m sim_backend serve`).

Why not pylon's camera emulator for HIL: it replays image files from a folder at its
own pace, so the cell's frames would have to be written to disk and re-read, with no
way to stamp them with the exposure time of the simulated world; a shared-memory
block carries each rendered frame with its exposure time (host monotonic clock) and
id, exactly what `latest()` returns. The pylon driver itself is tested against the
emulator separately (tests/test_drivers_camera.py).

Layout: a seqlock counter (u64), then frame id (u64), exposure time (f64, host
`time.monotonic()`), width, height, channels (u32 each), a format code (u32: index in
FORMATS), then the image bytes. One writer (`ShmCameraWriter`), any readers.
"""

from __future__ import annotations

import contextlib
import struct
import time
from multiprocessing import resource_tracker, shared_memory

import numpy as np

from drivers.base import CameraDriver, Frame
from drivers.errors import DeviceLost, DeviceNotFound, DriverConfigError, DriverStateError

HEADER = struct.Struct("<QQdIIII")
FORMATS = ("BayerBG8", "BayerRG8", "BayerGB8", "BayerGR8", "BGR8", "Mono8")


class ShmCameraWriter:
    """The camera's side: `write(image, t, frame_id, pixel_format)`."""

    def __init__(self, name: str, width: int, height: int, channels: int = 1):
        size = HEADER.size + width * height * channels
        with contextlib.suppress(FileNotFoundError):
            old = shared_memory.SharedMemory(name=name)
            old.close()
            old.unlink()
        self.shm = shared_memory.SharedMemory(name=name, create=True, size=size)
        self.shape = (height, width) if channels == 1 else (height, width, channels)
        self.channels = channels
        self._seq = np.ndarray((1,), np.uint64, buffer=self.shm.buf)
        self._img = np.ndarray(self.shape, np.uint8, buffer=self.shm.buf, offset=HEADER.size)
        self._seq[0] = 0

    def write(self, image: np.ndarray, t: float, frame_id: int, pixel_format: str) -> None:
        if image.shape != self.shape:
            raise ValueError(f"frame {image.shape} is not the block's {self.shape}")
        self._seq[0] += 1
        struct.pack_into("<QdIIII", self.shm.buf, 8, frame_id, t, self.shape[1], self.shape[0],
                         self.channels, FORMATS.index(pixel_format))
        self._img[...] = image
        self._seq[0] += 1

    def close(self) -> None:
        self._seq = self._img = None
        self.shm.close()
        with contextlib.suppress(FileNotFoundError):
            self.shm.unlink()


class ShmCamera(CameraDriver):
    def __init__(self, name: str = "cellctl_hil_camera", stall_timeout_s: float = 0.5,
                 connect_timeout_s: float = 5.0):
        super().__init__()
        if not isinstance(name, str) or not name:
            raise DriverConfigError("shm camera: `name` (the shared-memory block) is needed")
        self.name = name
        self.stall_s = float(stall_timeout_s)
        self.connect_s = float(connect_timeout_s)
        self.shm = None
        self._last_id = -1
        self._frame: Frame | None = None
        self._t_new = 0.0

    def on_configure(self) -> None:
        deadline = time.monotonic() + self.connect_s
        while True:
            try:
                self.shm = shared_memory.SharedMemory(name=self.name)
                break
            except (FileNotFoundError, ValueError):
                # ValueError: the block exists but is not sized yet ("cannot mmap an
                # empty file": the writer creates it, then sets its size; a loaded
                # machine was seen opening it in between)
                if time.monotonic() > deadline:
                    raise DeviceNotFound(f"shm camera: no block {self.name!r} (is the HIL "
                                         "server running?)") from None
                time.sleep(0.05)
        with contextlib.suppress(Exception):   # the writer owns and unlinks the block
            resource_tracker.unregister(self.shm._name, "shared_memory")
        self._seq = np.ndarray((1,), np.uint64, buffer=self.shm.buf)

    def on_activate(self) -> None:
        self._t_new = time.monotonic()

    def on_cleanup(self) -> None:
        if self.shm is not None:
            self._seq = None
            with contextlib.suppress(BufferError):
                self.shm.close()
            self.shm = None

    def latest(self) -> Frame | None:
        if self.state.value != "active":
            raise DriverStateError("shm camera: latest() before activate()")
        for _ in range(3):
            s1 = int(self._seq[0])
            if s1 & 1:
                continue
            fid, t, w, h, ch, fmt = struct.unpack_from("<QdIIII", self.shm.buf, 8)
            if fid == self._last_id or w == 0:
                break
            shape = (h, w) if ch == 1 else (h, w, ch)
            img = np.ndarray(shape, np.uint8, buffer=self.shm.buf, offset=HEADER.size).copy()
            if int(self._seq[0]) != s1:
                continue
            self._last_id = fid
            self._t_new = time.monotonic()
            self._frame = Frame(img, t, int(fid), FORMATS[fmt])
            return self._frame
        if time.monotonic() - self._t_new > self.stall_s:
            raise DeviceLost(f"shm camera {self.name!r}: no frame for {self.stall_s} s")
        return self._frame
