"""The swing/stance rule of one leg (common.contact), the NMPC's FSM and the WBC's stance decision."""

import numpy as np
import pytest

from centroidal_nmpc import gait as gaits
from legged_density_planner.common import contact
from legged_density_planner.common.contact import LATE, STANCE, SWING
from legged_density_planner.common.interfaces import MpcOutput, SwingTrajectory
from wbc_qp.leg_control import stance_at


def test_early_touchdown_after_the_fraction_ends_the_swing_and_latches():
    # in a scheduled swing, a touchdown before 60 % of it is ignored, one after ends the swing
    assert contact.leg_step(SWING, False, False, True, 0.59) == (SWING, False)
    assert contact.leg_step(SWING, False, False, True, 0.6) == (STANCE, True)
    # the early touchdown holds for the rest of the swing, even if the contact flickers
    assert contact.leg_step(STANCE, True, False, False, 0.7) == (STANCE, True)
    # the fraction is a setting
    assert contact.leg_step(SWING, False, False, True, 0.45, early_fraction=0.4) == (STANCE, True)
    assert contact.leg_step(SWING, False, False, True, 0.45, early_fraction=0.5) == (SWING, False)


def test_late_stance_until_contact_and_stance_legs_keep_stance():
    # scheduled stance without contact after a swing: late, until contact
    assert contact.leg_step(SWING, False, True, False, 0.0) == (LATE, False)
    assert contact.leg_step(LATE, False, True, False, 0.0) == (LATE, False)
    assert contact.leg_step(LATE, False, True, True, 0.0) == (STANCE, False)
    # a stance leg that loses contact (slip, bounce) stays in stance; the early flag is cleared
    assert contact.leg_step(STANCE, True, True, False, 0.0) == (STANCE, False)


def test_swing_progress():
    assert contact.swing_progress(1.05, 1.0, 1.2) == pytest.approx(0.25)
    assert contact.swing_progress(1.0, 1.0, 1.0) == 0.0      # a zero-length swing does not divide by zero


@pytest.mark.parametrize("t, touching, stance", [
    (0.95, False, True),     # before liftoff
    (1.05, True, False),     # 25 % of the swing: a touch is not a touchdown yet
    (1.15, True, True),      # 75 %: early touchdown
    (1.15, False, False),    # swinging
    (1.25, False, False),    # past touchdown time without contact: late, still a swing
    (1.25, True, True),      # late touchdown
    (1.45, False, True),     # past the late window: stance whatever the contact says
])
def test_planned_swing_stance(t, touching, stance):
    assert contact.planned_swing_stance(t, 1.0, 1.2, touching) is stance


def test_wbc_stance_decision_uses_the_rule_per_leg_with_its_fraction():
    traj = SwingTrajectory(np.zeros(3), np.array([0.1, 0.0, 0.0]), 1.0, 1.2, 0.08)
    mpc = MpcOutput(t0=1.0, dt=0.03, forces=np.zeros((2, 12)), contacts=np.ones((2, 4), bool),
                    states=np.zeros((3, 12)), swing=(traj, None, traj, None), stance_now=np.ones(4, bool),
                    gait="trot", ok=True, status="solved", timings_ms={})
    touching = np.array([True, False, False, True])
    # at 50 % of the swing: FL touches (not yet a touchdown at 0.6), RL swings, FR and RR have no swing
    np.testing.assert_array_equal(stance_at(mpc, 1.1, touching), [False, True, False, True])
    np.testing.assert_array_equal(stance_at(mpc, 1.1, touching, early_fraction=0.5), [True, True, False, True])


def test_fsm_and_the_planned_rule_agree_on_one_swing():
    """The FSM (with memory) and the planned-swing rule (without) give the same stance while a
    leg's contact is what it measures once touched down: one swing of FL, early touchdown at 70 %."""
    sched = gaits.GaitSchedule()
    sched.switch_to(gaits.make_gait("trot", 0.5, 0.5), 0.0)
    fsm = gaits.ContactFSM()
    liftoff, touchdown = sched.swing_window(0, 0.01)
    for t in np.arange(0.0, 0.25, 0.002):
        touching = bool(contact.swing_progress(t, liftoff, touchdown) >= 0.7 or t < liftoff)
        fsm.update(sched, t, [touching, True, True, True])
        assert fsm.in_stance()[0] == contact.planned_swing_stance(t, liftoff, touchdown, touching), t
