"""The driver contract (docs/design.md 5): a ros2_control-like lifecycle, and the cyclic
part called only from the control loop. Faults are data in what `read` returns; an
unrecoverable fault raises a DriverError subclass.

Lifecycle states, as ros2_control's hardware interface names them:
- UNCONFIGURED: constructed from options, nothing opened.
- INACTIVE: `configure()` connected, commissioned and verified the device (and
  failed loudly if it could not); it is ready but applies nothing (no torque).
- ACTIVE: `activate()` enabled it; the cyclic part (`read`/`write`, `latest`) may
  be called, from the control loop only.
- back to INACTIVE: `deactivate()` brought it to a controlled stop (torque off).
- `cleanup()` closes what `configure()` opened.
"""

from __future__ import annotations

import abc
import enum
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from drivers.errors import DriverStateError


class State(enum.Enum):
    UNCONFIGURED = "unconfigured"
    INACTIVE = "inactive"       # configured: connected, commissioned, verified
    ACTIVE = "active"
    FINALIZED = "finalized"


class Lifecycle(abc.ABC):
    """configure() → activate() → deactivate() → cleanup(), with the state checked."""

    def __init__(self) -> None:
        self.state = State.UNCONFIGURED

    def _require(self, *states: State) -> None:
        if self.state not in states:
            raise DriverStateError(f"{type(self).__name__}: {self.state.value}, needs "
                                   f"{' or '.join(s.value for s in states)}")

    def configure(self) -> None:
        self._require(State.UNCONFIGURED)
        self.on_configure()
        self.state = State.INACTIVE

    def activate(self) -> None:
        self._require(State.INACTIVE)
        self.on_activate()
        self.state = State.ACTIVE

    def deactivate(self) -> None:
        self._require(State.ACTIVE)
        self.on_deactivate()
        self.state = State.INACTIVE

    def cleanup(self) -> None:
        if self.state is State.ACTIVE:
            self.deactivate()
        if self.state is State.INACTIVE:
            self.on_cleanup()
        self.state = State.UNCONFIGURED

    @abc.abstractmethod
    def on_configure(self) -> None: ...

    def on_activate(self) -> None:  # noqa: B027 (optional hook)
        pass

    def on_deactivate(self) -> None:  # noqa: B027 (optional hook)
        pass

    def on_cleanup(self) -> None:  # noqa: B027 (optional hook)
        pass


@dataclass(frozen=True)
class Frame:
    """One camera frame: the one frame type of the project."""

    image: np.ndarray       # raw Bayer (H, W) uint8, or BGR (H, W, 3)
    t: float                # exposure time, s (camera clock where it has one)
    id: int                 # the camera's frame counter
    pixel_format: str       # GenICam name: BayerBG8, BGR8, Mono8, ...
    # what a simulated camera knows besides the picture (sim_backend.render.FrameTruth);
    # None from a real camera
    truth: Any = field(default=None, compare=False)


class MotionFault(enum.IntFlag):
    """Named fault flags of a motion driver's state (libfranka's `errors` as bits):
    `read` reports them; the supervisor stops the cell on any of them."""

    NONE = 0
    DRIVE_FAULT = 1          # a drive reports FAULT (CiA 402 statusword bit 3)
    HEARTBEAT_LOST = 2       # a drive's heartbeat stopped arriving
    BUS_ERROR = 4            # the fieldbus reports an error (bus-off, error passive)
    STATE_STALE = 8          # no fresh position from the device for too long
    JOINT_LIMIT = 16         # a joint left its range
    FOLLOWING_ERROR = 32     # the drive's own following-error or overload trip
    EMERGENCY = 64           # an EMCY that the drive did not follow with FAULT
    DISABLED = 128           # a drive left OPERATION ENABLED by itself (STO, say)
    BAD_FRAME = 256          # a cyclic frame unlike its commissioned mapping (its length)


@dataclass(slots=True)
class JointState:
    """What `MotionDriver.read` returns: one flat record of named fields, SI units."""

    t_s: float = 0.0                          # when the state was sampled (loop clock)
    # sequences of floats (a driver may hand out a list or a tuple it owns)
    q: Sequence[float] = (0.0, 0.0, 0.0)      # rad, rad, m
    qd: Sequence[float] = (0.0, 0.0, 0.0)     # rad/s, rad/s, m/s
    tau_nm: Sequence[float] = (0.0, 0.0, 0.0)  # measured torque (N·m, N·m, N)
    age_s: float = 0.0                        # how old the newest device data is
    faults: MotionFault = MotionFault.NONE
    late_cycles: int = 0                      # cycles whose device data came late


@dataclass(slots=True)
class GripperState:
    """What `GripperDriver.read` returns."""

    t_s: float = 0.0
    commanded_closed: bool = False   # the valve output as last written
    closed: bool = False             # jaw feedback where there is a switch, else the
    #                                  command delayed by the valve's switching time
    has_feedback: bool = False
    fault: str | None = None


class CameraDriver(Lifecycle):
    """latest() → the newest frame (latest wins, never a queue), or None before the first."""

    @abc.abstractmethod
    def latest(self) -> Frame | None: ...


class MotionDriver(Lifecycle):
    """Torque-controlled axes: `read(t)` the newest state, `write(t, tau)` the command.

    Both are called once per cycle, from the control loop only, and never block: a
    device that answers late is reported through `JointState.age_s`/`late_cycles`."""

    n_axes = 3

    @abc.abstractmethod
    def read(self, t: float) -> JointState: ...

    @abc.abstractmethod
    def write(self, t: float, tau_nm) -> None: ...


class GripperDriver(Lifecycle):
    """The gripper's valve: `write(t, close)` and `read(t)`."""

    @abc.abstractmethod
    def write(self, t: float, close: bool) -> None: ...

    @abc.abstractmethod
    def read(self, t: float) -> GripperState: ...
