"""A Zenoh `state` subscriber for `cellctl bench service`, run as its own process (as a
dashboard would be): it keeps each sample's age until its standard input closes, then
prints one JSON object of latencies in ms.

    python -m cellctl.bench.state_probe ENDPOINT KEY SCHED_FIFO_PRIORITY

With a priority > 0 its Zenoh threads, and the thread zenoh-python runs its callback
on, are at that SCHED_FIFO priority, as a dashboard on the cell PC that wants the
samples in time would be set up; 0 is the normal scheduler, where on a busy PC a
wake-up can wait for the next scheduler tick (4 ms at HZ=250). Each probe is a process
of its own because two subscribers in one interpreter share its lock: the one at the
normal scheduler, preempted while it holds the lock, would hold the other back too.
"""

from __future__ import annotations

import json
import sys
import time

from cellctl.bench.stats import percentiles
from cellctl.telemetry import at_priority, raise_this_thread, subscriber_config


class StateLatency:
    def __init__(self, endpoint: str, key: str, sched_fifo_priority: int = 0):
        import zenoh

        self.tick_ms: list[float] = []
        self.sampled_ms: list[float] = []
        self.put_ms: list[float] = []
        self.priority = sched_fifo_priority
        self._callback_thread_raised = sched_fifo_priority <= 0
        self.session, self.refused = at_priority(
            sched_fifo_priority, lambda: zenoh.open(subscriber_config([endpoint])))
        self.sub = self.session.declare_subscriber(key, self._on)

    def _on(self, sample) -> None:
        now = time.monotonic()
        if not self._callback_thread_raised:
            # zenoh-python runs Python callbacks on a thread of its own, started on the
            # first sample: that thread is the last hop of every sample
            self._callback_thread_raised = True
            raise_this_thread(self.priority)
        d = json.loads(sample.payload.to_string())
        self.tick_ms.append((now - d["wall_mono_s"]) * 1e3)
        self.sampled_ms.append((now - d["sampled_mono_s"]) * 1e3)
        self.put_ms.append((now - d["put_mono_s"]) * 1e3)

    def latency(self) -> dict:
        """Tick → subscriber, the sampler's read → subscriber, put → subscriber (ms)."""
        return {**percentiles(self.tick_ms), "samples": len(self.tick_ms),
                "sched_fifo_priority": 0 if self.refused else self.priority,
                "from_sampling": percentiles(self.sampled_ms), "from_put": percentiles(self.put_ms)}

    def close(self) -> None:
        self.sub.undeclare()
        self.session.close()


def main(endpoint: str, key: str, priority: int) -> dict:
    probe = StateLatency(endpoint, key, priority)
    print(json.dumps({"event": "subscribed"}), flush=True)
    try:
        sys.stdin.read()                 # until the bench closes our standard input
    finally:
        probe.close()
    return probe.latency()


if __name__ == "__main__":
    ep, k, prio = sys.argv[1:4]
    print(json.dumps(main(ep, k, int(prio))), flush=True)
