"""When a cable is done (cellctl.runtime.verdict), and the doubts the vision process
publishes for it: a seated wire's unsure sightings counted off its groove, sure ones
beyond the estimator's gate waiting for their confirmation, nothing seen in its
groove since it was seated."""

import itertools
import math

import numpy as np

from cellctl.runtime.verdict import HomeVerdict, doubted_wires
from cellctl.vision.estimator import TipEstimator
from cellctl.vision.pipeline import SteadySightings, WireTip


def test_done_at_home_at_once_without_doubt():
    v = HomeVerdict(max_wait_s=0.6)
    assert not v.done(1.0, doubt=False)             # not home yet
    v.decided(1.0, home=True)
    assert v.done(1.0, doubt=False)


def test_a_doubt_holds_the_cable_until_it_clears_and_one_that_outlasts_the_wait_is_overdue():
    """Unseen cable 1052 was reported done with Black out whenever the wait ran out
    before its escape (3 of 3 runs on session eleven's machine): an unresolved doubt
    never makes a cable done; it is overdue, and the caller calls the wire out."""
    v = HomeVerdict(max_wait_s=0.6)
    v.decided(2.0, home=True)
    assert not v.done(2.1, doubt=True) and not v.overdue(2.1, doubt=True)
    assert v.done(2.2, doubt=False)                 # cleared: done
    v.decided(3.0, home=True)
    assert not v.overdue(3.59, doubt=True)
    assert v.overdue(3.6, doubt=True) and not v.done(3.6, doubt=True)
    assert not v.overdue(3.6, doubt=False) and v.done(3.6, doubt=False)
    v.reset()                                       # called out: wait for the next home
    assert not v.overdue(9.0, doubt=True) and not v.done(9.0, doubt=False)


def test_no_doubt_must_last_the_clear_time_without_a_break():
    """Unseen cable 74166: Black lying out near the image's edge was read at two places
    by turns, each starting its count again, and the doubt lapsed for one frame between
    — the cable was done with Black out. No doubt counts only once it has lasted
    `loop.home_clear_s` (0.05 s by default) without a break."""
    from cellctl.config import load_config

    v = HomeVerdict.from_config(load_config(None))
    assert v.clear_s == 0.05
    v.decided(2.0, home=True)
    frame = 1 / 60
    for k in range(12):                             # a doubt that lapses every third frame
        assert not v.done(2.0 + k * frame, doubt=k % 3 != 1)
    t = 2.0 + 12 * frame
    assert not v.done(t, doubt=False) and not v.done(t + 0.049, doubt=False)
    assert v.done(t + 0.051, doubt=False)


def test_an_escape_at_home_takes_the_cable_up_again():
    v = HomeVerdict(max_wait_s=0.6)
    v.decided(2.0, home=True)
    v.decided(2.1, home=False)                      # escaped: the arm leaves home
    assert not v.done(3.0, doubt=False)
    v.decided(4.0, home=True)
    assert v.done(4.0, doubt=False)


def test_unsure_sightings_counted_off_the_groove_are_a_doubt():
    steady = SteadySightings(1, min_confidence=0.5)
    groove = (531.0, 719.0)
    assert not steady.counting_off(0, *groove, off_px=16.0)
    steady.rows([WireTip("black", 630.0, 647.0, True, 0.45)], [True])
    assert steady.counting_off(0, *groove, off_px=16.0)       # 120 px off, counting
    assert not steady.counting_off(0, 625.0, 650.0, off_px=16.0)   # at its groove
    steady.forget()
    assert not steady.counting_off(0, *groove, off_px=16.0)


def test_a_seated_wire_seen_only_off_its_groove_since_it_was_seated_is_a_doubt():
    """Unseen cable 79149: Black, released 30 px short of its groove, sprang back to
    lie 110 px away and was read there at 0.04-0.15 only; nothing was seen in its
    groove, and the cell went home with it out. A wire seen nowhere is no such doubt
    (a black one in its dark slot can show nothing: unseen cable 79000)."""
    groove = (531.0, 719.0)
    steady = SteadySightings(1, min_confidence=0.5, grooves_px=[groove])
    est = TipEstimator(1, 1 / 60, gate_px=20.0, confirm_frames=3)
    lying = WireTip("black", 642.0, 693.0, True, 0.1)
    hidden = WireTip("black", None, None, False, 0.0)

    def doubted(tip, seated):
        steady.rows([tip], [True], [seated])
        return doubted_wires([seated], [groove], steady, est, off_px=16.0)

    assert doubted(lying, False) == []          # not seated: nothing to doubt
    assert doubted(hidden, True) == []          # seated, seen nowhere: no evidence
    assert doubted(lying, True) == [0]          # seen only far off its groove
    assert doubted(hidden, True) == [0]         # ... within the last half second
    for _ in range(SteadySightings.SEEN_OFF_FRAMES):
        doubted(hidden, True)
    assert doubted(hidden, True) == []          # ... and no longer
    # seen in its groove, even unsure and covered: no doubt, and sightings far off
    # after it (a wire laid over it later, its end read where it goes under) raise
    # none again
    assert doubted(lying, True) == [0]
    assert doubted(WireTip("black", 536.0, 712.0, True, 0.1, covered=True), True) == []
    assert doubted(lying, True) == []
    assert doubted(hidden, False) == []         # called out: seated again, seen again
    assert doubted(lying, True) == [0]
    steady.forget()
    assert not steady.unseen_in_groove(0)


def test_a_jump_waiting_for_its_confirmation_is_a_doubt():
    est = TipEstimator(1, 1 / 60, gate_px=20.0, confirm_frames=3)
    est.update(0.0, [(531.0, 719.0)])
    est.update(1 / 60, [(531.0, 719.0)])
    assert not est.jump_pending(0)
    est.update(2 / 60, [(631.0, 650.0)])            # beyond the gate: held back
    assert est.jump_pending(0)
    est.update(3 / 60, [(631.0, 650.0)])
    est.update(4 / 60, [(631.0, 650.0)])            # the third agrees: the track moves
    assert not est.jump_pending(0)
    pos, _ = est.predict(4 / 60)
    assert math.hypot(pos[0][0] - 631.0, pos[0][1] - 650.0) < 1.0


def test_no_wait_configured_is_done_at_home_at_once():
    from cellctl.config import load_config

    assert load_config(None).loop.home_doubt_wait_s == 0.6
    v = HomeVerdict(max_wait_s=0.0)                  # loop.home_doubt_wait_s: 0
    v.decided(1.0, home=True)
    assert v.done(1.0, doubt=True) and not v.overdue(5.0, doubt=True)



def test_no_doubt_counts_only_on_frames_of_the_cell_at_home():
    """Beside CPU hogs the service's vision ran behind the loop and 1052 was done with
    Black out at a home where no doubt had been raised yet: the newest frame was taken
    before home. No doubt on such a frame says nothing."""
    v = HomeVerdict(max_wait_s=0.6)                  # loop.home_settle_s: 0
    v.decided(2.0, home=True)
    assert not v.done(2.0, doubt=False, t_exposed=1.983)
    assert v.done(2.03, doubt=False, t_exposed=2.0)
    v = HomeVerdict(max_wait_s=0.6, settle_s=0.05)
    v.decided(2.0, home=True)
    assert not v.done(2.06, doubt=False, t_exposed=2.033)
    assert v.done(2.07, doubt=False, t_exposed=2.05)
    assert not v.done(2.07, doubt=True, t_exposed=2.05)


class _Wires:
    """What the verdict reads of the vision (FeedWires / SharedWires)."""

    def __init__(self, doubted: list[int], t_last_exposure: float):
        self.doubted = doubted
        self.t_last_exposure = t_last_exposure


class _CallOuts:
    """The controller's side of the verdict: the wires it was told are out."""

    def __init__(self):
        self.called: list[int] = []

    def call_out(self, i: int) -> None:
        self.called.append(i)


def test_judge_calls_the_doubted_wires_out_when_overdue_and_is_done_on_fresh_frames():
    v, ctrl = HomeVerdict(max_wait_s=0.6), _CallOuts()
    v.decided(1.0, home=True)
    assert not v.judge(1.3, _Wires([3], 1.28), ctrl) and ctrl.called == []
    assert not v.judge(1.6, _Wires([1, 3], 1.58), ctrl)
    assert ctrl.called == [1, 3] and v.since is None   # called out; wait for home again
    v.decided(2.5, home=True)
    assert not v.judge(2.5, _Wires([], 2.483), ctrl)   # the frame is of before home
    assert v.judge(2.53, _Wires([], 2.5), ctrl)


def _with_disturbance(monkeypatch, add) -> None:
    """Each cable's scenario as built, with `add(scenario, recipe)` putting in more
    disturbances (hands, camera faults) before the world arms them."""
    from sim_backend import cell

    build = cell.build

    def built(name, cfg, recipe, seed):
        sc = build(name, cfg, recipe, seed)
        add(sc, recipe)
        return sc

    monkeypatch.setattr(cell, "build", built)


def test_the_loop_in_one_process_is_judged_as_the_service_is(monkeypatch):
    """`cellctl sim` and `bench cycle` end a cable on the service's verdict, not on the
    simulator's truth: Black, pulled out of its groove on the way home and hidden from
    the camera, is not seen out, so the service passes the cable at home — and the loop
    in one process ends there too, with the failure `done_with_wire_out`, where it used
    to run on and re-grasp it. (Until session nineteen this took unseen cable 1052
    with no wait at home, whose Black lay out unseen; the detector no longer misses it.)"""
    from cellctl.config import load_config
    from cellctl.simrun import run
    from sim_backend.disturbances import CameraFault, Hand, Trigger

    def black_out_unseen(sc, recipe):
        black = recipe.colors.index("black")
        sc.hands.append(Hand(black, (0.0, -0.004), Trigger(("seated", black), delay_s=0.15)))
        sc.camera_faults.append(CameraFault("hide", Trigger(("seated", black), delay_s=0.15),
                                            duration_s=2.0, wire=black))

    _with_disturbance(monkeypatch, black_out_unseen)
    s = run(load_config(None), "exp1", None, 0, vision="truth").summary
    assert not s["success"] and s["fault"] == "done_with_wire_out"
    homes = [e["t"] for e in s["events"] if e["kind"] == "home"]
    assert len(homes) == 1 and s["events"][-1]["kind"] == "fault"
    assert [w["seated"] for w in s["seat_error"]] == [True, True, True, False]


def test_a_wire_the_controller_lost_track_of_is_held_to_sure_sightings_no_more():
    steady = SteadySightings(1, min_confidence=0.5, grooves_px=[(531.0, 719.0)])
    off = WireTip("black", 630.0, 647.0, True, 0.45)
    rows = steady.rows([off], [True], [True], [False])   # seated: counted, held back
    assert math.isnan(rows[0][0]) and steady.counting_off(0, 531.0, 719.0, off_px=16.0)
    elsewhere = WireTip("black", 629.0, 629.0, True, 0.45)   # 18 px on: a new count
    rows = steady.rows([elsewhere], [True], [False], [True])  # called out at home
    assert rows[0][:2] == [629.0, 629.0]                 # passed on as it is seen
    rows = steady.rows([WireTip("black", 626.0, 650.0, True, 0.14)], [True], [False], [True])
    assert rows[0][:2] == [626.0, 650.0]
    rows = steady.rows([off], [True], [True], [False])   # seated again: held back again
    assert math.isnan(rows[0][0])


def test_a_wire_whose_escape_was_seen_stays_held_to_sure_sightings():
    """Unseen cable 67432: Red, taken for seated, was seen out and taken for escaped
    (no call-out); letting its unsure sightings through then moved its estimate onto a
    misread 200 px away, three frames in a row, and Red was lost for good (timeout)."""
    steady = SteadySightings(1, min_confidence=0.5, grooves_px=[(531.0, 719.0)])
    off = WireTip("red", 630.0, 647.0, True, 0.45)
    steady.rows([off], [True], [True], [False])
    rows = steady.rows([WireTip("red", 403.0, 594.0, True, 0.3)], [True], [False], [False])
    assert math.isnan(rows[0][0])


def test_a_wire_let_go_to_realign_another_is_followed_where_it_is_seen():
    """Unseen cable 67403: Black, carried, was let go when Red escaped; it sprang back
    200 px and was seen there only unsure (0.14-0.29), while its estimate stayed where
    the jaws let it go, inside its groove region: eq. (8) went home and the cable was
    done with Black out (a timeout in one process before the verdict came to it)."""
    from cellctl.config import load_config
    from cellctl.simrun import run

    s = run(load_config(None), "random", None, 67403, vision="pipeline").summary
    assert s["success"], s["fault"]
    black = [e for e in s["events"] if e["wire"] == "black"]
    assert [e["kind"] for e in black][:2] == ["grasped", "released"]
    assert black[-1]["kind"] == "seated"


def test_a_wire_released_short_of_its_groove_and_never_seen_there_is_taken_again():
    """Unseen cable 79149: Black, caught a millimetre behind its tip, was released with
    its tip 30 px short of its groove, sprang back onto the dark fixture and was read
    there at 0.04-0.15 only; taken for seated, with nothing seen in its groove, the
    cable was done with Black out. Now that is a doubt at home: Black is called out,
    grasped where it lies and seated."""
    from cellctl.config import load_config
    from cellctl.simrun import run

    s = run(load_config(None), "random", None, 79149, vision="pipeline").summary
    assert s["success"], s["fault"]
    black = [e["kind"] for e in s["events"] if e["wire"] == "black"]
    assert black.count("grasped") >= 2 and black[-1] == "seated"
    assert all(w["seated"] for w in s["seat_error"])


def _green_out_then_seated_again(seed: int, out_event: str) -> None:
    """Cable `seed` in the line's variety (`sim.scenes: varied`), in one process: done,
    Green out once (`out_event`), grasped again and seated, every wire in its groove."""
    from cellctl.config import load_config
    from cellctl.simrun import run

    cfg = load_config(None)
    cfg = cfg.model_copy(update={"sim": cfg.sim.model_copy(update={"scenes": "varied"})})
    s = run(cfg, "random", None, seed, vision="pipeline").summary
    assert s["success"], s["fault"]
    green = [e["kind"] for e in s["events"] if e["wire"] == "green"]
    assert out_event in green and green.count("grasped") >= 2 and green[-1] == "seated"
    assert all(w["seated"] for w in s["seat_error"])


def test_a_wire_pulled_out_and_seen_in_the_open_is_not_kept_seated_by_its_cover():
    """Unseen cable 81334, varied scenes: seated Green is pulled out of its groove while
    Black is carried and lies 446 px from it, read there at 1.0 on six frames in seven
    and covered on the seventh. Each covered frame renewed the memory of a covered end,
    so the sure sightings between were taken for it; Green stayed "seated" and the
    cable was done with it out. Now the sure sightings reach the estimator: Green is
    grasped again and seated."""
    _green_out_then_seated_again(81334, "escaped")


def test_a_wire_pulled_out_of_the_jaws_beside_a_dark_fixture_is_seen_left_behind():
    """Unseen cable 81531, varied scenes: Green is pulled out of the jaws and lies with
    its end at the dark fixture's edge. The blend of its lower edge with the fixture
    falls in black's band and ran along its end, and its tin lay ahead of it, joined to
    it in the wires' union: the end was read covered (0.3) on every whole-frame look,
    so the jaws were not seen to have left Green behind, the valve opened at its
    groove, and the cable was done with Green out. Now the end is seen sure where it
    lies: Green is grasped again and seated."""
    _green_out_then_seated_again(81531, "lost_grip")


def test_a_wire_thrown_onto_the_dark_fixture_is_seen_there():
    """Unseen cable 81448, varied scenes: Green springs out of its groove as it is
    released and comes to rest on the dark fixture. Its tin, as wide as the wire under
    the blur, was taken for insulation (the tip read 8 px beyond the insulation's end,
    0.15), and its shadow wrapped round its end for a wire lying over it (covered): never
    sure, Green stayed "seated" and the cable was done with it out. Now Green is seen
    out, grasped again and seated."""
    _green_out_then_seated_again(81448, "escaped")


def test_a_wire_called_out_at_home_is_grasped_where_it_lies(monkeypatch):
    """With a wait at home too short for the count (0.05 s), a seated Black pulled out
    of its groove just after home, halfway to the gripper (its sightings there unsure),
    is called out while its estimate is still at its groove; then Black is grasped where
    it lies — the jaws close on it — seated again and the cable done. (Before, the arm
    went to its empty groove, closed on nothing and came home again, time after time;
    until session nineteen this took unseen cable 1052, whose Black the detector no
    longer misreads.)"""
    from cellctl.config import load_config
    from cellctl.control import TwoLevelController
    from cellctl.model.camera import PinholeCamera
    from cellctl.simrun import run
    from sim_backend.disturbances import Hand, Trigger

    cfg = load_config(None)

    def black_pulled_towards_home(sc, recipe):
        black = recipe.colors.index("black")
        cam, z = PinholeCamera.from_config(cfg.camera), sc.layout.z_m
        groove = np.array(recipe.wires[black].groove_px, float)
        halfway = 0.5 * (groove + np.array(cfg.controller.home_px, float))
        off = cam.backproject(*halfway, z)[:2] - cam.backproject(*groove, z)[:2]
        sc.hands.append(Hand(black, tuple(off), Trigger(("seated", black), delay_s=0.45),
                             duration_s=0.3, move_s=0.1))

    called: list[int] = []
    call_out = TwoLevelController.call_out

    def spied(self, i):
        called.append(i)
        call_out(self, i)

    _with_disturbance(monkeypatch, black_pulled_towards_home)
    monkeypatch.setattr(TwoLevelController, "call_out", spied)
    short = cfg.model_copy(update={"loop": cfg.loop.model_copy(
        update={"home_doubt_wait_s": 0.05})})
    s = run(short, "exp1", None, 0, vision="pipeline").summary
    ev = s["events"]
    black = cfg.load_recipe().colors.index("black")
    assert black in called
    homes = [e["t"] for e in ev if e["kind"] == "home"]
    grasps = [e["t"] for e in ev if e["kind"] == "grasped" and e["wire"] == "black"]
    assert len(homes) >= 2 and s["success"], (homes, s["fault"])
    for a, b in itertools.pairwise(homes):
        assert any(a < g < b for g in grasps), (a, b, grasps)


def test_a_carried_wire_let_go_leaves_no_jump_pending():
    """Unseen cable 67114: one misread of Green while it was carried started a jump of
    its offset from the jaws; unconfirmed, it stayed pending after the release, a doubt
    at home about a wire seated well, and Green was called out (1.4 s lost). A jump of
    the offset means nothing once the wire is let go."""
    est = TipEstimator(1, 1 / 60, gate_px=20.0)
    est.record_gripper(0.0, 400.0, 300.0, 0.0, 0.0)
    est.update(-0.02, [(406.0, 297.0)])
    est.set_carrier(0)
    est.record_gripper(1 / 60, 400.0, 300.0, 0.0, 0.0)
    est.update(1 / 60, [(406.0, 351.0)])            # 54 px off the offset: held back
    assert est.jump_pending(0)
    est.set_carrier(None)                           # released into its groove
    assert not est.jump_pending(0)

