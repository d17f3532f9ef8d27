"""Where the control loop gets its wire tips: an estimator it can predict from at
its own tick time.

- `FeedWires`: in one process (`cellctl sim`, `bench cycle`): a camera feed whose
  frames due by now update a TipEstimator here.
- `SharedWires` (cellctl.runtime.channels): in the control process, the estimator
  state the vision process published into shared memory.

Both give `at(t, carried)` → (positions, velocities) at t, `dirs` (each wire's
direction at its tip, as last measured), `record_gripper` for the carried-wire
mode, `t_last_frame` for the supervisor, and for the verdict at home
(cellctl.runtime.verdict) `doubted` (the seated wires the vision doubts are still in
their grooves) and `t_last_exposure` (the newest delivered frame's exposure time).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from cellctl.vision.estimator import TipEstimator


class FeedWires:
    def __init__(self, feed, estimator: TipEstimator,
                 on_frame: Callable[[float, object], None] | None = None,
                 doubts: Callable[[], list[int]] | None = None):
        self.feed = feed
        self.est = estimator
        self.on_frame = on_frame     # (t_capture, truth) per delivered frame
        self.doubts = doubts         # the doubted wires after each frame (None: none)
        self.t_last_frame = 0.0
        self.t_last_exposure = -math.inf
        self.frames = 0
        self.doubted: list[int] = []
        self.fault_name: str | None = None   # never set: a feed in process has no link

    def reset(self, t: float) -> None:
        self.est.reset()
        self.t_last_frame = t
        self.t_last_exposure = -math.inf
        self.doubted = []

    def at(self, t: float, carried: int | None):
        est = self.est
        for t_cap, _fid, tips, truth in self.feed.poll(t):
            est.update(t_cap, tips[:, :2].tolist(), tips[:, 2:4].tolist(),
                       (tips[:, 4] > 0.5).tolist())
            self.t_last_frame = t
            self.t_last_exposure = t_cap
            self.frames += 1
            if self.doubts is not None:
                self.doubted = self.doubts()
            if self.on_frame is not None:
                self.on_frame(t_cap, truth)
        est.set_carrier(carried)
        return est.predict(t)

    @property
    def dirs(self) -> list:
        return self.est.dirs

    def record_gripper(self, t: float, x: float, y: float, xd: float, yd: float) -> None:
        self.est.record_gripper(t, x, y, xd, yd)


def nonfinite_valid(pos, valid) -> bool:
    """Some wire marked valid has a NaN or infinite position."""
    for (x, y), ok in zip(pos, valid, strict=True):
        if ok and not (math.isfinite(x) and math.isfinite(y)):
            return True
    return False


class SharedWires:
    """In the control process: the estimator state the vision process published,
    predicted to each tick here. A new record is copied only when its sequence
    number changed (one integer comparison per tick otherwise)."""

    def __init__(self, block, estimator: TipEstimator):
        self.block = block
        self.est = estimator
        n = estimator.n
        self._buf = np.zeros(block.layout.size)
        lay = block.layout
        self._o = {k: lay.slots[k] for k in lay.slots}
        self._version = -1
        self.t_last_frame = 0.0
        self.t_last_exposure = -math.inf
        self.frames = 0
        self.fault_name: str | None = None
        self.cable_id = -1.0
        self._n = n
        self._last_frame_id = -1.0
        # the seated wires the vision process doubts are still in their grooves
        self.doubted: list[int] = []

    def reset(self, t: float) -> None:
        self.est.reset()
        self.t_last_frame = t
        self.t_last_exposure = -math.inf
        self.fault_name = None
        self.doubted = []

    def _view(self, name: str) -> np.ndarray:
        off, size = self._o[name]
        return self._buf[off:off + size]

    def at(self, t: float, carried: int | None):
        est = self.est
        est.set_carrier(carried)
        v = self.block.version()
        if v != self._version and self.block.read(self._buf):
            self._version = v
            if self._view("cable_id")[0] == self.cable_id:
                self._load(t)
        return est.predict(t)

    def _load(self, t: float) -> None:
        frame = self._view("frame")[0]
        pos = self._view("pos").tolist()
        valid = self._view("valid").tolist()
        if nonfinite_valid(list(zip(pos[0::2], pos[1::2], strict=True)),
                           [v > 0.5 for v in valid]):
            self.fault_name = "nonfinite_vision"
            return
        off = self._view("offset")
        self.est.load_state(pos, self._view("vel").tolist(), self._view("t_meas").tolist(),
                            self._view("t_seen").tolist(), int(self._view("carrier")[0]),
                            float(off[0]), float(off[1]), self._view("offset_ok")[0] > 0.5,
                            self._view("dir").tolist())
        self.doubted = [i for i, d in enumerate(self._view("doubt")) if d > 0.5]
        self.t_last_exposure = float(self._view("t_capture")[0])
        if frame != self._last_frame_id:
            self._last_frame_id = frame
            self.t_last_frame = t
            self.frames += 1

    @property
    def dirs(self) -> list:
        return self.est.dirs

    def record_gripper(self, t: float, x: float, y: float, xd: float, yd: float) -> None:
        self.est.record_gripper(t, x, y, xd, yd)
