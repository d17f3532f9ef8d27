"""Drivers chosen by name in the config, found through entry points and imported only
when chosen — so a missing vendor SDK never breaks `import cellctl` (python-can's
lazy BACKENDS table is the model)."""

from __future__ import annotations

import importlib
import inspect
from importlib.metadata import entry_points

from drivers.errors import DriverConfigError, DriverNotAvailable

GROUPS = {"camera": "cellctl.drivers.camera", "motion": "cellctl.drivers.motion",
          "gripper": "cellctl.drivers.gripper"}
# The same table as pyproject.toml's entry points, for a source tree not installed.
BUILTIN = {
    "camera": {"pylon": "drivers.camera_pylon:PylonCamera",
               "file": "drivers.camera_file:FileCamera",
               "sim": "drivers.camera_sim:SimCamera",
               "shm": "drivers.camera_shm:ShmCamera"},
    "motion": {"sim": "sim_backend.drivers:SimMotion",
               "motioncard": "drivers.motioncard:MotionCard",
               "canopen402": "drivers.canopen402:Canopen402"},
    "gripper": {"sim": "sim_backend.drivers:SimGripper",
                "motioncard": "drivers.motioncard:MotionCardGripper",
                "cia401": "drivers.cia401:Cia401Valve"},
}


def available(kind: str) -> dict[str, str]:
    if kind not in GROUPS:
        raise DriverNotAvailable(f"no driver kind {kind!r}; known: {', '.join(GROUPS)}")
    table = dict(BUILTIN.get(kind, {}))
    for ep in entry_points(group=GROUPS[kind]):
        table[ep.name] = ep.value
    return table


def driver_class(kind: str, name: str):
    table = available(kind)
    if name not in table:
        raise DriverNotAvailable(f"no {kind} driver {name!r}; known: {', '.join(sorted(table))}")
    module, _, attr = table[name].partition(":")
    try:
        return getattr(importlib.import_module(module), attr)
    except ImportError as e:
        raise DriverNotAvailable(f"{kind} driver {name!r} cannot be loaded: {e}") from None


def make(kind: str, name: str, /, **options):
    """A driver from its config options; an option it does not take is named."""
    cls = driver_class(kind, name)
    params = inspect.signature(cls.__init__).parameters
    if not any(p.kind is p.VAR_KEYWORD for p in params.values()):
        unknown = sorted(set(options) - set(params) - {"self"})
        if unknown:
            known = ", ".join(n for n in params if n != "self")
            raise DriverConfigError(f"{kind} driver {name!r} has no option "
                                    f"{', '.join(unknown)} (options: {known})")
    return cls(**options)
