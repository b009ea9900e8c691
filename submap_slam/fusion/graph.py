"""A factor graph that grows in batches and is solved incrementally (iSAM2) or in batch (LM)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Literal

import gtsam
import networkx as nx
import numpy as np

from .covariance import factor_joint_covariances, key_dim
from .isam2_params import hold_linearization_point, isam2_params

__all__ = ["IncrementalGraph"]

MAX_JOINT_KEYS = 1500
"""Variables of the largest set whose joint marginal :meth:`IncrementalGraph.pair_covariances`
asks GTSAM for at once (a dense matrix of their dimension squared: 3000² doubles, 72 MB)."""


class IncrementalGraph:
    """All factors and the current estimate; new factors and values are queued until :meth:`update`.

    ``solver="isam2"`` feeds iSAM2 only the new factors and values (each key inserted once);
    ``solver="lm"`` re-solves the whole graph with Levenberg–Marquardt from the current estimate;
    ``solver="gauss_newton"`` takes one Gauss–Newton step of it (:meth:`release_incremental`).
    iSAM2 relinearises a variable whose update exceeds ``relinearize_threshold``, checking every
    ``relinearize_skip`` updates: 0.1 / 10 halved the fusion time of a 1000-landmark run against
    0.01 / 1; the final batch solve restores full accuracy (``docs/speed.md``).
    After an iSAM2 update the estimate is read only when asked (:attr:`estimate`, or one
    variable by :meth:`pose` / :meth:`point`). iSAM2's linearisation point is held from Python
    for the instance's life (:func:`~.isam2_params.hold_linearization_point`), so that the
    submap factors it relinearises read it without a copy.
    :meth:`optimize_batch` runs LM on everything, whatever the solver.
    """

    def __init__(self, solver: Literal["isam2", "lm", "gauss_newton"] = "isam2", relinearize_threshold: float = 0.1,
                 relinearize_skip: int = 10):
        self.solver = solver
        self.graph = gtsam.NonlinearFactorGraph()
        self._estimate: gtsam.Values | None = gtsam.Values()  # None: iSAM2's, not yet read (see estimate)
        self._keys: set[int] = set()
        self._new_graph = gtsam.NonlinearFactorGraph()
        self._new_values = gtsam.Values()
        self.warnings: list[str] = []
        self._relinearize = (relinearize_threshold, relinearize_skip)
        self._rebuild = False  # feed iSAM2 the whole graph at the next update (see reset_estimate)
        self._read: dict[int, object] = {}  # variables read from iSAM2 since its last update (pose / point)
        if solver == "isam2":
            self.isam = self._new_isam2("cholesky")

    @property
    def estimate(self) -> gtsam.Values:
        """The current estimate of every variable: the last solve's, and the initial guesses of
        the variables added since. After an iSAM2 update it is read from iSAM2 only when asked
        (O(variables)); :meth:`pose` and :meth:`point` read one variable without it."""
        if self._estimate is None:
            estimate = self.isam.calculateEstimate()
            estimate.insert(self._new_values)
            self._estimate = estimate
        return self._estimate

    def pose(self, key: int) -> gtsam.Pose2:
        """The current estimate of pose variable ``key`` (as in :attr:`estimate`, without reading all of it)."""
        if self._estimate is not None:
            return self._estimate.atPose2(key)
        if self._new_values.exists(key):
            return self._new_values.atPose2(key)
        if key not in self._read:  # a back-substitution through the Bayes tree: once per key and update
            self._read[key] = self.isam.calculateEstimatePose2(key)
        return self._read[key]

    def point(self, key: int) -> np.ndarray:
        """``(2,)`` the current estimate of point variable ``key`` (see :meth:`pose`)."""
        if self._estimate is not None:
            return np.asarray(self._estimate.atPoint2(key))
        if self._new_values.exists(key):
            return np.asarray(self._new_values.atPoint2(key))
        if key not in self._read:
            self._read[key] = np.asarray(self.isam.calculateEstimatePoint2(key))
        return self._read[key].copy()

    def _new_isam2(self, factorization: str) -> gtsam.ISAM2:
        isam = gtsam.ISAM2(isam2_params(factorization, *self._relinearize))
        self._linearization_point = hold_linearization_point(isam)
        return isam

    def _rebuild_with_qr(self, error: RuntimeError) -> None:
        """After a failed Cholesky update: a new iSAM2 with QR over the whole graph, from iSAM2's
        last estimate (which a failed update leaves in place) and the new variables' guesses."""
        reason = str(error).strip().splitlines()[0]
        self.warnings.append(f"iSAM2 (Cholesky) failed: {reason}; rebuilt with QR from the current estimate")
        if self._estimate is None:
            estimate = self.isam.calculateEstimate()
            for key in self._new_values.keys():
                if not estimate.exists(key):
                    estimate.insert(key, self._new_values.atPose2(key) if key_dim(key) == 3 else self._new_values.atPoint2(key))
            self._estimate = estimate
        self.isam = self._new_isam2("qr")
        self.isam.update(self.graph, self._estimate)

    def add(self, factor: gtsam.NonlinearFactor) -> None:
        self.graph.add(factor)
        self._new_graph.add(factor)

    def insert(self, key: int, value) -> None:
        """Add a new variable with its initial guess (visible in :attr:`estimate` at once)."""
        self._new_values.insert(key, value)
        self._keys.add(key)
        if self._estimate is not None:
            self._estimate.insert(key, value)

    def exists(self, key: int) -> bool:
        return key in self._keys

    def update(self) -> None:
        """Solve with the queued factors and values."""
        if self.solver == "isam2":
            try:
                if self._rebuild:
                    self.isam = self._new_isam2("cholesky")
                    self.isam.update(self.graph, self.estimate)
                else:
                    self.isam.update(self._new_graph, self._new_values)
            except RuntimeError as e:  # IndeterminantLinearSystem: Cholesky on a near-singular system
                self._rebuild_with_qr(e)
            self._rebuild = False
            self._estimate = None  # read from iSAM2 when asked
            self._read = {}
        elif self.solver == "gauss_newton":
            self._estimate = self._gauss_newton_step()
        else:
            self._estimate, _ = levenberg_marquardt(self.graph, self.estimate, _LM.getMaxIterations(),
                                                    _LM.getRelativeErrorTol())
        self._new_graph = gtsam.NonlinearFactorGraph()
        self._new_values = gtsam.Values()

    def release_incremental(self) -> None:
        """Read iSAM2's estimate and free iSAM2: from then on each :meth:`update` is one
        Gauss–Newton step of the whole graph from the current estimate, nothing kept between
        updates (``solver`` becomes ``"gauss_newton"``; nothing happens unless it was ``"isam2"``).
        iSAM2 keeps, for every clique of its Bayes tree, the marginal on its separator: with dense
        submap factors over a map revisited everywhere that was 690 of the 1040 MB of the
        35,000-step world, which a step's elimination holds only while it runs."""
        if self.solver != "isam2":
            return
        self._estimate = self.estimate
        self.isam = self._linearization_point = None
        self.solver = "gauss_newton"

    def _gauss_newton_step(self) -> gtsam.Values:
        """The current estimate moved by one Gauss–Newton step of the whole graph (multifrontal
        Cholesky, COLAMD ordering); unmoved, with a warning recorded, when the system is indeterminant."""
        linear = self.graph.linearize(self.estimate)
        try:
            return self.estimate.retract(linear.optimize(gtsam.Ordering.ColamdGaussianFactorGraph(linear)))
        except RuntimeError as e:  # IndeterminantLinearSystemException
            self.warnings.append(f"Gauss-Newton step failed: {str(e).strip().splitlines()[0]}; estimate kept")
            return self.estimate

    def reset_estimate(self, values: dict) -> None:
        """Move existing variables to new guesses ``{key: Pose2 or (2,) point}``. The next
        :meth:`update` solves from there: it is queued, not solved now, because what justifies
        the move (a loop closure) is usually not in the graph yet, and a solve without it would
        move the variables straight back. iSAM2, which cannot take a new linearisation point,
        is rebuilt at that update."""
        estimate = self.estimate
        for key, value in values.items():
            estimate.update(key, value)
            if self._new_values.exists(key):
                self._new_values.update(key, value)
        self._rebuild = self.solver == "isam2"

    def optimize_batch(self, max_iterations: int = 100) -> dict[str, float]:
        """Levenberg–Marquardt over the whole graph from the current estimate: GTSAM's algorithm,
        its loop run from Python (:func:`levenberg_marquardt`), so that the submap factors are
        never called with a copy of the values."""
        self.update()
        initial_error = self.graph.error(self.estimate)
        # from the incremental solution, a polish: 1e-10 cost 3 more iterations at 10k landmarks
        self._estimate, iterations = levenberg_marquardt(self.graph, self.estimate, max_iterations, 1e-6)
        return {"initial_error": initial_error, "final_error": self.graph.error(self.estimate),
                "iterations": iterations}

    def chi_square(self) -> tuple[float, int]:
        """χ² of the whole graph at the current estimate (twice GTSAM's error; a robust
        factor's loss counts as it is) and its degrees of freedom: residual dimensions minus
        variable dimensions (the prior on the first base counts as 3 residuals)."""
        residuals = sum(self.graph.at(i).dim() for i in range(self.graph.size()))
        return 2.0 * float(self.graph.error(self.estimate)), int(residuals - self.estimate.dim())

    def pair_covariances(self, key_pairs: Sequence[tuple[int, int]]) -> np.ndarray | None:
        """Joint marginal covariance ``(k, d_a + d_b, d_a + d_b)`` of each pair of variables
        ``(a, b)`` at the current estimate, of any two variables (not only of one factor's);
        ``None``, with a warning recorded, when the graph is too ill-conditioned to factorise.

        The pairs are grouped into the connected sets of variables they form, and the sets packed
        together (smallest first) up to :data:`MAX_JOINT_KEYS` variables; each pack is one GTSAM
        ``jointMarginalCovariance`` (one elimination with those variables last, then a dense
        inverse: a call costs about as much for 2 variables as for 20), and a connected set larger
        than the limit is asked pair by pair (I-SLSJF 8240, 634 landmarks, 12,498 pairs: 23 s pair
        by pair, 1.4 s as one set; a 17,500-step world without ids, 11 pairs in 5 sets: 7.7 s a
        set at a time, 1.8 s packed)."""
        if not key_pairs:
            return np.zeros((0, 0, 0))
        links = nx.Graph()
        links.add_edges_from(key_pairs)
        groups: list[tuple[list[int], list[int]]] = []  # (keys, pairs): whole components, packed up to MAX_JOINT_KEYS
        group_of: dict[int, int] = {}
        for component in sorted((sorted(c) for c in nx.connected_components(links)), key=len):
            if not groups or len(groups[-1][0]) + len(component) > MAX_JOINT_KEYS:
                groups.append(([], []))
            groups[-1][0].extend(component)
            group_of.update((key, len(groups) - 1) for key in component)
        for n, (a, _) in enumerate(key_pairs):
            groups[group_of[a]][1].append(n)
        blocks: list[np.ndarray | None] = [None] * len(key_pairs)
        try:
            marginals = gtsam.Marginals(self.graph, self.estimate)
            for keys, pairs in groups:
                if len(keys) <= MAX_JOINT_KEYS:
                    joint = marginals.jointMarginalCovariance(gtsam.KeyVector(keys))
                    for n in pairs:
                        a, b = key_pairs[n]
                        blocks[n] = np.block([[joint.at(a, a), joint.at(a, b)], [joint.at(b, a), joint.at(b, b)]])
                else:
                    for n in pairs:
                        blocks[n] = marginals.jointMarginalCovariance(gtsam.KeyVector(list(key_pairs[n]))).fullMatrix()
        except RuntimeError as e:
            self.warnings.append(f"pair covariances unavailable, the graph is ill-conditioned: {str(e).strip().splitlines()[0]}")
            return None
        return np.array(blocks)

    def joint_covariances(self, key_sets: Sequence[Sequence[int]]) -> list[np.ndarray] | None:
        """Joint marginal covariance of each key set (each the keys of one factor) at the current
        estimate, from one pass over a Bayes tree (:mod:`~submap_slam.fusion.covariance`);
        ``None``, with a warning recorded, when the graph is too ill-conditioned to factorise
        (the caller falls back to local covariances)."""
        try:
            return factor_joint_covariances(self.graph, self.estimate, key_sets)
        except RuntimeError as e:
            reason = str(e).strip().splitlines()[0]
            self.warnings.append(f"global covariances unavailable, the graph is ill-conditioned: {reason}")
            return None


_LM = gtsam.LevenbergMarquardtParams()  # GTSAM's defaults, read by levenberg_marquardt
MIN_MODEL_FIDELITY = 1e-3
"""GTSAM's ``minModelFidelity`` (not exposed to Python): a step is taken when the error's
decrease is more than this share of the linearised decrease."""


def levenberg_marquardt(graph: gtsam.NonlinearFactorGraph, values: gtsam.Values, max_iterations: int,
                        relative_error_tol: float) -> tuple[gtsam.Values, int]:
    """GTSAM's ``LevenbergMarquardtOptimizer`` at its default parameters (λ from 1e-5, multiplied
    or divided by 10, at most 1e5; absolute error tolerance 1e-5; a damping prior ``√λ I`` on every
    variable; COLAMD ordering, multifrontal Cholesky), with the loop in Python. Returns the
    solution and the iterations (steps taken).

    GTSAM's own loop evaluates the error of each trial step in C++, on values no Python handle
    refers to, and pybind11 calls every Python factor with a *copy* of them
    (:func:`~.isam2_params.hold_linearization_point`): on the 35,000-step world two thirds of an
    iteration. Here every ``Values`` is a Python object. The same iterates bit for bit (DLR: 6
    iterations, Victoria Park, procedural worlds; ``tests/test_speed_global.py``); 35,000-step
    world 10.2 → 3.4 s CPU, 3 iterations both (``docs/speed.md``).
    """
    ordering = gtsam.Ordering.ColamdNonlinearFactorGraph(graph)
    dims = sorted(values.dims().items())
    error, lam, iterations = graph.error(values), _LM.getlambdaInitial(), 0
    if error <= 0 or max_iterations <= 0:
        return values, 0
    while True:
        before = error
        values, error, lam, stepped = _lm_iteration(graph, values, error, lam, ordering, dims, relative_error_tol)
        iterations += stepped
        decrease = before - error
        converged = error <= 0 or decrease / before <= relative_error_tol or decrease <= _LM.getAbsoluteErrorTol()
        if iterations >= max_iterations or converged or not math.isfinite(before):
            return values, iterations


def _lm_iteration(graph, values, error, lam, ordering, dims, relative_error_tol):
    """One outer iteration: linearise at ``values``, solve the damped system for λ, 10 λ, … until a
    step is taken (``(trial, its error, λ / 10, True)``) or the search stops (``(values, error, λ, False)``):
    the error's change under ``relative_error_tol`` of it, or λ past its upper bound."""
    linear = graph.linearize(values)
    while True:
        step, stop = _damped_step(linear, lam, ordering, dims), False
        if step is not None:
            old_linear, new_linear = linear.error(gtsam.VectorValues.Zero(step)), linear.error(step)
            linear_change = old_linear - new_linear
            if linear_change >= 0:
                trial = values.retract(step)
                trial_error = graph.error(trial)
                change = error - trial_error
                if linear_change > np.finfo(float).eps * old_linear and change / linear_change > MIN_MODEL_FIDELITY:
                    return trial, trial_error, max(_LM.getlambdaLowerBound(), lam / _LM.getlambdaFactor()), True
                stop = abs(change) < relative_error_tol * error
        if stop:
            return values, error, lam, False
        lam *= _LM.getlambdaFactor()
        if lam >= _LM.getlambdaUpperBound():
            return values, error, lam, False


def _damped_step(linear: gtsam.GaussianFactorGraph, lam: float, ordering: gtsam.Ordering,
                 dims: list[tuple[int, int]]) -> gtsam.VectorValues | None:
    """The step of ``linear`` with a prior ``√λ I`` on every variable (``dims``: ``(key, dimension)``
    in key order); ``None`` when the system is indeterminant."""
    damped = gtsam.GaussianFactorGraph()
    damped.push_back(linear)
    sigma = 1.0 / math.sqrt(lam)
    priors = {d: (np.eye(d), np.zeros(d), gtsam.noiseModel.Isotropic.Sigma(d, sigma)) for d in {d for _, d in dims}}
    for key, d in dims:
        damped.add(gtsam.JacobianFactor(key, *priors[d]))
    try:
        return damped.optimize(ordering)
    except RuntimeError:  # IndeterminantLinearSystemException
        return None
