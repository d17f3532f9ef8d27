"""Faults as named data (libfranka's errors), and the exception that carries them
with the flight recorder's last cycles (libfranka's ControlException).

Two kinds:
- cell faults stop the cell: torque ramped to zero, drives disabled, recovery only
  on an explicit reset;
- cable faults reject the cable in hand (its wires could not be seated within the
  retry budget, or its cycle took too long) and the line goes on.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from cellctl.errors import CellctlError

# Name → what it means; the index is the code carried through shared memory.
CELL_FAULTS: dict[str, str] = {
    "deadline_miss": "the control loop missed loop.max_missed_in_row deadlines in a row",
    "drive_fault": "a drive reported FAULT",
    "heartbeat_lost": "a drive's heartbeat stopped",
    "bus_error": "the fieldbus reported an error",
    "state_stale": "the drives' state stopped updating",
    "joint_limit": "a joint left its configured range",
    "torque_limit": "a measured torque exceeded the axis' limit",
    "following_error": "a drive tripped on following error or overload",
    "emergency": "a drive sent an emergency message",
    "drive_disabled": "a drive left operation enabled by itself (STO?)",
    "bad_frame": ("a drive's cyclic frame did not have the length of the PDO mapping "
                  "commissioned (another device on its COB-ID, or its mapping changed)"),
    "nonfinite_state": "a joint position or velocity was NaN or infinite",
    "nonfinite_torque": "the controller computed a NaN or infinite torque",
    "nonfinite_vision": "a wire estimate marked valid was NaN or infinite",
    "vision_lost": "no new camera frame for loop.vision_lost_s",
    "vision_process_died": "the vision process exited",
    "control_process_died": "the control process exited",
    "stop_requested": "a software stop was requested",
    "driver_error": "a driver raised an error in its cyclic part",
    "gripper_fault": ("the gripper's driver reported a fault: the valve output not sent, "
                      "the jaw switch's input missing, the I/O module's heartbeat or "
                      "frames not received"),
    "cycle_timeout": "a cable did not leave the cell within production.cycle_timeout_s",
    "start_not_taken": ("the control process did not begin a new cable within "
                        "production.cable_start_timeout_s"),
    "supervisor_error": "the supervisor met an error no state expects (see its traceback "
                        "in the log)",
}
CABLE_FAULTS: dict[str, str] = {
    "regrasp_limit": "a wire kept slipping out of the gripper",
    "reseat_limit": "a wire never stayed in its groove",
    "timeout": "the cable was not aligned within sim.max_time_s",
    "unseen": ("a wire to be grasped next was never seen within "
               "controller.grip.unseen_limit_s (hidden under the others?)"),
    "approach_limit": ("the gripper was sent to a wire for "
                       "controller.grip.approach_limit_s without shutting on it (its "
                       "sightings never held still)"),
}
FAULT_NAMES: tuple[str, ...] = (*CELL_FAULTS, *CABLE_FAULTS)
FAULT_CODE: dict[str, int] = {n: i + 1 for i, n in enumerate(FAULT_NAMES)}


@dataclass
class Fault:
    """One fault: `name` (FAULT_NAMES), the wire or axis it concerns, when."""

    name: str
    t_s: float
    arg: int | None = None          # the wire (cable faults) or axis it names
    detail: str = ""
    recorder: np.ndarray | None = field(default=None, repr=False)  # the last cycles

    @property
    def label(self) -> str:
        """`name` or `name:arg`, as `cellctl sim --json` reports it."""
        return self.name if self.arg is None else f"{self.name}:{self.arg}"

    @property
    def is_cable_fault(self) -> bool:
        return self.name in CABLE_FAULTS

    @property
    def meaning(self) -> str:
        return CELL_FAULTS.get(self.name) or CABLE_FAULTS.get(self.name, "")

    @classmethod
    def parse(cls, label: str, t_s: float, detail: str = "") -> Fault:
        """From a label such as 'regrasp_limit:2'."""
        name, _, arg = label.partition(":")
        return cls(name, t_s, int(arg) if arg.isdigit() else None, detail)

    def encode(self) -> tuple[float, float]:
        return float(FAULT_CODE.get(self.name, 0)), float(-1 if self.arg is None else self.arg)

    @classmethod
    def decode(cls, code: float, arg: float, t_s: float) -> Fault | None:
        c = int(code)
        if c <= 0 or c > len(FAULT_NAMES):
            return None
        a = int(arg)
        return cls(FAULT_NAMES[c - 1], t_s, None if a < 0 else a)


class ControlFault(CellctlError):
    """A fault of the running cell, with the flight recorder's last cycles attached."""

    def __init__(self, fault: Fault):
        self.fault = fault
        super().__init__(f"{fault.label} at t={fault.t_s:.3f} s: {fault.meaning}"
                         + (f" ({fault.detail})" if fault.detail else ""))
