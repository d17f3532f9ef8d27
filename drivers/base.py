"""The driver contract (DESIGN.md 5): a ros2_control-like lifecycle, and the cyclic
part called only from the control loop. Faults are data in what `read` returns; an
unrecoverable fault raises a DriverError subclass."""

from __future__ import annotations

import abc
import enum
from dataclasses import dataclass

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
    image: np.ndarray       # raw Bayer (H, W) uint8, or BGR (H, W, 3)
    t: float                # exposure time, s (camera clock where it has one)
    id: int                 # the camera's frame counter
    pixel_format: str       # GenICam name: BayerBG8, BGR8, Mono8, ...


class CameraDriver(Lifecycle):
    """latest() → the newest frame (latest wins, never a queue), or None before the first."""

    @abc.abstractmethod
    def latest(self) -> Frame | None: ...
