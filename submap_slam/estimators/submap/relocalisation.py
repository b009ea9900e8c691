r"""Noticing that the robot is lost (a kidnap), and putting the map back together, for submap
SLAM with unknown association.

A kidnap is not in the odometry: the robot is carried away and its filter keeps predicting the
old place. What gives it away is the sensor: landmarks of the local map predicted in view go
unmatched, scan after scan, and the few matches there are come by chance.
:class:`LostDetector` weighs that evidence as a sequential likelihood-ratio test; when it
declares the robot lost, the submap estimator ends the current submap at the scan where the
evidence began to build up, with an unknown relative pose to the next one
(:data:`BREAK_SIGMAS`), and the next submaps form a new, unanchored piece of map until a loop
closure found without a pose prior (CCDA's no-prior mode) puts it back in place:
:class:`UnanchoredPieces` keeps those pieces and moves one rigidly into place.

The test (:func:`scan_log_likelihood_ratio`, :func:`cusum_threshold`)
-------------------------------------------------------------------
After scan ``k`` (``n_k ≥ 1`` valid detections; a scan with none is a sensor that saw nothing,
and no evidence either way), each confirmed landmark ``i`` of the local map known before the
scan has an outcome ``y_i``: *seen* — matched, or some detection inside its outer gate
``d² ≤ γ = χ²₂(c)`` with ``c`` the association's ``new_confidence`` (a detection there is not
taken for a new landmark: it was seen where the map predicts, if not matched) — or not. Its
prediction ``ẑ_i`` has innovation covariance ``S_i`` (robot, landmark and sensor noise; the
filter's state after the step), and the two hypotheses are

* ``H0``, the filter's pose is right: the landmark is in view with probability ``v_i`` (the
  Gaussian ``N(ẑ_i, S_i)`` integrated over the sensor's range limits and field of view, range
  and bearing independent, so a landmark at an edge counts in part), detected with probability
  ``p_i``, and inside its gate with probability ``c``: ``π_i = α_k v_i p_i c``. Independently,
  another detection may fall into its gate by chance, with probability ``q_i`` (below), so
  ``P(seen | H0) = 1 − (1 − π_i)(1 − q_i)``.
* ``H1``, the robot is lost: the scan's detections are unrelated to the map's predictions and
  a landmark is seen only by chance: ``P(seen | H1) = q_i``. With the ``n_k`` detections spread
  uniformly over the sensor's view area ``V`` (Poisson, density ``ρ_k = n_k / V``), a gate of
  area ``A_i = π γ √det S_i · |det ∂g/∂z|`` (mapped from measurement space to the plane by the
  sensor's inverse model ``g``) holds at least one with probability ``q_i = v_i (1 − e^{−ρ_k A_i})``.

The per-landmark log-likelihood ratios ``log P(y_i | H1) − log P(y_i | H0)`` are

* seen: ``log q_i − log(q_i + π_i (1 − q_i))`` ≤ 0 (evidence of ``H0``, the more so the smaller
  the gate),
* not seen: ``−log(1 − π_i)`` ≥ 0 (evidence of ``H1`` only as far as the landmark should have
  been seen),

and they add up to the scan's ``Λ_k`` (outcomes independent given the hypothesis). What else
makes an unseen landmark likely when the pose is right is in the model, learnt from the run's
own record and no dataset's numbers:

* *Detection probability.* ``p_i`` is not known (a simulator's ``p_detect`` is not in the
  sensor model; real trees and markers are occluded): it is the posterior mean of a
  ``Beta(a, b)`` prior (``detection_prior``, mean 0.5) given the record — times seen over
  times expected (the weights ``α v c``), updated after every scan so that each scan is
  predicted from the ones before (the Beta-Bernoulli predictive). Two records, and the smaller
  of the two means: the landmark's own, in the local map since it was born (a landmark often
  missed, or just born, gives little evidence), and the run's record of the cell of the
  sensor's view it is predicted in (:func:`footprint_cell`, 10° × an eighth of the range
  limits). The sensor models of real logs claim more than the sensor sees — all round where
  a camera looks sideways (DLR) or ahead (MRCLAM), or a laser covers 180° (Victoria Park's
  point observations) — and the cells learn where detections actually happen.
* *Occlusion.* A landmark not seen for ``occluded_after`` scans in a row while in view is
  taken for occluded: it testifies no more until it is seen again (a wall, a parked car, a
  landmark seen from another room: misses that persist are not independent).
* *Few detections.* A sensor that returns 1–2 detections where the map predicts ten landmarks
  could not have seen more than it detected, lost or not: the scan's visibility factor
  ``α_k = min(1, n_k / Σ_i v_i p_i)`` scales the expected detections down to the detections
  there are (a kidnapped robot's new place gives as many detections as usual: ``α_k = 1``).
* *Scans blind to the map.* A scan may show nothing of the map although the pose is right (a
  vehicle in front of the sensor, a glitch): with probability ``ε`` (``blind_scan_probability``)
  a scan under ``H0`` is distributed as under ``H1``, and the scan's ratio is
  ``ℓ_k = −log(ε + (1 − ε) e^{−Λ_k})``: about ``Λ_k`` when the scan agrees with the map, never
  more than ``−log ε``, so no single scan decides.

Page's CUSUM ``S_k = max(0, S_{k−1} + ℓ_k)`` declares the robot lost when ``S_k > h``. For a
log-likelihood ratio, the mean number of scans before a false alarm is at least ``e^h`` (Lorden
1971), so ``h = ln(1 / false_alarm_rate)`` gives at most one false alarm in ``1 / false_alarm_rate``
scans on average (``10⁻⁵``: ``h = 11.5``). While ``S_k > 0`` (an *excursion*) the landmarks
scored are those confirmed when it began (later ones may come from a new place, and say nothing
about the old one); when none of them can testify any more (out of view, or occluded), the
excursion cannot be decided and ends (``S = 0``). With ``ε = 0.05`` each scan adds at most
``3.0``, so a kidnap is declared four or more scans after it happened; the submap breaks
where ``S`` last left zero.
"""

from __future__ import annotations

import math

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, PositiveFloat
from scipy.special import ndtr

from ...association.nn import mahalanobis_table
from ...fusion.strategies import FusionStrategy
from ...geometry import compose, inverse
from ...models import ObservationModel, RangeBearingSensor

__all__ = [
    "BREAK_SIGMAS",
    "LostDetector",
    "RelocalisationConfig",
    "UnanchoredPieces",
    "break_covariance",
    "cusum_threshold",
    "footprint_cell",
    "in_view_probability",
    "scan_log_likelihood_ratio",
]

BREAK_SIGMAS = (1e3, 1e3, math.pi)
"""``[m, m, rad]``: standard deviations of a relative pose nothing is known about (across a kidnap)."""


def break_covariance() -> np.ndarray:
    """``(3, 3)`` covariance of a relative pose nothing is known about."""
    return np.diag(np.square(BREAK_SIGMAS))


class RelocalisationConfig(BaseModel):
    """Recovering from a kidnap (unknown association only: with ids, the filter takes any jump
    as a huge innovation). The test is derived in the docstring of
    :mod:`~submap_slam.estimators.submap.relocalisation`.

    Attributes:
        enabled: watch for the robot being lost.
        false_alarm_rate: per scan, on a run without a kidnap: the CUSUM threshold is
            ``h = ln(1 / false_alarm_rate)`` (Lorden: at least ``1 / false_alarm_rate`` scans
            between false alarms on average when the model holds; ``10⁻⁵`` → ``h = 11.5``).
        detection_prior: ``(a, b)`` of the Beta prior on a landmark's (and a view cell's)
            detection probability, updated with its record. ``(1, 1)``: uniform, mean 0.5 — a
            landmark must have been seen most times it was expected before a miss of it weighs
            much (after 10 of 10: ``p = 0.92``, a miss adds ``2.5``).
        blind_scan_probability: ``ε``, the probability that a scan shows nothing of the map
            although the pose is right (occlusion of the whole view, a glitch): one scan adds
            at most ``−ln ε`` to the statistic (``0.05`` → ``3.0``, so at least
            ``⌈h / 3.0⌉ = 4`` scans of evidence before the robot is declared lost).
        occluded_after: scans in view without being seen after which a landmark is taken for
            occluded and testifies no more until it is seen again. It must leave room for a
            kidnap to be declared: at least ``⌈h / −ln ε⌉`` (4 at the defaults).
        no_prior_sigma: m; a loop-closure candidate whose relative pose (composed along the
            submap graph) has a position standard deviation above this is matched by CCDA
            without a pose prior: across a kidnap nothing is known about it.
    """

    model_config = ConfigDict(extra="forbid")

    enabled: bool = True
    false_alarm_rate: float = Field(1e-5, gt=0.0, lt=1.0)
    detection_prior: tuple[PositiveFloat, PositiveFloat] = (1.0, 1.0)
    blind_scan_probability: float = Field(0.05, gt=0.0, lt=1.0)
    occluded_after: int = Field(8, ge=1)
    no_prior_sigma: float = Field(100.0, gt=0.0)

    @property
    def threshold(self) -> float:
        """``h``, the CUSUM threshold (:func:`cusum_threshold` of ``false_alarm_rate``)."""
        return cusum_threshold(self.false_alarm_rate)


def cusum_threshold(false_alarm_rate: float) -> float:
    """``h = ln(1 / false_alarm_rate)``: Page's CUSUM of a log-likelihood ratio with this threshold
    raises a false alarm at most once in ``e^h = 1 / false_alarm_rate`` steps on average (Lorden)."""
    if not 0.0 < false_alarm_rate < 1.0:
        raise ValueError(f"false_alarm_rate must be in (0, 1), got {false_alarm_rate}")
    return -math.log(false_alarm_rate)


def in_view_probability(sensor: ObservationModel, z_hat: np.ndarray, S: np.ndarray) -> np.ndarray:
    """``(m,)`` probability that measurements ``N(z_hat (m, 2), S (m, 2, 2))`` fall inside the
    sensor's range limits and field of view (range and bearing taken as independent)."""
    if isinstance(sensor, RangeBearingSensor):
        r, sigma_r = z_hat[:, 0], np.sqrt(S[:, 0, 0])
        inside = ndtr((sensor.max_range - r) / sigma_r) - ndtr((sensor.min_range - r) / sigma_r)
        if sensor.field_of_view < 2.0 * math.pi:
            half, b, sigma_b = 0.5 * sensor.field_of_view, z_hat[:, 1], np.sqrt(S[:, 1, 1])
            inside = inside * (ndtr((half - b) / sigma_b) - ndtr((-half - b) / sigma_b))
        return inside
    r = np.hypot(z_hat[:, 0], z_hat[:, 1])  # a point sensor: the range limit only
    u = z_hat / np.maximum(r, 1e-12)[:, None]
    sigma_r = np.sqrt(np.einsum("mi,mij,mj->m", u, S, u))
    return ndtr((sensor.max_range - r) / sigma_r)


FOOTPRINT_BEARINGS, FOOTPRINT_RANGES = 36, 8
FOOTPRINT_CELLS = FOOTPRINT_BEARINGS * FOOTPRINT_RANGES
"""Cells of the sensor's view (10° of bearing × an eighth of the range limits) whose detection
probability is learnt (:class:`LostDetector`)."""


def footprint_cell(sensor: ObservationModel, z_hat: np.ndarray) -> np.ndarray:
    """``(m,)`` footprint cell of predicted measurements ``z_hat (m, 2)``: bearing cell ×
    :data:`FOOTPRINT_RANGES` + range cell (ranges outside the limits in the first or last cell)."""
    if isinstance(sensor, RangeBearingSensor):
        r, b, r0 = z_hat[:, 0], z_hat[:, 1], sensor.min_range
    else:
        r, b, r0 = np.hypot(z_hat[:, 0], z_hat[:, 1]), np.arctan2(z_hat[:, 1], z_hat[:, 0]), 0.0
    ring = np.clip(((r - r0) / (sensor.max_range - r0) * FOOTPRINT_RANGES).astype(np.int64), 0, FOOTPRINT_RANGES - 1)
    sector = np.clip(((b + math.pi) / (2.0 * math.pi) * FOOTPRINT_BEARINGS).astype(np.int64), 0, FOOTPRINT_BEARINGS - 1)
    return sector * FOOTPRINT_RANGES + ring


def view_area(sensor: ObservationModel) -> float:
    """m²: area of the plane the sensor sees (an annular sector for a range-bearing sensor)."""
    if isinstance(sensor, RangeBearingSensor):
        return 0.5 * min(sensor.field_of_view, 2.0 * math.pi) * (sensor.max_range**2 - sensor.min_range**2)
    return math.pi * sensor.max_range**2


def scan_log_likelihood_ratio(matched: np.ndarray, expected: np.ndarray, chance: np.ndarray, blind: float) -> float:
    """``ℓ_k``: log-likelihood ratio, lost over not lost, of one scan's outcomes.

    Args:
        matched: ``(m,)`` bool, whether each landmark was matched.
        expected: ``(m,)`` ``π_i``, the probability that it is detected inside its gate if the
            pose is right.
        chance: ``(m,)`` ``q_i``, the probability that a detection falls into its gate by chance.
        blind: ``ε``, the probability that the scan shows nothing of the map although the pose is right.
    """
    matched = np.asarray(matched, dtype=bool)
    pi, q = np.asarray(expected, dtype=float), np.asarray(chance, dtype=float)
    p0 = q + pi * (1.0 - q)  # P(matched | H0)
    hit = np.log(np.maximum(q, 1e-300)) - np.log(np.maximum(p0, 1e-300))
    miss = -np.log1p(-np.minimum(pi, 1.0 - 1e-12))
    total = float(np.sum(np.where(matched, hit, miss)))  # Λ_k
    return -float(np.logaddexp(math.log(blind), math.log1p(-blind) - total))


class _Record:
    """Beta-Bernoulli records keyed by a non-negative integer: times seen and times expected
    (fractional weights), and the posterior mean of ``Beta(a, b)`` given them."""

    def __init__(self, prior: tuple[float, float], size: int = 0):
        self.prior = prior
        self.seen = np.zeros(size)
        self.expected = np.zeros(size)

    def mean(self, keys: np.ndarray) -> np.ndarray:
        a, b = self.prior
        seen, expected = np.zeros(len(keys)), np.zeros(len(keys))
        known = keys < len(self.seen)
        seen[known], expected[known] = self.seen[keys[known]], self.expected[keys[known]]
        return np.minimum((a + seen) / (a + b + expected), 1.0)

    def add(self, keys: np.ndarray, hits: np.ndarray, weights: np.ndarray) -> None:
        top = int(keys.max()) + 1 if len(keys) else 0
        if top > len(self.seen):
            grow = max(top, 2 * len(self.seen)) - len(self.seen)
            self.seen = np.concatenate([self.seen, np.zeros(grow)])
            self.expected = np.concatenate([self.expected, np.zeros(grow)])
        np.add.at(self.seen, keys, hits)
        np.add.at(self.expected, keys, weights)


class LostDetector:
    """Page's CUSUM of the scans' log-likelihood ratios, lost over not lost (module docstring).

    Use: :meth:`before` with the local filter before it processes a step, then :meth:`after`
    with what it returned. :attr:`streak_step` and :attr:`streak_labels` are the local step at
    which the statistic last left zero and the local map's confirmed landmarks then.

    Attributes:
        statistic: ``S_k``, the CUSUM after the last scan.
        threshold: ``h``.
        max_statistic: the largest ``S_k`` of the run (the margin to ``h`` on a run without kidnap).
    """

    def __init__(self, config: RelocalisationConfig, sensor: ObservationModel):
        self.config = config
        self.sensor = sensor
        self.threshold = config.threshold
        self.statistic = 0.0
        self.max_statistic = 0.0
        self.streak_labels: np.ndarray = np.zeros(0, dtype=np.int64)  # local labels when the streak began
        self.streak_step = -1  # the local step of the streak's first scan
        self._view_area = view_area(sensor)
        self._local = None  # the local filter whose landmarks the records are about
        self._watched: np.ndarray = np.zeros(0, dtype=np.int64)  # confirmed labels the scan is scored on
        self._present: np.ndarray = np.zeros(0, dtype=np.int64)  # all labels before the step
        prior = config.detection_prior
        self._by_landmark = _Record(prior)  # per local label (the open submap)
        self._misses = np.zeros(0, dtype=np.int64)  # per local label: scans in view missed since last seen
        self._by_cell = _Record(prior, FOOTPRINT_CELLS)  # per cell of the sensor's view (the run)

    def reset(self) -> None:
        """Forget the current excursion (after the robot was declared lost)."""
        self.statistic = 0.0

    @property
    def suspicious(self) -> bool:
        """The statistic is above zero: the submap should not be closed before it is decided."""
        return self.statistic > 0.0

    def before(self, local) -> None:
        """Remember the local map's landmarks before the step: all of them (their records are
        updated) and the confirmed ones (the scan is scored on those); during an excursion, the
        confirmed ones of its start (landmarks born since then may come from a new place)."""
        if local is not self._local:  # a new submap: a new filter, labels from 0
            self._local = local
            self._by_landmark = _Record(self.config.detection_prior)
            self._misses = np.zeros(0, dtype=np.int64)
            self.reset()
        self._present = local.ekf.labels.copy()
        if self.statistic == 0.0:
            self._watched = local.ekf.labels[local.confirmed_slots()]

    def after(self, local, labels: np.ndarray, detections: np.ndarray, step_index: int) -> bool:
        """Score one processed step; ``True`` when the robot is now declared lost.

        Args:
            local: the local :class:`~submap_slam.estimators.EKFSlamEstimator` after the step.
            labels: ``(M,)`` its labels for the step's detections (``-1``: none).
            detections: ``(M, 2)`` the step's measurements, as the sensor gives them (none, or
                none valid: no evidence either way).
            step_index: the step's index among the submap's steps.
        """
        z = np.asarray(detections, dtype=float).reshape(-1, 2)
        z = z[self.sensor.is_valid(z)]
        ekf = local.ekf
        slots = np.flatnonzero(np.isin(ekf.labels, self._present))  # those still there, in slot order as before
        present = ekf.labels[slots]
        if len(z) == 0 or len(present) == 0:
            return False
        z_hat, S, _, _ = ekf.predicted_observations(self.sensor, slots)
        view = in_view_probability(self.sensor, z_hat, S)
        gate, confidence = local.associator.new_gate, local.config.association.new_confidence
        seen = np.isin(present, labels[labels >= 0]) | (mahalanobis_table(self.sensor, z, z_hat, S).min(axis=0) <= gate)
        cells = footprint_cell(self.sensor, z_hat)
        misses = self._current_misses(present)
        p_detect = np.minimum(self._by_landmark.mean(present), self._by_cell.mean(cells))
        visibility = min(1.0, len(z) / max(float(np.sum(view * p_detect)), 1e-12))  # α_k

        testify = (misses < self.config.occluded_after) & (view > 0)  # the others are occluded under H0
        scored = np.isin(present, self._watched) & testify
        if self.statistic > 0.0 and not np.any(view[scored] > 0.5):
            self.statistic = 0.0  # no landmark of the excursion's start can testify any more: it cannot be decided
            self._watched = present[np.isin(present, local.ekf.labels[local.confirmed_slots()])]
            scored = np.isin(present, self._watched) & testify
        if scored.any():
            _, G_z = self.sensor.inverse_jacobians(ekf.pose, z_hat[scored])
            det_S = S[scored, 0, 0] * S[scored, 1, 1] - S[scored, 0, 1] * S[scored, 1, 0]
            area = math.pi * gate * np.sqrt(np.maximum(det_S, 0.0)) * np.abs(np.linalg.det(G_z))
            chance = view[scored] * -np.expm1(-len(z) / self._view_area * area)
            expected = visibility * view[scored] * p_detect[scored] * confidence
            llr = scan_log_likelihood_ratio(seen[scored], expected, chance, self.config.blind_scan_probability)
        else:
            llr = 0.0
        # the records: the next scan's prediction under H0 is the posterior given this one
        hits, weights = seen.astype(float), visibility * view * confidence
        self._by_landmark.add(present, hits, weights)
        self._by_cell.add(cells, hits, weights)
        self._count_misses(present, seen, view)
        if self.statistic == 0.0 and llr > 0.0:
            self.streak_step = step_index
            self.streak_labels = self._watched.copy()
        self.statistic = max(0.0, self.statistic + llr)
        self.max_statistic = max(self.max_statistic, self.statistic)
        return self.statistic > self.threshold

    def _current_misses(self, labels: np.ndarray) -> np.ndarray:
        """``(m,)`` each landmark's current run of scans in view without being seen."""
        misses = np.zeros(len(labels), dtype=np.int64)
        known = labels < len(self._misses)
        misses[known] = self._misses[labels[known]]
        return misses

    def _count_misses(self, labels: np.ndarray, seen: np.ndarray, view: np.ndarray) -> None:
        """A landmark seen starts a new run of misses; one missed while more likely in view than not extends it."""
        top = int(labels.max()) + 1
        if top > len(self._misses):
            grow = max(top, 2 * len(self._misses)) - len(self._misses)
            self._misses = np.concatenate([self._misses, np.zeros(grow, dtype=np.int64)])
        self._misses[labels[seen]] = 0
        self._misses[labels[~seen & (view > 0.5)]] += 1


class UnanchoredPieces:
    """The pieces of map begun after a kidnap and not yet tied to the rest.

    Submap ``j`` that ends at a kidnap is *broken*: its end pose says nothing about base
    ``j + 1``, where a new piece begins (its bases ``j + 1, …`` and the global landmark ids
    issued from then on). A loop closure found without a prior from a submap of the new piece
    to an older one moves the piece into place (:meth:`place`).
    """

    def __init__(self) -> None:
        self.broken: set[int] = set()
        """Submaps whose end pose is unknown relative to the next base."""
        self._open: list[tuple[int, int]] = []  # (first base, first global id) of each piece still unanchored

    def break_after(self, j: int, next_global: int) -> None:
        """Submap ``j`` ended at a kidnap; ``next_global``: the first global id of the new piece."""
        self.broken.add(j)
        self._open.append((j + 1, next_global))

    def place(self, i: int, j: int, transform: np.ndarray, fusion: FusionStrategy, next_global: int) -> bool:
        """A closure found without a prior puts base ``j`` at ``transform`` ``(3,)`` in base ``i``'s
        frame: move the latest unanchored piece holding ``j`` but not ``i`` (its bases up to ``j``,
        its landmark variables up to ``next_global``) rigidly so that ``B_j = B_i ⊕ transform``.
        ``False`` when there is no such piece (nothing moves)."""
        pieces = [(b, g) for b, g in self._open if i < b <= j]
        if not pieces:
            return False
        first_base, first_gid = max(pieces)
        self._open.remove((first_base, first_gid))
        correction = compose(compose(fusion.base(i), transform), inverse(fusion.base(j)))
        fusion.move(correction, range(first_base, j + 1), range(first_gid, next_global))
        return True
