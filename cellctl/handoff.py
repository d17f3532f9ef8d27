"""Telling the soldering machine that a cable is ready, by webhook (a POST of JSON to
the URL in `production.webhook_url`). Delivered from its own thread out of a bounded
queue, retried with exponential back-off; the cell never waits on it. The machine
answers over REST (POST /api/v1/handoff/soldered or /rejected)."""

from __future__ import annotations

import json
import queue
import threading
import urllib.error
import urllib.request
from collections.abc import Callable


class Webhook:
    BACKOFF_S = 0.25
    MAX_BACKOFF_S = 30.0

    def __init__(self, url: str, timeout_s: float, attempts: int,
                 log: Callable[[dict], None]):
        self.url = url
        self.timeout_s = timeout_s
        self.attempts = attempts
        self.log = log
        self.delivered = 0
        self.failed = 0
        self.dropped = 0
        self._q: queue.Queue = queue.Queue(maxsize=256)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="cellctl-webhook", daemon=True)
        self._thread.start()

    def offer(self, payload: dict) -> bool:
        try:
            self._q.put_nowait(payload)
            return True
        except queue.Full:
            self.dropped += 1
            return False

    def _post(self, payload: dict) -> None:
        body = json.dumps(payload).encode()
        req = urllib.request.Request(self.url, data=body, method="POST",
                                     headers={"Content-Type": "application/json"})
        with urllib.request.urlopen(req, timeout=self.timeout_s) as r:
            if r.status >= 300:
                raise urllib.error.HTTPError(self.url, r.status, "not accepted", r.headers, None)

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                payload = self._q.get(timeout=0.2)
            except queue.Empty:
                continue
            for k in range(self.attempts):
                try:
                    self._post(payload)
                    self.delivered += 1
                    break
                except (OSError, urllib.error.URLError) as e:
                    last = e
                    if self._stop.wait(min(self.BACKOFF_S * 2 ** k, self.MAX_BACKOFF_S)):
                        return
            else:
                self.failed += 1
                self.log({"event": "warning", "message": f"webhook {self.url}: cable "
                          f"{payload.get('cable_id')} not delivered after {self.attempts} "
                          f"attempts ({last})"})

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=1.0)
