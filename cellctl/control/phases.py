"""What the controller is doing, and the decisions it reports."""

from __future__ import annotations

from enum import StrEnum


class Phase(StrEnum):
    WAIT = "wait"              # the target wire has not been seen yet: hold at home
    GRASP = "grasp"            # Level-I grasping: x_o = x_i, gripper open
    CLOSE = "close"            # at rest on the tip, valve closing
    MANIPULATE = "manipulate"  # Level-I manipulation: x_o = x_di, wire held
    RELEASE = "release"        # at the groove, valve opening, gripper held still
    RECOVER = "recover"        # valve opening after a lost wire or to re-align
    HOME = "home"              # every a_i = 0: x_o = x_r
    FAULT = "fault"            # output stage tripped: zero torque until reset()


class Decision(StrEnum):
    """Controller decisions, reported in `out.event` as (Decision, wire index)."""

    CLOSE_GRIPPER = "close_gripper"
    GRASPED = "grasped"
    LOST_GRIP = "lost_grip"
    SEATED = "seated"
    ESCAPED = "escaped"
    REALIGN = "realign"        # a held lower-priority wire is let go to re-align a higher one
    HOME = "home"
    FAULT = "fault"
