"""Wire-tip estimator between 60 fps vision and the 1 kHz control loop.

Per wire an α-β filter on the image position, driven by the camera's own capture
timestamps: a detection that arrives 15 ms late still updates the state as of the
moment it was exposed, and `predict(t)` extrapolates to the control instant, so
the latency is compensated rather than seen as lag (docs/design.md 7). A detection farther
than `gate_px` from the prediction is held back: something may be covering part of
the wire (another wire carried across it, the gripper). Only when `confirm_frames`
detections in a row agree on the new place is the track restarted there (the wire
really moved: it slipped, escaped, or was pulled). A sighting held back does not
count as a sighting of the track: with nothing seen where it was, the old place goes
stale, so the controller does not go to grasp the wire there while it is seen
elsewhere. A track gone stale keeps the
place it was last measured at for this test: a wire lost for a while (a seated one
under wires laid over it later) is not moved by one confident misreading either.
A wire not detected in `stale_frames` consecutive frames is reported as NaN; until
then it is extrapolated for at most `horizon_frames` frame periods past its last
detection and held there (an occluded loose wire does not move by itself, and a
velocity estimated while the gripper's silhouette crept over its end would drift).

Direction. A detection may carry the wire's direction at its tip (a unit vector
towards the tip); the newest one measured is kept per wire (`dirs`), for the
controller to grasp the wire behind its tip. It is not filtered: the detector's
axis is fitted over several wire widths already, and a wire bends when it moves.

Carried wire. While the gripper holds wire i (`set_carrier(i)`), the tip moves with
the gripper, whose image position the loop knows every millisecond
(`record_gripper`). The estimator then filters the offset between each detection
and the gripper's position *at the detection's capture time* — a comparison with no
latency in it — and predicts x_i(t) = x(t) + offset. Camera lag disappears from
the held wire, and a wire that slips out shows as a growing offset at once.
The offset starts as where the wire was last seen against the gripper when it was
taken up (the jaws cover a tip held at its end: that sighting is the last true one).
A sighting "in the jaws" (`at_jaws`: the detector saw the wire run under the
gripper) says the wire is still held, not where its tip is: it keeps the offset —
unless the offset puts the tip well clear of the jaws (farther than `jaws_px` +
`gate_px` from their centre). The wire's end is then seen under the jaws and the
offset says it is out in the open, where the detector would have found it; when
`confirm_frames` such sightings agree, the tip is taken to be at the jaws. Without
this, an offset started wrong stays wrong for good: the controller carries a tip
that is not there, into a taut wire (cable 3 of the service, once in ~60 runs).
A sighting more than `gate_px` off the held position moves the offset only when
`confirm_frames` agree (one misread frame must not read as a slip).
"""

from __future__ import annotations

import math


class TipEstimator:
    def __init__(self, n_wires: int, frame_period_s: float, alpha: float = 0.6,
                 beta: float = 0.25, gate_px: float = 20.0, stale_frames: int = 6,
                 horizon_frames: float = 2.0, confirm_frames: int = 3,
                 jaws_px: float = 48.0):
        self.n = n_wires
        self.period = frame_period_s
        self.alpha, self.beta, self.gate = alpha, beta, gate_px
        self.stale_s = stale_frames * frame_period_s
        self.horizon_s = horizon_frames * frame_period_s
        self.confirm = confirm_frames
        self.clear_of_jaws2 = (jaws_px + gate_px) ** 2
        # Gripper image positions of the last ~0.25 s, one per control step (ring buffer).
        self._ring = 256
        self._gt = [-math.inf] * self._ring
        self._gx = [0.0] * self._ring
        self._gy = [0.0] * self._ring
        self.reset()

    @classmethod
    def from_config(cls, cfg, n_wires: int) -> TipEstimator:
        """The estimator of a cell: its camera's frame period, its gripper's size."""
        return cls(n_wires, 1.0 / cfg.camera.fps, jaws_px=cfg.vision.gripper_radius_px)

    def reset(self) -> None:
        n = self.n
        self.pos = [[math.nan, math.nan] for _ in range(n)]
        self.vel = [[0.0, 0.0] for _ in range(n)]
        self.t_meas = [-math.inf] * n   # capture time of each wire's state
        self.t_seen = [-math.inf] * n   # capture time of its last detection
        self._jump: list[list | None] = [None] * n   # [x, y, count] of a held-back jump
        self.out_pos = [[math.nan, math.nan] for _ in range(n)]
        self.out_vel = [[0.0, 0.0] for _ in range(n)]
        self.dirs = [[math.nan, math.nan] for _ in range(n)]
        self.carrier: int | None = None
        self.offset = [0.0, 0.0]
        self._offset_ok = False
        self._jaws_disagree = 0   # at-jaws sightings in a row against an offset clear of them
        # [x, y, count]: the carried wire's sightings beyond the gate at one image place
        self._lying: list | None = None
        self._left = False   # the carried wire was seen lying still: not carried after all
        self._gk = 0
        self._g_now = (0.0, 0.0, 0.0, 0.0, 0.0)

    def set_carrier(self, wire: int | None, t: float | None = None) -> None:
        """The wire the gripper holds from time t on (None: none; t None: now). Its
        offset starts from its last sighting against where the gripper was at t — at
        rest on it, just taken up (not where it is by the time a late frame says so)."""
        if wire != self.carrier:
            if self.carrier is not None:
                # its held-back jump was of its offset from the jaws, which means nothing
                # once it is let go: left pending, it was a doubt at home about a wire
                # seated well, and the wire was called out (unseen cable 67114: 1.4 s)
                self._jump[self.carrier] = None
            self.carrier = wire
            self._offset_ok = False
            self._jaws_disagree = 0
            self._lying = None
            self._left = False
            g = None if t is None else self._gripper_at(t)
            if g is None and self._gk:
                g = self._g_now[1:3]
            if wire is not None and math.isfinite(self.pos[wire][0]) and g is not None:
                self.offset[0] = self.pos[wire][0] - g[0]
                self.offset[1] = self.pos[wire][1] - g[1]
                self._offset_ok = True
            if wire is not None:
                self._jump[wire] = None

    def record_gripper(self, t: float, x: float, y: float, xd: float, yd: float) -> None:
        """The gripper's image position and velocity at control time t."""
        k = self._gk = (self._gk + 1) % self._ring
        self._gt[k], self._gx[k], self._gy[k] = t, x, y
        self._g_now = (t, x, y, xd, yd)

    def _gripper_at(self, t: float) -> tuple[float, float] | None:
        """The gripper's recorded image position at time t (linear interpolation)."""
        k = self._gk
        for _ in range(self._ring - 1):
            j = (k - 1) % self._ring
            if self._gt[j] <= t <= self._gt[k]:
                span = self._gt[k] - self._gt[j]
                f = (t - self._gt[j]) / span if span > 0 else 1.0
                return (self._gx[j] + f * (self._gx[k] - self._gx[j]),
                        self._gy[j] + f * (self._gy[k] - self._gy[j]))
            k = j
        return None

    def update(self, t_capture: float, tips, dirs=None, at_jaws=None) -> None:
        """One frame's detections, (N, 2) pixels, NaN rows for wires not seen; `dirs`
        (N, 2) their directions at the tip where measured (NaN rows: not); `at_jaws`
        (N,) true where the sighting is of the wire running under the gripper."""
        if dirs is not None:
            self._take_dirs(tips, dirs)
        a, b = self.alpha, self.beta
        for i, (zx, zy) in enumerate(tips):
            if not (math.isfinite(zx) and math.isfinite(zy)):
                # a frame that did not see the wire breaks a jump's run: a wire that
                # moved is seen where it went frame after frame, and a place seen only
                # every other frame is a misreading (unseen cable 72459: White, never
                # seen since the first frame, was read 110 px off its tip on three
                # frames out of five while the jaws closed on it; taken for its tip, it
                # was carried by an offset 5.5 mm wrong and released off its groove)
                self._jump[i] = None
                if i == self.carrier:
                    self._lying = None
                continue
            jaws = bool(at_jaws is not None and at_jaws[i])
            if i == self.carrier and not self._left:
                g = self._gripper_at(t_capture)
                if g is not None:
                    self._update_carried(i, t_capture, zx, zy, g, jaws)
                    continue
            if jaws:
                continue    # in jaws not (yet) carrying it: where its tip is, unknown
            p, v = self.pos[i], self.vel[i]
            dt = t_capture - self.t_meas[i]
            if not math.isfinite(p[0]) or dt <= 0:
                p[0], p[1], v[0], v[1] = zx, zy, 0.0, 0.0
            else:
                # a stale track is where the wire was last measured (no extrapolation):
                # a sighting far from it must be confirmed too — a seated wire lost
                # under wires laid over it later is not moved by one misread frame
                stale = dt > self.stale_s
                px, py = (p[0], p[1]) if stale else (p[0] + v[0] * dt, p[1] + v[1] * dt)
                rx, ry = zx - px, zy - py
                if rx * rx + ry * ry > self.gate * self.gate and i != self.carrier:
                    if self._jump_confirmed(i, zx, zy):
                        p[0], p[1], v[0], v[1] = zx, zy, 0.0, 0.0
                        self.t_meas[i] = self.t_seen[i] = t_capture
                    # a sighting held back is no sighting of the track: it must not keep
                    # an old place fresh, or the controller goes to grasp a wire there
                    # while it is seen elsewhere (unseen cable 198: pulled out of its
                    # groove, seen 120 px away, grasped at its groove)
                    continue
                self._jump[i] = None
                if stale:
                    p[0], p[1], v[0], v[1] = zx, zy, 0.0, 0.0
                else:
                    p[0], p[1] = px + a * rx, py + a * ry
                    v[0] += b / dt * rx
                    v[1] += b / dt * ry
            self.t_meas[i] = t_capture
            self.t_seen[i] = t_capture

    def jump_pending(self, i: int) -> bool:
        """Sightings of wire i beyond the gate wait for their confirmation."""
        return self._jump[i] is not None

    def _jump_confirmed(self, i: int, x: float, y: float) -> bool:
        """A sighting of wire i beyond the gate, at (x, y): True once `confirm_frames`
        in a row agree on that place (within the gate of each other)."""
        self._jump[i], confirmed = self._count_at(self._jump[i], x, y)
        return confirmed

    def _lying_confirmed(self, x: float, y: float) -> bool:
        """A sighting of the carried wire beyond the gate at image point (x, y): True
        once `confirm_frames` in a row agree on that place while the jaws move on. A
        wire the jaws did not take up lies still; its offset from moving jaws changes
        every frame and is never confirmed as a slip is (unseen cable 75094)."""
        self._lying, confirmed = self._count_at(self._lying, x, y)
        return confirmed

    def _count_at(self, run: list | None, x: float, y: float) -> tuple[list | None, bool]:
        """One more sighting at (x, y) for a run [x, y, count] of sightings that agree
        within the gate: (the run now, whether it reached `confirm_frames`; a
        confirmed run is spent, None)."""
        if run is None or (x - run[0]) ** 2 + (y - run[1]) ** 2 > self.gate ** 2:
            return [x, y, 1], False
        run[0], run[1], run[2] = x, y, run[2] + 1
        if run[2] >= self.confirm:
            return None, True
        return run, False

    def _leave_lying(self, i: int, t: float, x: float, y: float) -> None:
        """The carried wire lies still at (x, y): predicted there from now on, not with
        the jaws, until the gripper lets go (set_carrier); the controller finds its tip
        out of the jaws' reach and takes it again where it lies."""
        self._left = True
        self._jump[i] = None
        p, v = self.pos[i], self.vel[i]
        p[0], p[1], v[0], v[1] = x, y, 0.0, 0.0
        self.t_meas[i] = self.t_seen[i] = t

    def _update_carried(self, i: int, t: float, zx: float, zy: float, g, at_jaws: bool
                        ) -> None:
        """A sighting of the held wire: the offset from the jaws, filtered (module
        docstring); its position state follows the jaws."""
        off = self.offset
        if not at_jaws:
            self._jaws_disagree = 0
            ox, oy = zx - g[0], zy - g[1]
            if not self._offset_ok:
                off[0], off[1] = ox, oy
                self._offset_ok = True
            elif (ox - off[0]) ** 2 + (oy - off[1]) ** 2 <= self.gate * self.gate:
                self._jump[i] = None
                self._lying = None
                off[0] += self.alpha * (ox - off[0])
                off[1] += self.alpha * (oy - off[1])
            else:
                # confirmed at one offset from the jaws (it slipped and moves with them)
                # or at one place in the image (it was never taken up: it lies there)
                slipped = self._jump_confirmed(i, ox, oy)
                if self._lying_confirmed(zx, zy):
                    self._leave_lying(i, t, zx, zy)
                    return
                if slipped:
                    off[0], off[1] = ox, oy
        elif not self._offset_ok:
            return      # in the jaws, but where in them is not known yet
        elif off[0] * off[0] + off[1] * off[1] > self.clear_of_jaws2:
            self._jaws_disagree += 1
            if self._jaws_disagree >= self.confirm:
                off[0], off[1] = zx - g[0], zy - g[1]     # the sighting is the jaws
                self._jaws_disagree = 0
        else:
            self._jaws_disagree = 0
        p, v = self.pos[i], self.vel[i]
        p[0], p[1] = g[0] + off[0], g[1] + off[1]
        v[0] = v[1] = 0.0
        self.t_meas[i] = t
        self.t_seen[i] = t

    def _take_dirs(self, tips, dirs) -> None:
        for (zx, zy), (ux, uy), d in zip(tips, dirs, self.dirs, strict=True):
            c = zx + zy + ux + uy
            if c - c == 0.0:
                d[0], d[1] = ux, uy

    def predict(self, t: float) -> tuple[list, list]:
        """Positions and velocities at time t (preallocated lists, overwritten)."""
        for i in range(self.n):
            op, ov = self.out_pos[i], self.out_vel[i]
            p, v = self.pos[i], self.vel[i]
            if t - self.t_seen[i] > self.stale_s:
                op[0] = op[1] = math.nan
                ov[0] = ov[1] = 0.0
                continue
            if i == self.carrier and self._offset_ok and not self._left:
                tg, gx, gy, gxd, gyd = self._g_now
                dt = t - tg   # the gripper was recorded after the last control step
                op[0] = gx + gxd * dt + self.offset[0]
                op[1] = gy + gyd * dt + self.offset[1]
                ov[0], ov[1] = gxd, gyd
                continue
            dt = t - self.t_meas[i]
            if dt > self.horizon_s:
                dt = self.horizon_s
                ov[0] = ov[1] = 0.0
            else:
                ov[0], ov[1] = v[0], v[1]
            op[0], op[1] = p[0] + v[0] * dt, p[1] + v[1] * dt
        return self.out_pos, self.out_vel

    # ---- across processes: the vision process filters, the control loop predicts ----
    def export_state(self, pos: list, vel: list, t_meas: list, t_seen: list,
                     dirs: list | None = None) -> tuple:
        """Fill flat lists (2N, 2N, N, N[, 2N]) with the filter state; returns
        (carrier, offset_x, offset_y, offset_ok) of the carried-wire mode."""
        if dirs is not None:
            for i, (ux, uy) in enumerate(self.dirs):
                dirs[2 * i], dirs[2 * i + 1] = ux, uy
        for i in range(self.n):
            pos[2 * i], pos[2 * i + 1] = self.pos[i]
            vel[2 * i], vel[2 * i + 1] = self.vel[i]
            t_meas[i] = max(self.t_meas[i], -1e9)
            t_seen[i] = max(self.t_seen[i], -1e9)
        carrier = -1 if self.carrier is None else self.carrier
        carried = self._offset_ok and not self._left    # else predicted where it lies
        return carrier, self.offset[0], self.offset[1], 1.0 if carried else 0.0

    def load_state(self, pos, vel, t_meas, t_seen, carrier: int, offset_x: float,
                   offset_y: float, offset_ok: bool, dirs=None) -> None:
        """Take the filter state another estimator exported. The carried-wire offset
        is used only while both sides agree on the carrier (at a hand-over the other
        side has not filtered the new one yet)."""
        for i in range(self.n):
            p, v = self.pos[i], self.vel[i]
            p[0], p[1] = pos[2 * i], pos[2 * i + 1]
            v[0], v[1] = vel[2 * i], vel[2 * i + 1]
            self.t_meas[i] = t_meas[i]
            self.t_seen[i] = t_seen[i]
        if dirs is not None:
            for i, d in enumerate(self.dirs):
                d[0], d[1] = dirs[2 * i], dirs[2 * i + 1]
        mine = -1 if self.carrier is None else self.carrier
        self._offset_ok = bool(offset_ok) and carrier == mine
        self.offset[0], self.offset[1] = offset_x, offset_y
