"""The camera's measurements of the wire tips, on a camera's clock.

Frames are exposed every 1/fps s and delivered `latency_s` (± jitter) later, as a
camera and its transport would. What a frame measures is either ground truth
projected through the camera with pixel noise ('--vision truth'), or whatever a
`measure(t)` callable returns — the rendered frame through the vision pipeline
('--vision pipeline'). Each wire's row is (x, y, ux, uy, at_jaws): its tip, the
unit direction of the wire at the tip (NaN where not measured), and 1 where it was
seen running under the gripper's jaws (cellctl.vision.pipeline.measurement_rows).
Camera faults (sim_backend.disturbances) drop frames, delay them, or hide one wire.
"""

from __future__ import annotations

import collections
import math

import numpy as np

from sim_backend.disturbances import CameraFault


class CameraFeed:
    def __init__(self, world, fps: float, latency_s: float, jitter_s: float, noise_px: float,
                 rng: np.random.Generator, faults: list[CameraFault] | None = None,
                 measure=None):
        self.world = world
        self.period = 1.0 / fps
        self.latency = latency_s
        self.jitter = jitter_s
        self.noise = noise_px
        self.rng = rng
        self.faults = faults or []
        self.next_capture = 0.0
        self.frame_id = 0
        self.pending: collections.deque = collections.deque()
        self.dropped = 0
        self.measure = measure   # t -> (N, 5) rows as above; None: truth + noise

    def poll(self, t: float) -> list[tuple[float, int, np.ndarray, np.ndarray]]:
        """Frames delivered by time t: (t_capture, frame_id, tips, truth_px); tips
        (N, 5): x, y px, the direction ux, uy at the tip, at_jaws."""
        while t + 1e-12 >= self.next_capture:
            self._capture(self.next_capture)
            self.next_capture += self.period
        out = []
        while self.pending and self.pending[0][0] <= t + 1e-12:
            out.append(self.pending.popleft()[1:])
        return out

    def _capture(self, t: float) -> None:
        self.frame_id += 1
        truth = self.world.tips_px()
        latency = self.latency + self.rng.uniform(-self.jitter, self.jitter)
        if any(f.kind == "drop" and f.active(t) for f in self.faults):
            self.dropped += 1
            return
        if self.measure is None:
            tips = np.hstack([truth + self.rng.normal(0.0, self.noise, truth.shape),
                              self.world.tip_dirs_px(), np.zeros((len(truth), 1))])
        else:
            tips = np.array(self.measure(t), float)
        for f in self.faults:
            if not f.active(t):
                continue
            if f.kind == "late":
                latency += f.extra_latency_s
            elif f.kind == "hide" and f.wire is not None:
                tips[f.wire] = math.nan
        item = (t + latency, t, self.frame_id, tips, truth)
        # keep delivery order (a late frame delays the ones behind it, as a queue would)
        if self.pending and self.pending[-1][0] > item[0]:
            item = (self.pending[-1][0], *item[1:])
        self.pending.append(item)
