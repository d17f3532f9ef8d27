"""The paper's two-level controller (eqs. 3–14), as a library with no I/O."""

from cellctl.control.controller import ControlOutput, TwoLevelController
from cellctl.control.phases import Decision, Phase

__all__ = ["ControlOutput", "Decision", "Phase", "TwoLevelController"]
