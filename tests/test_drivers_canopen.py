"""CiA 402 drives and a CiA 401 valve module over CANopen, for real: the canopen402 and
cia401 drivers (masters, python-can + canopen) against emulated devices on canopen
LocalNodes, on python-can's `virtual` bus in this process. Commissioning read-back,
PDO verification, the state machine, torque in per mille, and each fault checked on
the drive side."""

import contextlib
import time
from pathlib import Path

import pytest

pytest.importorskip("canopen")
import can
import canopen

from drivers import registry
from drivers.axes import AxisUnits
from drivers.base import MotionFault
from drivers.errors import DeviceNotFound, DriverConfigError
from sim_backend.canopen_devices import (
    EmulatedDrive,
    EmulatedIO,
    InertiaPlant,
    SyncHub,
)

ROOT = Path(__file__).resolve().parent.parent
DRIVE_EDS = str(ROOT / "config" / "eds" / "cellctl_cia402_drive.eds")
IO_EDS = str(ROOT / "config" / "eds" / "cellctl_cia401_io.eds")
UNITS = [{"counts_per_rev": 4096, "gear_ratio": 50},
         {"counts_per_rev": 4096, "gear_ratio": 30, "direction": -1},
         {"counts_per_rev": 2048, "gear_ratio": 1, "kind": "prismatic", "lead_m": 0.01}]
RATED = [400.0, 300.0, 600.0]


class Cell:
    """Three emulated drives and an I/O module on their own network (the devices' side)."""

    def __init__(self, channel: str):
        self.net = canopen.Network()
        self.net.NOTIFIER_CYCLE = 0.05
        self.net.connect(interface="virtual", channel=channel, receive_own_messages=False)
        self.plant = InertiaPlant()
        self.drives = [EmulatedDrive(self.net, i + 1, DRIVE_EDS,
                                     AxisUnits.from_options("t", UNITS[i]), RATED[i],
                                     self.plant, i) for i in range(3)]
        self.valve = 0
        self.io = EmulatedIO(self.net, 10, IO_EDS, self._out, lambda: self.valve)
        self.hub = SyncHub(self.net, self.plant, [*self.drives, self.io])

    def _out(self, bits: int) -> None:
        self.valve = bits          # the jaw switch follows the valve at once here

    def close(self) -> None:
        self.net.disconnect()


_chan = iter(range(10**6))


@pytest.fixture
def cell():
    ch = f"canopen-test-{next(_chan)}"
    c = Cell(ch)
    c.channel = ch
    yield c
    c.close()


def master(cell, **kw):
    axes = [{"node_id": i + 1, "eds": DRIVE_EDS, **UNITS[i]} for i in range(3)]
    opts = {"interface": "virtual", "channel": cell.channel, "axes": axes,
            "heartbeat_ms": 20, "master_heartbeat_ms": 10, "sdo_timeout_s": 0.2}
    opts.update(kw)
    return registry.make("motion", "canopen402", **opts)


def cycle(m, n, tau=(0.0, 0.0, 0.0), dt=0.001):
    s = None
    for _ in range(n):
        s = m.read(0.0)
        m.write(0.0, tau)
        time.sleep(dt)
    return s


def until_fault(m, flags, timeout_s=1.0, tau=(1.0, 1.0, 10.0)):
    """Cycle until every one of `flags` is reported (or the time is up)."""
    deadline = time.monotonic() + timeout_s
    s = cycle(m, 1, tau=tau)
    while (s.faults & flags) != flags and time.monotonic() < deadline:
        s = cycle(m, 1, tau=tau)
    return s


def test_commissioning_reads_everything_back_and_enables(cell):
    m = master(cell)
    t0 = time.monotonic()
    m.configure()
    m.activate()
    commissioning_s = time.monotonic() - t0
    try:
        assert [d.state for d in cell.drives] == ["OE"] * 3
        assert [d.mode for d in cell.drives] == [10] * 3
        assert m.rated_mnm == RATED                      # read from 0x6076
        assert m.commissioned[1]["0x1016:1"] == (127 << 16) | 50
        assert commissioning_s < 2.0
        s = cycle(m, 30, tau=(2.0, 1.5, 30.0))
        assert s.faults == MotionFault.NONE
        # per mille of the rated torque at the motor: 2 N·m / 50 / 0.4 N·m = 100 ‰
        assert cell.drives[0].pending_torque == 100
        assert cell.drives[1].pending_torque == -167      # 1.5 / 30 / 0.3, direction −1
        f_pm = round(30.0 * 0.01 / (2 * 3.141592653589793) * 1e6 / 600.0)
        assert cell.drives[2].pending_torque == f_pm
        assert s.q[0] > 0 and s.qd[0] > 0 and s.q[1] > 0  # joints move with their torque
        assert s.age_s < 0.05
    finally:
        m.cleanup()


def test_the_position_is_carried_forward_by_velocity_at_most_extrapolate_s(cell):
    """A link that falls behind: the newest position, carried forward by the drive's
    velocity over its age, and no farther than extrapolate_s — never stepped back."""
    m = master(cell, extrapolate_s=0.02, stale_s=1.0)
    m.configure()
    m.activate()
    try:
        cycle(m, 60, tau=(2.0, 0.0, 0.0))
        time.sleep(0.003)                      # the last SYNC's TPDOs are in
        near = m.read(0.0).q[0]
        time.sleep(0.06)                       # no SYNC for well over extrapolate_s
        far = m.read(0.0)
        time.sleep(0.03)
        later = m.read(0.0).q[0]
        assert far.qd[0] > 0.0
        assert far.q[0] > near                  # carried forward, not stepped back
        assert later == pytest.approx(far.q[0], abs=1e-12)   # and held at the bound
    finally:
        m.cleanup()


def test_late_cycles_count_sync_cycles_a_drive_left_unanswered_not_ticks(cell):
    """SYNC every 4 ticks (the HIL config): the ticks between two SYNCs are not late
    cycles (they were counted, 3 of every 4 per drive); a SYNC a drive leaves
    unanswered is, once for that drive — and counted for that drive: a host's stall
    makes every drive late at once (32 against a bound of 30 for the total once, on a
    loaded host), the silent one alone is late beyond the others."""
    m = master(cell, sync_period_s=0.004, stale_s=1.0)
    m.configure()
    m.activate()
    try:
        cycle(m, 80)
        answered = m.read(0.0).late_cycles
        # ~20 SYNCs, all answered bar a host's stall (6 seen on a noisy host); counting
        # ticks without a new TPDO gave ~180 here (three ticks in four, three drives)
        assert answered <= 15, answered
        assert sum(m.late_cycles_by_node.values()) == answered
        before = m.late_cycles_by_node
        cell.drives[1].silent = True               # drive 2 answers no SYNC for a while
        s0 = m.syncs_sent
        cycle(m, 40)
        syncs_silent = m.syncs_sent - s0
        cell.drives[1].silent = False
        cycle(m, 40)
        late = {n: c - before[n] for n, c in m.late_cycles_by_node.items()}
        beyond = late[2] - max(late[1], late[3])
        # each SYNC it left unanswered, give or take the one at either end
        assert abs(beyond - syncs_silent) <= 3, (late, syncs_silent)
        assert m.read(0.0).late_cycles - answered == sum(late.values())
    finally:
        m.cleanup()


def test_a_drive_that_refuses_a_value_fails_configure_by_name(cell):
    cell.drives[1].refuse.add((0x6060, 0))
    with pytest.raises(DriverConfigError, match=r"node 2: 0x6060:0 = 10: refused"):
        master(cell).configure()


def test_a_value_read_back_different_fails_configure(cell):
    cell.drives[0].misreport[(0x1017, 0)] = 999
    with pytest.raises(DriverConfigError, match=r"node 1: 0x1017:0 = 20: read back 999"):
        master(cell).configure()


def test_a_pdo_mapping_that_does_not_verify_fails(cell):
    cell.drives[2].mapping_broken = True
    with pytest.raises(DriverConfigError, match=r"node 3: PDO 0x1600"):
        master(cell).configure()


def test_a_missing_drive_is_named(cell):
    axes = [{"node_id": i + 1, "eds": DRIVE_EDS, **UNITS[i]} for i in range(3)]
    axes[2]["node_id"] = 42
    with pytest.raises(DeviceNotFound, match="node 42: no answer"):
        master(cell, axes=axes).configure()


def stopped_on_drive_side(cell, m, n=30):
    """After the driver's reaction: no drive applies torque, and none does later."""
    cycle(m, n, tau=(3.0, 3.0, 50.0))
    assert all(t == 0.0 for t in cell.plant.tau), cell.plant.tau
    assert all(d.state != "OE" for d in cell.drives), [d.state for d in cell.drives]


def test_drive_fault_in_torque_mode_quick_stops_every_drive(cell):
    m = master(cell)
    m.configure()
    m.activate()
    try:
        cycle(m, 20, tau=(1.0, 1.0, 10.0))
        cell.drives[1].inject_fault(0x2310)              # over-current
        # the EMCY and the FAULT statusword reach the master's next reads: on a loaded
        # machine that can take longer than a few 1 ms cycles
        s = until_fault(m, MotionFault.DRIVE_FAULT | MotionFault.EMERGENCY)
        assert s.faults & MotionFault.DRIVE_FAULT and s.faults & MotionFault.EMERGENCY
        assert any("0x2310 continuous over-current" in e for e in m.emergencies())
        stopped_on_drive_side(cell, m)
        m.deactivate()
        cycle_free(cell)
    finally:
        m.cleanup()


def cycle_free(cell, n=5):
    """SYNCs from elsewhere after the stop: the drives still apply nothing."""
    for _ in range(n):
        cell.hub._on_sync(0x80, b"", 0.0)
    assert all(t == 0.0 for t in cell.plant.tau)


def test_a_tpdo_of_the_wrong_length_is_named_not_read_and_stops_every_drive(cell):
    """A frame on a drive's TPDO COB-ID unlike its commissioned mapping (another device
    there, or the mapping changed behind our back): its bytes are not taken as the
    drive's state, the fault names it (bad_frame, before the state goes stale), and
    every drive is stopped."""
    m = master(cell)
    m.configure()
    m.activate()
    try:
        s = cycle(m, 20, tau=(1.0, 1.0, 10.0))
        q_before = s.q[1]
        # six bytes where statusword + position + torque are eight: all 0xFF, which
        # read as the old layout would be a FAULT statusword and position -1
        cell.net.bus.send(can.Message(arbitration_id=0x182, data=b"\xff" * 6,
                                      is_extended_id=False))
        s = until_fault(m, MotionFault.BAD_FRAME)
        assert s.faults & MotionFault.BAD_FRAME
        assert not s.faults & MotionFault.DRIVE_FAULT        # the bytes were not read
        assert abs(s.q[1] - q_before) < 0.05
        assert m.bad_frames == ["node 2: frame 0x182 of 6 bytes where its commissioned "
                                "mapping gives 8"]
        stopped_on_drive_side(cell, m)
    finally:
        m.cleanup()


def test_the_supervisor_names_a_bad_frame_before_a_stale_state():
    from cellctl.config import load_config
    from cellctl.model.scara import ScaraArm
    from cellctl.runtime.supervision import Supervisor
    from drivers.base import JointState

    cfg = load_config(None)
    sup = Supervisor(cfg, ScaraArm.from_config(cfg.robot))
    f = sup.check_state(0.0, JointState(faults=MotionFault.BAD_FRAME | MotionFault.STATE_STALE))
    assert f.name == "bad_frame" and "length" in f.meaning


def test_heartbeat_lost_is_named_and_stops_the_others(cell):
    m = master(cell)
    m.configure()
    m.activate()
    try:
        cycle(m, 20, tau=(1.0, 1.0, 10.0))
        cell.drives[0].go_silent()
        s = until_fault(m, MotionFault.HEARTBEAT_LOST)
        assert s.faults & MotionFault.HEARTBEAT_LOST
        # the two drives still on the bus get QUICK STOP and zero torque from then on
        cycle(m, 5, tau=(3.0, 3.0, 50.0))
        assert cell.plant.tau[1] == 0.0 and cell.plant.tau[2] == 0.0
        assert cell.drives[1].state != "OE" and cell.drives[2].state != "OE"
    finally:
        m.cleanup()


def test_emcy_storm_keeps_memory_bounded_and_each_tick_short(cell):
    """A drive that babbles EMCYs: the log stays bounded, and a tick takes at most
    `frames_per_tick` frames off the bus (the rest wait for the next ticks), so the
    loop's read stays short while the storm is worked through."""
    m = master(cell, emcy_log_size=32, frames_per_tick=16)
    m.configure()
    m.activate()
    try:
        cell.drives[2].emcy_storm(500)
        time.sleep(0.01)
        m.read(0.0)
        assert 0 < m.links[2].emcy_count <= 16
        deadline = time.monotonic() + 2.0
        while m.links[2].emcy_count < 500 and time.monotonic() < deadline:
            cycle(m, 1, tau=(0.0, 0.0, 0.0))
        # all 500 taken (a drive's own EMCY may follow: on a loaded host one saw the
        # master's heartbeat late while the storm was worked through, 0x8130)
        assert m.links[2].emcy_count >= 500
        assert len(m.emcy_log) == 32
        s = cycle(m, 3, tau=(1.0, 1.0, 10.0))
        assert s.faults & MotionFault.EMERGENCY
        stopped_on_drive_side(cell, m)
    finally:
        m.cleanup()


def test_bus_error_trips_and_no_torque_is_left(cell):
    m = master(cell)
    m.configure()
    m.activate()
    try:
        cycle(m, 10, tau=(1.0, 1.0, 10.0))
        bus = m.network.bus

        def broken(msg, timeout=None):
            raise can.CanOperationError("bus-off")
        bus.send = broken
        m.write(0.0, (1.0, 1.0, 10.0))
        s = m.read(0.0)
        assert s.faults & MotionFault.BUS_ERROR and m.bus_errors == 1
        # the master cannot send: its heartbeat stops, and the drives stop themselves
        deadline = time.monotonic() + 1.0
        while any(d.state != "FAULT" for d in cell.drives) and time.monotonic() < deadline:
            cell.hub._on_sync(0x80, b"", 0.0)
            time.sleep(0.005)
        assert [d.state for d in cell.drives] == ["FAULT"] * 3
        assert all(d.error_code == 0x8130 for d in cell.drives)
        assert all(t == 0.0 for t in cell.plant.tau)
    finally:
        del m.network.bus.send
        m.cleanup()


def test_a_silent_master_is_stopped_by_the_drives_consumer_heartbeat(cell):
    m = master(cell)
    m.configure()
    m.activate()
    try:
        cycle(m, 20, tau=(1.0, 1.0, 10.0))
        assert cell.plant.tau[0] != 0.0
        # the master stops (its process hangs): only SYNCs of the plant go on
        t0 = time.monotonic()
        while any(d.state != "FAULT" for d in cell.drives) and time.monotonic() - t0 < 1.0:
            cell.hub._on_sync(0x80, b"", 0.0)
            time.sleep(0.002)
        assert [d.state for d in cell.drives] == ["FAULT"] * 3
        assert time.monotonic() - t0 < 0.2                  # 5 x 10 ms of silence
        assert all(t == 0.0 for t in cell.plant.tau)
    finally:
        m.cleanup()


@contextlib.contextmanager
def valve_and_drives(cell, **valve_options):
    """The cia401 valve (jaw switch on bit 2) beside the drives that SYNC it, both
    configured and active, as the control process has them."""
    opts = {"output_bit": 2, "feedback_bit": 2, **valve_options}
    g = registry.make("gripper", "cia401", interface="virtual", channel=cell.channel,
                      node_id=10, eds=IO_EDS, **opts)
    m = master(cell)
    m.configure()
    g.configure()
    m.activate()
    g.activate()
    try:
        yield g, m
    finally:
        g.cleanup()
        m.cleanup()


def ticks(g, m, n):
    """n ticks: both drivers read every tick, as the loop does; the valve's last state."""
    s = None
    for _ in range(n):
        cycle(m, 1)
        s = g.read(0.0)
    return s


def test_cia401_valve_with_feedback(cell):
    with valve_and_drives(cell) as (g, m):
        for close in (True, False, True):
            g.write(0.0, close)
            s = ticks(g, m, 10)
            assert s.commanded_closed is close and s.closed is close and s.fault is None
            assert cell.io.outputs == (4 if close else 0)


def test_cia401_names_a_jaw_switch_not_heard_and_clears_when_it_is_again(cell):
    with valve_and_drives(cell, stale_s=0.03) as (g, m):
        assert ticks(g, m, 10).fault is None
        cell.io.silent = True                   # the module stops sending its inputs
        assert ticks(g, m, 60).fault == "jaw feedback: no input PDO from the I/O module"
        cell.io.silent = False
        assert ticks(g, m, 10).fault is None


def test_cia401_names_a_module_whose_heartbeat_stops_with_no_jaw_switch_wired(cell):
    """Without a jaw switch nothing else shows that the valve's commands reach no one:
    the module's heartbeat (`heartbeat_ms`, produced at 0x1017) is watched."""
    with valve_and_drives(cell, feedback_bit=None, heartbeat_ms=20) as (g, m):
        assert ticks(g, m, 30).fault is None
        cell.io.go_silent()                     # unplugged: no heartbeat, no PDO
        deadline = time.monotonic() + 1.0
        s = ticks(g, m, 1)
        while s.fault is None and time.monotonic() < deadline:
            s = ticks(g, m, 1)
        assert s.fault == "I/O module's heartbeat not heard for 60 ms"


def test_cia401_refuses_a_module_that_is_not_401(cell):
    with pytest.raises(DriverConfigError, match="not a CiA 401"):
        registry.make("gripper", "cia401", interface="virtual", channel=cell.channel,
                      node_id=1, eds=IO_EDS).configure()


def test_option_errors_are_named():
    with pytest.raises(DriverConfigError, match=r"axes\[0\]: node_id must be 1..127"):
        registry.make("motion", "canopen402", interface="virtual", axes=[
            {"node_id": 0, "eds": DRIVE_EDS, **UNITS[0]}, {}, {}])
    with pytest.raises(DriverConfigError, match="no EDS/DCF file"):
        registry.make("motion", "canopen402", interface="virtual", axes=[
            {"node_id": 1, "eds": "nope.eds", **UNITS[0]}, {}, {}])
    with pytest.raises(DriverConfigError, match="distinct"):
        registry.make("motion", "canopen402", interface="virtual", axes=[
            {"node_id": 1, "eds": DRIVE_EDS, **UNITS[i]} for i in range(3)])
    with pytest.raises(DriverConfigError, match=r"receive must be one of \['loop', 'thread'\]"):
        registry.make("motion", "canopen402", interface="virtual", receive="poll", axes=[
            {"node_id": i + 1, "eds": DRIVE_EDS, **UNITS[i]} for i in range(3)])
    with pytest.raises(DriverConfigError, match=r"frames_per_tick must be 1\.\.1024"):
        registry.make("gripper", "cia401", interface="virtual", eds=IO_EDS,
                      frames_per_tick=0)


def _reader(net) -> bool:
    """A listener thread reads this network's bus (the cell's devices, on the same
    channel, have their own)."""
    return net.notifier is not None and not net.notifier.stopped


def test_active_the_loop_reads_the_bus_itself_and_sdo_gets_a_reader_back(cell):
    """`receive: loop` (the default): once active no bus thread is left (the loop's
    reads take the frames); deactivate starts one for its SDOs, and re-activation —
    SDO all the way to OPERATION ENABLED — ends without one again. `receive: thread`
    keeps canopen's listener thread."""
    import threading

    m = master(cell)
    m.configure()
    assert _reader(m.network)                           # commissioning: SDO needs it
    threads = threading.active_count()
    m.activate()
    try:
        assert not _reader(m.network) and threading.active_count() == threads - 1
        s = cycle(m, 20, tau=(1.0, 1.0, 10.0))
        assert s.faults == MotionFault.NONE and s.age_s < 0.05
        m.deactivate()
        assert _reader(m.network) and threading.active_count() == threads
        assert all(d.state != "OE" for d in cell.drives)
        m.activate()
        assert not _reader(m.network) and threading.active_count() == threads - 1
        assert [d.state for d in cell.drives] == ["OE"] * 3
        assert cycle(m, 10).faults == MotionFault.NONE
    finally:
        m.cleanup()
    t = master(cell, receive="thread")
    t.configure()
    t.activate()
    try:
        assert _reader(t.network)
        assert cycle(t, 20).faults == MotionFault.NONE
    finally:
        t.cleanup()


@pytest.mark.parametrize("receive", ["loop", "thread"])
def test_the_first_read_after_activation_and_after_a_reset_is_fresh(cell, receive):
    """The loop's first tick after activate() finds the drives' state fresh — within
    30 ms here (a real cell's stale_s is 10 ms; the margin is this shared host's) — and
    so after a stop and the explicit reset (re-activation): until session fifteen the
    first read was 50 ms old or more (state_stale; then, in the loop's mode, up to the
    listener thread's stop later: 3.5-11 ms here), and after a reset the state from before the stop
    (DISABLED) and its EMCYs were taken for the drives', which stopped the cell again
    at once."""
    m = master(cell, receive=receive, stale_s=0.03)
    m.configure()
    m.activate()
    try:
        assert m.read(0.0).faults == MotionFault.NONE
        cycle(m, 10, tau=(1.0, 1.0, 10.0))
        cell.drives[1].inject_fault(0x2310)
        s = until_fault(m, MotionFault.DRIVE_FAULT | MotionFault.EMERGENCY)
        assert s.faults & MotionFault.DRIVE_FAULT
        cycle(m, 5)
        m.deactivate()
        m.activate()                              # the reset: fault reset, enabled again
        assert [d.state for d in cell.drives] == ["OE"] * 3
        assert m.read(0.0).faults == MotionFault.NONE
        assert cycle(m, 10).faults == MotionFault.NONE
        assert any("0x2310" in e for e in m.emergencies())   # the log keeps it
    finally:
        m.cleanup()


def test_a_receive_that_fails_in_the_loop_is_a_bus_error_and_stops_every_drive(cell):
    m = master(cell)
    m.configure()
    m.activate()
    bus = m.network.bus
    try:
        cycle(m, 10, tau=(1.0, 1.0, 10.0))

        def broken(timeout=None):
            raise can.CanOperationError("controller in bus-off")
        bus.recv = broken
        s = m.read(0.0)
        assert s.faults & MotionFault.BUS_ERROR and m.bus_errors == 1
        assert m.last_bus_error == "CanOperationError: controller in bus-off"
        del bus.recv
        stopped_on_drive_side(cell, m)
    finally:
        m.cleanup()


def test_node_filters_pass_every_frame_of_the_nodes_and_nothing_else():
    """The receive filters the drivers give interfaces that filter outside the process
    (socketcan, python-can-remote): each node's TPDOs, SDO answers, heartbeat and EMCY,
    not another node's nor the SYNC; checked with python-can's own filter matching."""
    from drivers.canopen_sdo import node_filters

    ch = f"filters-{next(_chan)}"
    rx = can.Bus(interface="virtual", channel=ch, can_filters=node_filters([1, 2]))
    tx = can.Bus(interface="virtual", channel=ch)
    try:
        ids = [0x181, 0x282, 0x581, 0x702, 0x082, 0x183, 0x080, 0x77F, 0x000, 0x20A]
        for i in ids:
            tx.send(can.Message(arbitration_id=i, data=b"\x00", is_extended_id=False))
        got = []
        while (msg := rx.recv(0.05)) is not None:
            got.append(msg.arbitration_id)
        assert got == [0x181, 0x282, 0x581, 0x702, 0x082]
    finally:
        rx.shutdown()
        tx.shutdown()
