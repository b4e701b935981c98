"""The WBC core (wbc_qp.controller, no rclpy): safe stand, QP failure fallback, tick adaptation, settings."""

import dataclasses

import numpy as np
import pytest

from centroidal_nmpc.controller import LocomotionController
from centroidal_nmpc.reference import from_twist
from legged_density_planner.common import robot
from legged_density_planner.common.interfaces import LegCommand, RobotState
from wbc_qp.baseline import BaselineController
from wbc_qp.controller import (BASELINE_FALLBACK, SAFE_STAND, TRACKING, WbcController,
                               WbcControllerSettings)
from wbc_qp.leg_control import LegControlError
from wbc_qp.wbc import WholeBodyQP


def _state(t=0.0):
    height, stand = robot.nominal_stand()
    return RobotState(t, np.array([0.0, 0.0, height]), np.array([0, 0, 0, 1.0]), np.zeros(3), np.zeros(3),
                      stand.copy(), np.zeros(12), np.ones(4, bool))


@pytest.fixture(scope="module")
def mpc():
    ctl = LocomotionController()
    ref = from_twist(0.0, (0.0, 0.0), 0.0, (0.0, 0.0), 0.0, ctl.base_height, 1.0, 0.03)
    return ctl.update(_state(), ref)


def _is_stand(cmd, settings):
    _, q_stand = robot.nominal_stand()
    np.testing.assert_array_equal(cmd.q, q_stand)
    np.testing.assert_array_equal(cmd.qd, 0.0)
    np.testing.assert_array_equal(cmd.tau, robot.static_stand_torques())
    np.testing.assert_array_equal(cmd.kp, settings.stand_kp)
    np.testing.assert_array_equal(cmd.kd, settings.stand_kd)
    return True


def test_stale_mpc_means_a_safe_stand_and_fresh_mpc_tracking_again(mpc):
    settings = WbcControllerSettings(mpc_timeout=0.1, stand_kp=33.0, stand_kd=0.7)
    c = WbcController(settings)
    out = c.update(_state(0.0), mpc)
    assert out.mode == TRACKING and out.log == () and not c.safe_stand
    assert not np.array_equal(out.command.kp, settings.stand_kp)         # the QP's gains, not the stand's

    out = c.update(_state(0.1 + 1e-6), mpc)                              # older than mpc_timeout
    assert out.mode == SAFE_STAND and _is_stand(out.command, settings) and c.safe_stand
    assert [m.level for m in out.log] == ["error"] and "safe stand" in out.log[0].text
    out = c.update(_state(0.102), mpc)
    assert out.mode == SAFE_STAND and out.log == ()                      # said once
    assert c.update(_state(0.104), None).mode == SAFE_STAND              # no MPC output at all

    fresh = dataclasses.replace(mpc, t0=0.106)
    out = c.update(_state(0.106), fresh)
    assert out.mode == TRACKING and not c.safe_stand
    assert [m.level for m in out.log] == ["info"] and "back" in out.log[0].text
    assert c.counters == {"commands": 5, "safe_stand_ticks": 3, "qp_failures": 0, "clamped_commands": 0,
                          "nonfinite_commands": 0}
    assert c.timer.count == 5


def test_no_mpc_before_the_first_output_is_a_safe_stand():
    c = WbcController()
    out = c.update(_state(0.0), None)
    assert out.mode == SAFE_STAND and _is_stand(out.command, c.settings)
    with pytest.raises(ValueError):
        out.command.q[0] = 1.0                                           # the stand is read-only


def test_failed_qp_gives_the_baseline_command_for_that_tick(mpc):
    c = WbcController()
    real = c.qp._qp
    c.qp._qp = lambda *a: (None, False, "QP not solved: injected")
    state = _state(0.0)
    out = c.update(state, mpc)
    expected = BaselineController(c.settings.baseline).command(state, mpc)   # independent instance
    assert out.mode == BASELINE_FALLBACK
    for name in ("q", "qd", "tau", "stance", "kp", "kd"):
        np.testing.assert_array_equal(getattr(out.command, name), getattr(expected, name))
    assert c.counters["qp_failures"] == 1 and c.last_qp_status == "QP not solved: injected"
    assert out.log[0].level == "error" and out.log[0].repeats
    c.qp._qp = real
    out = c.update(_state(0.002), mpc)                                   # only that tick
    assert out.mode == TRACKING and c.counters["qp_failures"] == 1
    np.testing.assert_array_equal(out.command.kp, c.settings.qp.joint_kp)


def test_both_leg_controllers_return_a_leg_command_and_fail_the_same_way(mpc):
    state = _state(0.0)
    for ctl in (WholeBodyQP(), BaselineController()):
        cmd = ctl.command(state, mpc)
        assert type(cmd) is LegCommand and cmd.q.shape == (12,) and cmd.stance.shape == (4,)
    poisoned = dataclasses.replace(mpc, forces=np.full_like(mpc.forces, np.nan))
    for ctl in (WholeBodyQP(), BaselineController()):
        with pytest.raises(LegControlError):
            ctl.command(state, poisoned)
    # and the core passes nothing non-finite on: neither has a command, so it stands for that tick
    c = WbcController()
    out = c.update(state, poisoned)
    assert out.mode == SAFE_STAND and _is_stand(out.command, c.settings) and c.counters["qp_failures"] == 1
    assert [m.level for m in out.log] == ["error", "error"]


def test_control_dt_follows_the_real_tick_and_survives_a_settings_change(mpc):
    c = WbcController()
    c.update(_state(0.0), mpc)
    c.update(_state(0.004), mpc)
    assert c.qp.settings.control_dt == 0.004 - 0.0
    c.update(_state(0.104), dataclasses.replace(mpc, t0=0.104))        # a pause, not a tick: kept
    assert c.qp.settings.control_dt == 0.004
    c.replace_settings(WbcControllerSettings(qp=dataclasses.replace(c.settings.qp, w_swing=50.0)))
    assert c.qp.settings.control_dt == 0.004 and c.qp.settings.w_swing == 50.0


def test_replaced_settings_switch_the_mode_and_the_stand_gains(mpc):
    c = WbcController()
    c.replace_settings(WbcControllerSettings(mode="baseline", stand_kp=12.0))
    state = _state(0.0)
    out = c.update(state, mpc)
    expected = BaselineController().command(state, mpc)
    assert out.mode == TRACKING
    np.testing.assert_array_equal(out.command.tau, expected.tau)
    assert c.update(_state(1.0), mpc).command.kp[0] == 12.0
    with pytest.raises(ValueError, match="mode"):
        WbcControllerSettings(mode="mpc")


def test_a_command_never_leaves_past_the_urdf_limits(mpc, monkeypatch):
    """A leg controller's command past the URDF limits is clamped to them (counted); one that
    is not finite becomes the safe stand (counted), whatever the leg controller returns."""
    c = WbcController()
    limits = robot.urdf_joint_limits()
    n = robot.NUM_JOINTS
    wild = LegCommand(q=np.full(n, 50.0), qd=np.full(n, -1e6), tau=np.full(n, 1e299), stance=np.ones(4, bool),
                      kp=np.full(n, 40.0), kd=np.ones(n))
    monkeypatch.setattr(c.qp, "command", lambda state, mpc: wild)
    out = c.update(_state(0.0), mpc)
    assert out.mode == TRACKING and c.counters["clamped_commands"] == 1
    np.testing.assert_array_equal(out.command.q, limits.upper)
    np.testing.assert_array_equal(out.command.qd, -limits.velocity)
    np.testing.assert_array_equal(out.command.tau, limits.effort)
    monkeypatch.setattr(c.qp, "command", lambda state, mpc: dataclasses.replace(wild, tau=np.full(n, np.nan)))
    out = c.update(_state(0.002), mpc)
    assert out.mode == SAFE_STAND and c.counters["nonfinite_commands"] == 1
    assert _is_stand(out.command, c.settings) and "not finite" in out.log[-1].text
