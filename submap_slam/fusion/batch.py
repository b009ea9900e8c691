"""The full landmark SLAM problem as one GTSAM factor graph, solved in batch.

:class:`FullSlamProblem` keeps every pose and every landmark as a GTSAM variable. It is fed the
steps one at a time (:meth:`~FullSlamProblem.add_step`: the step's relative motion and the
detections of known landmarks), and builds

* a prior on pose 0 from the initial pose and its world-frame covariance (a zero covariance
  becomes a tight anchor of standard deviation ``anchor_sigma``, which fixes the gauge);
* one ``BetweenFactorPose2(x_k, x_k+1)`` per step;
* one factor per detection: ``BearingRangeFactor2D`` for a
  :class:`~submap_slam.models.RangeBearingSensor`; for a :class:`~submap_slam.models.CartesianSensor`
  (GTSAM's Python wrapper has no built-in pose-to-point factor) Python ``CustomFactor`` objects,
  each holding ``cartesian_factor_size`` consecutive detections, so that Python factors stay few
  and large (``cartesian_model="python"``, the default); or one compiled
  ``gtsam_unstable.DeltaFactor`` per detection, the same error (``"delta"``); or one built-in
  ``BearingRangeFactor2D`` per detection with the noise propagated to first order
  (``"bearing_range"``: an approximation, :func:`~.slam_factors.cartesian_bearing_range_factors`);
* the initial values: dead reckoning for the poses, each landmark from its first sighting.

The factors and their noise models are those of :mod:`~submap_slam.fusion.slam_factors`.
:meth:`~FullSlamProblem.solve` optimises the whole graph (Levenberg–Marquardt or dogleg, from
dead reckoning or from an iSAM2 pass, or from dead reckoning with an iSAM2 retry) and computes
the marginal covariances; it returns a :class:`FullSlamEstimate` of numpy arrays. The method
``"batch"`` (:mod:`submap_slam.estimators.batch`) is this problem behind the estimator contract;
:mod:`.isam2` solves the same problem incrementally.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any, Literal

import gtsam
import numpy as np
from scipy.stats import chi2

from ..models import CartesianSensor, ObservationModel
from .conversions import from_pose2, landmark_key, pose_cov_body_to_world, pose_key, to_pose2
from .isam2_params import isam2_params
from .slam_factors import (CARTESIAN_GROUP_SIZE, CARTESIAN_MODELS, cartesian_detection_factors, detection_factors,
                           odometry_factor, pose_prior_factor)

__all__ = ["FullSlamEstimate", "FullSlamProblem"]

PLAUSIBLE = 0.9999
"""χ² quantile above which a converged solution from dead reckoning counts as a local minimum."""
_SOLVE_KEYS = ("initialisation_used", "initialisation_time", "initial_error", "optimisation_time", "iterations", "final_error")


@dataclass(frozen=True)
class FullSlamEstimate:
    """An estimate of the full problem (the solution, or an intermediate one), world frame.

    Attributes:
        poses: ``(K + 1, 3)`` [m, m, rad].
        pose_covs: ``(K + 1, 3, 3)`` marginal covariances (m², rad²), NaN where not computed.
        landmark_ids: ``(M,)`` int, sorted.
        landmark_xy: ``(M, 2)`` m.
        landmark_covs: ``(M, 2, 2)`` marginal covariances (m²), NaN where not computed.
        values: the GTSAM values the arrays were read from.
    """

    poses: np.ndarray
    pose_covs: np.ndarray
    landmark_ids: np.ndarray
    landmark_xy: np.ndarray
    landmark_covs: np.ndarray
    values: gtsam.Values


class FullSlamProblem:
    """Every pose and landmark of a run as GTSAM variables, and the factors between them.

    Args:
        sensor: the observation model; a :class:`~submap_slam.models.CartesianSensor`'s detections
            are ``[x, y]`` in the robot frame, any other's ``[range, bearing]``.
        initial_pose: ``(3,)`` pose 0, world frame.
        initial_cov: ``(3, 3)`` its world-frame covariance (zero: anchored).
        anchor_sigma: m and rad, added in quadrature to the prior's standard deviations.
        cartesian_factor_size: with a Cartesian sensor, detections (whole steps) per Python factor.
        cartesian_model: with a Cartesian sensor, ``"python"`` (grouped Python factors of the
            point in the robot frame), ``"delta"`` (the same error, compiled, one factor per
            detection) or ``"bearing_range"`` (built-in factors, first-order noise).

    Attributes:
        graph: the ``gtsam.NonlinearFactorGraph``; a step's first factor is its odometry.
        initial: the initial ``gtsam.Values`` (dead reckoning, landmarks from first sighting).
        solution: the solved ``gtsam.Values`` (``None`` before :meth:`solve`).
        diagnostics: the solve's record (see :meth:`solve`) and ``warnings``, a list of strings.
    """

    def __init__(self, sensor: ObservationModel, initial_pose: np.ndarray, initial_cov: np.ndarray,
                 anchor_sigma: float = 1e-6, cartesian_factor_size: int = CARTESIAN_GROUP_SIZE,
                 cartesian_model: Literal["python", "delta", "bearing_range"] = "python"):
        if cartesian_model != "python" and cartesian_model not in CARTESIAN_MODELS:
            raise ValueError(f"unknown cartesian_model {cartesian_model!r}; choose python, {', '.join(CARTESIAN_MODELS)}")
        self.sensor = sensor
        cartesian = isinstance(sensor, CartesianSensor)
        self._grouped_cartesian = cartesian and cartesian_model == "python"
        self._cartesian_model = cartesian_model if cartesian and not self._grouped_cartesian else None
        self.cartesian_factor_size = cartesian_factor_size
        self.graph = gtsam.NonlinearFactorGraph()
        self.initial = gtsam.Values()
        pose0 = np.asarray(initial_pose, dtype=float)
        self.graph.add(pose_prior_factor(pose_key(0), pose0, initial_cov, anchor_sigma))
        self.initial.insert(pose_key(0), to_pose2(pose0))
        self.solution: gtsam.Values | None = None
        self.diagnostics: dict[str, Any] = {"warnings": []}
        self._deltas: list[gtsam.Pose2] = []
        self._step_factors: list[int] = [self.graph.size()]  # graph size after the prior and after each step
        self._step_new_landmarks: list[list[tuple[int, np.ndarray]]] = []
        self._landmark_ids: set[int] = set()
        self._last = to_pose2(pose0)
        self._dead_reckoning = [pose0.copy()]
        self._cartesian_buffer: list[tuple[int, int, np.ndarray]] = []

    # ------------------------------------------------------------------ building

    @property
    def num_steps(self) -> int:
        """Steps added so far (``K``; the problem has ``K + 1`` poses)."""
        return len(self._deltas)

    @property
    def landmark_ids(self) -> np.ndarray:
        """``(M,)`` the ids of the landmarks seen so far, sorted."""
        return np.array(sorted(self._landmark_ids), dtype=np.int64)

    def dead_reckoning(self) -> np.ndarray:
        """``(K + 1, 3)`` the initial poses: pose 0 composed with every step's relative motion."""
        return np.array(self._dead_reckoning, dtype=float).reshape(-1, 3)

    def dead_reckoned_pose(self, k: int = -1) -> np.ndarray:
        """``(3,)`` the initial (dead-reckoned) pose ``k``, the latest by default."""
        return self._dead_reckoning[k].copy()

    def add_step(self, delta: np.ndarray, cov: np.ndarray, z: np.ndarray, landmark_ids: np.ndarray) -> None:
        """Add one step: its odometry factor, the new pose and the factors of its detections.

        Args:
            delta: ``(3,)`` the step's relative motion in the frame of the previous pose, finite.
            cov: ``(3, 3)`` its tangent covariance (``MotionModel.relative_motion``), finite.
            z: ``(k, 2)`` the detections taken at the new pose, valid for the sensor.
            landmark_ids: ``(k,)`` their landmark ids (non-negative); a new id gets a variable,
                initialised from its first detection seen from the dead-reckoned pose.
        """
        k = len(self._deltas)
        self.graph.add(odometry_factor(pose_key(k), pose_key(k + 1), delta, cov))
        step = to_pose2(delta)
        self._last = self._last.compose(step)
        pose = from_pose2(self._last)
        self._dead_reckoning.append(pose)
        self._deltas.append(step)
        self.initial.insert(pose_key(k + 1), self._last)
        new: list[tuple[int, np.ndarray]] = []
        self._step_new_landmarks.append(new)
        ids = np.asarray(landmark_ids, dtype=np.int64)
        if len(ids):
            xk = pose_key(k + 1)
            for zi, lid in zip(z, ids.tolist()):
                if lid not in self._landmark_ids:
                    self._landmark_ids.add(lid)
                    new.append((lid, zi))
                    self.initial.insert(landmark_key(lid), self.sensor.inverse(pose, zi)[0])
            if self._grouped_cartesian:
                self._cartesian_buffer.extend((xk, landmark_key(lid), zi) for zi, lid in zip(z, ids.tolist()))
                if len(self._cartesian_buffer) >= self.cartesian_factor_size:
                    self._flush_cartesian()
            else:
                keys = [xk] * len(ids), [landmark_key(lid) for lid in ids.tolist()]
                if self._cartesian_model is not None:
                    factors = cartesian_detection_factors(self._cartesian_model, self.sensor, *keys, z)
                else:
                    factors = detection_factors(self.sensor, *keys, z)
                for factor in factors:
                    self.graph.add(factor)
        self._step_factors.append(self.graph.size())

    def _flush_cartesian(self) -> None:
        """Turn the buffered Cartesian detections (whole steps) into one ``CustomFactor``."""
        buffer, self._cartesian_buffer = self._cartesian_buffer, []
        if not buffer:
            return
        pose_keys, lm_keys, z = zip(*buffer)
        for factor in detection_factors(self.sensor, pose_keys, lm_keys, np.array(z, dtype=float)):
            self.graph.add(factor)

    def close_steps(self) -> None:
        """Put the buffered Cartesian detections into the graph (their factor belongs to the last step)."""
        if self._cartesian_buffer:
            self._flush_cartesian()
            self._step_factors[-1] = self.graph.size()

    # ------------------------------------------------------------------ solving

    def isam2_estimate(self, factorization: str = "qr", relinearize_threshold: float = 0.1,
                       relinearize_skip: int = 10, update_every: int = 10) -> gtsam.Values:
        """Incremental iSAM2 over the factors in time order, each key inserted once: each new pose
        predicted from iSAM2's estimate of the previous one, each new landmark from its first
        sighting at that pose; ``update_every`` steps per ``ISAM2.update``."""
        isam = gtsam.ISAM2(isam2_params(factorization, relinearize_threshold, relinearize_skip))
        sensor = self.sensor
        graph = self.graph
        factors = gtsam.NonlinearFactorGraph()
        values = gtsam.Values()
        for i in range(self._step_factors[0]):
            factors.push_back(graph.at(i))
        values.insert(pose_key(0), self.initial.atPose2(pose_key(0)))
        isam.update(factors, values)
        pose = isam.calculateEstimatePose2(pose_key(0))
        n_steps, chunk = len(self._deltas), update_every
        for k0 in range(0, n_steps, chunk):
            k1 = min(k0 + chunk, n_steps)
            factors = gtsam.NonlinearFactorGraph()
            values = gtsam.Values()
            for i in range(self._step_factors[k0], self._step_factors[k1]):
                factors.push_back(graph.at(i))
            for k in range(k0, k1):
                # new poses predicted from iSAM2's latest estimate, not from the drifting dead reckoning
                pose = pose.compose(self._deltas[k])
                values.insert(pose_key(k + 1), pose)
                p = from_pose2(pose)
                for lid, z in self._step_new_landmarks[k]:
                    values.insert(landmark_key(lid), sensor.inverse(p, z)[0])
            isam.update(factors, values)
            pose = isam.calculateEstimatePose2(pose_key(k1))
        return isam.calculateBestEstimate()

    def solve(
        self,
        *,
        optimizer: Literal["lm", "dogleg"] = "lm",
        initialisation: Literal["auto", "odometry", "isam2"] = "auto",
        max_iterations: int = 100,
        relative_error_tol: float = 1e-10,
        absolute_error_tol: float = 1e-9,
        isam2_factorization: str = "qr",
        isam2_relinearize_threshold: float = 0.1,
        isam2_relinearize_skip: int = 10,
        isam2_update_every: int = 10,
        covariances: bool = True,
    ) -> FullSlamEstimate:
        """Optimise the whole graph and compute the marginals (once; later calls return the same).

        ``initialisation``: ``"odometry"`` starts the optimiser from :attr:`initial`; ``"isam2"``
        from :meth:`isam2_estimate` (``isam2_*`` settings), or from :attr:`initial` with a warning
        if iSAM2 throws or its estimate is worse; ``"auto"`` from :attr:`initial`, and if the
        optimiser stops at ``max_iterations`` or converges to a χ² above its :data:`PLAUSIBLE`
        quantile, again from iSAM2, keeping the lower ½χ². ``covariances=False`` leaves the
        covariances NaN. :attr:`diagnostics` records ``initialisation``, ``optimizer``,
        ``factors``, ``poses``, ``landmarks``, ``dof`` (degrees of freedom of χ² at the
        optimum), ``odometry_error`` (½χ² of :attr:`initial`), ``initialisation_used``,
        ``initialisation_time``, ``initial_error``, ``optimisation_time``, ``iterations``,
        ``final_error`` (½χ²), after a retry ``odometry_start_final_error`` / ``_iterations`` /
        ``_optimisation_time``, and ``covariance_time`` (s), ``covariance_method``.
        """
        if self.solution is not None:
            return self.read(self.solution)
        self.close_steps()
        diag = self.diagnostics
        warnings: list[str] = diag["warnings"]
        diag.update(
            initialisation=initialisation,
            optimizer=optimizer,
            factors=int(self.graph.size()),
            poses=len(self._deltas) + 1,
            landmarks=len(self._landmark_ids),
            dof=self._degrees_of_freedom(),
            odometry_error=float(self.graph.error(self.initial)),
        )
        settings = dict(optimizer=optimizer, max_iterations=max_iterations,
                        relative_error_tol=relative_error_tol, absolute_error_tol=absolute_error_tol)
        isam2 = dict(factorization=isam2_factorization, relinearize_threshold=isam2_relinearize_threshold,
                     relinearize_skip=isam2_relinearize_skip, update_every=isam2_update_every)
        solution = self._solve_from_isam2(isam2, settings) if initialisation == "isam2" else None
        if solution is None:
            solution = self._solve_from(self.initial, "odometry", 0.0, settings)
            stalled = diag["iterations"] >= max_iterations
            implausible = 2.0 * diag["final_error"] > chi2.ppf(PLAUSIBLE, self._degrees_of_freedom())
            if initialisation == "auto" and (stalled or implausible):
                first = {k: diag[k] for k in _SOLVE_KEYS}
                why = (f"did not converge in {max_iterations} iterations" if stalled else
                       f"converged to an implausible χ² (above its {PLAUSIBLE} quantile: a local minimum)")
                warnings.append(
                    f"{optimizer} from dead reckoning {why} (½χ² {first['final_error']:.6g}); "
                    "solved again from an iSAM2 pass"
                )
                diag.update({f"odometry_start_{k}": first[k] for k in ("final_error", "iterations", "optimisation_time")})
                retry = self._solve_from_isam2(isam2, settings)
                if retry is not None and diag["final_error"] < first["final_error"]:
                    solution = retry
                else:
                    if retry is not None:
                        warnings.append("the iSAM2 start did no better; kept the solution from dead reckoning")
                    diag.update(first)
        t0 = time.perf_counter()
        result = self._finish(solution, covariances)
        diag["covariance_time"] = time.perf_counter() - t0
        return result

    def _optimise(self, start: gtsam.Values, optimizer: str, max_iterations: int,
                  relative_error_tol: float, absolute_error_tol: float) -> tuple[gtsam.Values, int]:
        params = gtsam.DoglegParams() if optimizer == "dogleg" else gtsam.LevenbergMarquardtParams()
        params.setMaxIterations(max_iterations)
        params.setRelativeErrorTol(relative_error_tol)
        params.setAbsoluteErrorTol(absolute_error_tol)
        if optimizer == "dogleg":
            solver = gtsam.DoglegOptimizer(self.graph, start, params)
        else:
            solver = gtsam.LevenbergMarquardtOptimizer(self.graph, start, params)
        result = solver.optimize()
        return result, int(solver.iterations())

    def _degrees_of_freedom(self) -> int:
        """Residual dimensions minus variable dimensions: the dof of χ² at the optimum."""
        residuals = sum(self.graph.at(i).dim() for i in range(self.graph.size()))
        return max(1, residuals - 3 * (len(self._deltas) + 1) - 2 * len(self._landmark_ids))

    def _solve_from(self, start: gtsam.Values, used: str, init_time: float, settings: dict) -> gtsam.Values:
        """Run the batch optimiser from ``start``; record where it started and how it went."""
        diag = self.diagnostics
        diag.update(initialisation_used=used, initialisation_time=init_time, initial_error=float(self.graph.error(start)))
        t0 = time.perf_counter()
        try:
            solution, iterations = self._optimise(start, **settings)
        except RuntimeError as exc:
            diag["warnings"].append(f"{settings['optimizer']} optimisation failed ({exc}); kept the initial estimate")
            solution, iterations = start, 0
        diag.update(optimisation_time=time.perf_counter() - t0, iterations=iterations,
                    final_error=float(self.graph.error(solution)))
        return solution

    def _solve_from_isam2(self, isam2: dict, settings: dict) -> gtsam.Values | None:
        """The optimiser started from an iSAM2 pass; ``None`` (and a warning) if iSAM2 throws or
        its estimate is worse than dead reckoning."""
        warnings = self.diagnostics["warnings"]
        t0 = time.perf_counter()
        try:
            estimate = self.isam2_estimate(**isam2)
        except RuntimeError as exc:  # IndeterminantLinearSystem and friends
            warnings.append(f"iSAM2 initialisation failed ({exc}); started from odometry")
            return None
        error = float(self.graph.error(estimate))
        if not (np.isfinite(error) and error <= self.diagnostics["odometry_error"]):
            warnings.append(f"iSAM2 estimate (½χ² {error:.6g}) is worse than dead reckoning; started from odometry")
            return None
        return self._solve_from(estimate, "isam2", time.perf_counter() - t0, settings)

    # ------------------------------------------------------------------ marginals and reading

    def _finish(self, solution: gtsam.Values, covariances: bool) -> FullSlamEstimate:
        """Keep ``solution`` as :attr:`solution`, compute its marginals, read it as arrays."""
        self.solution = solution
        self._pose_covs, self._landmark_covs = self._marginal_covariances(solution, covariances)
        return self.read(solution)

    def read(self, values: gtsam.Values) -> FullSlamEstimate:
        """``values`` (every pose and landmark) read as arrays; the covariances are the marginals
        if ``values`` is :attr:`solution`, NaN otherwise."""
        ids = self.landmark_ids
        poses = gtsam.utilities.extractPose2(values).reshape(-1, 3)
        xy = np.array([values.atPoint2(landmark_key(int(i))) for i in ids], dtype=float).reshape(-1, 2)
        if values is self.solution:
            nan = np.full((2, 2), np.nan)
            pose_covs = self._pose_covs.copy()
            lm_covs = np.array([self._landmark_covs.get(int(i), nan) for i in ids], dtype=float).reshape(-1, 2, 2)
        else:
            pose_covs, lm_covs = np.full((len(poses), 3, 3), np.nan), np.full((len(ids), 2, 2), np.nan)
        return FullSlamEstimate(poses, pose_covs, ids, xy, lm_covs, values)

    def _marginal_covariances(self, solution: gtsam.Values, covariances: bool) -> tuple[np.ndarray, dict[int, np.ndarray]]:
        """World-frame pose covariances ``(K + 1, 3, 3)`` and landmark id → ``(2, 2)`` of
        ``solution``: GTSAM's Marginals (Cholesky), else iSAM2 with QR, else NaN, each failure a
        warning; NaN without a try if ``covariances`` is False."""
        poses = gtsam.utilities.extractPose2(solution)
        nan = np.full((len(poses), 3, 3), np.nan), {}
        if not covariances:
            self.diagnostics["covariance_method"] = "disabled"
            return nan
        warnings = self.diagnostics["warnings"]
        try:
            marginals = gtsam.Marginals(self.graph, solution)
            covs = self._read_marginals(marginals, poses)
            self.diagnostics["covariance_method"] = "marginals"
            return covs
        except (RuntimeError, ValueError) as exc:
            warnings.append(f"Marginals (Cholesky) failed: {exc}")
        try:  # iSAM2 with QR factorisation, relinearisation off: marginals of the same linearisation
            isam = gtsam.ISAM2(isam2_params("qr", relinearize=False))
            isam.update(self.graph, solution)
            covs = self._read_marginals(isam, poses)
            self.diagnostics["covariance_method"] = "isam2-qr"
            return covs
        except (RuntimeError, ValueError) as exc:
            warnings.append(f"QR marginals failed: {exc}; covariances are NaN")
        self.diagnostics["covariance_method"] = "none"
        return nan

    def _read_marginals(self, marginals: gtsam.Marginals | gtsam.ISAM2, poses: np.ndarray) -> tuple[np.ndarray, dict[int, np.ndarray]]:
        """World-frame covariances of the poses ``(K + 1, 3)`` (body-frame marginals rotated by
        their headings) and of the landmarks, from anything with ``marginalCovariance``."""
        covs = np.empty((len(poses), 3, 3))
        for k, pose in enumerate(poses):
            covs[k] = pose_cov_body_to_world(pose[2], marginals.marginalCovariance(pose_key(k)))
        landmark_covs = {lid: np.array(marginals.marginalCovariance(landmark_key(lid))) for lid in sorted(self._landmark_ids)}
        return covs, landmark_covs
