"""OpenCV on the calling thread only.

OpenCV parallelises an operation over a pool of worker threads, one per CPU. Our
images are small windows or one 640×512 binned frame, so each operation is split
into slivers that cost more to hand out than to compute: alone on this 2-core
machine, the closed loop with rendering and detection took the same wall time with
the pool and 35 % more CPU time. The pool would also put vision work on the core the
1 kHz control process runs on (docs/runtime.md), and `bench cycle --jobs 2` would run
four busy threads on two cores. So every component that calls OpenCV in a hot path
turns the pool off.
"""

from __future__ import annotations

import cv2


def opencv_on_calling_thread() -> None:
    """No OpenCV worker threads in this process (process-wide and idempotent)."""
    if cv2.getNumThreads() != 0:
        cv2.setNumThreads(0)
