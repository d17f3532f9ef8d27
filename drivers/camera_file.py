"""`file` camera: replay a folder of images (sorted by name) or a video file at the
configured frame rate — for offline runs, and for lines that record their camera.

latest() returns the frame that a camera started at activate() would be showing now
(by the wall clock, or by `clock` if given), looping at the end when `loop` is set.
"""

from __future__ import annotations

import time
from pathlib import Path

import cv2
import numpy as np

from drivers.base import CameraDriver, Frame
from drivers.errors import DriverConfigError, DriverStateError

IMAGE_SUFFIXES = {".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff"}


class FileCamera(CameraDriver):
    def __init__(self, path: str, fps: float = 60.0, pixel_format: str = "BayerBG8",
                 loop: bool = True, clock=time.monotonic):
        super().__init__()
        self.path = Path(path)
        self.fps = float(fps)
        self.pixel_format = pixel_format
        self.loop = loop
        self.clock = clock
        self._frames: list[np.ndarray] = []
        self._t0 = 0.0

    def on_configure(self) -> None:
        if self.fps <= 0:
            raise DriverConfigError(f"file camera: fps must be > 0 (got {self.fps})")
        raw = self.pixel_format.startswith("Bayer") or self.pixel_format == "Mono8"
        if self.path.is_dir():
            files = sorted(p for p in self.path.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
            if not files:
                raise DriverConfigError(f"file camera: no images in {self.path}")
            for p in files:
                img = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
                if img is None:
                    raise DriverConfigError(f"file camera: cannot read {p}")
                self._frames.append(self._checked(img, raw, p))
        elif self.path.is_file():
            cap = cv2.VideoCapture(str(self.path))
            if not cap.isOpened():
                raise DriverConfigError(f"file camera: cannot open video {self.path}")
            while True:
                ok, img = cap.read()
                if not ok:
                    break
                if raw:
                    img = img[..., 0].copy()  # a raw frame stored as grey video
                self._frames.append(img)
            cap.release()
            if not self._frames:
                raise DriverConfigError(f"file camera: no frames in {self.path}")
        else:
            raise DriverConfigError(f"file camera: {self.path} is neither a folder nor a file")

    def _checked(self, img: np.ndarray, raw: bool, p: Path) -> np.ndarray:
        if img.dtype != np.uint8:
            raise DriverConfigError(f"file camera: {p} has {img.dtype} pixels, expected 8-bit")
        if raw and img.ndim != 2:
            raise DriverConfigError(f"file camera: {p} has {img.shape[2]} channels but "
                                    f"pixel_format is {self.pixel_format} (one channel)")
        if not raw and img.ndim != 3:
            raise DriverConfigError(f"file camera: {p} is single-channel but pixel_format "
                                    f"is {self.pixel_format}")
        return img

    def on_activate(self) -> None:
        self._t0 = self.clock()

    def latest(self) -> Frame | None:
        if self.state.value != "active":
            raise DriverStateError("file camera: latest() before activate()")
        el = self.clock() - self._t0
        k = int(el * self.fps)
        n = len(self._frames)
        if k >= n and not self.loop:
            k = n - 1
        return Frame(self._frames[k % n], self._t0 + k / self.fps, k + 1, self.pixel_format)
