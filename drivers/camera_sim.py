"""`sim` camera: the simulated cell's camera behind the camera driver contract.

It renders the world (sim_backend.render) as exposed at the last 1/fps boundary of
the world's clock, once per frame, so latest() costs nothing between frames.
"""

from __future__ import annotations

from drivers.base import CameraDriver, Frame
from drivers.errors import DriverConfigError, DriverStateError


class SimCamera(CameraDriver):
    def __init__(self, world=None, renderer=None, fps: float = 60.0):
        super().__init__()
        self.world, self.renderer, self.fps = world, renderer, float(fps)
        self._frame: Frame | None = None
        self._k = -1

    def on_configure(self) -> None:
        if self.world is None or self.renderer is None:
            raise DriverConfigError("sim camera: needs the simulated world and its renderer "
                                    "(created by the sim backend, not from a config file)")

    def latest(self) -> Frame | None:
        if self.state.value != "active":
            raise DriverStateError("sim camera: latest() before activate()")
        k = int(self.world.t * self.fps + 1e-9)
        if k != self._k:
            self._k = k
            f = self.renderer.render(self.world, k / self.fps)
            self._frame = Frame(f.image, f.t, k + 1, f.pixel_format)
        return self._frame
