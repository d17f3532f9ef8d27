"""`motioncard`: torque outputs, encoder inputs and digital I/O of a motion card,
behind the small C ABI of `drivers/motioncard.h`, loaded with ctypes.

An integrator writes one thin shared library implementing that header over the
card vendor's SDK and names it in the config (`library:`); this driver does the
units, the lifecycle and the faults:
- joint position from counts: q = direction · counts / counts_per_rev · 2π / gear_ratio
  (revolute), or · lead_m / gear_ratio (prismatic: lead_m per screw revolution);
- motor torque from joint torque (force): τ_m = direction · τ / gear_ratio, or
  direction · F · lead_m / (2π · gear_ratio);
- velocity: the filtered difference of positions over the card's own timestamps;
- the card's status bits and failed calls become named `MotionFault` flags in what
  `read` returns (the supervisor stops the cell); `write` never raises in the loop.

`motioncard` also serves the gripper's valve as one digital output of the same card
(`MotionCardGripper`), with an optional feedback input.
"""

from __future__ import annotations

import ctypes
import math
import threading
import time
from typing import ClassVar

from drivers.axes import AxisUnits
from drivers.base import GripperDriver, GripperState, JointState, MotionDriver, MotionFault
from drivers.errors import DeviceNotFound, DriverConfigError, DriverNotAvailable

ABI_VERSION = 1
MC_OK = 0
ST_ENABLED, ST_AMP_FAULT, ST_ENCODER_FAULT, ST_WATCHDOG, ST_ESTOP = 0x1, 0x2, 0x4, 0x8, 0x10
ERRORS = {-1: "bad argument", -2: "cannot open", -3: "I/O error", -4: "card fault",
          -5: "not allowed now"}


class _Card:
    """One opened card, shared by the motion and gripper drivers that name it."""

    _open: ClassVar[dict[tuple[str, str], _Card]] = {}
    _lock: ClassVar[threading.Lock] = threading.Lock()

    def __init__(self, library: str, options: str):
        try:
            lib = ctypes.CDLL(library)
        except OSError as e:
            raise DriverNotAvailable(f"motioncard: cannot load {library!r}: {e}") from None
        self.lib = lib
        try:
            self._bind(lib)
        except AttributeError as e:
            raise DriverConfigError(f"motioncard: {library} lacks a function of the ABI: "
                                    f"{e}") from None
        ver = lib.mc_abi_version()
        if ver != ABI_VERSION:
            raise DriverConfigError(f"motioncard: {library} implements ABI version {ver}, "
                                    f"this driver needs {ABI_VERSION} (drivers/motioncard.h)")
        self.handle = lib.mc_open(options.encode())
        if not self.handle:
            raise DeviceNotFound(f"motioncard: mc_open({options!r}) failed: "
                                 f"{lib.mc_last_error(None).decode(errors='replace')}")
        self.axes = lib.mc_axes(self.handle)
        self.users = 0
        self.key = (library, options)

    @staticmethod
    def _bind(lib) -> None:
        P = ctypes.c_void_p
        sig = {
            "mc_abi_version": (ctypes.c_int, []),
            "mc_open": (P, [ctypes.c_char_p]),
            "mc_close": (None, [P]),
            "mc_axes": (ctypes.c_int, [P]),
            "mc_enable": (ctypes.c_int, [P, ctypes.c_int]),
            "mc_read_encoders": (ctypes.c_int, [P, ctypes.POINTER(ctypes.c_int64), ctypes.c_int,
                                                ctypes.POINTER(ctypes.c_uint64)]),
            "mc_write_torques": (ctypes.c_int, [P, ctypes.POINTER(ctypes.c_double),
                                                ctypes.c_int]),
            "mc_write_dout": (ctypes.c_int, [P, ctypes.c_uint32, ctypes.c_uint32]),
            "mc_read_din": (ctypes.c_int, [P, ctypes.POINTER(ctypes.c_uint32)]),
            "mc_status": (ctypes.c_uint32, [P]),
            "mc_last_error": (ctypes.c_char_p, [P]),
        }
        for name, (res, args) in sig.items():
            fn = getattr(lib, name)
            fn.restype, fn.argtypes = res, args

    @classmethod
    def acquire(cls, library: str, options: str) -> _Card:
        with cls._lock:
            card = cls._open.get((library, options))
            if card is None:
                card = cls._open[(library, options)] = _Card(library, options)
            card.users += 1
            return card

    def release(self) -> None:
        with self._lock:
            self.users -= 1
            if self.users <= 0:
                self.lib.mc_close(self.handle)
                self._open.pop(self.key, None)

    def error(self, code: int) -> str:
        return (f"{ERRORS.get(code, code)}: "
                f"{self.lib.mc_last_error(self.handle).decode(errors='replace')}")


def _status_flags(st: int, active: bool) -> MotionFault:
    f = MotionFault.NONE
    if st & ST_AMP_FAULT:
        f |= MotionFault.DRIVE_FAULT
    if st & ST_ENCODER_FAULT:
        f |= MotionFault.STATE_STALE
    if st & ST_WATCHDOG:
        f |= MotionFault.HEARTBEAT_LOST
    if st & ST_ESTOP:
        f |= MotionFault.EMERGENCY
    if active and not st & ST_ENABLED:
        f |= MotionFault.DISABLED
    return f


class MotionCard(MotionDriver):
    def __init__(self, library: str = "", options: str = "", axes: list | None = None,
                 velocity_filter_s: float = 0.002, stale_s: float = 0.01):
        super().__init__()
        if not library:
            raise DriverConfigError("motioncard: `library` (the ABI shim's .so path) is needed")
        if not isinstance(axes, list) or len(axes) != self.n_axes:
            raise DriverConfigError(f"motioncard: `axes` must list {self.n_axes} axes, each "
                                    "{counts_per_rev, gear_ratio, direction, kind, lead_m}")
        self.library, self.options = str(library), str(options)
        self.specs = [AxisUnits.from_options(f"motioncard axes[{i}]", a)
                      for i, a in enumerate(axes)]
        self._k = [s.joint_per_count() for s in self.specs]
        self._m = [s.motor_per_joint_torque() for s in self.specs]
        self._vf = velocity_filter_s
        self._stale_s = stale_s
        self.card: _Card | None = None
        n = self.n_axes
        self._counts = (ctypes.c_int64 * n)()
        self._t_ns = ctypes.c_uint64()
        self._tau = (ctypes.c_double * n)()
        self._state = JointState()
        self._q_prev: list[float] | None = None
        self._t_prev = 0
        self._qd = [0.0] * n
        self._flags = MotionFault.NONE
        self._t_fresh = time.monotonic()

    def on_configure(self) -> None:
        card = _Card.acquire(self.library, self.options)
        if card.axes != self.n_axes:
            card.release()
            raise DriverConfigError(f"motioncard: the card has {card.axes} torque axes, the "
                                    f"robot {self.n_axes}")
        self.card = card
        r = card.lib.mc_read_encoders(card.handle, self._counts, self.n_axes, self._t_ns)
        if r != MC_OK:
            card.release()
            self.card = None
            raise DriverConfigError(f"motioncard: encoders cannot be read: {card.error(r)}")

    def on_activate(self) -> None:
        c = self.card
        r = c.lib.mc_enable(c.handle, 1)
        if r != MC_OK:
            raise DriverConfigError(f"motioncard: the amplifiers do not enable: {c.error(r)}")

    def on_deactivate(self) -> None:
        c = self.card
        for i in range(self.n_axes):
            self._tau[i] = 0.0
        c.lib.mc_write_torques(c.handle, self._tau, self.n_axes)
        c.lib.mc_enable(c.handle, 0)

    def on_cleanup(self) -> None:
        if self.card is not None:
            self.card.release()
            self.card = None

    def read(self, t: float) -> JointState:
        c, n, s = self.card, self.n_axes, self._state
        r = c.lib.mc_read_encoders(c.handle, self._counts, n, self._t_ns)
        flags = self._flags
        now = time.monotonic()
        if r == MC_OK:
            t_ns = self._t_ns.value
            q = [self._counts[i] * self._k[i] for i in range(n)]
            if self._q_prev is not None and t_ns > self._t_prev:
                dt = (t_ns - self._t_prev) * 1e-9
                a = dt / (self._vf + dt)
                for i in range(n):
                    self._qd[i] += a * ((q[i] - self._q_prev[i]) / dt - self._qd[i])
            if t_ns != self._t_prev:
                self._t_fresh = now
            self._q_prev, self._t_prev = q, t_ns
            s.q = tuple(q)
            s.qd = tuple(self._qd)
        else:
            flags |= MotionFault.BUS_ERROR
        s.age_s = now - self._t_fresh
        if s.age_s > self._stale_s and self.state.value == "active":
            flags |= MotionFault.STATE_STALE
        s.t_s = t
        s.faults = flags | _status_flags(c.lib.mc_status(c.handle),
                                         self.state.value == "active")
        return s

    def write(self, t: float, tau_nm) -> None:
        c, n = self.card, self.n_axes
        for i in range(n):
            self._tau[i] = tau_nm[i] * self._m[i]
        r = c.lib.mc_write_torques(c.handle, self._tau, n)
        # a failed write is reported by the next read, as a fault flag (never raised here)
        self._flags = MotionFault.NONE if r == MC_OK else MotionFault.BUS_ERROR
        self._state.tau_nm = tuple(tau_nm)


class MotionCardGripper(GripperDriver):
    """The valve on digital output `bit` of a motion card; jaw feedback on input
    `feedback_bit` when wired, else the command delayed by `switch_time_s`."""

    def __init__(self, library: str = "", options: str = "", bit: int = 0,
                 feedback_bit: int | None = None, switch_time_s: float = 0.035):
        super().__init__()
        if not library:
            raise DriverConfigError("motioncard gripper: `library` is needed")
        for name, b in (("bit", bit), ("feedback_bit", feedback_bit)):
            if b is not None and not (isinstance(b, int) and 0 <= b < 32):
                raise DriverConfigError(f"motioncard gripper: {name} must be 0..31, not {b!r}")
        if not (isinstance(switch_time_s, int | float) and 0 <= switch_time_s <= 1):
            raise DriverConfigError("motioncard gripper: switch_time_s must be in [0, 1] s")
        self.library, self.options = str(library), str(options)
        self.mask = 1 << bit
        self.fb_mask = None if feedback_bit is None else 1 << feedback_bit
        self.switch_s = float(switch_time_s)
        self.card: _Card | None = None
        self._state = GripperState(has_feedback=feedback_bit is not None)
        self._din = ctypes.c_uint32()
        self._t_switch = -math.inf
        self._cmd = False

    def on_configure(self) -> None:
        self.card = _Card.acquire(self.library, self.options)

    def on_cleanup(self) -> None:
        if self.card is not None:
            self.card.release()
            self.card = None

    def write(self, t: float, close: bool) -> None:
        close = bool(close)
        if close != self._cmd:
            self._cmd, self._t_switch = close, t
        c = self.card
        r = c.lib.mc_write_dout(c.handle, self.mask, self.mask if close else 0)
        self._state.fault = None if r == MC_OK else f"valve output: {c.error(r)}"

    def read(self, t: float) -> GripperState:
        s, c = self._state, self.card
        s.t_s = t
        s.commanded_closed = self._cmd
        if self.fb_mask is not None:
            r = c.lib.mc_read_din(c.handle, ctypes.byref(self._din))
            if r == MC_OK:
                s.closed = bool(self._din.value & self.fb_mask)
            else:
                s.fault = f"jaw feedback input: {c.error(r)}"
        else:
            # no switch wired: the jaws as the valve's switching time has them
            switched = t - self._t_switch >= self.switch_s
            s.closed = switched if self._cmd else not switched
        return s
