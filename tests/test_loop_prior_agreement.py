"""A loop-closure match must agree with its relative-pose prior (``LoopClosureConfig.prior_agreement_confidence``)."""

from __future__ import annotations

from collections import Counter

import numpy as np
import pytest
from scipy.stats import chi2

from submap_slam.estimators.submap import SubmapConfig
from submap_slam.estimators.submap.matching import SubmapMatcher, prior_disagreement
from submap_slam.estimators.submap.record import Submap
from submap_slam.geometry import inverse, transform_points, wrap_angle


def test_prior_disagreement_by_hand():
    cov = np.diag([1.0, 4.0, 0.01])
    prior_cov = np.diag([1.0, 4.0, 0.01])
    # δ = (1, 2, 0.1): 1²/2 + 2²/8 + 0.1²/0.02 = 0.5 + 0.5 + 0.5
    assert prior_disagreement(np.array([1.0, 2.0, 0.1]), cov, np.zeros(3), prior_cov) == pytest.approx(1.5)
    # the heading difference is wrapped: 3.1 and −3.1 are 0.0832 rad apart
    d2 = prior_disagreement(np.array([0.0, 0.0, 3.1]), cov, np.array([0.0, 0.0, -3.1]), prior_cov)
    assert d2 == pytest.approx((2 * np.pi - 6.2) ** 2 / 0.02)


def _submap(index: int, landmarks: np.ndarray) -> Submap:
    m = len(landmarks)
    cov = np.eye(3 + 2 * m) * 0.05**2
    return Submap(index=index, first_pose=0, state=np.concatenate([np.zeros(3), landmarks.ravel()]), cov=cov,
                  labels=np.arange(100 * index, 100 * index + m), poses=np.zeros((1, 3)), pose_covs=np.zeros((1, 3, 3)))


@pytest.mark.parametrize("prior_heading, accepted", [(np.pi, True), (0.0, False)])
def test_a_match_turned_against_its_prior_is_rejected(prior_heading, accepted):
    """Six irregular landmarks seen from a base turned by 180°. Under a loose position prior every
    pairing passes the prior's gate whatever the prior's heading, and the pairings fit the true
    transform; with a prior heading of 0 ± 0.3 rad that transform is ~10σ from the prior."""
    old_points = np.array([[2.0, 1.0], [6.0, -3.0], [-4.0, 5.0], [1.0, 8.0], [-7.0, -2.0], [5.0, 6.5]])
    truth = np.array([3.0, -1.0, np.pi])  # the new base in the old base's frame
    new_points = transform_points(inverse(truth), old_points)
    # CCDA's own heading test (on by default) would cut the turned pairings before the fit:
    # off here, so that this test sees the match
    config = SubmapConfig(loop_closure={"ccda": {"heading_confidence": None}})
    matcher = SubmapMatcher(config, known=False, fusion=None, pieces=None, counts=Counter())
    prior = np.array([3.0, -1.0, prior_heading])
    prior_cov = np.diag([20.0**2, 20.0**2, 0.3**2])
    old, new = _submap(0, old_points), _submap(2, new_points)
    match, info = matcher.match(old, new, prior, prior_cov)
    bound = chi2.ppf(SubmapConfig().loop_closure.prior_agreement_confidence, 3)
    default = SubmapMatcher(SubmapConfig(), known=False, fusion=None, pieces=None, counts=Counter())
    with_heading_test, heading_info = default.match(old, new, prior, prior_cov)
    if accepted:
        assert match is not None
        np.testing.assert_allclose(match.transform[:2], truth[:2], atol=1e-6)
        assert abs(wrap_angle(match.transform[2] - truth[2])) < 1e-6
        assert info["prior_d2"] < 1.0
        np.testing.assert_allclose(with_heading_test.transform, match.transform, atol=1e-9)
    else:
        assert match is None
        assert info["reason"] == "disagrees with the relative-pose prior"
        assert info["prior_d2"] > bound
        # with the default heading test no pairings agree: rejected before any fit
        assert with_heading_test is None and heading_info["reason"] == "too few consistent pairings"
