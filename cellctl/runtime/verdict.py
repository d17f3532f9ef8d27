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
"""

from __future__ import annotations


class HomeVerdict:
    def __init__(self, max_wait_s: float):
        self.max_wait_s = max_wait_s
        self.since: float | None = None     # when eq. (8) last went home

    def reset(self) -> None:
        self.since = None

    def decided(self, t: float, home: bool) -> None:
        """A decision of the sequencer: home starts the wait, any other ends it."""
        self.since = t if home else None

    def done(self, t: float, doubt: bool) -> bool:
        """At home, with no doubt left (any doubt, with no wait configured)."""
        if self.since is None:
            return False
        return not doubt or self.max_wait_s <= 0.0

    def overdue(self, t: float, doubt: bool) -> bool:
        """At home, with a doubt not resolved within max_wait_s: the doubted wires are
        to be called out (the caller's part), and the wait starts again at the next
        home."""
        if self.since is None or not doubt or self.max_wait_s <= 0.0:
            return False
        return t - self.since >= self.max_wait_s
