"""``isam2``: GTSAM iSAM2 on the full landmark SLAM problem, step by step — the tool a user would
otherwise pick.

:class:`ISAM2Estimator` keeps every pose and every landmark as a variable, like the batch
reference solver (:class:`~submap_slam.estimators.batch.BatchEstimator`), and builds exactly the
same factors with the same noise models and the same handling of landmark ids (its problem is an
:class:`~submap_slam.fusion.isam2.ISAM2FullSlam`, a
:class:`~submap_slam.fusion.batch.FullSlamProblem`), so the two minimise one objective. The
difference is when the solving happens: every ``update_every`` steps the factors and variables
not yet given to iSAM2 go into one ``ISAM2.update``, and the estimate is available after every
update.

* After an update the estimate is iSAM2's, close to, not at, the optimum of the problem so far
  (toolbox, seed 0, GTSAM's defaults: poses within 5 mm of the batch optimum of the same
  steps). :meth:`ISAM2Estimator.converge` iterates until it is there.
* :meth:`ISAM2Estimator.current_pose` reads the estimate of the latest pose and its iSAM2
  marginal covariance; between updates (``update_every > 1``) the pending poses are predicted
  from the last estimate and the covariance is propagated along the pending odometry factors.
* :meth:`ISAM2Estimator.finalize` runs the last update, then :meth:`~ISAM2Estimator.converge`
  (``final_iterations``), then the covariances of every pose and landmark as the batch solver
  computes them (Marginals, iSAM2 with QR, then NaN, each with a warning in the diagnostics).

Cartesian detections (Victoria Park's iSAM file) are compiled ``gtsam_unstable.DeltaFactor``
factors by default (``cartesian_model="delta"``: the batch solver's error, without a Python call
per linearisation); on that file the run is then 1.3–1.5× a hand-driven GTSAM iSAM2 with
first-order ``BearingRangeFactor2D`` and at the batch optimum, where that approximation is up to
0.46 m off (``benchmarks/isam2_reference.py``, ``docs/speed.md``).

Association is by the dataset's landmark ids (``sees_landmark_ids`` is True); detections
without an id are dropped and counted (``unknown_id_dropped``). Nearest-neighbour association
against the iSAM2 estimate is not implemented.
"""

from __future__ import annotations

from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from ..fusion.isam2 import ISAM2FullSlam
from ..fusion.slam_factors import CARTESIAN_GROUP_SIZE
from ..stream import Step
from .base import LandmarkMap
from .batch import BatchEstimator
from .registry import register

__all__ = ["ISAM2Config", "ISAM2Estimator"]


class ISAM2Config(BaseModel):
    """Configuration of the incremental (iSAM2) solver of the full problem.

    Attributes:
        update_every: steps whose new factors and variables go into one iSAM2 update. ``1``
            (default) updates at every step, as a user of iSAM2 would; larger values are
            cheaper (an update re-eliminates the top of the Bayes tree whatever its size) and
            leave the poses of an unfinished chunk predicted by odometry.
        factorization: iSAM2's linear solver. ``"qr"`` (default) copes with the near-singular
            step covariances of (v, ω) odometry, on which ``"cholesky"`` (GTSAM's default) can
            throw IndeterminantLinearSystem (see :class:`~submap_slam.estimators.batch.BatchConfig`);
            on the toolbox both take about 0.2 ms per median step.
        relinearize_threshold: iSAM2 relinearises a variable whose delta (tangent space, m and
            rad) exceeds this; GTSAM's default 0.1.
        relinearize_skip: iSAM2 looks for variables to relinearise every this many updates;
            GTSAM's default 10.
        wildfire_threshold: iSAM2 back-substitutes into a clique only while the change exceeds
            this; GTSAM's default 0.001; ``0`` solves the whole tree every update. Measured on
            the toolbox (seed 0, first 1000 steps; busy 2-core machine): with 0.001 the estimate
            after step 1000 is 4.5 mm from the optimum of those steps (mean step 0.6–0.8 ms),
            with 0 0.4 mm (1.2 ms); with ``relinearize_threshold=0.001`` and
            ``relinearize_skip=1`` on top 0.025 mm (2.2 ms).
        final_iterations: the most iterations of :meth:`ISAM2Estimator.converge` at
            :meth:`ISAM2Estimator.finalize`; ``0``: the final estimate is the one after the last
            step. Measured on the toolbox (seed 0, defaults): after the last step ½χ² 2940.6 and
            poses up to 3 mm from the optimum (½χ² 2866.82); after one iteration 3e-6 m.
        final_tolerance: m and rad: the iterations stop once no variable moves by more.
        anchor_sigma: m and rad, added in quadrature to the prior's standard deviations (as in
            the batch solver: with a zero ``initial_cov`` it anchors the world frame).
        cartesian_model: with a :class:`~submap_slam.models.CartesianSensor`, how a detection
            becomes a factor. ``"delta"`` (default): one compiled ``gtsam_unstable.DeltaFactor``
            each, the exact error ``R(θ)ᵀ (l − p) − z`` of the batch solver. ``"bearing_range"``:
            one built-in ``BearingRangeFactor2D`` each with the Cartesian noise propagated to
            first order (:func:`~submap_slam.fusion.slam_factors.cartesian_bearing_range_factors`;
            an approximation: on Victoria Park its optimum is up to 0.46 m, RMS 0.10 m, from the
            exact one, and it is no faster). ``"python"``: the batch solver's grouped Python
            factors (``cartesian_factor_size``): every relinearisation calls Python, 231 s on
            Victoria Park against about 35 s for either compiled model.
        cartesian_factor_size: with ``cartesian_model="python"``, at most this many detections
            per Python factor (as in the batch solver); a group is also closed at every update.
        covariances: compute every marginal covariance at :meth:`ISAM2Estimator.finalize`
            (``gtsam.Marginals`` at the final estimate: 0.7 s of the run on Victoria Park, 7120
            variables); ``False`` leaves them NaN. During the run no marginal is computed unless
            :meth:`ISAM2Estimator.current_pose` is called.
    """

    model_config = ConfigDict(extra="forbid")

    update_every: int = Field(1, ge=1)
    factorization: Literal["qr", "cholesky"] = "qr"
    relinearize_threshold: float = Field(0.1, gt=0)
    relinearize_skip: int = Field(10, ge=1)
    wildfire_threshold: float = Field(0.001, ge=0)
    final_iterations: int = Field(10, ge=0)
    final_tolerance: float = Field(1e-6, gt=0)
    anchor_sigma: float = Field(1e-6, gt=0)
    cartesian_model: Literal["delta", "bearing_range", "python"] = "delta"
    cartesian_factor_size: int = Field(CARTESIAN_GROUP_SIZE, ge=1)
    covariances: bool = True


@register
class ISAM2Estimator(BatchEstimator):
    """Incremental smoothing and mapping (iSAM2) over all poses and landmarks, updated as the
    steps arrive (see the module docstring); the factors and the detection handling are those
    of the batch solver.

    Attributes:
        problem: the :class:`~submap_slam.fusion.isam2.ISAM2FullSlam` (its ``isam`` is the
            ``gtsam.ISAM2`` instance).
    """

    name = "isam2"
    Config = ISAM2Config

    def _new_problem(self) -> ISAM2FullSlam:
        setup, cfg = self.setup, self.config
        return ISAM2FullSlam(
            setup.sensor, setup.initial_pose, setup.initial_cov,
            factorization=cfg.factorization, relinearize_threshold=cfg.relinearize_threshold,
            relinearize_skip=cfg.relinearize_skip, wildfire_threshold=cfg.wildfire_threshold,
            anchor_sigma=cfg.anchor_sigma, cartesian_factor_size=cfg.cartesian_factor_size,
            cartesian_model=cfg.cartesian_model,
        )

    @property
    def updates(self) -> int:
        """iSAM2 updates with new factors so far."""
        return self.problem.updates

    def process(self, step: Step) -> np.ndarray:
        """Add the step's factors (those of the batch solver) and, every ``update_every``
        steps, update iSAM2 with the factors and variables not yet given to it.

        Returns:
            ``(k,)`` the landmark id of each detection, ``-1`` where it was not used.

        Raises:
            RuntimeError: after :meth:`finalize`; iSAM2 failing (e.g. IndeterminantLinearSystem
                with ``factorization="cholesky"``), with the step.
            ValueError: a non-finite control, ``dt`` or step covariance.
        """
        labels, _ = self._add_step(step)
        if self.problem.pending_steps >= self.config.update_every:
            self.problem.update()
        return labels

    def converge(self, max_iterations: int, tolerance: float) -> int:
        """Iterate iSAM2 to the optimum of the steps so far; the number of iterations (see
        :meth:`~submap_slam.fusion.isam2.ISAM2FullSlam.converge`)."""
        return self.problem.converge(max_iterations, tolerance)

    def finalize(self) -> None:
        """Last update, :meth:`converge`, marginal covariances (once; later calls do nothing)."""
        if self._estimate is not None:
            return
        cfg = self.config
        self._estimate = self.problem.finish(cfg.final_iterations, cfg.final_tolerance, cfg.covariances)

    # ------------------------------------------------------------------ reading

    def current_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """The latest pose ``(3,)`` and its world-frame covariance ``(3, 3)``: iSAM2's estimate
        and marginal, propagated along the odometry of pending steps; NaN before the first
        update; after :meth:`finalize`, the solution's marginal."""
        return self.problem.current_pose()

    def trajectory(self) -> tuple[np.ndarray, np.ndarray]:
        """All poses ``(K + 1, 3)`` of the current estimate (the final one after
        :meth:`finalize`) and their covariances ``(K + 1, 3, 3)`` (NaN before ``finalize``)."""
        if self._estimate is not None:
            return super().trajectory()
        estimate = self.problem.current_estimate()
        return estimate.poses, estimate.pose_covs

    def landmark_map(self) -> LandmarkMap:
        """The landmarks of the current estimate (covariances NaN before :meth:`finalize`)."""
        if self._estimate is not None:
            return super().landmark_map()
        estimate = self.problem.current_estimate()
        return LandmarkMap(estimate.landmark_ids, estimate.landmark_xy, estimate.landmark_covs)

    def diagnostics(self) -> dict[str, Any]:
        d = super().diagnostics()
        d["incremental_updates"] = self.updates
        return d
