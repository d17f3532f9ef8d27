"""One exception hierarchy for every driver (as python-can roots its in CanError),
itself under the project's root `cellctl.errors.CellctlError`."""

from cellctl.errors import CellctlError


class DriverError(CellctlError):
    """Base of every driver failure."""


class DriverNotAvailable(DriverError):
    """The driver, or the vendor SDK it needs, is not installed or not known."""


class DriverConfigError(DriverError):
    """The driver's options are wrong, or the device rejected them (name the field)."""


class DeviceNotFound(DriverError):
    """No device matches (serial number, address)."""


class DeviceLost(DriverError):
    """The device went away while active (cable pulled, power lost)."""


class DriverStateError(DriverError):
    """A lifecycle call in the wrong state (e.g. latest() before activate())."""
