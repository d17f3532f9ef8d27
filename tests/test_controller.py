"""TwoLevelController: the API of docs/design.md 3.4 and properties of the output stage."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cellctl.control import Decision, Phase, TwoLevelController


@pytest.fixture(scope="module")
def ctrl(cfg):
    return TwoLevelController.from_config(cfg)


def home_q(ctrl):
    return ctrl.robot.q_at_pixel(ctrl.home_px, 0.002)


def test_api_shape(ctrl, cfg):
    ctrl.reset()
    wires = ctrl.grooves_px + 100.0
    out = ctrl.step(0.0, home_q(ctrl), np.zeros(3), wires, False)
    assert out.tau.shape == (3,) and out.x.shape == (2,) and out.x_o.shape == (2,)
    assert out.w.shape == (4,) and out.a.shape == (4,)
    assert isinstance(out.grip, bool) and isinstance(out.phase, Phase)
    assert out.target == 0 and out.phase is Phase.GRASP
    assert np.allclose(out.x_o, wires[0])             # Table I row 1, grasping Red
    assert np.all(np.abs(out.tau) <= ctrl.robot.tau_max)
    assert ctrl.wires == ["red", "white", "green", "black"]
    assert ctrl.grooves_px.shape == (4, 2) and ctrl.home_px.shape == (2,)
    r = ctrl.robot
    q = home_q(ctrl)
    assert r.jacobian(q).shape == (2, 3) and r.mass(q).shape == (3, 3)
    assert r.coriolis(q, np.ones(3)).shape == (3, 3) and r.gravity(q).shape == (3,)
    assert np.allclose(r.image_point(q), ctrl.home_px)


def test_eight_wires(cfg):
    c = TwoLevelController.from_config(cfg, "lan8")
    out = c.step(0.0, home_q(c), np.zeros(3), c.grooves_px + 80.0, False)
    assert out.w.shape == (8,) and out.target == 0


def test_wrong_number_of_wire_rows_is_an_error(ctrl):
    ctrl.reset()
    with pytest.raises(ValueError, match="3 rows, the recipe 4 wires"):
        ctrl.step(0.0, home_q(ctrl), np.zeros(3), np.zeros((3, 2)), False)


def test_nonfinite_state_faults_with_zero_torque_until_reset(ctrl):
    ctrl.reset()
    q = home_q(ctrl)
    wires = ctrl.grooves_px + 100.0
    ctrl.step(0.0, q, np.zeros(3), wires, False)
    bad = q.copy()
    bad[1] = np.nan
    out = ctrl.step(0.001, bad, np.zeros(3), wires, False)
    assert out.phase is Phase.FAULT and out.fault == "nonfinite_state"
    assert out.event == (Decision.FAULT, None)
    assert np.all(out.tau == 0.0)
    out = ctrl.step(0.002, q, np.zeros(3), wires, False)   # latched
    assert out.phase is Phase.FAULT and np.all(out.tau == 0.0) and out.event is None
    ctrl.reset()
    out = ctrl.step(0.003, q, np.zeros(3), wires, False)
    assert out.fault is None and out.phase is Phase.GRASP


def test_unseen_wire_waits_at_home(ctrl):
    ctrl.reset()
    wires = ctrl.grooves_px + 100.0
    wires[0] = np.nan                      # Red never seen: priority says wait for it
    out = ctrl.step(0.0, home_q(ctrl), np.zeros(3), wires, False)
    assert out.phase is Phase.WAIT and out.target == 0
    assert np.allclose(out.x_o, ctrl.home_px)


def test_a_wire_never_seen_is_a_named_fault_after_the_unseen_limit(ctrl, cfg):
    """Unseen cable 68245: Red ran under Green from the sheath to its end and was never
    found; the cell waited for it until the cable's timeout (20 s). It now gives up
    after `unseen_limit_s` with the fault naming the wire; seen in time, no fault."""
    limit = cfg.controller.grip.unseen_limit_s
    assert limit > 0
    q = home_q(ctrl)
    hidden = ctrl.grooves_px + 100.0
    hidden[0] = np.nan

    def run_until(t_end, wires_at):
        out, t = None, 0.0
        while t <= t_end:
            out = ctrl.step(t, q, np.zeros(3), wires_at(t), False)
            if out.fault is not None:
                break
            t += 0.001
        return out, t

    ctrl.reset()
    out, t = run_until(limit + 0.1, lambda t: hidden)
    assert out.fault == "unseen:0" and out.phase is Phase.FAULT
    assert limit - 0.002 <= t <= limit + 0.002
    assert np.all(out.tau == 0.0)
    ctrl.reset()                           # Red comes into view just in time
    seen = ctrl.grooves_px + 100.0
    out, _ = run_until(limit + 0.1, lambda t: hidden if t < limit - 0.1 else seen)
    assert out.fault is None and out.target == 0 and out.phase is not Phase.WAIT


def test_a_wire_approached_for_too_long_is_a_named_fault(cfg):
    """Unseen cables 78038 and 77280: a seated wire misread far off its groove was
    called out, then read at two places in turn, each unsure as the jaws came near; the
    arm went between them (and home and back) for 9 s and 16 s without once shutting
    the jaws, until the cable's timeout. The gripper sent to one wire for
    `approach_limit_s` in all without grasping it is the fault naming the wire. (Here
    the arm is held where it is, so it never gets there.)"""
    def approach(limit_s: float, t_end: float):
        grip = cfg.controller.grip.model_copy(update={"approach_limit_s": limit_s})
        c = TwoLevelController.from_config(cfg.model_copy(update={
            "controller": cfg.controller.model_copy(update={"grip": grip})}))
        q = home_q(c)
        wires = c.grooves_px + 100.0
        out, t = None, 0.0
        while t <= t_end:
            out = c.step(t, q, np.zeros(3), wires, False)
            if out.fault is not None:
                break
            t += 0.001
        return out, t

    out, t = approach(2.0, 2.1)
    assert out.fault == "approach_limit:0" and out.phase is Phase.FAULT
    assert 2.0 - 0.002 <= t <= 2.0 + 0.002
    assert np.all(out.tau == 0.0)
    out, _ = approach(0.0, 2.1)                # no limit
    assert out.fault is None and out.phase is Phase.GRASP and out.target == 0


def test_a_wire_lost_from_view_keeps_its_last_position(ctrl):
    ctrl.reset()
    wires = ctrl.grooves_px + 100.0
    q = home_q(ctrl)
    ctrl.step(0.0, q, np.zeros(3), wires, False)
    hidden = wires.copy()
    hidden[0] = np.nan
    out = ctrl.step(0.001, q, np.zeros(3), hidden, False)
    assert np.allclose(out.x_o, wires[0])


def test_out_is_reused_but_arrays_are_fresh(ctrl):
    ctrl.reset()
    q = home_q(ctrl)
    out = ctrl.step(0.0, q, np.zeros(3), ctrl.grooves_px + 100.0, False)
    tau0, snap = out.tau, out.copy()
    out2 = ctrl.step(0.001, q, np.array([0.5, 0.0, 0.0]), ctrl.grooves_px + 100.0, False)
    assert out2 is out
    assert np.array_equal(snap.tau, tau0) and not np.array_equal(out2.tau, tau0)


finite = st.floats(allow_nan=False, allow_infinity=False)
wire_row = st.one_of(
    st.tuples(st.floats(-1e4, 1e4), st.floats(-1e4, 1e4)),
    st.just((math.nan, math.nan)),
    st.tuples(finite, finite),
)


@settings(max_examples=400, deadline=None)
@given(q=st.tuples(st.floats(-10, 10), st.floats(-10, 10), st.floats(-0.5, 0.5)),
       qd=st.tuples(st.floats(-100, 100), st.floats(-100, 100), st.floats(-10, 10)),
       wires=st.lists(wire_row, min_size=4, max_size=4),
       closed=st.booleans(), steps=st.integers(1, 5))
def test_torque_finite_and_within_limits_for_any_finite_input(cfg, q, qd, wires, closed, steps):
    c = TwoLevelController.from_config(cfg)
    lim = c.robot.tau_max
    for k in range(steps):
        out = c.step(k * 1e-3, np.array(q), np.array(qd), np.array(wires), closed)
        assert np.all(np.isfinite(out.tau))
        assert np.all(np.abs(out.tau) <= lim)


@settings(max_examples=200, deadline=None)
@given(q=st.tuples(finite, finite, finite), qd=st.tuples(finite, finite, finite),
       wires=st.lists(st.tuples(finite, finite), min_size=4, max_size=4))
def test_extreme_finite_input_never_raises(cfg, q, qd, wires):
    c = TwoLevelController.from_config(cfg)
    out = c.step(0.0, np.array(q), np.array(qd), np.array(wires), False)
    assert np.all(np.isfinite(out.tau)) and np.all(np.abs(out.tau) <= c.robot.tau_max)


@settings(max_examples=200, deadline=None)
@given(nan_rows=st.lists(st.booleans(), min_size=4, max_size=4),
       jitter=st.lists(st.floats(-300, 300), min_size=8, max_size=8))
def test_nan_wire_rows_never_produce_nan_torque(cfg, nan_rows, jitter):
    c = TwoLevelController.from_config(cfg)
    q = home_q(c)
    wires = c.grooves_px + np.array(jitter).reshape(4, 2)
    for k in range(20):
        w = wires.copy()
        if k % 2:
            w[np.array(nan_rows)] = np.nan
        out = c.step(k * 1e-3, q, np.zeros(3), w, False)
        assert np.all(np.isfinite(out.tau)) and out.fault is None


def _behind(cfg, metres):
    grip = cfg.controller.grip.model_copy(update={"grasp_behind_m": metres})
    cc = cfg.controller.model_copy(update={"grip": grip})
    return TwoLevelController.from_config(cfg.model_copy(update={"controller": cc}))


def test_a_wire_pointing_at_its_groove_is_grasped_behind_its_tip(cfg):
    """grip.grasp_behind_m: the gripper is sent that far behind the tip along the
    measured direction, when the end points towards its groove."""
    c = _behind(cfg, 0.003)
    d_px = 0.003 * c.robot.camera.px_per_m(cfg.controller.z_work_m)
    wires = c.grooves_px + [-200.0, 0.0]          # each 200 px left of its groove
    towards = np.tile([1.0, 0.0], (4, 1))         # ends pointing at their grooves
    out = c.step(0.0, home_q(c), np.zeros(3), wires, False, None, towards)
    assert out.target == 0
    assert np.allclose(out.x_o, wires[0] - [d_px, 0.0])


def test_a_wire_pointing_away_or_without_a_direction_is_grasped_at_its_tip(cfg):
    c = _behind(cfg, 0.003)
    wires = c.grooves_px + [-200.0, 0.0]
    away = np.tile([-1.0, 0.0], (4, 1))            # its end would have to turn round
    out = c.step(0.0, home_q(c), np.zeros(3), wires, False, None, away)
    assert np.allclose(out.x_o, wires[0])
    c.reset()
    unknown = np.full((4, 2), np.nan)
    out = c.step(0.0, home_q(c), np.zeros(3), wires, False, None, unknown)
    assert np.allclose(out.x_o, wires[0])
    # grasp_behind_m 0 (the default): at the tip whatever the direction
    c0 = _behind(cfg, 0.0)
    out = c0.step(0.0, home_q(c0), np.zeros(3), wires, False, None, np.tile([1.0, 0.0], (4, 1)))
    assert np.allclose(out.x_o, wires[0])


def test_a_seated_wire_seen_short_of_its_groove_is_taken_again(cfg):
    """grip.seat_check_px: a wire in its groove region (a_i = 0 there) but seen more
    than seat_check_px from the groove for escape_window_s did not go in: ESCAPED,
    and eq. (8) takes it again. With the check off, eq. (7) alone keeps it seated."""
    def run(check_px):
        grip = cfg.controller.grip.model_copy(update={"seat_check_px": check_px})
        c = TwoLevelController.from_config(cfg.model_copy(update={
            "controller": cfg.controller.model_copy(update={"grip": grip})}))
        q = home_q(c)
        wires = c.grooves_px.copy()                  # all first seen in their grooves
        events = []
        for k in range(200):
            if k == 20:
                wires[1] = c.grooves_px[1] + [0.0, 18.0]    # 0.9 mm short, a_i still 0
            out = c.step(k * 0.001, q, np.zeros(3), wires, False)
            if out.event is not None:
                events.append(out.event)
        return events, c
    events, c = run(12.0)
    assert (Decision.ESCAPED, 1) in events and not c.seated[1]
    events, c = run(0.0)
    assert (Decision.ESCAPED, 1) not in events and c.seated[1]


def test_a_seated_wire_seen_out_in_the_open_escapes_with_the_gripper_near_its_groove(cfg):
    """The gripper within grip.occlusion_radius_px of a seated wire's groove hides
    the wire's end there, so what is seen of it does not call it out — unless the
    tip is seen clear of the gripper too. Unseen cables 62122, 62242: Red lay 100 px
    from its groove; the gripper, on its way to it, was always near the groove, Red
    was never called out, and eq. (8) went to it and dropped it in turn until the
    timeout."""
    def events_with_tip_at(offset_px):
        c = TwoLevelController.from_config(cfg)
        gripper = c.grooves_px[1] + [-110.0, 0.0]        # inside the occlusion radius
        q = c.robot.q_at_pixel(gripper, 0.002)
        wires = c.grooves_px.copy()                      # all first seen in their grooves
        events = []
        for k in range(200):
            if k == 20:
                wires[1] = c.grooves_px[1] + offset_px
            out = c.step(k * 0.001, q, np.zeros(3), wires, False)
            if out.event is not None:
                events.append(out.event)
        return events

    assert (Decision.ESCAPED, 1) in events_with_tip_at([100.0, 0.0])      # 210 px away
    assert (Decision.ESCAPED, 1) not in events_with_tip_at([-60.0, 30.0])  # by the jaws


def test_a_wire_found_off_its_groove_inside_its_region_is_the_target_not_home(cfg):
    """Eq. (7) calls a wire 23 px from its groove aligned (0 < a_i < ½ inside δ_II);
    the seat check has found it out of the groove. Eq. (8) alone then went home with
    it out, or (a_i > 0) held x_o between it and home for good — unseen cable 50169
    parked 25 px short of home for 17 s. Found off its groove, it is the target
    (a_i = 1) until it is seated again."""
    c = TwoLevelController.from_config(cfg)
    q = home_q(c)
    wires = c.grooves_px.copy()                      # all first seen in their grooves
    out_px = np.array([16.0, -16.0])                 # 23 px: eq. (7) a_i ≈ 0.17
    targets, events = [], []
    for k in range(300):
        if k == 20:
            wires[2] = c.grooves_px[2] + out_px
        out = c.step(k * 0.001, q, np.zeros(3), wires, False)
        targets.append(out.target)
        if out.event is not None:
            events.append(out.event)
    from cellctl.control.weights import region_sigma

    k = cfg.controller
    a_eq7, _ = region_sigma(float(out_px @ out_px), k.delta_II_px, k.kappa_II)
    assert 0.0 < a_eq7 < 0.5                           # eq. (7) itself: "aligned"
    assert (Decision.ESCAPED, 2) in events and not c.seated[2]
    assert targets[-1] == 2
    assert out.a[2] == 1.0
    assert np.allclose(out.x_o, wires[2], atol=0.5)    # x_o on it, not blended


def _white_let_go(cfg, lies_off_groove_px=None):
    """A controller whose White slipped out of the jaws on its way and was let go; the
    others loose, Red first seen in its groove. Lost far from the jaws, White is read
    `lies_off_groove_px` from its groove from the jaws' opening on (None: where it was
    lost). (controller, run(steps, q, closed), the wires to set, the grooves, q on
    White's grasp point)."""
    c = TwoLevelController.from_config(cfg)
    g = c.grooves_px
    wires = g.astype(float)                          # Red first seen in its groove
    for i, off in ((1, (-150.0, -40.0)), (2, (-160.0, 60.0)), (3, (-170.0, 90.0))):
        wires[i] = g[i] + off                        # the others loose
    clock = iter(range(10**6))

    def run(steps, q, closed):
        out, events = None, []
        for _ in range(steps):
            out = c.step(next(clock) * 0.001, q, np.zeros(3), wires, closed)
            if out.event is not None:
                events.append(out.event)
        return out, events

    at_white = c.robot.q_at_pixel(wires[1], 0.002)
    run(60, at_white, False)
    _, events = run(60, at_white, True)
    assert (Decision.GRASPED, 1) in events and c.held_wire == 1
    wires[1] = g[1] + (-250.0, -150.0)               # out of the jaws
    _, events = run(80, at_white, True)
    assert (Decision.LOST_GRIP, 1) in events
    if lies_off_groove_px is not None:
        wires[1] = g[1] + np.asarray(lies_off_groove_px, float)
    run(60, at_white, False)                         # the jaws open: let go
    return c, run, wires, g, at_white


def test_a_wire_let_go_short_of_its_groove_and_read_in_its_region_band_stays_the_target(cfg):
    """White slips out of the jaws on its way and is let go; later it is read 24-26 px
    from its groove, in eq. (7)'s transition band (a_i 0.40-0.83 from frame to frame).
    Left to eq. (7), x_o blended it with Green, the dominant term flipped between them
    and the gripper grasped neither — unseen cable 73620 timed out so. Having strayed
    out of the region since it was let go, it is not aligned (a_i = 1) until seated."""
    from cellctl.control.weights import region_sigma

    c, run, wires, g, at_white = _white_let_go(cfg)
    u = np.array([0.6, -0.8])
    k = cfg.controller
    a_far, _ = region_sigma(26.2 ** 2, k.delta_II_px, k.kappa_II)
    a_near, _ = region_sigma(24.3 ** 2, k.delta_II_px, k.kappa_II)
    assert a_near < 0.5 < a_far < 1.0                # both in the band, either side of ½
    targets = []
    for step in range(200):
        wires[1] = g[1] + u * (26.2 if (step // 17) % 2 == 0 else 24.3)
        out, _ = run(1, at_white, False)
        targets.append(out.target)
    assert set(targets[40:]) == {1}
    assert out.a[1] == 1.0 and not c.seated[1]


@pytest.mark.parametrize("off_px, strays", [(23.0, True), (10.0, False)])
def test_a_wire_let_go_and_read_beyond_the_seat_check_in_its_region_is_the_target(
        cfg, off_px, strays):
    """Green, let go at its groove as White escaped, was read 23 px off: beyond the
    seat check, yet a_i < ½ by eq. (7). x_o stayed between it and home, home was never
    reached at rest and unseen cable 75037 timed out. A wire let go that lies beyond
    the seat check is not aligned (the target, a_i = 1) until seated, as a seated wire
    read there would be called out; one read within it is left to eq. (7)."""
    from cellctl.control.weights import region_sigma

    c, run, _, _, at_white = _white_let_go(cfg, np.array([0.6, -0.8]) * off_px)
    k = cfg.controller
    a_eq7, _ = region_sigma(off_px ** 2, k.delta_II_px, k.kappa_II)
    assert a_eq7 < 0.5 and (off_px > k.grip.seat_check_px) == strays
    outs = [run(1, at_white, False)[0] for _ in range(200)]
    assert c.seq.strayed[1] == strays
    if strays:
        assert {o.target for o in outs[40:]} == {1} and outs[-1].a[1] == 1.0
    else:
        assert outs[-1].a[1] == pytest.approx(a_eq7, abs=0.05)    # eq. (7)'s own


def test_a_carry_that_does_not_move_lets_the_wire_go_to_grasp_it_again(ctrl, cfg):
    """The jaws shut on Red and the arm blocked (it does not move whatever the torque):
    after `stall_s` at rest far from x_o the wire is let go as a lost grip and grasped
    again, not pushed at the torque limit until the cable's timeout (unseen cables 69935
    and 69946 in the service: 15 s at 12 N·m, the arm still)."""
    g = cfg.controller.grip
    assert g.stall_s > 0
    ctrl.reset()
    wires = ctrl.grooves_px + 100.0
    q = ctrl.robot.q_at_pixel(wires[0], 0.002)        # on Red's tip, and stuck there
    t, out, closed, t_grasped = 0.0, None, False, None
    while t < 1.0 + g.stall_s + 0.5:
        out = ctrl.step(t, q, np.zeros(3), wires, closed)
        if out.phase is Phase.CLOSE or out.phase is Phase.MANIPULATE:
            closed = True
        if out.event == (Decision.GRASPED, 0):
            t_grasped = t
        if out.event is not None and out.event[0] is Decision.LOST_GRIP:
            break
        t += 0.001
    assert t_grasped is not None
    assert out.event == (Decision.LOST_GRIP, 0) and out.phase is Phase.RECOVER
    assert t - t_grasped == pytest.approx(g.stall_s, abs=0.01)
    assert np.linalg.norm(out.x_o - out.x) > g.stall_px   # eq. (8) still wanted it moved


def _stuck_carry(cfg, tau_max: float, tip_at):
    """Red grasped with the arm held on its first tip and the jaws' distance to x_o out
    of play (`stall_px` huge); Red's tip at `tip_at(groove, t)`. Steps until the first
    lost grip or 1.5 s past `stall_s`: (last output, t then, t of the grasp)."""
    grip = cfg.controller.grip.model_copy(update={"stall_px": 1e6})
    c2 = cfg.model_copy(update={
        "controller": cfg.controller.model_copy(update={"grip": grip}),
        "robot": cfg.robot.model_copy(update={"tau_max": [tau_max] * 3})})
    ctrl = TwoLevelController.from_config(c2)
    wires = ctrl.grooves_px + 100.0
    q = ctrl.robot.q_at_pixel(wires[0], 0.002)
    t, out, closed, t_grasped = 0.0, None, False, None
    while t < 1.0 + grip.stall_s + 0.5:
        w = wires.copy()
        w[0] = tip_at(ctrl.grooves_px[0], t)
        out = ctrl.step(t, q, np.zeros(3), w, closed)
        closed = closed or out.phase in (Phase.CLOSE, Phase.MANIPULATE)
        if out.event == (Decision.GRASPED, 0):
            t_grasped = t
        if out.event is not None and out.event[0] is Decision.LOST_GRIP:
            break
        t += 0.001
    return out, t, t_grasped


def _nearing(groove, t):
    """A tip that keeps getting nearer its groove, slowly (2.8 px/s)."""
    return groove + 100.0 * (1.0 - 0.025 * t)


def test_a_carry_pushing_at_the_torque_limit_lets_the_wire_go(cfg):
    """The other half of the stall check: near x_o (within `stall_px`) but with the
    torque clipped at its limit all along (unseen cable 69942 in the service: the arm
    still 10 px from x_o, the shoulder at 12 N·m). Here every torque is clipped and the
    distance criteria are out of play: the jaws' to x_o by `stall_px`, the tip's to its
    groove by a tip that keeps getting nearer it."""
    out, t, t_grasped = _stuck_carry(cfg, 1e-3, _nearing)
    assert t_grasped is not None and out.event == (Decision.LOST_GRIP, 0)
    assert t - t_grasped == pytest.approx(cfg.controller.grip.stall_s, abs=0.01)


def test_a_carried_tip_that_gets_no_nearer_its_groove_lets_the_wire_go(cfg):
    """The third stall check: unseen cable 78497 held a wire whose tip was taken to lie
    285 px from the jaws (the estimate had jumped to a misreading while they shut); x_o
    came to rest on the jaws and the tip stayed 31 px from its groove for 16 s, until
    the timeout. With the jaws' distance to x_o and the torque out of play, a held tip
    farther than `seat_tol_px` from its groove and no nearer for `stall_s` is a lost
    grip; one that keeps getting nearer is not."""
    out, t, t_grasped = _stuck_carry(cfg, 1e6, lambda groove, t: groove + 100.0)
    assert t_grasped is not None and out.event == (Decision.LOST_GRIP, 0)
    assert t - t_grasped == pytest.approx(cfg.controller.grip.stall_s, abs=0.01)
    out, _, t_grasped = _stuck_carry(cfg, 1e6, _nearing)
    assert t_grasped is not None and out.phase is Phase.MANIPULATE
