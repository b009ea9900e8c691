"""GTSAM iSAM2 on the full landmark SLAM problem, as the steps arrive.

:class:`ISAM2FullSlam` is the :class:`~submap_slam.fusion.batch.FullSlamProblem` (the same
factors, noise models and landmark handling, so the batch and incremental solvers minimise one
objective) with an ``ISAM2`` instance that :meth:`~ISAM2FullSlam.update` gives the factors and
variables not yet given to it (each key exactly once); the estimate is available after every
update. The method ``"isam2"`` (:mod:`submap_slam.estimators.isam2`) decides when to update.

* A new pose is initialised from iSAM2's estimate of the previous pose composed with the step's
  relative motion; a new landmark from its first detection seen from that pose.
* After an update the estimate is iSAM2's: one Gauss–Newton step on the relinearised part,
  back-substituted only where the change exceeds the wildfire threshold. It is close to, not at,
  the optimum of the problem so far; :meth:`ISAM2FullSlam.converge` iterates until it is there.
* :meth:`ISAM2FullSlam.current_pose`: the estimate of the latest pose and its iSAM2 marginal
  covariance; the poses of steps not yet updated are the predictions above and the covariance
  is propagated along their odometry factors.
* :meth:`ISAM2FullSlam.finish`: the last update, :meth:`~ISAM2FullSlam.converge`, then the
  marginal covariances of every pose and landmark as in the batch solver (Marginals, iSAM2 with
  QR, then NaN, each with a warning in the diagnostics).
"""

from __future__ import annotations

import gtsam
import numpy as np

from ..models import ObservationModel
from .batch import FullSlamEstimate, FullSlamProblem
from .conversions import from_pose2, landmark_key, pose_cov_body_to_world, pose_key
from .isam2_params import hold_linearization_point, isam2_params
from .slam_factors import CARTESIAN_GROUP_SIZE

__all__ = ["ISAM2FullSlam"]


class ISAM2FullSlam(FullSlamProblem):
    """The full problem solved incrementally by iSAM2 (see the module docstring).

    Args:
        sensor, initial_pose, initial_cov, anchor_sigma, cartesian_factor_size, cartesian_model: as for
            :class:`~submap_slam.fusion.batch.FullSlamProblem`.
        factorization: iSAM2's linear solver, ``"qr"`` or ``"cholesky"``.
        relinearize_threshold: iSAM2 relinearises a variable whose delta (m, rad) exceeds this.
        relinearize_skip: iSAM2 looks for variables to relinearise every this many updates.
        wildfire_threshold: iSAM2 back-substitutes into a clique only while the change exceeds this.

    Attributes:
        isam: the ``gtsam.ISAM2`` instance.
        updates: iSAM2 updates with new factors so far.
    """

    def __init__(self, sensor: ObservationModel, initial_pose: np.ndarray, initial_cov: np.ndarray, *,
                 factorization: str = "qr", relinearize_threshold: float = 0.1, relinearize_skip: int = 10,
                 wildfire_threshold: float = 0.001, anchor_sigma: float = 1e-6,
                 cartesian_factor_size: int = CARTESIAN_GROUP_SIZE, cartesian_model: str = "delta"):
        super().__init__(sensor, initial_pose, initial_cov, anchor_sigma, cartesian_factor_size, cartesian_model)
        self.factorization = factorization
        self.isam = gtsam.ISAM2(isam2_params(factorization, relinearize_threshold, relinearize_skip, wildfire_threshold))
        self._linearization_point = hold_linearization_point(self.isam)  # Python factors read it uncopied
        self.updates = 0
        self._new_values = gtsam.Values()  # initial guesses not yet given to iSAM2
        self._latest = gtsam.Pose2()  # iSAM2's estimate, or the prediction, of the latest pose
        self._fed_factors = 0  # factors of self.graph given to iSAM2 so far
        self._fed_steps = 0  # steps whose factors are in iSAM2
        self._queue_values(0)

    def _queue_values(self, k: int) -> None:
        """Initial guesses of pose ``k`` and of the landmarks first seen from it (in step ``k − 1``)."""
        pose = self.initial.atPose2(pose_key(0)) if k == 0 else self._latest.compose(self._deltas[k - 1])
        self._new_values.insert(pose_key(k), pose)
        self._latest = pose
        if k > 0:
            p = from_pose2(pose)
            for lid, z in self._step_new_landmarks[k - 1]:
                self._new_values.insert(landmark_key(lid), self.sensor.inverse(p, z)[0])

    def add_step(self, delta: np.ndarray, cov: np.ndarray, z: np.ndarray, landmark_ids: np.ndarray) -> None:
        """:meth:`FullSlamProblem.add_step`, and the new variables' guesses queued for iSAM2."""
        super().add_step(delta, cov, z, landmark_ids)
        self._queue_values(len(self._deltas))

    @property
    def pending_steps(self) -> int:
        """Steps added since the last :meth:`update`."""
        return len(self._deltas) - self._fed_steps

    def update(self) -> None:
        """One iSAM2 update with every factor and variable not yet given to it.

        Raises:
            RuntimeError: iSAM2 failing (e.g. IndeterminantLinearSystem with ``"cholesky"``),
                naming the factorisation and the step.
        """
        self.close_steps()
        factors = gtsam.NonlinearFactorGraph()
        for i in range(self._fed_factors, self.graph.size()):
            factors.push_back(self.graph.at(i))
        try:
            self.isam.update(factors, self._new_values)
        except RuntimeError as exc:
            reason = str(exc).strip().splitlines()[0]
            raise RuntimeError(f"iSAM2 ({self.factorization}) update at step {len(self._deltas)} failed: {reason}") from exc
        self._fed_factors, self._fed_steps = self.graph.size(), len(self._deltas)
        self._new_values = gtsam.Values()
        self._latest = self.isam.calculateEstimatePose2(pose_key(self._fed_steps))
        self.updates += 1

    def current_estimate(self) -> FullSlamEstimate:
        """iSAM2's estimate of every variable, with the initial guesses of those not yet given to
        it (covariances NaN); the solution once :meth:`finish` has run."""
        if self.solution is not None:
            return self.read(self.solution)
        estimate = self.isam.calculateEstimate() if self.updates else gtsam.Values()
        estimate.insert(self._new_values)
        return self.read(estimate)

    def converge(self, max_iterations: int, tolerance: float) -> int:
        """Iterate iSAM2 to the optimum of the factors it has: updates without new factors,
        each relinearising every variable whose delta exceeds the threshold (whatever
        ``relinearize_skip``) and back-substituting the whole tree (no wildfire threshold),
        until no variable moves by more than ``tolerance`` (m or rad) or ``max_iterations``.

        Pending steps are given to iSAM2 first. Returns the number of iterations. A failing
        iteration stops them, with a warning in :attr:`diagnostics` (:meth:`finish` then keeps
        the estimate before it).
        """
        return self._iterate(max_iterations, tolerance)[1]

    def _iterate(self, max_iterations: int, tolerance: float) -> tuple[gtsam.Values, int]:
        """:meth:`converge`, returning the last good estimate too."""
        if self._fed_steps < len(self._deltas) or self.updates == 0:
            self.update()
        params = gtsam.ISAM2UpdateParams()
        params.force_relinearize = True
        params.forceFullSolve = True
        estimate = self.isam.calculateEstimate()
        iterations = 0
        while iterations < max_iterations:
            try:
                self.isam.update(gtsam.NonlinearFactorGraph(), gtsam.Values(), params)
            except RuntimeError as exc:  # IndeterminantLinearSystem
                reason = str(exc).strip().splitlines()[0]
                self.diagnostics["warnings"].append(f"iSAM2 iteration failed ({reason}); kept the estimate before it")
                break
            iterations += 1
            before, estimate = estimate, self.isam.calculateEstimate()
            if np.max(np.abs(before.localCoordinates(estimate).vector()), initial=0.0) < tolerance:
                break
        self._latest = estimate.atPose2(pose_key(self._fed_steps))
        return estimate, iterations

    def finish(self, final_iterations: int, final_tolerance: float, covariances: bool = True) -> FullSlamEstimate:
        """The last update, :meth:`converge` (``final_iterations``, ``final_tolerance``), the
        marginal covariances (once; later calls return the same solution).

        :attr:`diagnostics` records ``error_after_last_step`` and ``final_error`` (½χ²),
        ``final_iterations``, ``incremental_updates``, ``factors``, ``poses``, ``landmarks``, ``dof``
        and ``covariance_method``.
        """
        if self.solution is not None:
            return self.read(self.solution)
        diag = self.diagnostics
        if self._fed_steps < len(self._deltas) or self.updates == 0:
            self.update()
        diag["error_after_last_step"] = float(self.graph.error(self.isam.calculateEstimate()))
        solution, diag["final_iterations"] = self._iterate(final_iterations, final_tolerance)
        diag.update(
            incremental_updates=self.updates,
            factors=int(self.graph.size()),
            poses=len(self._deltas) + 1,
            landmarks=len(self._landmark_ids),
            dof=self._degrees_of_freedom(),
            final_error=float(self.graph.error(solution)),
        )
        return self._finish(solution, covariances)

    def current_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """The latest pose ``(3,)`` and its world-frame covariance ``(3, 3)``.

        The covariance is iSAM2's marginal of the last updated pose, propagated along the
        odometry factors of the steps not yet updated (``Σ ← Ad(δ⁻¹) Σ Ad(δ⁻¹)ᵀ + Σ_δ``, body
        frame); NaN before the first update; after :meth:`finish`, the solution's marginal.
        """
        k = len(self._deltas)
        if self.solution is not None:
            return from_pose2(self.solution.atPose2(pose_key(k))), self._pose_covs[-1].copy()
        pose = from_pose2(self._latest)
        if self.updates == 0:
            return pose, np.full((3, 3), np.nan)
        cov = np.array(self.isam.marginalCovariance(pose_key(self._fed_steps)))
        for j in range(self._fed_steps, k):
            odometry = self.graph.at(self._step_factors[j])  # a step's first factor is its odometry
            A = odometry.measured().inverse().AdjointMap()
            cov = A @ cov @ A.T + odometry.noiseModel().covariance()
        return pose, pose_cov_body_to_world(pose[2], cov)
