"""A read-only view of a running runtime's shared memory, for the REST API and the
telemetry publisher: its own mapping and buffers, a lock for the threads that share
it, and nothing the control process could ever wait on (docs/design.md 4)."""

from __future__ import annotations

import contextlib
import threading
import time

import numpy as np

from cellctl.runtime.channels import state_block, timing_block, vision_block
from cellctl.runtime.histogram import hist_stats
from cellctl.runtime.supervision import Mode

# The PHASE_CODE order of cellctl.runtime.loop (a test keeps them equal): the view must
# not import the controller.
PHASES = ("wait", "grasp", "close", "manipulate", "release", "recover", "home", "fault")


class RuntimeView:
    def __init__(self, prefix: str, colors: list[str], same_process: bool = True):
        n = len(colors)
        self.colors = colors
        self._st = state_block(prefix, n, same_process=same_process)
        self._vi = vision_block(prefix, n, same_process=same_process)
        self._tm = timing_block(prefix, same_process=same_process)
        self._sbuf = np.zeros(self._st.layout.size)
        self._vbuf = np.zeros(self._vi.layout.size)
        self._lock = threading.Lock()
        self._closed = False

    def _get(self, layout, buf, name: str):
        off, size = layout.slots[name]
        v = buf[off:off + size]
        return float(v[0]) if size == 1 else [float(x) for x in v]

    def state(self) -> dict | None:
        """The newest tick: joint state, controller diagnostics, timing; None once closed."""
        with self._lock:
            if self._closed or not self._st.read_wait(self._sbuf):
                return None
            lay, b = self._st.layout, self._sbuf

            def g(name):
                return self._get(lay, b, name)

            phase = int(g("phase"))
            target = int(g("target"))
            return {
                "tick": int(g("tick")), "t_s": g("t_s"), "wall_mono_s": g("wall_s"),
                "age_ms": (time.monotonic() - g("wall_s")) * 1e3,
                "cable_id": int(g("cable_id")), "mode": Mode(int(g("mode"))).name.lower(),
                "phase": PHASES[phase] if 0 <= phase < len(PHASES) else str(phase),
                "target": self.colors[target] if 0 <= target < len(self.colors) else None,
                "gripper_closed": g("grip") > 0.5, "q": g("q"), "qd": g("qd"),
                "tau_nm": g("tau_nm"), "x_px": g("x_px"), "x_o_px": g("xo_px"), "V": g("V"),
                "w": g("w"), "a": g("a"), "late_us": g("late_us"), "compute_us": g("compute_us"),
                "late_1ms": int(g("late_1ms")), "missed_in_row": int(g("missed_in_row")),
                "frames": int(g("frames")), "ready": g("ready") > 0.5,
            }

    def vision(self) -> dict | None:
        """The estimator after the newest frame: each wire's tip, velocity and whether
        it was seen; None once closed."""
        with self._lock:
            if self._closed or not self._vi.read_wait(self._vbuf):
                return None
            lay, b = self._vi.layout, self._vbuf
            pos = self._get(lay, b, "pos")
            vel = self._get(lay, b, "vel")
            valid = self._get(lay, b, "valid")
            t_meas = self._get(lay, b, "t_meas")
            conf = self._get(lay, b, "confidence")
            if not isinstance(valid, list):
                valid, t_meas, conf = [valid], [t_meas], [conf]
            wires = []
            for i, c in enumerate(self.colors):
                seen = valid[i] > 0.5
                x, y = pos[2 * i], pos[2 * i + 1]
                finite = np.isfinite(x) and np.isfinite(y)
                wires.append({"color": c, "visible": bool(seen and finite),
                              "confidence": round(conf[i], 3),
                              "x": x if finite else None, "y": y if finite else None,
                              "vx_px_s": vel[2 * i] if np.isfinite(vel[2 * i]) else None,
                              "vy_px_s": vel[2 * i + 1] if np.isfinite(vel[2 * i + 1]) else None,
                              "t_meas_s": t_meas[i] if np.isfinite(t_meas[i]) else None})
            return {"frame": int(self._get(lay, b, "frame")),
                    "t_capture_s": self._get(lay, b, "t_capture"),
                    "cable_id": int(self._get(lay, b, "cable_id")), "wires": wires}

    def timing(self, histogram: bool = False) -> dict | None:
        """The control loop's wake-up lateness and tick compute time since it started
        (p50/p99/p99.9/max, ticks late by more than 1 ms); with `histogram`, the
        non-empty 1 µs bins of the lateness too (to take differences between reads)."""
        with self._lock:
            if self._closed:
                return None
            late = self._tm.field("late_hist").copy()     # counters: a torn read is harmless
            comp = self._tm.field("compute_hist").copy()
        out = {"ticks": int(late.sum()), "lateness_us": hist_stats(late),
               "compute_us": hist_stats(comp)}
        if histogram:
            nz = np.flatnonzero(late)
            out["lateness_hist"] = {int(i): int(late[i]) for i in nz}
        return out

    def close(self) -> None:
        with self._lock:
            if self._closed:
                return
            self._closed = True
            self._sbuf = self._vbuf = None
            for blk in (self._st, self._vi, self._tm):
                with contextlib.suppress(Exception):
                    blk.close()
