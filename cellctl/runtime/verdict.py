"""When the service calls a cable done.

Eq. (8) going home (`Decision.HOME`: every a_i = 0, every wire seen inside its groove
region) says the controller takes the cable for aligned. On the simulated cell that was
wrong now and then: a seated wire lay out of its groove while its sightings there were
still unsure and being counted, or sure ones beyond the estimator's gate waited for
their confirmation — a fraction of a second from turning into an escape that sends the
arm back (unseen cable 1052: Black on the dark fixture, reported done with it out on
every run, while the loop in one process, running on past home, re-grasped it). So a
cable is done at home only when the vision process has no such doubt left, or when it
has waited `max_wait_s` (`loop.home_doubt_wait_s`) for one to resolve; an escape in
the meantime (any decision but home) takes the cable up again. Without doubt it costs
nothing.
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
        """At home, with no doubt left (or none resolved within max_wait_s)."""
        if self.since is None:
            return False
        return not doubt or t - self.since >= self.max_wait_s
