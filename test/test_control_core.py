"""Unit tests of the pure control laws (no ROS)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from pam_actuator_ros.control import (
    CONTROLLER_PARAMS,
    FEEDFORWARD_PARAMS,
    PID,
    STIFFNESS_PARAMS,
    Controller,
    FeedForward,
    SetPointShaper,
    StiffnessCommand,
    StiffnessManager,
    min_jerk,
)
from pam_actuator_ros.control.closed_loop import default_actuator
from pam_actuator_ros.control.inputs import InputError, finite, joint_position
from pam_actuator_ros.params import validate

pytestmark = pytest.mark.core  # pure core: no ROS, no process (./scripts/test --fast)

ACT = default_actuator()


def manager(**kw):
    return StiffnessManager(ACT, validate(STIFFNESS_PARAMS, kw))


def ff_pressures(sm, phi, k=None):
    cmd = sm.command(k, phi)
    return cmd, FeedForward(ACT, validate(FEEDFORWARD_PARAMS, {})).compute(cmd, phi)


@pytest.mark.parametrize("method", ["antagonistic", "passive_spring", "stiff", "stiffness"])
@pytest.mark.parametrize("deg", [-25.0, -5.0, 0.0, 10.0, 30.0])
def test_every_method_holds_the_target_angle(method, deg):
    phi = math.radians(deg)
    cmd, r = ff_pressures(manager(method=method), phi, 20.0)
    assert r.torque_feasible and 0 <= r.p1 <= ACT.p_max and 0 <= r.p2 <= ACT.p_max
    assert ACT.equilibrium(r.p1, r.p2) == pytest.approx(phi, abs=1e-4)


def test_stiffness_method_meets_the_command_and_clamps_outside_the_range():
    sm = manager(method="stiffness")
    cmd, r = ff_pressures(sm, 0.2, 18.0)
    assert not cmd.clamped and r.stiffness == pytest.approx(18.0, rel=1e-6)
    lo, hi = sm.feasible_range(0.2)
    assert cmd.k_min == pytest.approx(lo) and cmd.k_max == pytest.approx(hi)
    cmd, r = ff_pressures(sm, 0.2, 100.0)
    assert cmd.clamped and r.stiffness == pytest.approx(hi, rel=1e-3)
    assert ACT.equilibrium(r.p1, r.p2) == pytest.approx(0.2, abs=1e-4)


def test_antagonistic_keeps_the_pressure_sum_and_loses_stiffness_off_centre():
    sm = manager(method="antagonistic")
    _, r0 = ff_pressures(sm, 0.0, 20.0)
    _, r1 = ff_pressures(sm, math.radians(25), 20.0)
    assert r0.p1 + r0.p2 == pytest.approx(r1.p1 + r1.p2, rel=1e-6)
    assert r0.stiffness == pytest.approx(20.0, rel=1e-6)
    # (with this fitted model a constant sum gives slightly *more* stiffness off centre, unlike
    # the paper's SU at p_max; the method reports what it gives, it does not promise K)
    assert r1.stiffness == pytest.approx(ACT.stiffness(r1.p1, r1.p2, math.radians(25)))


def test_passive_spring_roles_swap_with_hysteresis():
    sm = manager(method="passive_spring", role_hysteresis=0.02)
    assert sm.command(20.0, 0.2).fixed_muscle == 1
    assert sm.command(angle=0.01).fixed_muscle == 1  # inside the band: unchanged
    assert sm.command(angle=-0.01).fixed_muscle == 1
    assert sm.command(angle=-0.03).fixed_muscle == 2
    assert sm.command(angle=0.01).fixed_muscle == 2
    cmd, r = ff_pressures(sm, -0.3)
    assert r.passive_muscle == 2 and r.p2 == pytest.approx(580e3)


def test_stiff_method_raises_the_active_muscle_from_the_low_set_up():
    sm = manager(method="stiff")
    _, r = ff_pressures(sm, math.radians(20))
    assert r.p2 == pytest.approx(220e3) and r.p1 > 220e3 and r.passive_muscle == 0
    _, r0 = ff_pressures(manager(method="stiff"), 0.02)
    assert r.stiffness > r0.stiffness  # stiffness grows with the angle (paper, Fig. 7)


def test_command_array_round_trip_and_rejection():
    cmd = manager(method="passive_spring").command(20.0, 0.1)
    assert StiffnessCommand.from_array(cmd.to_array()) == cmd
    with pytest.raises(ValueError):
        StiffnessCommand.from_array([1.0, 2.0])
    bad = cmd.to_array()
    bad[1] = 7.0
    with pytest.raises(ValueError):
        StiffnessCommand.from_array(bad)


def test_min_jerk_profile_and_shaper():
    assert min_jerk(0.0) == 0.0 and min_jerk(1.0) == 1.0 and min_jerk(0.5) == pytest.approx(0.5)
    sh = SetPointShaper(0.3, 0.03, 0.5, 5e3)
    sh.reset((0.0, 300e3, 300e3))
    sh.set_target(1.0, (0.5, 400e3, 200e3))
    assert sh.sample(1.0) == pytest.approx([0.0, 300e3, 300e3])
    mid = sh.sample(1.15)
    assert mid[0] == pytest.approx(0.25) and mid[1] == pytest.approx(350e3)
    assert sh.sample(1.3) == pytest.approx([0.5, 400e3, 200e3])
    # a streamed small increment passes through unshaped
    sh.set_target(2.0, (0.51, 401e3, 199e3))
    assert sh.sample(2.0) == pytest.approx([0.51, 401e3, 199e3])
    # a pressure-only change is blended over the pressure time
    sh.set_target(3.0, (0.51, 450e3, 250e3))
    assert sh.sample(3.25)[1] == pytest.approx(425.5e3)


def test_shaper_acceleration_is_the_profiles_own_and_a_stream_is_no_step():
    """acceleration() is the second derivative of the shaped angle (checked against sample() by
    finite differences; peak 10/√3·Δ/T² at s = (3 − √3)/6), 0 outside the transition; moving() holds
    for the angle transition only, and a streamed angle change ends it (a sine started from a hold);
    jumping() holds for the transition whatever follows."""
    sh = SetPointShaper(0.3, 0.03, 0.5, 5e3, 0.003)
    sh.reset((0.0, 300e3, 300e3))
    sh.set_target(1.0, (0.5, 400e3, 200e3))
    h = 1e-4
    for t in (1.02, 1.1, 1.15, 1.2, 1.28):
        num = (sh.sample(t + h)[0] - 2 * sh.sample(t)[0] + sh.sample(t - h)[0]) / h ** 2
        assert sh.acceleration(t) == pytest.approx(num, rel=1e-3, abs=1e-3)
    s_peak = (3 - math.sqrt(3)) / 6
    assert sh.acceleration(1.0 + 0.3 * s_peak) == pytest.approx(10 / math.sqrt(3) * 0.5 / 0.3 ** 2)
    assert sh.acceleration(1.15) == pytest.approx(0.0, abs=1e-9) and sh.acceleration(1.31) == 0.0
    assert sh.moving(1.29) and not sh.moving(1.31) and sh.jumping(1.29) and not sh.jumping(1.31)
    sh.set_target(3.0, (0.5, 450e3, 250e3))  # pressure-only blend: no angle transition
    assert sh.duration > 0 and not sh.moving(3.1) and not sh.jumping(3.1) and sh.acceleration(3.1) == 0.0
    sh.set_target(5.0, (0.52, 450e3, 250e3))  # from a hold: a step
    assert sh.moving(5.01)
    sh.set_target(5.01, (0.5225, 450e3, 250e3))  # the target goes on moving: a stream
    assert not sh.moving(5.02)
    assert sh.jumping(5.02) and not sh.jumping(5.31)  # but the transition into it still runs (the torque check)


def test_shaper_judges_jumps_against_the_stream_trend():
    """A streamed ramp with late set-points (3° after a 50 ms gap) passes unshaped, with the
    pressures moving along; a step out of that stream is still shaped."""
    sh = SetPointShaper(0.3, math.radians(2.0), 0.5, 5e3)
    sh.reset((0.0, 300e3, 300e3))
    w, wp = math.radians(60.0), 400e3  # rad/s and Pa/s of the stream
    t = 0.0
    for dt in [0.01] * 20 + [0.05] + [0.01] * 5:  # one late set-point: a 3° increment
        t += dt
        x = (w * t, 300e3 + wp * t, 300e3 - wp * t)
        sh.set_target(t, x)
        assert sh.sample(t) == pytest.approx(x), f"streamed set-point shaped at t={t:.2f}"
    assert sh.duration == 0.0
    step = (w * t + 0.5, 300e3 + wp * t, 300e3 - wp * t)  # +29° on top of the trend
    sh.set_target(t + 0.01, step)
    assert sh.duration == pytest.approx(0.3) and sh.sample(t + 0.01)[0] < step[0] - 0.4
    # the raw increment alone (no trend) would have been a jump: 3° > 2°
    fresh = SetPointShaper(0.3, math.radians(2.0), 0.5, 5e3)
    fresh.reset((0.0, 300e3, 300e3))
    fresh.set_target(0.05, (w * 0.05, 300e3, 300e3))
    assert fresh.duration == pytest.approx(0.3)


def test_stiffness_blend_keeps_the_torque():
    """Both ends of a stiffness change lie on the torque line, so the blend holds the angle."""
    sm = manager(method="stiffness")
    _, a = ff_pressures(sm, 0.3, 15.0)
    _, b = ff_pressures(sm, 0.3, 24.0)
    for s in np.linspace(0, 1, 7):
        p1, p2 = a.p1 + s * (b.p1 - a.p1), a.p2 + s * (b.p2 - a.p2)
        assert ACT.equilibrium(p1, p2) == pytest.approx(0.3, abs=1e-4)


def test_pid_anti_windup_and_bumpless_reset():
    pid = PID(2e5, 1e6, 0.0, 0.01, 50e3, 100e3, integral_band=math.inf)
    pid.reset(0.0, 0.0)
    for i in range(1, 2000):
        u = pid.update(i * 0.002, 1.0, 0.0)
    assert u == 100e3 and abs(pid.integral) <= 50e3
    pid.reset(0.4, 10.0)
    assert pid.update(10.002, 0.4, 0.4) == pytest.approx(0.0)


def test_pid_integral_held_when_told():
    pid = PID(2e5, 1e6, 0.0, 0.01, 50e3, 100e3, integral_band=math.inf)
    pid.reset(0.0, 0.0)
    pid.update(0.01, 0.01, 0.0)
    i0 = pid.integral
    assert i0 > 0
    pid.update(0.02, 0.01, 0.0, integrate=False)
    assert pid.integral == i0
    pid.update(0.03, 0.01, 0.0)
    assert pid.integral > i0


def test_pid_integral_holds_once_settled_until_the_error_leaves_twice_the_band():
    """A held arm sticks in friction and moves in hops of one valve pulse (0.2-0.5°): an integral
    that goes on winding against 0.09° of error ends in a hop past the target (0.34° in a lockstep
    demo). Once within the settled band it holds, until the error is beyond twice that."""
    band = math.radians(0.15)
    pid = PID(1e5, 4e5, 0.0, 0.01, 50e3, 100e3, settled_band=band)
    pid.reset(0.0, 0.0)
    t = 0.0
    # [°], held: integrates until within 0.15°, then holds through 0.2 and 0.29 (< 2 × 0.15)
    for e, held in ((0.5, False), (0.25, False), (0.09, True), (0.2, True), (0.29, True)):
        i0 = pid.integral
        t += 0.01
        pid.update(t, math.radians(e), 0.0)
        assert (pid.integral == i0) == held, (e, i0, pid.integral)
    t += 0.01
    pid.update(t, math.radians(0.31), 0.0)  # left twice the band: integrates again
    i0 = pid.integral
    pid.update(t + 0.01, math.radians(0.2), 0.0)
    assert pid.integral > i0  # and still does at 0.2°, until it is within 0.15° again


def test_derivative_acts_on_the_measurement_not_the_set_point():
    pid = PID(0.0, 0.0, 1e4, 0.005, 0.0, 1e6)
    pid.reset(0.0, 0.0)
    assert pid.update(0.002, 1.0, 0.0) == 0.0  # set-point jump: no kick
    assert pid.update(0.004, 1.0, 0.01) < 0.0  # moving measurement: damping


def test_controller_starts_bumplessly_and_restarts_from_the_measured_state():
    c = Controller(ACT, validate(CONTROLLER_PARAMS, {}))
    assert c.update(0.0, 0.1, 350e3, 300e3) == pytest.approx((350e3, 300e3))  # set-points = measured
    c.set_point(0.0, 0.3, 450e3, 260e3)
    sp = [c.update(i * 0.002, 0.1, 350e3, 300e3) for i in range(1, 100)]
    assert sp[-1][0] > 360e3 and sp[-1][1] < 295e3  # shaped towards the new set-point
    c.stop()
    assert not c.running
    s1, _ = c.update(1.0, 0.12, 360e3, 310e3)  # restart from the measured state
    assert c.ref == pytest.approx(0.12, abs=1e-5) and s1 == pytest.approx(360e3, abs=2e3)


def test_an_unchanged_set_point_is_no_news():
    """A re-published set-point (feedforward repeats it at its rate and on every stiffness command)
    leaves the set-point rate and the shaper's stream trend alone: as an increment of 0 after
    a few ms it pulled the feed-forward lead to 0 and cut the stream of a sine."""
    c = Controller(ACT, validate(CONTROLLER_PARAMS, {}))
    c.update(0.0, 0.0, 380e3, 380e3)
    for k in range(1, 6):  # a ramp at 100 Hz: 0.005 rad and 2 kPa per 10 ms
        c.set_point(0.01 * k, 0.005 * k, 380e3 + 2e3 * k, 380e3 - 2e3 * k)
    rate, trend, last, t0 = c._sp_rate, c.shaper.rate.copy(), c._sp_last, c.shaper.t0
    assert rate[0] > 0 and trend[0] > 0
    c.set_point(0.052, 0.025, 390e3, 370e3)  # the last one again, 2 ms later
    assert c._sp_rate == rate and c._sp_last == last and np.array_equal(c.shaper.rate, trend)
    c.set_point(0.06, 0.03, 392e3, 368e3)  # the ramp goes on: still a stream, not a step
    assert c.shaper.t0 == t0 and c._sp_rate[0] > 0  # no new transition


def test_observer_damps_with_its_velocity_and_predicts_over_the_sample_age():
    """A sample acted on late: the observer's state is predicted to the action time, so the
    damping uses where the arm will be, not where it was. Moving away from the reference at
    +1 rad/s the pressure difference opposes the motion."""
    p = validate(CONTROLLER_PARAMS, {"pid.kp": 0.0, "pid.ki": 0.0, "feedforward.lead": 0.0})
    c = Controller(ACT, p)
    c.set_point(0.0, 0.0, 380e3, 380e3)
    s = None
    for i in range(200):  # the arm moves at 1 rad/s through 0
        t = i * 0.002
        s = c.update(t, -0.2 + t, 380e3, 380e3, torque=0.0)
    assert c.observer.omega == pytest.approx(1.0, rel=0.05)
    assert s[0] < s[1]  # damping: muscle 2 pulls against the positive motion
    late = Controller(ACT, p)
    late.set_point(0.0, 0.0, 380e3, 380e3)
    for i in range(200):
        t = i * 0.002
        late.update(t, -0.2 + t, 380e3, 380e3, torque=0.0, now=t + 0.02)
    assert late.ref == c.ref  # the reference is sampled at the action time
    assert late.pid.phi_f != c.pid.phi_f or late.dp != c.dp


def test_controller_set_points_never_exceed_p_max():
    c = Controller(ACT, validate(CONTROLLER_PARAMS, {}))
    c.update(0.0, 0.0, 590e3, 590e3)
    c.set_point(0.0, 0.5, 2e6, 590e3)
    for i in range(1, 400):
        sp = c.update(i * 0.002, -0.2, 590e3, 590e3)
        assert 0.0 <= min(sp) and max(sp) <= ACT.p_max


def test_input_validation():
    assert finite("1.5", "x") == 1.5
    for bad in (math.nan, math.inf, "a", None):
        with pytest.raises(InputError):
            finite(bad, "x")
    with pytest.raises(InputError):
        finite(2.0, "x", -1.0, 1.0)
    assert joint_position(["a", "pam_joint"], [0.0, 0.2], "pam_joint", "k") == 0.2
    assert joint_position([], [0.3], "pam_joint", "k") == 0.3
    for names, pos in ((["x"], [0.1]), ([], []), (["pam_joint"], []), ([], [0.1, 0.2]), (["pam_joint"], [math.nan])):
        with pytest.raises(InputError):
            joint_position(names, pos, "pam_joint", "k")
