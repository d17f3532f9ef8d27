"""When the service calls a cable done.

Eq. (8) going home (`Decision.HOME`: every a_i = 0, every wire seen inside its groove
region) says the controller takes the cable for aligned. On the simulated cell that was
wrong now and then: a seated wire lay out of its groove while its sightings there were
still unsure and being counted, or sure ones beyond the estimator's gate waited for
their confirmation — a fraction of a second from turning into an escape that sends the
arm back (unseen cable 1052: Black on the dark fixture, reported done with it out on
every run, while the loop in one process, running on past home, re-grasped it). So a
cable is done at home only when the vision process has no such doubt left. A doubt not
resolved within `max_wait_s` (`loop.home_doubt_wait_s`) is taken for what it says: the
doubted wire is called out of its groove and handled again, as an escape would be
(bounded by the sequencer's `reseat_limit`). Before, the cable was then done anyway,
and 1052 was still reported done with Black out whenever its escape came later than the
wait (3 of 3 runs on session eleven's machine). An escape in the meantime (any decision
but home) takes the cable up again; without doubt it costs nothing. `max_wait_s` 0: done
at home at once, doubt or not (the behaviour before any of this).

"No doubt" is only worth something about frames of the cell at home. Beside CPU hogs
the vision process ran behind the loop, and 1052 was still reported done with Black
out, at a home where no doubt had been raised yet: the newest frame then was taken
while the arm still hid the wire. So the absence of doubt counts only once the vision
has delivered frames exposed from `settle_s` (`loop.home_settle_s`) after eq. (8) went
home on; the cell in one process (`cellctl sim`, `bench cycle`) is judged the same way,
rather than by the simulator's truth.

Nor is one frame without doubt: it must last `clear_s` (`loop.home_clear_s`, three
frames at 60 fps). Black pulled out of the jaws and lying near the image's edge was
read at two places 17-19 px apart frame about frame, once sure; each reading started
its count again (cellctl.vision.pipeline.SteadySightings), the doubt lapsed for the
one frame between, and the cable was done with Black out (unseen cable 74166).
"""

from __future__ import annotations

import math
from collections.abc import Sequence


class HomeVerdict:
    def __init__(self, max_wait_s: float, settle_s: float = 0.0, clear_s: float = 0.0):
        self.max_wait_s = max_wait_s
        self.settle_s = settle_s
        self.clear_s = clear_s
        self.since: float | None = None     # when eq. (8) last went home
        self.clear_since: float | None = None   # no doubt on settled frames since

    @classmethod
    def from_config(cls, cfg) -> HomeVerdict:
        lp = cfg.loop
        return cls(lp.home_doubt_wait_s, lp.home_settle_s, lp.home_clear_s)

    def reset(self) -> None:
        self.since = self.clear_since = None

    def decided(self, t: float, home: bool) -> None:
        """A decision of the sequencer: home starts the wait, any other ends it."""
        self.since = t if home else None
        self.clear_since = None

    def done(self, t: float, doubt: bool, t_exposed: float = math.inf) -> bool:
        """At home, with no doubt left on frames exposed `settle_s` after home or later
        (`t_exposed`: the newest delivered frame's exposure), for `clear_s` without a
        break; with no wait configured, at once, doubt or not."""
        if self.since is None:
            return False
        if self.max_wait_s <= 0.0:
            return True
        if doubt or t_exposed < self.since + self.settle_s:
            self.clear_since = None
            return False
        if self.clear_since is None:
            self.clear_since = t
        return t - self.clear_since >= self.clear_s

    def overdue(self, t: float, doubt: bool) -> bool:
        """At home, with a doubt not resolved within max_wait_s: the doubted wires are
        to be called out (the caller's part), and the wait starts again at the next
        home."""
        if self.since is None or not doubt or self.max_wait_s <= 0.0:
            return False
        return t - self.since >= self.max_wait_s

    def judge(self, t: float, wires, ctrl) -> bool:
        """One tick's verdict at home: True when the cable is done; a doubt overdue
        calls the doubted wires out of their grooves on `ctrl`. `wires` gives
        `doubted` and `t_last_exposure` (cellctl.runtime.wires)."""
        doubted = wires.doubted
        if self.done(t, bool(doubted), wires.t_last_exposure):
            return True
        if self.overdue(t, bool(doubted)):
            for i in doubted:
                ctrl.call_out(i)
            self.reset()
        return False


def off_groove_px(cfg) -> float:
    """How far from its groove a seated wire's sightings are off it: as far as the seat
    check after release counts (`grip.seat_check_px`; its 0: eq. (7)'s region alone)."""
    return cfg.controller.grip.seat_check_px or cfg.controller.delta_II_px


def doubted_wires(seated: Sequence[bool], grooves_px, steady, est,
                  off_px: float) -> list[int]:
    """The seated wires that may be out of their grooves while the estimate does not
    say so yet: unsure sightings being counted more than `off_px` off the groove
    (`steady`: cellctl.vision.pipeline.SteadySightings), sure ones beyond the
    estimator's gate waiting for their confirmation, or none in the groove since the
    wire was seated while it was just seen far off it (`unseen_in_groove`)."""
    out = []
    for i, s in enumerate(seated):
        if not s:
            continue
        gx, gy = grooves_px[i]
        if (steady.counting_off(i, float(gx), float(gy), off_px) or est.jump_pending(i)
                or steady.unseen_in_groove(i)):
            out.append(i)
    return out
