"""When a cable is done (cellctl.runtime.verdict), and the doubts the vision process
publishes for it: a seated wire's unsure sightings counted off its groove, sure ones
beyond the estimator's gate waiting for their confirmation."""

import math

from cellctl.runtime.verdict import HomeVerdict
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

