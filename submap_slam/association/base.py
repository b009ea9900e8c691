"""The association interface and its configuration."""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from functools import lru_cache
from typing import ClassVar, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field
from scipy.stats import chi2

from ..ekf import EKFSlam
from ..models import ObservationModel

__all__ = ["Association", "AssociationConfig", "Associator", "chi2_gate"]


@lru_cache(maxsize=256)
def chi2_gate(confidence: float, dof: int = 2) -> float:
    """Squared Mahalanobis threshold: ``χ²_dof`` quantile at ``confidence`` (0.95, 2 → 5.991)."""
    return float(chi2.ppf(confidence, dof))


class AssociationConfig(BaseModel):
    """How detections are paired with landmarks.

    Attributes:
        mode: ``known`` uses the dataset's landmark ids (detections without an id are dropped);
            ``nn`` is nearest neighbour with individual-compatibility gating; ``jcbb`` is joint
            compatibility branch and bound (Neira & Tardós 2001: the most pairings whose stacked
            innovations pass one χ² test with their full covariance); ``rjc`` is randomised joint
            compatibility (Paz et al. 2007: JCBB on random samples, completed by nearest neighbour
            under the joint test, RANSAC-style).
        match_confidence: χ²₂ confidence of the match gate (0.95 → d² ≤ 5.991); in ``jcbb`` and
            ``rjc`` also the confidence of the joint test (χ² with 2·pairings dof).
        new_confidence: χ²₂ confidence of the new-landmark gate: a detection starts a new
            landmark only if its d² to every landmark exceeds this quantile (0.9999 → 18.4).
            Detections between the two gates are ambiguous and dropped, which avoids duplicates.
        confirm_after: sightings (including the first) that confirm a provisional landmark.
            ``1`` confirms at once. Known-association mode always confirms at once. With 2,
            two chance hits in one gate make a landmark: ~100 clutter landmarks at 3 false
            detections a scan (``benchmarks/association.py``), and merged landmarks in the
            aliased world whose submaps then closed 54 false loops; 3 removes both (5 and 0)
            at equal recall and equal accuracy on raw Victoria Park (GPS RMSE 2.53 m vs 2.58 m).
        provisional_scans: scans (steps with detections) after which a landmark still
            unconfirmed is pruned from the state.
        jcbb_max_nodes: bound on the interpretation-tree nodes JCBB visits in one scan. The
            search is exact below it; at the bound it stops, warns, and keeps the best hypothesis
            found so far (jointly compatible, and at least as good as sequential nearest
            neighbour under the joint test, which seeds the search). Scans of the simulated
            worlds need few: median 6 (toolbox) and 19 (a dense procedural world, ~20
            detections per scan), at most 441 seen.
        rjc_sample_size: detections ``b`` drawn per RJC hypothesis (JCBB runs on these).
        rjc_p_good: prior lower bound on the fraction of detections that have a correct pairing;
            raised during the scan to the fraction the best hypothesis pairs (adaptive RANSAC).
        rjc_p_fail: accepted probability that no draw is all-good: RJC draws
            ``t = ⌈log(p_fail) / log(1 − p_good^b)⌉`` samples (17 with the defaults 0.01,
            0.5, 2 and no adaptation).
        seed: seed of the random generator an ``rjc`` associator holds (one per associator,
            so a run is reproducible).
    """

    model_config = ConfigDict(extra="forbid")

    mode: Literal["known", "nn", "jcbb", "rjc"] = "known"
    match_confidence: float = Field(0.95, gt=0.0, lt=1.0)
    new_confidence: float = Field(0.9999, gt=0.0, lt=1.0)
    confirm_after: int = Field(3, ge=1)
    provisional_scans: int = Field(10, ge=1)
    jcbb_max_nodes: int = Field(20_000, ge=1)
    rjc_sample_size: int = Field(2, ge=1)
    rjc_p_good: float = Field(0.5, gt=0.0, lt=1.0)
    rjc_p_fail: float = Field(0.01, gt=0.0, lt=1.0)
    seed: int = Field(0, ge=0)


@dataclass(frozen=True)
class Association:
    """Decisions for the ``k`` detections of one scan.

    Attributes:
        matched_obs: ``(m,)`` indices of detections paired with existing landmarks.
        matched_slots: ``(m,)`` the EKF slots they are paired with.
        new_obs: ``(q,)`` indices of detections that start new landmarks.
        new_labels: ``(q,)`` labels for those landmarks (dataset ids in known mode, ``-1``
            where the estimator must number them).
        linearisation: ``(ν (m, 2), H (m, 2, 5))``, the innovations and measurement Jacobians of
            the matched pairs at the state the association saw, when it computed them (the
            update then reuses them: :meth:`~submap_slam.ekf.EKFSlam.update`); ``None`` otherwise.
        Every other detection is rejected (ambiguous, or without an id in known mode).
    """

    matched_obs: np.ndarray
    matched_slots: np.ndarray
    new_obs: np.ndarray
    new_labels: np.ndarray
    linearisation: tuple[np.ndarray, np.ndarray] | None = None


class Associator(ABC):
    """Pairs detections ``z (k, 2)`` with the landmarks of an :class:`EKFSlam`."""

    name: ClassVar[str]
    confirms_immediately: ClassVar[bool] = False

    def __init__(self, config: AssociationConfig):
        self.config = config
        self.match_gate = chi2_gate(config.match_confidence)
        self.new_gate = chi2_gate(config.new_confidence)

    @abstractmethod
    def associate(
        self, ekf: EKFSlam, sensor: ObservationModel, z: np.ndarray, ids: np.ndarray
    ) -> Association:
        """Decide each detection; ``ids (k,)`` may be read only by the ``known`` mode."""
