"""``batch``: the reference solver, the maximum-likelihood solution of the whole landmark SLAM problem.

:class:`BatchEstimator` keeps every pose and every landmark as a variable of a
:class:`~submap_slam.fusion.batch.FullSlamProblem` (the factor graph: a prior on pose 0, one
odometry factor per step from ``MotionModel.relative_motion``, one factor per valid detection
with a known landmark id) and solves the full nonlinear least-squares problem once, at
:meth:`~BatchEstimator.finalize`.

It is the accuracy ceiling the other methods are measured against: same data, known
association, all information used, smoothed over the whole run.
"""

from __future__ import annotations

from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from ..fusion.batch import FullSlamEstimate, FullSlamProblem
from ..fusion.slam_factors import CARTESIAN_GROUP_SIZE
from ..models import CartesianSensor
from ..stream import Step
from .base import Estimator, EstimatorSetup, LandmarkMap
from .registry import register

__all__ = ["BatchConfig", "BatchEstimator"]


class BatchConfig(BaseModel):
    """Configuration of the batch maximum-likelihood solver.

    Attributes:
        optimizer: ``"lm"`` (Levenberg–Marquardt, default) or ``"dogleg"`` (Powell's dogleg).
            Dogleg from dead reckoning stalled on the 30 000-step procedural world (100
            iterations, 218 s, ½χ² 3.3e8 against LM's 1.22e5, ATE 224 m); both agree on the toolbox.
        initialisation: where the optimiser starts. ``"odometry"``: dead reckoning for the poses
            and each landmark from its first sighting. ``"isam2"``: an incremental iSAM2 pass over
            the factors in time order (each new pose predicted from iSAM2's estimate of the
            previous one, each new landmark from its first sighting at that pose), then the batch
            optimiser from iSAM2's estimate; if iSAM2 throws or its estimate is worse than dead
            reckoning (its Gauss–Newton steps can diverge at a large loop closure), from dead
            reckoning, with a warning. ``"auto"`` (default): from dead reckoning, and if the
            optimiser stops at ``max_iterations``, or converges to a χ² above its 0.9999 quantile
            (a local minimum: the I-SLSJF 8240-step world ends at an ATE of 62.6 m from dead
            reckoning, 0.25 m from iSAM2), again from an iSAM2 pass, keeping the lower ½χ².
            Measured (GTSAM 4.3, seed 0, LM; times on a busy 2-core machine): neither start is
            right everywhere —
            toolbox (3962 steps): both reach ½χ² 2866.82 (to 1e-11); odometry 5 iterations,
            0.15–0.4 s; iSAM2 1.2–3 s, then 2 iterations.
            Procedural, 1013 landmarks, 178 495 steps, 934 550 factors: from odometry ½χ² 7.6e10 →
            7.53e5 in 29 iterations (184 s), ATE 0.025 m (odometry alone: 51 m).
            Procedural, 2987 landmarks, 30 000 steps, one 3 km loop: from odometry 6.6e8 → 1.22e5
            in 30 iterations (64 s), ATE 0.45 m (odometry: 14 m); the iSAM2 pass diverged at the
            loop closure (½χ² 2e32 after 625 s).
            Victoria Park (6969 poses, 151 landmarks, Cartesian): from odometry LM stalls —
            100 iterations (94 s), ½χ² 6.7e7 → 3.2e5; from iSAM2 (8.6 s) 3 iterations to 3038.76.
            ``"auto"`` takes the cheap start when it works and pays for iSAM2 when it does not.
        max_iterations: outer iterations of the batch optimiser.
        relative_error_tol: stop when an iteration lowers ½χ² by less than this fraction. Keep it
            tight: with GTSAM's default (1e-5) LM stopped after 17 iterations on the 30 000-step
            procedural world, ½χ² only 4.5e-6 above the optimum's but ATE 0.72 m instead of 0.45 m.
        absolute_error_tol: stop when an iteration lowers ½χ² by less than this.
        anchor_sigma: m and rad, added in quadrature to the prior's standard deviations: with a
            zero ``initial_cov`` this is the (tiny) prior that anchors the world frame.
        isam2_factorization: linear solver of the iSAM2 pass. ``"qr"`` (default) copes with the
            near-singular step covariances of (v, ω) odometry; ``"cholesky"`` is faster but threw
            IndeterminantLinearSystem after ≈1460 steps of the procedural world even with the
            1e-7 regularisation of :func:`~submap_slam.fusion.conversions.gaussian` (1e-6 passed).
        isam2_relinearize_threshold: iSAM2 relinearises a variable whose delta exceeds this.
        isam2_relinearize_skip: iSAM2 checks for relinearisation every this many updates.
        isam2_update_every: steps whose new factors and values go into one iSAM2 update (every
            factor and every key is still given to iSAM2 exactly once, in time order). An update
            re-eliminates the top of the Bayes tree whatever its size, so one update per step is
            the slowest choice: 14 000 procedural steps took 132 s one step at a time, 17 s ten
            steps at a time, with QR.
        cartesian_model: with a :class:`~submap_slam.models.CartesianSensor`, how a detection
            enters the graph (:mod:`~submap_slam.fusion.slam_factors`): ``"delta"`` (default)
            one compiled ``gtsam_unstable.DeltaFactor`` per detection; ``"python"`` grouped
            Python ``CustomFactor``s of ``cartesian_factor_size`` detections, the same error.
            On the Victoria Park iSAM file both reach ½χ² 3038.75642 (equal to 1e-12 relative;
            poses within 5e-6 m) and ``"delta"`` took 3.6× less CPU time (36 s against 129 s,
            ``docs/speed.md``); ``"bearing_range"`` built-in factors with the noise propagated
            to first order (a different objective).
        cartesian_factor_size: with ``cartesian_model="python"``, detections (whole scans,
            consecutive) per Python ``CustomFactor``. Each call of a Python factor has a fixed
            cost (a Python call and numpy work, about 7 µs of GTSAM overhead with GTSAM 4.3,
            which does not copy the ``Values``: the same with 100 or 20 000 variables), so few
            large factors are cheaper than one per detection; a group densely couples its poses
            and landmarks in the elimination, which stays cheap for groups of tens of detections.
        covariances: compute the marginal covariance of every pose and landmark with
            ``gtsam.Marginals`` after the solve (28 s for the 178 495 poses and 1013 landmarks of
            the large procedural world, about 15 % of the solve); ``False`` leaves them NaN.
    """

    model_config = ConfigDict(extra="forbid")

    optimizer: Literal["lm", "dogleg"] = "lm"
    initialisation: Literal["auto", "odometry", "isam2"] = "auto"
    max_iterations: int = Field(100, ge=1)
    relative_error_tol: float = Field(1e-10, ge=0)
    absolute_error_tol: float = Field(1e-9, ge=0)
    anchor_sigma: float = Field(1e-6, gt=0)
    isam2_factorization: Literal["cholesky", "qr"] = "qr"
    isam2_relinearize_threshold: float = Field(0.1, gt=0)
    isam2_relinearize_skip: int = Field(10, ge=1)
    isam2_update_every: int = Field(10, ge=1)
    cartesian_model: Literal["delta", "python", "bearing_range"] = "delta"
    cartesian_factor_size: int = Field(CARTESIAN_GROUP_SIZE, ge=1)
    covariances: bool = True


@register
class BatchEstimator(Estimator):
    """Full smoothing and mapping: nonlinear least squares over all poses and landmarks.

    ``process`` only adds the step to the :class:`~submap_slam.fusion.batch.FullSlamProblem`
    (factors and dead-reckoning initial values, no optimisation); ``finalize`` optimises (see
    :class:`BatchConfig`) and computes the marginal covariances. Association is by the dataset's
    landmark ids (``sees_landmark_ids`` is True): detections with ``UNKNOWN_ID`` (any negative
    id) are dropped and counted (``unknown_id_dropped``), non-finite or non-positive-range ones
    rejected and counted (``invalid_observations``).

    With a :class:`~submap_slam.models.CartesianSensor` a detection's ``[range, bearing]`` fields
    carry its ``[x, y]`` in the robot frame; only non-finite detections are rejected then.

    Before ``finalize`` the estimate is dead reckoning: :meth:`current_pose` gives the
    dead-reckoned pose with its covariance propagated along the odometry (``G P Gᵀ + V Q Vᵀ``,
    as the ``odometry`` method does), :meth:`trajectory` and :meth:`landmark_map` the initial
    values with NaN covariances. After it, the solution and its marginal covariances.

    Attributes:
        problem: the :class:`~submap_slam.fusion.batch.FullSlamProblem` (its GTSAM graph, initial
            values and, after ``finalize``, solution).
    """

    name = "batch"
    Config = BatchConfig

    def __init__(self, setup: EstimatorSetup, config: BatchConfig | dict | None = None):
        super().__init__(setup, config)
        self._cartesian = isinstance(setup.sensor, CartesianSensor)
        self.problem = self._new_problem()
        self.unknown_id_dropped = 0
        self.observations_used = 0
        self._estimate: FullSlamEstimate | None = None  # the solution, after finalize
        self._cov = np.array(setup.initial_cov, dtype=float)  # dead-reckoning covariance of the latest pose

    def _new_problem(self) -> FullSlamProblem:
        setup, cfg = self.setup, self.config
        return FullSlamProblem(setup.sensor, setup.initial_pose, setup.initial_cov, cfg.anchor_sigma, cfg.cartesian_factor_size,
                               cfg.cartesian_model)

    @property
    def sees_landmark_ids(self) -> bool:
        return True

    # ------------------------------------------------------------------ streaming

    def _usable(self, step: Step) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Indices, measurements ``(k, 2)`` and ids of the valid detections with a known id."""
        if self._cartesian:
            obs = step.observations
            ok = np.isfinite(obs.range) & np.isfinite(obs.bearing)
            self.invalid_observations += int(len(ok) - np.count_nonzero(ok))
            idx = np.flatnonzero(ok)
            z, ids = np.column_stack([obs.range[idx], obs.bearing[idx]]), obs.landmark_id[idx]
        else:
            idx, z, ids = self._valid(step)
        known = ids >= 0  # UNKNOWN_ID (-1), or any other negative id, carries no association
        self.unknown_id_dropped += int(len(ids) - np.count_nonzero(known))
        return idx[known], z[known], ids[known].astype(np.int64)

    def _add_step(self, step: Step) -> tuple[np.ndarray, np.ndarray]:
        """Add the step to the problem; the labels of its detections ``(k,)`` and its control
        covariance ``Q``.

        Raises:
            RuntimeError: after :meth:`finalize`.
            ValueError: a non-finite control, ``dt`` or step covariance (it would poison the graph).
        """
        if self._estimate is not None:
            raise RuntimeError(f"{type(self).__name__}.process() called after finalize()")
        motion = self.setup.motion
        k = self.problem.num_steps
        u = np.asarray(step.control, dtype=float)
        Q = np.asarray(step.control_cov if step.control_cov is not None else motion.noise_cov(u, step.dt), dtype=float)
        delta, cov = motion.relative_motion(u, step.dt, Q)
        if not (np.all(np.isfinite(delta)) and np.all(np.isfinite(cov))):
            raise ValueError(f"step {k}: non-finite control {u}, dt {step.dt} or control covariance")
        labels = np.full(len(step.observations), -1, dtype=np.int64)
        if len(labels):
            idx, z, ids = self._usable(step)
            labels[idx] = ids
            self.observations_used += len(ids)
        else:
            z, ids = np.zeros((0, 2)), np.zeros(0, dtype=np.int64)
        self.problem.add_step(delta, cov, z, ids)
        return labels, Q

    def process(self, step: Step) -> np.ndarray:
        """Add the step's odometry factor and its detections' factors; no optimisation."""
        pose = self.problem.dead_reckoned_pose()
        labels, Q = self._add_step(step)
        G, V = self.setup.motion.jacobians(pose, np.asarray(step.control, dtype=float), step.dt)
        self._cov = G @ self._cov @ G.T + V @ Q @ V.T
        return labels

    def finalize(self) -> None:
        """Optimise the whole graph and compute the marginals (once; later calls do nothing)."""
        if self._estimate is not None:
            return
        cfg = self.config
        self._estimate = self.problem.solve(
            optimizer=cfg.optimizer,
            initialisation=cfg.initialisation,
            max_iterations=cfg.max_iterations,
            relative_error_tol=cfg.relative_error_tol,
            absolute_error_tol=cfg.absolute_error_tol,
            isam2_factorization=cfg.isam2_factorization,
            isam2_relinearize_threshold=cfg.isam2_relinearize_threshold,
            isam2_relinearize_skip=cfg.isam2_relinearize_skip,
            isam2_update_every=cfg.isam2_update_every,
            covariances=cfg.covariances,
        )

    # ------------------------------------------------------------------ reading

    def current_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """The latest pose ``(3,)`` and its world-frame covariance ``(3, 3)``: dead reckoning
        and its propagated covariance before :meth:`finalize`, the solution and its marginal after."""
        if self._estimate is not None:
            return self._estimate.poses[-1].copy(), self._estimate.pose_covs[-1].copy()
        return self.problem.dead_reckoned_pose(), self._cov.copy()

    def trajectory(self) -> tuple[np.ndarray, np.ndarray]:
        """All poses ``(K + 1, 3)`` and covariances ``(K + 1, 3, 3)``: the solution and its
        marginals after :meth:`finalize`; before it, dead reckoning with NaN covariances."""
        if self._estimate is not None:
            return self._estimate.poses.copy(), self._estimate.pose_covs.copy()
        poses = self.problem.dead_reckoning()
        return poses, np.full((len(poses), 3, 3), np.nan)

    def landmark_map(self) -> LandmarkMap:
        """The solution's landmarks and marginals after :meth:`finalize`; before it, each landmark
        from its first sighting, covariances NaN."""
        estimate = self._estimate if self._estimate is not None else self.problem.read(self.problem.initial)
        return LandmarkMap(estimate.landmark_ids.copy(), estimate.landmark_xy.copy(), estimate.landmark_covs.copy())

    def diagnostics(self) -> dict[str, Any]:
        d = super().diagnostics()
        d["unknown_id_dropped"] = self.unknown_id_dropped
        d["observations_used"] = self.observations_used
        d.update({k: (list(v) if isinstance(v, list) else v) for k, v in self.problem.diagnostics.items()})
        return d
