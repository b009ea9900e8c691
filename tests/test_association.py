"""Known and nearest-neighbour association on hand-made scenes, and the provisional list."""

import numpy as np

from submap_slam.association import AssociationConfig, make_associator
from submap_slam.ekf import EKFSlam
from submap_slam.estimators import EKFSlamEstimator, EstimatorSetup
from submap_slam.models import RangeBearingSensor, UnicycleModel
from submap_slam.stream import UNKNOWN_ID, Observations, Step

SENSOR = RangeBearingSensor(0.1, np.radians(1.0), max_range=30.0)


def filter_with(landmarks, sigma=0.2):
    """Robot at the origin (heading 0, exact) with independent landmarks of std ``sigma``."""
    ekf = EKFSlam(np.zeros(3), np.zeros((3, 3)))
    z = SENSOR.observe(np.zeros(3), np.asarray(landmarks, float))
    ekf.augment(SENSOR, z, np.arange(100, 100 + len(z)))
    ekf.P[3:, 3:] = np.eye(ekf.dim - 3) * sigma**2
    return ekf


def test_known_association_matches_ids_and_starts_unseen_ones_once():
    ekf = filter_with([[10.0, 0.0], [0.0, 10.0]])
    assoc = make_associator(AssociationConfig(mode="known"))
    z = np.array([[10, 0], [10, 1.57], [5, 0.5], [5.1, 0.5], [7, 1.0]])
    ids = np.array([100, 101, 7, 7, UNKNOWN_ID])
    a = assoc.associate(ekf, SENSOR, z, ids)
    assert a.matched_obs.tolist() == [0, 1] and a.matched_slots.tolist() == [0, 1]
    assert a.new_obs.tolist() == [2] and a.new_labels.tolist() == [7]


def test_nearest_neighbour_matches_gates_and_separates_new_from_ambiguous():
    landmarks = np.array([[10.0, 0.0], [0.0, 10.0], [-10.0, 0.0]])
    ekf = filter_with(landmarks, sigma=0.1)
    assoc = make_associator(AssociationConfig(mode="nn", match_confidence=0.95, new_confidence=0.999))
    # d² of an offset δ along x from landmark 0: S_xx ≈ σ_lm² + σ_r² = 0.02 → d² = δ² / 0.02.
    near = SENSOR.observe(np.zeros(3), [[10.1, 0.0]])[0]        # d² ≈ 0.5: match
    ambiguous = SENSOR.observe(np.zeros(3), [[0.0, 10.45]])[0]  # d² ≈ 10: between the gates
    far = SENSOR.observe(np.zeros(3), [[20.0, 20.0]])[0]        # nowhere near: new landmark
    swapped = SENSOR.observe(np.zeros(3), [[-10.05, 0.0]])[0]
    a = assoc.associate(ekf, SENSOR, np.array([far, swapped, near, ambiguous]), np.full(4, UNKNOWN_ID))
    assert dict(zip(a.matched_obs.tolist(), a.matched_slots.tolist())) == {1: 2, 2: 0}
    assert a.new_obs.tolist() == [0]


def test_nearest_neighbour_assignment_is_one_to_one():
    """Two detections near one landmark: the closer gets it, the other is not matched twice."""
    ekf = filter_with([[10.0, 0.0]], sigma=0.2)
    assoc = make_associator(AssociationConfig(mode="nn"))
    z = SENSOR.observe(np.zeros(3), [[10.05, 0.0], [10.2, 0.1]])
    a = assoc.associate(ekf, SENSOR, z, np.full(2, UNKNOWN_ID))
    assert a.matched_obs.tolist() == [0] and a.matched_slots.tolist() == [0]


def still_step(observations):
    return Step(time=0.0, dt=0.1, control=np.zeros(2), observations=observations)


def test_unconfirmed_clutter_is_pruned_and_never_reaches_the_map():
    setup = EstimatorSetup(UnicycleModel(0.01, 0.001), SENSOR, np.zeros(3), np.zeros((3, 3)))
    est = EKFSlamEstimator(setup, {"association": {"mode": "nn", "confirm_after": 2, "provisional_scans": 3}})
    landmark = SENSOR.observe(np.zeros(3), [[8.0, 3.0]])[0]
    est.process(still_step(Observations(np.array([landmark[0], 12.0]), np.array([landmark[1], -2.0]), np.full(2, -1))))
    assert est.ekf.num_landmarks == 2
    for _ in range(3):
        est.process(still_step(Observations(landmark[:1], landmark[1:], np.full(1, -1))))
    assert est.ekf.num_landmarks == 1 and est.counts["pruned"] == 1
    lm = est.landmark_map()
    assert len(lm) == 1 and np.allclose(lm.xy[0], [8.0, 3.0], atol=0.1)


def test_invalid_detections_are_rejected_and_counted():
    setup = EstimatorSetup(UnicycleModel(0.01, 0.001), SENSOR, np.zeros(3), np.zeros((3, 3)))
    est = EKFSlamEstimator(setup, {"association": {"mode": "known"}})
    obs = Observations(np.array([5.0, np.nan, -1.0, 0.0, np.inf, 6.0]),
                       np.array([0.1, 0.2, 0.3, 0.4, 0.5, np.nan]), np.arange(6))
    labels = est.process(still_step(obs))
    assert est.invalid_observations == 5
    assert labels.tolist() == [0, -1, -1, -1, -1, -1]
    assert est.ekf.num_landmarks == 1 and np.all(np.isfinite(est.ekf.P))
