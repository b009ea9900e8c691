"""The speed changes of the global graph keep its objective: the submap factor whitened in numpy
against the same factor under GTSAM's Gaussian noise model (written here from ``submap_error``),
the whitening matrix against the inverse covariance, and iSAM2's relinearisation settings of
``SubmapConfig`` reaching GTSAM."""

import gtsam
import numpy as np
import pytest

from submap_slam.estimators import EstimatorSetup, make_estimator
from submap_slam.fusion.conversions import REGULARISATION, base_key, gaussian, landmark_key, whitening
from submap_slam.fusion.factors import submap_error, submap_factor
from submap_slam.models import RangeBearingSensor, UnicycleModel


def _gaussian_model_factor(keys, z, cov):
    """The submap factor as a plain ``CustomFactor`` with ``gaussian(cov)`` as its noise model."""
    m = len(keys) - 2

    def error(this, values, jacobians):
        b0, b1 = values.atPose2(keys[0]), values.atPose2(keys[1])
        base, nxt = np.array([b0.x(), b0.y(), b0.theta()]), np.array([b1.x(), b1.y(), b1.theta()])
        landmarks = np.array([values.atPoint2(k) for k in keys[2:]]).reshape(m, 2)
        if jacobians is None:
            return submap_error(base, nxt, landmarks, z)
        e, J_base, J_next, J_lm = submap_error(base, nxt, landmarks, z, want_jacobians=True)
        jacobians[0], jacobians[1] = J_base, J_next
        for j in range(m):
            jacobians[2 + j] = J_lm[j]
        return e

    return gtsam.CustomFactor(gaussian(cov), keys, error)


@pytest.mark.parametrize("m", [1, 7])
def test_whitened_submap_factor_has_the_gaussian_model_factors_error_and_hessian(m):
    rng = np.random.default_rng(m)
    keys = [base_key(3), base_key(4), *(landmark_key(10 + j) for j in range(m))]
    n = 3 + 2 * m
    A = rng.normal(size=(n, n))
    cov = 0.01 * (A @ A.T) + 0.001 * np.eye(n)  # full, correlated
    z = rng.normal(size=n)
    values = gtsam.Values()
    values.insert(keys[0], gtsam.Pose2(1.0, -2.0, 0.4))
    values.insert(keys[1], gtsam.Pose2(3.0, 0.5, -1.1))
    for k in keys[2:]:
        values.insert(k, rng.uniform(-5, 5, 2))
    fast, plain = submap_factor(keys[0], keys[1], keys[2:], z, cov), _gaussian_model_factor(keys, z, cov)
    assert fast.error(values) == pytest.approx(plain.error(values), rel=1e-12)
    assert fast.dim() == plain.dim() == n
    (A_fast, b_fast), (A_plain, b_plain) = fast.linearize(values).jacobian(), plain.linearize(values).jacobian()
    H_fast, g_fast = A_fast.T @ A_fast, A_fast.T @ b_fast  # information matrix and vector of the linearisation
    H_plain, g_plain = A_plain.T @ A_plain, A_plain.T @ b_plain
    np.testing.assert_allclose(H_fast, H_plain, rtol=1e-9, atol=1e-9 * np.abs(H_plain).max())
    np.testing.assert_allclose(g_fast, g_plain, rtol=1e-9, atol=1e-9 * np.abs(g_plain).max())


def test_whitening_is_the_lower_inverse_cholesky_factor_of_the_regularised_covariance():
    cov = np.array([[4.0, 1.0, 0.5], [1.0, 2.0, 0.2], [0.5, 0.2, 1.0]])
    W = whitening(cov)
    assert np.allclose(np.triu(W, 1), 0.0)
    np.testing.assert_allclose(W.T @ W, np.linalg.inv(cov + REGULARISATION * np.eye(3)), rtol=1e-12)
    with pytest.raises(np.linalg.LinAlgError):
        whitening(np.diag([1.0, -1.0]))


def test_relinearisation_settings_reach_the_global_isam2():
    setup = EstimatorSetup(UnicycleModel(), RangeBearingSensor(), np.zeros(3), np.zeros((3, 3)))
    default = make_estimator("submap", setup, {"local": {"association": {"mode": "known"}}})
    tuned = make_estimator("submap", setup, {"local": {"association": {"mode": "known"}},
                                             "relinearize_threshold": 0.5, "relinearize_skip": 40})
    assert default.fusion.graph.isam.params().relinearizeSkip == 10  # GTSAM's default
    assert tuned.fusion.graph.isam.params().relinearizeSkip == 40
    assert tuned.fusion.graph._relinearize == (0.5, 40)
