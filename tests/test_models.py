"""Independent checks of ``submap_slam.models``: Jacobians by central finite differences,
predictions against hand geometry and numerical integration, sensor model hand cases."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from submap_slam import geometry as geo
from submap_slam.models import CarModel, OdometryModel, RangeBearingSensor, UnicycleModel

# Per-test settings (not a global profile, which would leak into other test modules).
SETTINGS = settings(deadline=None, max_examples=60)


# --------------------------------------------------------------------------- helpers


def _wrap(a):
    """Wrapped angle difference, independent of the code under test."""
    return np.arctan2(np.sin(a), np.cos(a))


def numerical_jacobian(f, x, eps=1e-6, angle_idx=()):
    """Central-difference Jacobian of ``f`` at ``x``; output components in ``angle_idx`` are
    differenced as wrapped angles. ``f`` returns any shape; the Jacobian has shape
    ``f(x).shape + x.shape`` (flattened input)."""
    x = np.asarray(x, dtype=float).ravel()
    f0 = np.asarray(f(x.copy()), dtype=float)
    J = np.empty(f0.shape + (x.size,))
    idx = list(angle_idx)
    for i in range(x.size):
        h = eps  # absolute step: inputs here are O(1e3) at most, so rounding stays ~1e-7
        xp, xm = x.copy(), x.copy()
        xp[i] += h
        xm[i] -= h
        d = np.asarray(f(xp), dtype=float) - np.asarray(f(xm), dtype=float)
        if idx:
            d[..., idx] = _wrap(d[..., idx])
        J[..., i] = d / (xp[i] - xm[i])
    return J


def assert_jac_close(analytic, numeric, atol=1e-6, rtol=1e-6):
    analytic = np.asarray(analytic, dtype=float)
    assert analytic.shape == numeric.shape
    np.testing.assert_allclose(analytic, numeric, atol=atol, rtol=rtol)


def assert_pose_close(got, expected, atol=1e-9):
    got = np.asarray(got, dtype=float)
    np.testing.assert_allclose(got[:2], expected[:2], rtol=0, atol=atol)
    assert abs(_wrap(got[2] - expected[2])) <= atol
    assert -math.pi <= got[2] < math.pi


coord = st.floats(-1e3, 1e3, allow_nan=False, allow_infinity=False)
angle = st.floats(-math.pi, math.pi, allow_nan=False, allow_infinity=False)
poses = st.tuples(coord, coord, angle).map(np.array)
speeds = st.floats(-20.0, 20.0, allow_nan=False, allow_infinity=False)
dts = st.floats(0.01, 2.0, allow_nan=False, allow_infinity=False)

# Turn angles ω·dt over the interesting regimes: exactly 0, the series branch (|ω dt/2| < 1e-4,
# i.e. |ω dt| < 2e-4), either side of the boundary, moderate and large turns.
TURNS = [0.0, 1e-12, 1e-8, 1e-5, -1e-5, 1.9999e-4, 2e-4, 2.0001e-4, -2e-4, 1e-3, -1e-3, 0.1, 1.0, -2.5, 3.0, 6.0, -10.0]
turns = st.one_of(
    st.sampled_from(TURNS),
    st.floats(-1e-3, 1e-3, allow_nan=False, allow_infinity=False),
    st.floats(-12.0, 12.0, allow_nan=False, allow_infinity=False),
)


# --------------------------------------------------------------------------- UnicycleModel


def _unicycle_jacobians_check(pose, v, turn, dt):
    model = UnicycleModel()
    u = np.array([v, turn / dt])
    G, V = model.jacobians(pose, u, dt)
    assert G.shape == (3, 3) and V.shape == (3, 2)
    G_num = numerical_jacobian(lambda p: model.predict(p, u, dt), pose, angle_idx=[2])
    V_num = numerical_jacobian(lambda q: model.predict(pose, q, dt), u, eps=1e-7, angle_idx=[2])
    assert_jac_close(G, G_num)
    assert_jac_close(V, V_num)


@pytest.mark.parametrize("turn", TURNS)
@pytest.mark.parametrize("v, dt", [(1.0, 1.0), (-3.0, 0.1), (15.0, 0.5)])
def test_unicycle_jacobians_regimes(turn, v, dt):
    for theta in (0.0, 0.7, -2.9, math.pi - 1e-3):
        _unicycle_jacobians_check(np.array([3.0, -4.0, theta]), v, turn, dt)


@SETTINGS
@given(poses, speeds, turns, dts)
def test_unicycle_jacobians_property(pose, v, turn, dt):
    _unicycle_jacobians_check(pose, v, turn, dt)


def test_unicycle_omega_exactly_zero_is_straight_line():
    model = UnicycleModel()
    pose = np.array([1.0, 2.0, 0.3])
    got = model.predict(pose, np.array([2.0, 0.0]), 1.5)
    expected = np.array([1.0 + 3.0 * math.cos(0.3), 2.0 + 3.0 * math.sin(0.3), 0.3])
    assert_pose_close(got, expected, atol=1e-14)
    G, V = model.jacobians(pose, np.array([2.0, 0.0]), 1.5)
    # ∂/∂ω at ω = 0: the lateral displacement grows as v·dt²/2 along the left normal.
    np.testing.assert_allclose(V[:, 1], [-3.0 * 1.5 / 2 * math.sin(0.3), 3.0 * 1.5 / 2 * math.cos(0.3), 1.5], atol=1e-12)
    np.testing.assert_allclose(V[:, 0], [1.5 * math.cos(0.3), 1.5 * math.sin(0.3), 0.0], atol=1e-14)


@SETTINGS
@given(poses, speeds, dts, st.floats(-1.0, 1.0, allow_nan=False, allow_infinity=False))
def test_unicycle_continuous_through_zero_turn(pose, v, dt, scale):
    """Tiny turn rates tend to the straight line v·dt; the deviation is O(v·dt·ω·dt)."""
    model = UnicycleModel()
    straight = np.array([pose[0] + v * dt * math.cos(pose[2]), pose[1] + v * dt * math.sin(pose[2]), pose[2]])
    assert_pose_close(model.predict(pose, np.array([v, 0.0]), dt), straight, atol=1e-9)
    for turn in (1e-12, 1e-9, 1e-6, 1e-4, 1.9999e-4, 2.0001e-4, 1e-3):
        a = turn * scale
        got = model.predict(pose, np.array([v, a / dt]), dt)
        dev = np.hypot(got[0] - straight[0], got[1] - straight[1])
        assert dev <= 0.5 * abs(v * dt * a) * (1 + 1e-6) + 1e-9
        assert abs(_wrap(got[2] - (pose[2] + a))) <= 1e-12


@pytest.mark.parametrize("boundary", [2e-4, -2e-4])
def test_unicycle_continuous_across_series_boundary(boundary):
    """Both sides of the |ω dt/2| = 1e-4 switch give the same pose and Jacobians."""
    model = UnicycleModel()
    pose = np.array([0.5, -0.2, 1.1])
    dt = 1.0
    below = np.array([4.0, boundary * (1 - 1e-9)])
    above = np.array([4.0, boundary * (1 + 1e-9)])
    np.testing.assert_allclose(model.predict(pose, below, dt), model.predict(pose, above, dt), atol=1e-12)
    for jb, ja in zip(model.jacobians(pose, below, dt), model.jacobians(pose, above, dt)):
        np.testing.assert_allclose(jb, ja, atol=1e-10)


def _arc_end(pose, v, omega, dt):
    """End of the circular arc by hand geometry: centre on the left normal at radius v/ω."""
    x, y, th = pose
    radius = v / omega
    cx, cy = x - radius * math.sin(th), y + radius * math.cos(th)
    th1 = th + omega * dt
    return np.array([cx + radius * math.sin(th1), cy - radius * math.cos(th1), th1])


@pytest.mark.parametrize(
    "pose, v, omega, dt",
    [
        (np.array([0.0, 0.0, 0.0]), 1.0, math.pi / 2, 1.0),  # quarter circle of radius 2/π
        (np.array([2.0, -1.0, 0.8]), 3.0, -0.4, 2.0),
        (np.array([-5.0, 7.0, -2.5]), -2.0, 1.3, 0.7),  # reversing
        (np.array([1.0, 1.0, 3.0]), 0.5, 5.0, 2.0),  # more than a full turn
    ],
)
def test_unicycle_exact_arc_cases(pose, v, omega, dt):
    got = UnicycleModel().predict(pose, np.array([v, omega]), dt)
    assert_pose_close(got, _arc_end(pose, v, omega, dt), atol=1e-12)


def test_unicycle_quarter_circle_by_hand():
    # v = 1, ω = π/2, dt = 1: radius 2/π, from the origin heading +x to (R, R) heading +y.
    got = UnicycleModel().predict(np.zeros(3), np.array([1.0, math.pi / 2]), 1.0)
    r = 2 / math.pi
    assert_pose_close(got, np.array([r, r, math.pi / 2]), atol=1e-14)


@SETTINGS
@given(poses, speeds, st.floats(0.05, 6.0).flatmap(lambda m: st.sampled_from([m, -m])), dts)
def test_unicycle_exact_arc_property(pose, v, omega, dt):
    got = UnicycleModel().predict(pose, np.array([v, omega]), dt)
    assert_pose_close(got, _arc_end(pose, v, omega, dt), atol=1e-8)


@pytest.mark.parametrize(
    "pose, v, omega, dt",
    [
        (np.array([0.0, 0.0, 0.0]), 1.0, 0.0, 1.0),
        (np.array([1.0, -2.0, 0.4]), 2.0, 1e-4, 1.0),
        (np.array([3.0, 1.0, -1.0]), 1.5, 0.8, 1.2),
        (np.array([-1.0, 4.0, 2.8]), -1.0, -2.0, 1.5),
    ],
)
def test_unicycle_matches_euler_integration(pose, v, omega, dt):
    n = 200_000
    h = dt / n
    # Forward Euler of ẋ = v cos θ, ẏ = v sin θ, θ̇ = ω (θ uses its value at the step start).
    theta_k = pose[2] + omega * h * np.arange(n)
    x = pose[0] + np.sum(v * h * np.cos(theta_k))
    y = pose[1] + np.sum(v * h * np.sin(theta_k))
    th = pose[2] + omega * dt
    got = UnicycleModel().predict(pose, np.array([v, omega]), dt)
    # Euler's global error is O(h): |v|·|ω|·dt·h/2 plus rounding.
    tol = abs(v * omega) * dt * h + 1e-9
    assert_pose_close(got, np.array([x, y, th]), atol=tol)


def test_unicycle_noise_cov():
    m = UnicycleModel(sigma_v=0.2, sigma_omega=0.05)
    np.testing.assert_allclose(m.noise_cov(np.array([1.0, 0.1]), 0.5), np.diag([0.04, 0.0025]))
    assert m.control_dim == 2


# --------------------------------------------------------------------------- CarModel


def test_car_predict_by_hand():
    model = CarModel(wheelbase=2.0)
    got = model.predict(np.array([1.0, 2.0, 0.0]), np.array([2.0, math.pi / 6]), 0.5)
    # V·dt = 1 along θ + γ = 30°, heading change V·dt·sin γ / L = 0.5/2.
    assert_pose_close(got, np.array([1.0 + math.sqrt(3) / 2, 2.5, 0.25]), atol=1e-14)


def test_car_straight_when_not_steering():
    got = CarModel().predict(np.array([0.0, 0.0, math.pi / 2]), np.array([3.0, 0.0]), 2.0)
    assert_pose_close(got, np.array([0.0, 6.0, math.pi / 2]), atol=1e-14)


@SETTINGS
@given(
    poses,
    speeds,
    st.floats(-1.0, 1.0, allow_nan=False, allow_infinity=False),
    dts,
    st.floats(0.5, 6.0, allow_nan=False, allow_infinity=False),
)
def test_car_jacobians(pose, v, steer, dt, wheelbase):
    model = CarModel(wheelbase=wheelbase)
    u = np.array([v, steer])
    G, V = model.jacobians(pose, u, dt)
    assert G.shape == (3, 3) and V.shape == (3, 2)
    assert_jac_close(G, numerical_jacobian(lambda p: model.predict(p, u, dt), pose, angle_idx=[2]))
    assert_jac_close(V, numerical_jacobian(lambda q: model.predict(pose, q, dt), u, eps=1e-7, angle_idx=[2]))


def test_car_noise_cov():
    m = CarModel(sigma_v=0.5, sigma_steer=0.1)
    np.testing.assert_allclose(m.noise_cov(np.array([1.0, 0.1]), 0.5), np.diag([0.25, 0.01]))


# --------------------------------------------------------------------------- OdometryModel

odometry = st.tuples(
    st.floats(-10, 10, allow_nan=False), st.floats(-10, 10, allow_nan=False), st.floats(-4, 4, allow_nan=False)
).map(np.array)


@SETTINGS
@given(poses, odometry)
def test_odometry_equals_compose(pose, u):
    got = OdometryModel().predict(pose, u, 1.0)
    assert_pose_close(got, geo.compose(pose, u), atol=1e-9)


@SETTINGS
@given(poses, odometry)
def test_odometry_jacobians(pose, u):
    model = OdometryModel()
    G, V = model.jacobians(pose, u, 1.0)
    assert G.shape == (3, 3) and V.shape == (3, 3)
    assert_jac_close(G, numerical_jacobian(lambda p: model.predict(p, u, 1.0), pose, angle_idx=[2]))
    assert_jac_close(V, numerical_jacobian(lambda q: model.predict(pose, q, 1.0), u, angle_idx=[2]))


def test_odometry_noise_cov_default_and_custom():
    cov = np.diag([0.1, 0.2, 0.3])
    np.testing.assert_allclose(OdometryModel(default_cov=cov).noise_cov(np.zeros(3), 1.0), cov)
    assert OdometryModel().noise_cov(np.zeros(3), 1.0).shape == (3, 3)


# --------------------------------------------------------------------------- RangeBearingSensor


def test_observe_straight_ahead():
    z = RangeBearingSensor.observe(np.array([1.0, 1.0, 0.0]), np.array([[4.0, 1.0]]))
    np.testing.assert_allclose(z, [[3.0, 0.0]], atol=1e-15)


def test_observe_left_of_rotated_robot():
    # Robot facing +y: its left is -x.
    z = RangeBearingSensor.observe(np.array([0.0, 0.0, math.pi / 2]), np.array([[-2.0, 0.0]]))
    np.testing.assert_allclose(z, [[2.0, math.pi / 2]], atol=1e-15)
    # Robot at (1, 1) facing 45°: landmark at (1, 3) is 45° to its left.
    z = RangeBearingSensor.observe(np.array([1.0, 1.0, math.pi / 4]), np.array([[1.0, 3.0]]))
    np.testing.assert_allclose(z, [[2.0, math.pi / 4]], atol=1e-15)


def test_observe_right_and_multiple():
    z = RangeBearingSensor.observe(np.array([0.0, 0.0, 0.0]), np.array([[0.0, -5.0], [3.0, 4.0]]))
    np.testing.assert_allclose(z, [[5.0, -math.pi / 2], [5.0, math.atan2(4.0, 3.0)]], atol=1e-15)


def test_observe_bearing_wraps_near_pi():
    sensor = RangeBearingSensor
    # Heading 3.0 rad, landmark in world direction -3.0 rad: raw bearing -6.0 wraps to 2π - 6.
    pose = np.array([0.0, 0.0, 3.0])
    lm = np.array([[10 * math.cos(-3.0), 10 * math.sin(-3.0)]])
    z = sensor.observe(pose, lm)
    np.testing.assert_allclose(z, [[10.0, 2 * math.pi - 6.0]], atol=1e-12)
    # Just behind, slightly to the right / left of the tail.
    z = sensor.observe(np.zeros(3), np.array([[-1.0, -1e-3], [-1.0, 1e-3]]))
    np.testing.assert_allclose(z[:, 1], [-math.pi + math.atan(1e-3), math.pi - math.atan(1e-3)], atol=1e-12)
    # Exactly behind: -π by the [-π, π) convention.
    z = sensor.observe(np.zeros(3), np.array([[-1.0, 0.0]]))
    assert z[0, 1] == pytest.approx(-math.pi, abs=1e-15)
    assert np.all(z[:, 1] >= -math.pi) and np.all(z[:, 1] < math.pi)


landmark_offsets = st.tuples(
    st.floats(0.5, 100.0, allow_nan=False), st.floats(-math.pi, math.pi, allow_nan=False)
)


def _landmarks(pose, offsets):
    return np.array([[pose[0] + r * math.cos(a), pose[1] + r * math.sin(a)] for r, a in offsets])


@SETTINGS
@given(poses, st.lists(landmark_offsets, min_size=1, max_size=5))
def test_observe_jacobians(pose, offsets):
    lms = _landmarks(pose, offsets)
    H_p, H_l = RangeBearingSensor.jacobians(pose, lms)
    m = len(lms)
    assert H_p.shape == (m, 2, 3) and H_l.shape == (m, 2, 2)
    for i in range(m):
        lm = lms[i]
        num_p = numerical_jacobian(lambda p: RangeBearingSensor.observe(p, lm)[0], pose, angle_idx=[1])
        num_l = numerical_jacobian(lambda q: RangeBearingSensor.observe(pose, q)[0], lm, angle_idx=[1])
        assert_jac_close(H_p[i], num_p, atol=1e-6)
        assert_jac_close(H_l[i], num_l, atol=1e-6)


@SETTINGS
@given(poses, st.lists(landmark_offsets, min_size=1, max_size=5))
def test_inverse_jacobians(pose, offsets):
    z = np.array([[r, a] for r, a in offsets])
    G_p, G_z = RangeBearingSensor.inverse_jacobians(pose, z)
    k = len(z)
    assert G_p.shape == (k, 2, 3) and G_z.shape == (k, 2, 2)
    for i in range(k):
        zi = z[i]
        num_p = numerical_jacobian(lambda p: RangeBearingSensor.inverse(p, zi)[0], pose)
        num_z = numerical_jacobian(lambda q: RangeBearingSensor.inverse(pose, q)[0], zi)
        assert_jac_close(G_p[i], num_p, atol=1e-6)
        assert_jac_close(G_z[i], num_z, atol=1e-6)


@SETTINGS
@given(poses, st.lists(landmark_offsets, min_size=1, max_size=6))
def test_inverse_observe_round_trip(pose, offsets):
    lms = _landmarks(pose, offsets)
    z = RangeBearingSensor.observe(pose, lms)
    assert z.shape == (len(lms), 2)
    np.testing.assert_allclose(z[:, 0], [r for r, _ in offsets], rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(RangeBearingSensor.inverse(pose, z), lms, rtol=0, atol=1e-9)
    # And the other way: observe(inverse(z)) == z.
    z2 = RangeBearingSensor.observe(pose, RangeBearingSensor.inverse(pose, z))
    np.testing.assert_allclose(z2[:, 0], z[:, 0], atol=1e-9)
    np.testing.assert_allclose(_wrap(z2[:, 1] - z[:, 1]), 0.0, atol=1e-9)


def test_inverse_by_hand():
    g = RangeBearingSensor.inverse(np.array([1.0, 2.0, math.pi / 2]), np.array([3.0, -math.pi / 2]))
    np.testing.assert_allclose(g, [[4.0, 2.0]], atol=1e-14)


def test_in_view_limits():
    sensor = RangeBearingSensor(min_range=1.0, max_range=10.0, field_of_view=math.pi / 2)
    z = np.array(
        [
            [5.0, 0.0],  # inside
            [1.0, 0.0],  # at min range: inside
            [10.0, 0.0],  # at max range: inside
            [0.5, 0.0],  # too close
            [10.5, 0.0],  # too far
            [5.0, math.pi / 4 - 1e-9],  # edge of the fov, inside
            [5.0, -math.pi / 4 + 1e-9],
            [5.0, math.pi / 4 + 1e-6],  # just outside
            [5.0, -math.pi / 4 - 1e-6],
            [5.0, math.pi - 0.01],  # behind
            [5.0, -math.pi],
        ]
    )
    expected = [True, True, True, False, False, True, True, False, False, False, False]
    got = sensor.in_view(z)
    assert got.dtype == bool and got.shape == (len(z),)
    np.testing.assert_array_equal(got, expected)


def test_in_view_all_round():
    sensor = RangeBearingSensor(max_range=30.0)
    z = np.array([[5.0, -math.pi], [5.0, math.pi - 1e-9], [5.0, 0.0], [31.0, 0.0], [0.0, 1.0]])
    np.testing.assert_array_equal(sensor.in_view(z), [True, True, True, False, True])


def test_sensor_R():
    s = RangeBearingSensor(sigma_range=0.2, sigma_bearing=0.01)
    np.testing.assert_allclose(s.R, np.diag([0.04, 0.0001]))


# --------------------------------------------------------------------------- constructor validation


@pytest.mark.parametrize(
    "factory, field",
    [
        (lambda: UnicycleModel(sigma_v=-0.1), "sigma_v"),
        (lambda: UnicycleModel(sigma_omega=-1e-3), "sigma_omega"),
        (lambda: UnicycleModel(sigma_v=float("nan")), "sigma_v"),
        (lambda: CarModel(wheelbase=0.0), "wheelbase"),
        (lambda: CarModel(wheelbase=-2.0), "wheelbase"),
        (lambda: CarModel(sigma_v=-0.3), "sigma_v"),
        (lambda: CarModel(sigma_steer=-0.1), "sigma_steer"),
        (lambda: RangeBearingSensor(sigma_range=-0.1), "sigma_range"),
        (lambda: RangeBearingSensor(sigma_bearing=-0.01), "sigma_bearing"),
        (lambda: RangeBearingSensor(sigma_range=0.0), "sigma_range"),
        (lambda: RangeBearingSensor(max_range=-1.0), "max_range"),
        (lambda: RangeBearingSensor(min_range=-1.0), "min_range"),
        (lambda: RangeBearingSensor(min_range=5.0, max_range=5.0), "min_range"),
        (lambda: RangeBearingSensor(min_range=6.0, max_range=5.0), "min_range"),
        (lambda: RangeBearingSensor(field_of_view=0.0), "field_of_view"),
        (lambda: OdometryModel(default_cov=np.diag([1.0, -1.0, 1.0])), "default_cov"),
        (lambda: OdometryModel(default_cov=np.eye(2)), "default_cov"),
        (lambda: OdometryModel(default_cov=np.array([[1.0, 0.5, 0], [0, 1.0, 0], [0, 0, 1.0]])), "default_cov"),
    ],
)
def test_constructor_validation(factory, field):
    with pytest.raises(ValueError, match=field):
        factory()


def test_valid_constructors():
    UnicycleModel(sigma_v=0.0, sigma_omega=0.0)
    CarModel(wheelbase=2.5, sigma_v=0.0, sigma_steer=0.0)
    RangeBearingSensor(min_range=0.0, max_range=1e-3)
    OdometryModel(default_cov=np.zeros((3, 3)))


@pytest.mark.parametrize(
    "model, u",
    [
        (UnicycleModel(0.05, 0.02), np.array([2.0, 0.4])),
        (CarModel(4.0, 0.3, np.radians(3.0)), np.array([3.0, 0.2])),
        (OdometryModel(np.diag([0.01, 0.004, 0.001])), np.array([0.5, 0.1, 0.3])),
    ],
)
def test_relative_motion_is_the_step_seen_from_the_body_frame_with_tangent_covariance(model, u):
    import gtsam

    dt = 0.5
    delta, cov = model.relative_motion(u, dt, model.noise_cov(u, dt))
    start = np.array([3.0, -1.0, 2.0])
    np.testing.assert_allclose(geo.compose(start, delta), model.predict(start, u, dt), atol=1e-12)
    rng = np.random.default_rng(0)
    noise = rng.multivariate_normal(np.zeros(len(u)), model.noise_cov(u, dt) * 1e-2, size=20000)
    measured = gtsam.Pose2(*delta)
    xi = np.array([gtsam.Pose2.Logmap(measured.between(gtsam.Pose2(*model.predict(np.zeros(3), u + n, dt))))
                   for n in noise])
    expected = cov * 1e-2
    scale = np.sqrt(np.outer(np.diag(expected), np.diag(expected)))  # sampling error ~ 1% of this
    assert np.all(np.abs(np.cov(xi.T) - expected) <= 0.04 * scale + 1e-15)
