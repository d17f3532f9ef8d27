"""The simulated cell behind the driver contract (docs/design.md 5): `motion: sim` and
`gripper: sim`, as ros2_control's mock components stand behind the real interface.

The MuJoCo step is inside `SimMotion.write`: the control loop's write is what moves
the simulated plant on by one timestep, so the loop code is the same for the
simulated and the real cell. The gripper driver must therefore be written before
the motion driver in a cycle (the loop does so).

`inject(flags)` sets named fault flags in what `read` returns, for fault-injection
tests and for HIL; a real drive reports them by itself.
"""

from __future__ import annotations

from drivers.base import GripperDriver, GripperState, JointState, MotionDriver, MotionFault
from drivers.errors import DriverConfigError, DriverStateError
from sim_backend.cell import SimCell


class SimMotion(MotionDriver):
    def __init__(self, cell: SimCell | None = None):
        super().__init__()
        self.cell = cell
        self._faults = MotionFault.NONE
        self._state = JointState()

    def on_configure(self) -> None:
        if self.cell is None:
            raise DriverConfigError("motion driver 'sim': needs the simulated cell "
                                    "(created by the runtime, not from a config file)")

    def on_deactivate(self) -> None:
        if self.cell.world is not None:
            self.cell.world.write_torque((0.0, 0.0, 0.0))

    def inject(self, flags: MotionFault) -> None:
        self._faults = MotionFault(flags)

    def read(self, t: float) -> JointState:
        w = self.cell.world
        if w is None:
            raise DriverStateError("motion driver 'sim': no cable loaded")
        s = self._state
        s.t_s = w.t
        s.q, s.qd, s.tau_nm = w.arm_lists()   # lists of floats: no tuple built per tick
        s.faults = self._faults
        return s

    def write(self, t: float, tau_nm) -> None:
        w = self.cell.world
        w.write_torque(tau_nm)
        w.step()


class SimGripper(GripperDriver):
    def __init__(self, cell: SimCell | None = None):
        super().__init__()
        self.cell = cell
        self._state = GripperState(has_feedback=True)
        self._last: bool | None = None
        self._world = None

    def on_configure(self) -> None:
        if self.cell is None:
            raise DriverConfigError("gripper driver 'sim': needs the simulated cell "
                                    "(created by the runtime, not from a config file)")

    def write(self, t: float, close: bool) -> None:
        w = self.cell.world
        if close is not self._last or w is not self._world:   # the valve switches on a change
            self._last, self._world = close, w
            w.write_gripper(close)

    def inject(self, fault: str | None) -> None:
        """A gripper fault as a real driver reports it (fault-injection tests)."""
        self._state.fault = fault

    def read(self, t: float) -> GripperState:
        w = self.cell.world
        s = self._state
        s.t_s = w.t
        s.commanded_closed = w.gripper.commanded
        s.closed = w.gripper_closed
        return s
