"""The one exception root of the project (python-can roots everything in CanError).

Every error cellctl raises on purpose derives from `CellctlError`: configuration
errors, driver errors (drivers.errors), calibration errors and the control faults
of the runtime. A caller that wants "anything cellctl refused" catches this one.
It imports nothing, so drivers and the simulated cell can use it without pulling
in any service part of cellctl.
"""


class CellctlError(Exception):
    """Base of every error cellctl raises on purpose."""
