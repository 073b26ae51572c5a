"""Static model properties: monotonicity, affinity, derivatives, equilibrium, inverse map, clamping."""
import numpy as np
import pytest

from pam_actuator_ros.model import LoadParams, Muscle, RotaryActuator, load_load, load_muscle, load_rig
from pam_actuator_ros.paths import config_file

pytestmark = pytest.mark.core  # pure core: no ROS, no process (./scripts/test --fast)

RNG = np.random.default_rng(1234)


@pytest.fixture(scope="module")
def act():
    rig = load_rig(config_file("rig.yaml"))
    return RotaryActuator(Muscle(load_muscle(config_file("muscle_mas20.yaml"))), rig,
                          load_load(config_file("rig.yaml")))


@pytest.fixture(scope="module")
def bare(act):
    """The same actuator without arm and payload (pure muscle torque balance)."""
    return RotaryActuator(act.muscle, act.rig, LoadParams(payload_kg=0.0, arm_mass_kg=0.0))


def test_force_monotone_in_pressure(act):
    m = act.muscle
    k = np.linspace(0, act.rig.max_contraction, 51)[:, None]
    p = np.linspace(0, act.p_max, 61)[None, :]
    f, fu = m.force(p, k), m.force_unclamped(p, k)
    assert np.all(np.diff(fu, axis=1) > 0)  # strictly increasing before the clamp
    assert np.all(np.diff(f, axis=1) >= 0)
    assert f.min() >= 0 and f.max() <= m.max_force


def test_force_monotone_in_contraction(act):
    m = act.muscle
    k = np.linspace(0, act.rig.max_contraction, 101)[:, None]
    p = np.linspace(0, act.p_max, 13)[None, :]
    assert np.all(np.diff(m.force_unclamped(p, k), axis=0) < 0)
    assert np.all(np.diff(m.force(p, k), axis=0) <= 0)


def test_force_affine_in_pressure(act):
    m = act.muscle
    k = RNG.uniform(0, 0.25, 200)
    pa, pb, al = RNG.uniform(0, 600e3, 200), RNG.uniform(0, 600e3, 200), RNG.uniform(-1, 2, 200)
    lhs = m.force_unclamped(al * pa + (1 - al) * pb, k)
    rhs = al * m.force_unclamped(pa, k) + (1 - al) * m.force_unclamped(pb, k)
    np.testing.assert_allclose(lhs, rhs, rtol=1e-10, atol=1e-8)
    np.testing.assert_allclose(m.force_unclamped(pa, k), pa * m.g(k) + m.h(k), rtol=1e-12, atol=1e-9)


def test_force_units_match_coefficients(act):
    """SI at the API: 300 kPa and 10 % give the formula's value with p in kPa and κ in %."""
    c = act.muscle.params.coefficients
    expected = (c["a1"] * 300 + c["a2"]) * np.exp(c["a3"] * 10) + c["a4"] * 10 * 300 + c["a5"] * 300 + c["a6"]
    assert act.muscle.force_unclamped(300e3, 0.10) == pytest.approx(expected, rel=1e-12)


def test_partial_derivatives_vs_finite_differences(act):
    m = act.muscle
    p, k = RNG.uniform(250e3, 600e3, 300), RNG.uniform(0.03, 0.15, 300)
    assert np.all(m._active(p, k))
    hp, hk = 1.0, 1e-7
    fd_p = (m.force(p + hp, k) - m.force(p - hp, k)) / (2 * hp)
    fd_k = (m.force(p, k + hk) - m.force(p, k - hk)) / (2 * hk)
    np.testing.assert_allclose(m.dforce_dp(p, k), fd_p, rtol=1e-6)
    np.testing.assert_allclose(m.dforce_dkappa(p, k), fd_k, rtol=1e-6)
    # where the force is clamped (slack) the derivatives are 0
    assert m.dforce_dp(0.0, 0.2) == 0 and m.dforce_dkappa(0.0, 0.2) == 0


def test_slack_pressure(act):
    m = act.muscle
    k = np.linspace(0.02, 0.25, 50)
    ps = m.slack_pressure(k)
    assert np.all(np.diff(ps) > 0)  # a more contracted muscle needs more pressure to be taut
    np.testing.assert_allclose(m.force_unclamped(ps, k), 0, atol=1e-9)
    assert m.slack_pressure(0.40) == np.inf  # beyond the range where g > 0: never taut


def test_stiffness_vs_finite_differences(act):
    phi = RNG.uniform(-0.5, 0.5, 300)
    p1, p2 = RNG.uniform(350e3, 600e3, 300), RNG.uniform(350e3, 600e3, 300)
    h = 1e-7
    fd = -(act.torque(p1, p2, phi + h) - act.torque(p1, p2, phi - h)) / (2 * h)
    k = act.stiffness(p1, p2, phi)
    assert np.all(k > 0)
    np.testing.assert_allclose(k, fd, rtol=1e-5)


def test_stiffness_largest_at_max_pressures(act):
    p = np.linspace(200e3, 600e3, 9)
    k = act.stiffness(p, p, 0.0)
    assert np.all(np.diff(k) > 0)


def test_kinematics_sign_convention(act):
    k1, k2 = act.contractions(0.1)
    assert k1 > act.rig.setup_contraction > k2  # muscle 1 shortens for positive φ
    np.testing.assert_allclose(k1 - k2, 2 * act.r * 0.1 / act.l0)


def test_equilibrium_balances_torque(act):
    n = 500
    p1, p2 = RNG.uniform(150e3, 600e3, n), RNG.uniform(150e3, 600e3, n)
    tau = RNG.uniform(-2, 2, n)
    phi = act.equilibrium(p1, p2, load_torque=tau)
    inside = np.abs(phi) < act.rig.stroke_angle_rad - 1e-9
    assert inside.mean() > 0.9
    net = act.torque(p1, p2, phi) + tau + act.load_torque(phi)
    np.testing.assert_allclose(net[inside], 0, atol=1e-9)
    # stable: the net torque falls through zero
    h = 1e-6
    slope = (act.torque(p1, p2, phi + h) + act.load_torque(phi + h) - act.torque(p1, p2, phi - h)
             - act.load_torque(phi - h))[inside]
    assert np.all(slope < 0)


def test_equilibrium_symmetric_and_end_stop(bare):
    assert bare.equilibrium(400e3, 400e3) == pytest.approx(0, abs=1e-12)
    # muscle 2 vented, muscle 1 at p_max: muscle 1 pulls the arm to the positive side
    assert bare.equilibrium(600e3, 0.0) > 0.5
    # a torque no muscle can hold: the arm rests on the end stop
    assert bare.equilibrium(0.0, 0.0, load_torque=1e3) == pytest.approx(bare.rig.stroke_angle_rad)


def test_equilibrium_scalar_and_vector_agree(act):
    v = act.equilibrium(np.array([300e3, 500e3]), np.array([400e3, 200e3]))
    assert v[0] == act.equilibrium(300e3, 400e3) and v[1] == act.equilibrium(500e3, 200e3)


def _feasible_targets(act, n):
    phi = RNG.uniform(-act.rig.max_angle_rad, act.rig.max_angle_rad, n)
    kmin, kmax = act.stiffness_range(phi)
    ok = np.isfinite(kmin) & (kmax - kmin > 1e-3)
    phi, kmin, kmax = phi[ok], kmin[ok], kmax[ok]
    return phi, kmin + RNG.uniform(0.01, 0.99, phi.size) * (kmax - kmin)


def test_inverse_forward_round_trip_stiffness(act):
    phi, k = _feasible_targets(act, 2000)
    assert phi.size > 1000
    r = act.inverse(phi, stiffness=k)
    assert not r.clamped.any() and r.torque_feasible.all()
    need = act.required_torque(phi)
    np.testing.assert_allclose(act.torque(r.p1, r.p2, phi), need, rtol=0, atol=1e-9 * act.r * act.muscle.max_force)
    np.testing.assert_allclose(act.stiffness(r.p1, r.p2, phi), k, rtol=1e-9)
    np.testing.assert_allclose(r.stiffness, k, rtol=1e-9)
    # and the forward model puts the arm back at φ
    np.testing.assert_allclose(act.equilibrium(r.p1, r.p2), phi, atol=1e-9)


def test_inverse_round_trip_pressure_sum(act):
    phi = RNG.uniform(-0.3, 0.3, 500)
    s = RNG.uniform(700e3, 1000e3, 500)
    r = act.inverse(phi, pressure_sum=s)
    ok = ~r.clamped
    assert ok.mean() > 0.8
    np.testing.assert_allclose((r.p1 + r.p2)[ok], s[ok], rtol=1e-9)
    np.testing.assert_allclose(act.torque(r.p1, r.p2, phi)[ok], act.required_torque(phi)[ok], atol=1e-8)


def test_inverse_clamps_stiffness_to_feasible_segment(act):
    phi = np.linspace(-0.5, 0.5, 21)
    kmin, kmax = act.stiffness_range(phi)
    hi = act.inverse(phi, stiffness=kmax + 100.0)
    lo = act.inverse(phi, stiffness=np.zeros_like(phi))
    for r, kk in ((hi, kmax), (lo, kmin)):
        assert r.clamped.all() and r.torque_feasible.all()
        assert np.all(r.p1 <= act.p_max) and np.all(r.p2 <= act.p_max)
        assert np.all(r.p1 >= 0) and np.all(r.p2 >= 0)
        np.testing.assert_allclose(r.stiffness, kk, rtol=1e-9)  # the nearest feasible stiffness
        np.testing.assert_allclose(act.torque(r.p1, r.p2, phi), act.required_torque(phi), atol=1e-8)
    assert np.isclose(np.maximum(hi.p1, hi.p2), act.p_max).all()  # max stiffness: one muscle at p_max


def test_inverse_torque_infeasible(act):
    phi = np.array([0.0, 0.2, -0.2])
    for tau in (500.0, -500.0):
        r = act.inverse(phi, stiffness=np.full(3, 20.0), load_torque=tau)
        assert not r.torque_feasible.any() and r.clamped.all()
        assert np.all((r.p1 >= 0) & (r.p1 <= act.p_max) & (r.p2 >= 0) & (r.p2 <= act.p_max))
        # the best the muscles can do: full torque against the load
        assert np.all(np.sign(act.torque(r.p1, r.p2, phi)) == -np.sign(tau))


def test_inverse_needs_exactly_one_target(act):
    with pytest.raises(ValueError):
        act.inverse(0.0)
    with pytest.raises(ValueError):
        act.inverse(0.0, stiffness=10.0, pressure_sum=1e5)


def test_stiffness_range_ordered_and_nan_when_unholdable(act):
    kmin, kmax = act.stiffness_range(np.linspace(-0.6, 0.6, 31))
    ok = np.isfinite(kmin)
    assert ok.all() and np.all(kmax >= kmin)
    kmin, kmax = act.stiffness_range(0.0, load_torque=1e3)
    assert np.isnan(kmin) and np.isnan(kmax)


def test_load_stiffness_is_minus_the_derivative_of_the_load_torque(act):
    phi = np.linspace(-0.6, 0.6, 7)
    h = 1e-6
    numeric = -(act.load_torque(phi + h, 0.3) - act.load_torque(phi - h, 0.3)) / (2 * h)
    assert np.allclose(act.load_stiffness(phi, 0.3), numeric, rtol=1e-6, atol=1e-9)
