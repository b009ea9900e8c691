"""Property tests of ``submap_slam.geometry`` with ``gtsam.Pose2`` as the oracle; ``align_se2``
against exact transforms and a brute-force search over rotations."""

from __future__ import annotations

import math

import gtsam
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from submap_slam import geometry as geo

# Per-test settings (not a global profile, which would leak into other test modules).
SETTINGS = settings(deadline=None, max_examples=100)

POS = 1e3  # bound on |x|, |y|
ATOL = 1e-9  # absolute tolerance on positions (values up to a few 1e3 m)
ANG_ATOL = 1e-10

coord = st.floats(-POS, POS, allow_nan=False, allow_infinity=False)
angle = st.floats(-4 * math.pi, 4 * math.pi, allow_nan=False, allow_infinity=False)
poses = st.tuples(coord, coord, angle).map(lambda t: np.array(t, dtype=float))
points = st.tuples(coord, coord).map(lambda t: np.array(t, dtype=float))
sizes = st.integers(1, 8)


def pose_stack(n: int):
    return st.lists(poses, min_size=n, max_size=n).map(np.array)


def point_stack(n: int):
    return st.lists(points, min_size=n, max_size=n).map(np.array)


def to_gtsam(p: np.ndarray) -> gtsam.Pose2:
    return gtsam.Pose2(float(p[0]), float(p[1]), float(p[2]))


def from_gtsam(p: gtsam.Pose2) -> np.ndarray:
    return np.array([p.x(), p.y(), p.theta()])


def angle_diff(a, b):
    """Wrapped difference, independent of the code under test."""
    d = np.asarray(a, dtype=float) - np.asarray(b, dtype=float)
    return np.arctan2(np.sin(d), np.cos(d))


def assert_pose_close(got, expected, atol=ATOL):
    got = np.asarray(got, dtype=float)
    expected = np.asarray(expected, dtype=float)
    assert got.shape == expected.shape
    np.testing.assert_allclose(got[..., :2], expected[..., :2], rtol=0, atol=atol)
    np.testing.assert_allclose(angle_diff(got[..., 2], expected[..., 2]), 0.0, rtol=0, atol=ANG_ATOL)
    # Angles of results are wrapped into [-π, π).
    assert np.all(got[..., 2] >= -math.pi) and np.all(got[..., 2] < math.pi)


# --------------------------------------------------------------------------- wrap_angle


@pytest.mark.parametrize(
    "value, expected",
    [
        (0.0, 0.0),
        (math.pi, -math.pi),
        (-math.pi, -math.pi),
        (3 * math.pi, -math.pi),
        (-3 * math.pi, -math.pi),
        (2 * math.pi, 0.0),
        (math.pi / 2, math.pi / 2),
        (-math.pi / 2, -math.pi / 2),
        (1.5 * math.pi, -0.5 * math.pi),
        (-1.5 * math.pi, 0.5 * math.pi),
        (7.0, 7.0 - 2 * math.pi),
        (-1e-17, -1e-17),
        # The float just below -π is -π - 4.4e-16: it must come back as (about) -π, inside [-π, π).
        (float(np.nextafter(-math.pi, -math.inf)), -math.pi),
    ],
)
def test_wrap_angle_hand_cases(value, expected):
    got = geo.wrap_angle(value)
    assert isinstance(got, float)
    assert -math.pi <= got < math.pi, f"wrap_angle({value!r}) = {got!r} is outside [-π, π)"
    assert got == pytest.approx(expected, abs=1e-12)


@SETTINGS
@given(st.floats(-1e3, 1e3, allow_nan=False, allow_infinity=False))
def test_wrap_angle_range_and_modulo(x):
    w = geo.wrap_angle(x)
    assert isinstance(w, float)
    assert -math.pi <= w < math.pi
    # Same angle modulo 2π.
    assert math.cos(w) == pytest.approx(math.cos(x), abs=1e-10)
    assert math.sin(w) == pytest.approx(math.sin(x), abs=1e-10)
    k = (x - w) / (2 * math.pi)
    assert abs(k - round(k)) < 1e-10
    # Idempotent.
    assert geo.wrap_angle(w) == pytest.approx(w, abs=1e-15)


@SETTINGS
@given(hnp.arrays(float, hnp.array_shapes(min_dims=1, max_dims=3, max_side=5), elements=st.floats(-1e3, 1e3)))
def test_wrap_angle_arrays_keep_shape(x):
    w = geo.wrap_angle(x)
    assert isinstance(w, np.ndarray)
    assert w.shape == x.shape
    assert np.all(w >= -math.pi) and np.all(w < math.pi)
    np.testing.assert_allclose(np.cos(w), np.cos(x), atol=1e-10)
    np.testing.assert_allclose(np.sin(w), np.sin(x), atol=1e-10)


def test_wrap_angle_keeps_scalars_scalar():
    for value in (1.0, 4, np.float64(5.0), np.float32(-4.0), np.array(7.0)):
        assert isinstance(geo.wrap_angle(value), float)
    assert geo.wrap_angle(np.array([7.0])).shape == (1,)


# --------------------------------------------------------------------------- single poses vs gtsam


@SETTINGS
@given(poses, poses)
def test_compose_matches_gtsam(a, b):
    expected = from_gtsam(to_gtsam(a).compose(to_gtsam(b)))
    got = geo.compose(a, b)
    assert got.shape == (3,)
    assert_pose_close(got, expected)


@SETTINGS
@given(poses)
def test_inverse_matches_gtsam(a):
    expected = from_gtsam(to_gtsam(a).inverse())
    got = geo.inverse(a)
    assert got.shape == (3,)
    assert_pose_close(got, expected)


@SETTINGS
@given(poses, poses)
def test_between_matches_gtsam(a, b):
    expected = from_gtsam(to_gtsam(a).between(to_gtsam(b)))
    got = geo.between(a, b)
    assert got.shape == (3,)
    assert_pose_close(got, expected)


@SETTINGS
@given(poses, points)
def test_transform_points_matches_gtsam(pose, p):
    expected = np.asarray(to_gtsam(pose).transformFrom(p), dtype=float)
    got = geo.transform_points(pose, p)
    assert got.shape == (2,)
    np.testing.assert_allclose(got, expected, rtol=0, atol=ATOL)


@SETTINGS
@given(poses, points)
def test_inverse_transform_points_matches_gtsam(pose, p):
    expected = np.asarray(to_gtsam(pose).transformTo(p), dtype=float)
    got = geo.inverse_transform_points(pose, p)
    assert got.shape == (2,)
    np.testing.assert_allclose(got, expected, rtol=0, atol=ATOL)


def test_rotation_matrix():
    np.testing.assert_allclose(geo.rotation(math.pi / 2), [[0.0, -1.0], [1.0, 0.0]], atol=1e-15)
    r = geo.rotation(0.3)
    np.testing.assert_allclose(r, to_gtsam(np.array([0.0, 0.0, 0.3])).rotation().matrix(), atol=1e-15)


# --------------------------------------------------------------------------- vectorised stacks


@SETTINGS
@given(sizes.flatmap(lambda n: st.tuples(pose_stack(n), pose_stack(n))))
def test_compose_stack_rowwise(ab):
    a, b = ab
    got = geo.compose(a, b)
    assert got.shape == a.shape
    for i in range(len(a)):
        assert_pose_close(got[i], from_gtsam(to_gtsam(a[i]).compose(to_gtsam(b[i]))))


@SETTINGS
@given(poses, sizes.flatmap(pose_stack))
def test_compose_broadcasts_single_with_stack(a, b):
    left = geo.compose(a, b)
    right = geo.compose(b, a)
    assert left.shape == b.shape and right.shape == b.shape
    for i in range(len(b)):
        assert_pose_close(left[i], from_gtsam(to_gtsam(a).compose(to_gtsam(b[i]))))
        assert_pose_close(right[i], from_gtsam(to_gtsam(b[i]).compose(to_gtsam(a))))


@SETTINGS
@given(sizes.flatmap(pose_stack))
def test_inverse_stack_rowwise(a):
    got = geo.inverse(a)
    assert got.shape == a.shape
    for i in range(len(a)):
        assert_pose_close(got[i], from_gtsam(to_gtsam(a[i]).inverse()))


@SETTINGS
@given(sizes.flatmap(lambda n: st.tuples(pose_stack(n), pose_stack(n))))
def test_between_stack_rowwise(ab):
    a, b = ab
    got = geo.between(a, b)
    assert got.shape == a.shape
    for i in range(len(a)):
        assert_pose_close(got[i], from_gtsam(to_gtsam(a[i]).between(to_gtsam(b[i]))))


@SETTINGS
@given(sizes.flatmap(lambda n: st.tuples(pose_stack(n), point_stack(n))))
def test_transform_points_stack_rowwise(data):
    pose, pts = data
    got = geo.transform_points(pose, pts)
    inv = geo.inverse_transform_points(pose, pts)
    assert got.shape == pts.shape and inv.shape == pts.shape
    for i in range(len(pts)):
        g = to_gtsam(pose[i])
        np.testing.assert_allclose(got[i], g.transformFrom(pts[i]), rtol=0, atol=ATOL)
        np.testing.assert_allclose(inv[i], g.transformTo(pts[i]), rtol=0, atol=ATOL)


@SETTINGS
@given(poses, sizes.flatmap(point_stack))
def test_transform_points_single_pose_many_points(pose, pts):
    got = geo.transform_points(pose, pts)
    inv = geo.inverse_transform_points(pose, pts)
    assert got.shape == pts.shape and inv.shape == pts.shape
    g = to_gtsam(pose)
    for i in range(len(pts)):
        np.testing.assert_allclose(got[i], g.transformFrom(pts[i]), rtol=0, atol=ATOL)
        np.testing.assert_allclose(inv[i], g.transformTo(pts[i]), rtol=0, atol=ATOL)


@SETTINGS
@given(poses, sizes.flatmap(point_stack))
def test_transform_round_trip(pose, pts):
    back = geo.inverse_transform_points(pose, geo.transform_points(pose, pts))
    np.testing.assert_allclose(back, pts, rtol=0, atol=1e-8)


# --------------------------------------------------------------------------- group laws


@SETTINGS
@given(poses, poses, poses)
def test_compose_associative(a, b, c):
    left = geo.compose(geo.compose(a, b), c)
    right = geo.compose(a, geo.compose(b, c))
    assert_pose_close(left, right, atol=1e-8)


@SETTINGS
@given(poses)
def test_inverse_gives_identity(a):
    identity = np.zeros(3)
    assert_pose_close(geo.compose(a, geo.inverse(a)), identity, atol=1e-9)
    assert_pose_close(geo.compose(geo.inverse(a), a), identity, atol=1e-9)
    assert_pose_close(geo.inverse(geo.inverse(a)), a, atol=1e-9)


@SETTINGS
@given(poses)
def test_identity_is_neutral(a):
    identity = np.zeros(3)
    assert_pose_close(geo.compose(a, identity), a)
    assert_pose_close(geo.compose(identity, a), a)


@SETTINGS
@given(poses, poses)
def test_between_is_inverse_compose(a, b):
    assert_pose_close(geo.between(a, b), geo.compose(geo.inverse(a), b), atol=1e-9)
    # a ⊕ between(a, b) = b
    assert_pose_close(geo.compose(a, geo.between(a, b)), b, atol=1e-8)


@SETTINGS
@given(poses, poses, points)
def test_transform_points_respects_composition(a, b, p):
    direct = geo.transform_points(geo.compose(a, b), p)
    nested = geo.transform_points(a, geo.transform_points(b, p))
    np.testing.assert_allclose(direct, nested, rtol=0, atol=1e-8)


@settings(max_examples=50, deadline=None)
@given(a=st.tuples(st.floats(-100, 100), st.floats(-100, 100), st.floats(-3.1, 3.1)),
       b=st.tuples(st.floats(-100, 100), st.floats(-100, 100), st.floats(-3.1, 3.1)))
def test_compose_and_inverse_jacobians_match_finite_differences(a, b):
    a, b = np.array(a), np.array(b)
    eps = 1e-6

    def numeric(f, x):
        cols = []
        for i in range(3):
            d = np.zeros(3)
            d[i] = eps
            diff = f(x + d) - f(x - d)
            diff[2] = geo.wrap_angle(diff[2])
            cols.append(diff / (2 * eps))
        return np.column_stack(cols)

    J_a, J_b = geo.compose_jacobians(a, b)
    np.testing.assert_allclose(J_a, numeric(lambda x: geo.compose(x, b), a), atol=1e-4)
    np.testing.assert_allclose(J_b, numeric(lambda x: geo.compose(a, x), b), atol=1e-4)
    np.testing.assert_allclose(geo.inverse_jacobian(a), numeric(geo.inverse, a), atol=1e-4)


def test_batched_jacobians_equal_the_single_pose_ones():
    rng = np.random.default_rng(5)
    a = rng.uniform([-50, -50, -np.pi], [50, 50, np.pi], (20, 3))
    b = rng.uniform([-50, -50, -np.pi], [50, 50, np.pi], (20, 3))
    J_a, J_b = geo.compose_jacobians_many(a, b)
    J_inv = geo.inverse_jacobians_many(a)
    for k in range(len(a)):
        single_a, single_b = geo.compose_jacobians(a[k], b[k])
        np.testing.assert_allclose(J_a[k], single_a, atol=1e-12)
        np.testing.assert_allclose(J_b[k], single_b, atol=1e-12)
        np.testing.assert_allclose(J_inv[k], geo.inverse_jacobian(a[k]), atol=1e-12)


# --------------------------------------------------------------------------- align_se2


def test_align_se2_rejects_bad_input():
    with pytest.raises(ValueError, match="shape"):
        geo.align_se2(np.zeros((4, 2)), np.zeros((5, 2)))
    with pytest.raises(ValueError, match="shape"):
        geo.align_se2(np.zeros((4, 3)), np.zeros((4, 3)))
    with pytest.raises(ValueError, match="at least 2"):
        geo.align_se2(np.zeros((1, 2)), np.zeros((1, 2)))


def test_align_se2_never_returns_a_reflection():
    # The reference is the mirror image of the estimate, so the best orthogonal fit is the exact
    # reflection y → −y. The answer must be the best *proper* rotation: check against a dense grid.
    rng = np.random.default_rng(3)
    est = rng.normal(size=(12, 2)) * [4.0, 1.0]
    ref = est * [1.0, -1.0] + [2.0, 1.0]
    t = geo.align_se2(est, ref)
    cost = np.sum((geo.transform_points(t, est) - ref) ** 2)
    grid_costs = []
    for theta in np.linspace(-np.pi, np.pi, 7201):
        moved = est @ geo.rotation(theta).T
        moved += ref.mean(axis=0) - moved.mean(axis=0)  # optimal translation for this rotation
        grid_costs.append(np.sum((moved - ref) ** 2))
    assert cost <= min(grid_costs) + 1e-9
    assert cost > 1.0  # a reflection would have fitted exactly


@SETTINGS
@given(
    tx=st.floats(-100.0, 100.0),
    ty=st.floats(-100.0, 100.0),
    theta=st.floats(-np.pi, np.pi),
    n=st.integers(2, 30),
    seed=st.integers(0, 2**32 - 1),
)
def test_align_se2_recovers_an_exact_transform(tx, ty, theta, n, seed):
    est = np.random.default_rng(seed).normal(scale=10.0, size=(n, 2))
    ref = geo.transform_points(np.array([tx, ty, theta]), est)
    t = geo.align_se2(est, ref)
    assert t[:2] == pytest.approx([tx, ty], abs=1e-7)
    assert abs(math.remainder(t[2] - theta, 2 * math.pi)) < 1e-9
