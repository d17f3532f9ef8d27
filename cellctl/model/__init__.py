"""Robot and camera models: closed-form, SI units, no I/O."""

from cellctl.model.camera import PinholeCamera
from cellctl.model.scara import ScaraArm, ScaraParams
from cellctl.model.visual_robot import VisualRobot, pinv_2x3

__all__ = ["PinholeCamera", "ScaraArm", "ScaraParams", "VisualRobot", "pinv_2x3"]
