"""The gripper command, which the paper leaves implicit, and the gates of eq. (5)/(8).

The paper's weights switch x_o the moment a region is entered; a solenoid gripper
needs time. The sequencer therefore
- closes only when the gripper is on the target's tip (≤ close_radius) and nearly at
  rest, and lets eq. (5) switch to manipulation (grip_ok) only after the valve's
  closing time (docs/design.md 7: a gripper that closes while moving misses the wire);
- keeps the held wire the target (hold, a_i = 1) until it is at its groove and the
  valve has opened, so the gripper does not carry it away from the groove;
- opens and re-grasps when w_i (eq. 4) stays below ½ for lost_window_s: the wire
  fell off (the time window stops camera lag from firing it falsely);
- reports a seated wire whose a_j (eq. 7) stays above ½ for escape_window_s as
  escaped, and lets go of a held wire as soon as eq. (8) has preferred another
  (higher-priority, escaped) wire for that long: Level-II priority, re-align first.
Everything else — which wire is the target, where the gripper goes — is eq. (8).
"""

from __future__ import annotations

import math

from cellctl.config import GripperLogicConfig
from cellctl.control.composite import CompositeState
from cellctl.control.phases import Decision, Phase

STALL_PROGRESS_PX = 2.0   # nearer to x_o by this much: the carry still moves (_blocked)


class _Progress:
    """A distance that should shrink: since when it has been above `done_px` and got
    no nearer by STALL_PROGRESS_PX (None: it is within `done_px`, or getting nearer)."""

    def __init__(self) -> None:
        self.since: float | None = None
        self.ref: float | None = None

    def stalled_for(self, t: float, d: float, done_px: float) -> float:
        if d <= done_px:
            self.since = self.ref = None
        elif self.ref is None or d < self.ref - STALL_PROGRESS_PX:
            self.since, self.ref = t, d        # far, but getting nearer
        return 0.0 if self.since is None else t - self.since


class GripSequencer:
    def __init__(self, n_wires: int, cfg: GripperLogicConfig):
        self.n = n_wires
        self.cfg = cfg
        self.close_r2 = cfg.close_radius_px ** 2
        self.seat_r2 = cfg.seat_tol_px ** 2
        self.check_r2 = cfg.seat_check_px ** 2 if cfg.seat_check_px > 0 else math.inf
        self.occl_r2 = cfg.occlusion_radius_px ** 2
        self.grip_ok = [False] * n_wires
        self.hold = [False] * n_wires
        self.defer = [False] * n_wires
        self.reset()

    def reset(self) -> None:
        self.phase = Phase.WAIT
        self.grip = False
        self.held: int | None = None
        self.t_mark = 0.0
        self.seated = [False] * self.n
        # seated, then seen off its groove by the seat check while eq. (7) still calls it
        # aligned: not aligned until it is seated again (the controller's a-gate)
        self.off_groove = [False] * self.n
        # let go before it was seated (to re-align another, or lost), until grasped
        # again; and of those, seen since outside eq. (7)'s region around its groove
        # (a_j above ½ for escape_window_s): not aligned until seated (`_strays`)
        self.dropped = [False] * self.n
        self.strayed = [False] * self.n
        self.stray_since: list[float | None] = [None] * self.n
        self.seen = [False] * self.n
        self.all_seen = False
        self.lost_since: float | None = None
        self._clear_stall()
        self.wait_since: float | None = None   # WAIT for a target never seen, since
        # GRASP: how long the gripper has been sent to each wire since its last grasp;
        # the wire and the time of the last step of the approach under way (None: none)
        self.approach_s = [0.0] * self.n
        self._approach_wire: int | None = None
        self._approach_t = 0.0
        # a wire held behind its tip: lost when its tip is farther than this from the
        # jaws (set by the controller at the grasp; 0: eq. (3) alone decides)
        self.reach_px = 0.0
        self.realign_since: float | None = None
        self.escape_since: list[float | None] = [None] * self.n
        self.home_reported = False
        self._esc_tick = 0
        self.losses = [0] * self.n  # lost grips per wire in this cable
        self.seats = [0] * self.n   # times each wire was released at its groove
        self.fault: str | None = None
        self._called_out: list[int] = []   # call_out(): escapes for the next steps
        # per wire: left where nothing but the vision can say where it lies — called out
        # of its groove, or let go on its way there — until grasped or seated again
        self.lost_track = [False] * self.n
        self.switches = 0  # counts gate changes: x_o may step there (no derivative across)
        for i in range(self.n):
            self.grip_ok[i] = False
            self.hold[i] = False
            self.defer[i] = False

    def _let_go(self, t: float, phase: Phase) -> None:
        i = self.held
        if i is not None:
            self.grip_ok[i] = False
            self.hold[i] = False
            self.dropped[i] = not self.seated[i]
        self.held = None
        self.grip = False
        for j in range(self.n):
            self.defer[j] = False
        self.lost_since = None
        self._clear_stall()
        self.realign_since = None
        self.phase = phase
        self.t_mark = t
        self.switches += 1

    def _outranked(self, t: float, target: int | None) -> bool:
        """Eq. (8) has preferred another wire than the held one for escape_window_s.

        hold[i] keeps a_i = 1 for the held wire, so only a higher-priority wire whose
        a_j rose (it left its groove) can outrank it: Level-II priority says go there."""
        if target == self.held:
            self.realign_since = None
            return False
        if self.realign_since is None:
            self.realign_since = t
        return t - self.realign_since >= self.cfg.escape_window_s

    def _escapes(self, t: float, st: CompositeState, x: float, y: float,
                 wires: list, grooves: list) -> int | None:
        """The highest-priority seated wire whose a_j has stayed above ½ long enough,
        or whose tip has stayed farther than `seat_check_px` from its groove (released
        short of it: the groove did not take it) — not counting wires whose groove and
        tip the gripper is working next to (occluded, the end seen cut short). A tip
        seen out in the open, clear of the gripper, counts even while the gripper is
        near its groove: it may be on its way to that very wire (unseen cables 62122,
        62242: Red lying 100 px from its groove, never called out, approached and
        dropped from eq. (8) in turn until the timeout)."""
        found = None
        win = self.cfg.escape_window_s
        occ2 = self.occl_r2
        for j in range(self.n):
            if not self.seated[j]:
                continue
            gx, gy = grooves[j]
            wx, wy = wires[j]
            groove_near = (gx - x) * (gx - x) + (gy - y) * (gy - y) < occ2
            # written so that an unseen tip (NaN) counts as near: hidden by the gripper
            tip_clear = (wx - x) * (wx - x) + (wy - y) * (wy - y) >= occ2
            if groove_near and not tip_clear:
                self.escape_since[j] = None
                continue
            off2 = (wx - gx) * (wx - gx) + (wy - gy) * (wy - gy)
            if st.raw_a[j] > 0.5 or off2 > self.check_r2:
                since = self.escape_since[j]
                if since is None:
                    self.escape_since[j] = t
                elif t - since >= win and found is None:
                    found = j
            else:
                self.escape_since[j] = None
        if found is not None:
            self._mark_escaped(found, off_groove=st.raw_a[found] <= 0.5)
        return found

    def _strays(self, t: float, st: CompositeState, wires: list, grooves: list) -> None:
        """Latch `strayed` for a wire not seated and not held whose a_j has stayed
        above ½, or whose tip has stayed farther than `seat_check_px` from its groove,
        for escape_window_s. Such a wire was let go near its groove (to re-align
        another, or lost) and is not aligned whatever eq. (7) later makes of its tip:
        left to eq. (7), a tip read in its region's transition band (a_j between 0.4
        and 0.9 from frame to frame) made x_o a blend of it and the next wire, the
        dominant term flipped between them every few frames, and the gripper grasped
        neither (unseen cable 73620: White let go 9 px from its groove to re-align
        Red, later read 24-29 px off; the cable timed out after 16 s). Nor is one
        beyond the seat check that eq. (7) counts in: x_o stayed between it and home,
        home was never reached at rest and the cable timed out (unseen cable 75037:
        Green let go at its groove as White escaped, read 23 px off, a_j below ½) —
        what a wire seated there would have been called out for."""
        win = self.cfg.escape_window_s
        for j in range(self.n):
            if not self.dropped[j] or self.strayed[j]:
                self.stray_since[j] = None
                continue
            (wx, wy), (gx, gy) = wires[j], grooves[j]
            off2 = (wx - gx) * (wx - gx) + (wy - gy) * (wy - gy)
            if st.raw_a[j] > 0.5 or off2 > self.check_r2:
                since = self.stray_since[j]
                if since is None:
                    self.stray_since[j] = t
                elif t - since >= win:
                    self.strayed[j] = True
                    self.switches += 1
            else:
                self.stray_since[j] = None

    def _mark_escaped(self, j: int, off_groove: bool) -> None:
        self.seated[j] = False
        self.off_groove[j] = off_groove
        self.escape_since[j] = None
        self.defer[j] = False  # an escaped wire may interrupt the held one
        self.switches += 1

    def call_out(self, j: int) -> None:
        """Take seated wire j for out of its groove at the next step, reported as its
        escape: something outside the sequencer (the service's verdict at home) holds
        it out. Not aligned until seated again, whatever eq. (7) makes of its tip."""
        if self.seated[j] and j not in self._called_out:
            self._called_out.append(j)

    def _take_called_out(self) -> int | None:
        """The next wire called out that is still seated (one per step: a step
        reports one decision), taken for out."""
        while self._called_out:
            j = self._called_out.pop(0)
            if self.seated[j]:
                self._mark_escaped(j, off_groove=True)
                self.lost_track[j] = True
                return j
        return None

    def update(self, t: float, x: float, y: float, speed: float, target: int | None,
               wires: list, grooves: list, known: list, st: CompositeState,
               gripper_closed: bool, home_dist2: float, approach: list | None = None,
               pushing: bool = False) -> tuple | None:
        """Advance one step; returns a (Decision, wire) the step made, or None.
        `wires`: the tips; `approach`: where each is grasped (None: at the tip);
        `pushing`: the last tick's torque was at its limit on some axis.

        First the bookkeeping every phase shares (wires seen for the first time, seated
        wires that escaped, let-go wires that strayed), then the phase's own step."""
        if not self.all_seen:
            self._first_sightings(known, st)
        # Escapes need a_j above ½ for escape_window_s (30 ms): a look every 4 steps
        # is as good, and the scan over every seated wire is the sequencer's costliest part.
        self._esc_tick += 1
        escaped = self._take_called_out()
        if escaped is None and (self._esc_tick >= 4 or self.phase is Phase.MANIPULATE):
            self._esc_tick = 0
            escaped = self._escapes(t, st, x, y, wires, grooves)
            self._strays(t, st, wires, grooves)
        event = (Decision.ESCAPED, escaped) if escaped is not None else None
        at_rest = speed <= self.cfg.rest_speed_px_s
        ph = self.phase
        if ph is Phase.CLOSE:
            return self._closing(t, target, gripper_closed, event)
        if ph is Phase.MANIPULATE:
            return self._manipulating(t, x, y, target, wires, grooves, st, at_rest, pushing,
                                      event)
        if ph is Phase.RELEASE:
            return self._releasing(t, gripper_closed, event)
        if ph is Phase.RECOVER and not self._recovered(t, gripper_closed):
            return event
        return self._free(t, x, y, target, wires if approach is None else approach, known,
                          at_rest, home_dist2, event)

    def _first_sightings(self, known: list, st: CompositeState) -> None:
        for i in range(self.n):
            if known[i] and not self.seen[i]:
                # A wire first seen inside its groove region counts as already aligned.
                self.seen[i] = True
                self.seated[i] = st.raw_a[i] < 0.5
                self.switches += 1      # the a-gates depend on what is seated
        self.all_seen = all(self.seen)

    # ---- one method per phase --------------------------------------------------------
    def _closing(self, t: float, target: int | None, gripper_closed: bool,
                 event: tuple | None) -> tuple | None:
        """CLOSE: the valve is closing on the target's tip."""
        cfg, i = self.cfg, self.held
        if self._outranked(t, target):
            self._let_go(t, Phase.RECOVER)
            return event or (Decision.REALIGN, i)
        if t - self.t_mark >= cfg.close_time_s and gripper_closed:
            self.approach_s[i] = 0.0
            self.grip_ok[i] = True
            self.hold[i] = True
            self.dropped[i] = self.strayed[i] = False
            self.lost_track[i] = False
            self.switches += 1
            self.phase = Phase.MANIPULATE
            self.lost_since = None
            self._clear_stall()
            return (Decision.GRASPED, i)
        if t - self.t_mark > 10.0 * cfg.close_time_s + 0.2:
            # The gripper never reported closed: open and try again.
            self._let_go(t, Phase.RECOVER)
            return (Decision.LOST_GRIP, i)
        return event

    def _manipulating(self, t: float, x: float, y: float, target: int | None, wires: list,
                      grooves: list, st: CompositeState, at_rest: bool, pushing: bool,
                      event: tuple | None) -> tuple | None:
        """MANIPULATE: the held wire is carried to its groove; lost, outranked or there."""
        cfg, i = self.cfg, self.held
        if self._outranked(t, target):
            # where it falls is not where its offset from the jaws put it: it may spring
            # back far (unseen cable 67403: 200 px, and seen there only unsure)
            self.lost_track[i] = True
            self._let_go(t, Phase.RECOVER)
            return event or (Decision.REALIGN, i)
        wx, wy = wires[i]
        if st.raw_w[i] < 0.5 or self._out_of_reach(x, y, wx, wy):
            if self.lost_since is None:
                self.lost_since = t
            elif t - self.lost_since >= cfg.lost_window_s:
                return self._lost(t, i)
        else:
            self.lost_since = None
        gx, gy = grooves[i]
        ex, ey = wx - gx, wy - gy
        if self._blocked(t, x, y, st, pushing, math.sqrt(ex * ex + ey * ey)):
            return self._lost(t, i)
        if ex * ex + ey * ey <= self.seat_r2 and at_rest:
            self.grip = False
            self.phase = Phase.RELEASE
            self.t_mark = t
        return event

    def _lost(self, t: float, i: int) -> tuple:
        """Let the held wire go to grasp it again; too many times is the cable's fault."""
        self._let_go(t, Phase.RECOVER)
        self.losses[i] += 1
        if self.losses[i] > self.cfg.max_regrasps:
            # The wire keeps slipping (out of reach, damaged, caught): stop rather than
            # loop; the supervisor reports it to the operator.
            self.fault = f"regrasp_limit:{i}"
        return (Decision.LOST_GRIP, i)

    def _clear_stall(self) -> None:
        """MANIPULATE's stall checks from scratch: the jaws far from x_o, the held tip
        far from its groove, each without getting nearer, and the torque at its limit
        (since)."""
        self.jaws_progress = _Progress()
        self.tip_progress = _Progress()
        self.pushing_since: float | None = None

    def _blocked(self, t: float, x: float, y: float, st: CompositeState,
                 pushing: bool, tip_to_groove_px: float) -> bool:
        """The carry has stopped short, for `stall_s`: the jaws farther than `stall_px`
        from x_o and no nearer by STALL_PROGRESS_PX since, the held wire's tip farther
        than `seat_tol_px` from its groove and no nearer either, or the torque at its
        limit on some axis all that time. In the service unseen cables 69935, 69942 and
        69946 were carried against something for 15 s, the shoulder at its limit
        (12 N·m), the arm still or shaking in place 90 px from x_o or 10 px, until the
        cable's timeout. Unseen cable 78497 held a wire whose tip was taken to lie
        285 px from the jaws (the estimate had jumped to a misreading while they shut,
        then lapsed): x_o came to rest on the jaws, and the tip, taken to move with
        them, stayed 31 px from its groove for 16 s, until the timeout."""
        limit = self.cfg.stall_s
        if limit <= 0.0:
            return False
        d = math.hypot(st.x_o[0] - x, st.x_o[1] - y)
        if not pushing:
            self.pushing_since = None
        elif self.pushing_since is None:
            self.pushing_since = t
        return (self.jaws_progress.stalled_for(t, d, self.cfg.stall_px) >= limit
                or self.tip_progress.stalled_for(t, tip_to_groove_px,
                                                 self.cfg.seat_tol_px) >= limit
                or (self.pushing_since is not None and t - self.pushing_since >= limit))

    def _out_of_reach(self, x: float, y: float, wx: float, wy: float) -> bool:
        r = self.reach_px
        return r > 0.0 and (wx - x) * (wx - x) + (wy - y) * (wy - y) > r * r

    def _releasing(self, t: float, gripper_closed: bool, event: tuple | None
                   ) -> tuple | None:
        """RELEASE: at the groove, the valve opening, the gripper held still."""
        cfg, i = self.cfg, self.held
        if t - self.t_mark >= cfg.open_time_s and not gripper_closed:
            # The target this step was chosen with the hold gate still on: the next
            # grasp is decided next step, by eq. (8) without it.
            self.seated[i] = True
            self.off_groove[i] = False
            self.lost_track[i] = False
            self.seats[i] += 1
            if self.seats[i] > cfg.max_regrasps + 1:
                # Released at its groove again and again, yet it never stays (groove
                # blocked or damaged, wire too short): stop instead of looping.
                self.fault = f"reseat_limit:{i}"
            self._let_go(t, Phase.GRASP)
            return (Decision.SEATED, i)
        return event

    def _recovered(self, t: float, gripper_closed: bool) -> bool:
        """RECOVER: the valve opening after a lost wire or to re-align; done when open."""
        if t - self.t_mark >= self.cfg.open_time_s and not gripper_closed:
            self.phase = Phase.GRASP
            return True
        return False

    def _wait_for(self, t: float, target: int) -> None:
        """WAIT for a target never seen: after `unseen_limit_s` the fault `unseen:i`. A
        wire hidden under the others from the sheath to its end is never found, and the
        cell waited for it until the cable's timeout (20 s in `cellctl sim`, 60 s in the
        service: unseen cable 68245, Red under Green all along)."""
        if self.wait_since is None:
            self.wait_since = t
        elif 0.0 < self.cfg.unseen_limit_s <= t - self.wait_since:
            self.fault = f"unseen:{target}"

    def _approach(self, t: float, target: int) -> None:
        """GRASP towards `target`: its time approached since its last grasp grows, and
        past `approach_limit_s` it is the fault `approach_limit:i`. A sighting that
        never holds still — a seated wire misread far from its groove, called out,
        then read at two places in turn, each made unsure as the jaws came near — sent
        the arm between them, and home and back, for 9 s and 16 s with no grasp to
        count, until the cable's timeout (unseen cables 78038, 77280)."""
        if self._approach_wire == target:
            self.approach_s[target] += t - self._approach_t
        self._approach_wire, self._approach_t = target, t
        if 0.0 < self.cfg.approach_limit_s <= self.approach_s[target]:
            self.fault = f"approach_limit:{target}"

    def _free(self, t: float, x: float, y: float, target: int | None, approach: list,
              known: list, at_rest: bool, home_dist2: float, event: tuple | None
              ) -> tuple | None:
        """Gripper open, nothing held (GRASP, HOME, WAIT): eq. (8) chooses where to go;
        close when on the target's grasp point and nearly at rest."""
        if target is None or known[target]:
            self.wait_since = None
        if target is None or not known[target]:
            self._approach_wire = None
        if target is None:
            self.phase = Phase.HOME
            if not self.home_reported and home_dist2 <= 4.0 and at_rest:
                self.home_reported = True
                return event or (Decision.HOME, None)
            return event
        self.home_reported = False
        if not known[target]:
            self.phase = Phase.WAIT
            self._wait_for(t, target)
            return event
        self.phase = Phase.GRASP
        self._approach(t, target)
        wx, wy = approach[target]
        ex, ey = x - wx, y - wy
        if ex * ex + ey * ey <= self.close_r2 and at_rest:
            self._approach_wire = None
            self.grip = True
            self.held = target
            self.phase = Phase.CLOSE
            self.t_mark = t
            # Higher-priority wires now wait for this one, unless one escapes its groove
            # (a groove that was blocked and comes free must not make us drop this wire).
            for j in range(target):
                self.defer[j] = True
            self.switches += 1
            return event or (Decision.CLOSE_GRIPPER, target)
        return event
