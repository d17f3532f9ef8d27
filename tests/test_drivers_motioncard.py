"""The motion-card driver against a loopback implementation of its C ABI, built
here with `cc` from drivers/native/mc_loopback.c: units, lifecycle, the gripper on
a digital output, and faults as named flags."""

import ctypes
import math
import shutil
import subprocess
import time
from pathlib import Path

import pytest

from drivers import registry
from drivers.base import MotionFault
from drivers.errors import DeviceNotFound, DriverConfigError, DriverNotAvailable

ROOT = Path(__file__).resolve().parent.parent
SRC = ROOT / "drivers" / "native" / "mc_loopback.c"
AXES = [{"counts_per_rev": 4096, "gear_ratio": 50, "direction": 1},
        {"counts_per_rev": 4096, "gear_ratio": 30, "direction": -1},
        {"counts_per_rev": 2048, "gear_ratio": 1, "kind": "prismatic", "lead_m": 0.01}]

pytestmark = pytest.mark.skipif(shutil.which("cc") is None, reason="no C compiler (cc)")


def build(tmp: Path, name: str, *defs: str) -> str:
    out = tmp / name
    subprocess.run(["cc", "-O2", "-shared", "-fPIC", "-o", str(out), str(SRC), *defs],
                   check=True)
    return str(out)


@pytest.fixture(scope="module")
def lib(tmp_path_factory):
    return build(tmp_path_factory.mktemp("mc"), "libmc_loopback.so")


def motion(lib, options="axes=3 counts=4096 inertia=0.01", **kw):
    return registry.make("motion", "motioncard", library=lib, options=options, axes=AXES, **kw)


def hooks(lib):
    h = ctypes.CDLL(lib)
    h.mc_loopback_inject.argtypes = [ctypes.c_void_p, ctypes.c_uint32, ctypes.c_int]
    h.mc_loopback_torque.argtypes = [ctypes.c_void_p, ctypes.c_int]
    h.mc_loopback_torque.restype = ctypes.c_double
    return h


def test_torque_in_motor_units_and_positions_in_joint_units(lib):
    m = motion(lib)
    m.configure()
    m.activate()
    try:
        h = hooks(lib)
        m.write(0.0, (5.0, 3.0, 2.0 * math.pi))
        # shoulder: 5 N·m / gear 50; elbow reversed: −3/30; Z: F · lead / (2π · gear)
        assert h.mc_loopback_torque(m.card.handle, 0) == pytest.approx(0.1)
        assert h.mc_loopback_torque(m.card.handle, 1) == pytest.approx(-0.1)
        assert h.mc_loopback_torque(m.card.handle, 2) == pytest.approx(0.01)
        q_start = m.read(0.0).q            # read() returns the same record, updated
        for k in range(60):              # the loopback integrates over wall time
            m.write(k * 1e-3, (5.0, 3.0, 0.0))
            time.sleep(0.001)
        s1 = m.read(0.04)
        assert s1.faults == MotionFault.NONE
        # a positive joint torque moves the joint positive whatever the motor's direction
        assert s1.q[0] > q_start[0] and s1.q[1] > q_start[1]
        assert s1.qd[0] > 0.0
    finally:
        m.cleanup()


def test_gripper_on_a_digital_output_with_feedback(lib):
    g = registry.make("gripper", "motioncard", library=lib, options="axes=3", bit=3,
                      feedback_bit=3)
    g.configure()
    g.activate()
    try:
        assert not g.read(0.0).closed
        g.write(0.0, True)
        s = g.read(0.001)
        assert s.commanded_closed and s.closed and s.has_feedback   # loopback wiring
        g.write(0.002, False)
        assert not g.read(0.003).closed
    finally:
        g.cleanup()


def test_gripper_without_feedback_follows_the_valve_time(lib):
    g = registry.make("gripper", "motioncard", library=lib, options="axes=3", bit=0,
                      switch_time_s=0.04)
    g.configure()
    g.activate()
    g.write(1.0, True)
    assert not g.read(1.02).closed and g.read(1.05).closed
    g.write(2.0, False)
    assert g.read(2.02).closed and not g.read(2.05).closed
    g.cleanup()


def test_card_faults_are_named_flags_and_failed_calls_are_bus_errors(lib):
    m = motion(lib)
    m.configure()
    m.activate()
    try:
        h = hooks(lib)
        h.mc_loopback_inject(m.card.handle, 0x2, 0)          # amplifier fault
        m.write(0.0, (0.0, 0.0, 0.0))
        f = m.read(0.001).faults
        assert f & MotionFault.DRIVE_FAULT and f & MotionFault.BUS_ERROR
        h.mc_loopback_inject(m.card.handle, 0x10, 0)         # emergency stop input
        assert m.read(0.002).faults & MotionFault.EMERGENCY
        h.mc_loopback_inject(m.card.handle, 0, 1)            # the card stops answering
        assert m.read(0.003).faults & MotionFault.BUS_ERROR
        h.mc_loopback_inject(m.card.handle, 0, 0)
        m.write(0.004, (0.0, 0.0, 0.0))
        assert m.read(0.005).faults == MotionFault.NONE
    finally:
        m.cleanup()


def test_disabled_amplifiers_while_active_are_reported(lib):
    m = motion(lib)
    m.configure()
    m.activate()
    m.card.lib.mc_enable(m.card.handle, 0)                  # behind the driver's back
    assert m.read(0.0).faults & MotionFault.DISABLED
    m.cleanup()


def test_open_and_abi_errors_are_typed_and_named(lib, tmp_path):
    with pytest.raises(DeviceNotFound, match="fail_open"):
        motion(lib, options="fail_open=1").configure()
    with pytest.raises(DriverNotAvailable, match="cannot load"):
        motion(str(tmp_path / "missing.so")).configure()
    v2 = build(tmp_path, "libmc_v2.so", "-DLOOPBACK_ABI=2")
    with pytest.raises(DriverConfigError, match="ABI version 2"):
        motion(v2).configure()
    with pytest.raises(DriverConfigError, match="robot 3"):
        motion(lib, options="axes=2").configure()
    with pytest.raises(DriverConfigError, match=r"axes\[1\]: direction must be 1 or -1"):
        registry.make("motion", "motioncard", library=lib,
                      axes=[AXES[0], {**AXES[1], "direction": 2}, AXES[2]])
    with pytest.raises(DriverConfigError, match=r"axes\[2\]: a prismatic axis needs lead_m"):
        registry.make("motion", "motioncard", library=lib,
                      axes=[AXES[0], AXES[1], {"counts_per_rev": 10, "kind": "prismatic"}])
    with pytest.raises(DriverConfigError, match="unknown option"):
        registry.make("motion", "motioncard", library=lib,
                      axes=[AXES[0], AXES[1], {**AXES[2], "pitch": 1}])
