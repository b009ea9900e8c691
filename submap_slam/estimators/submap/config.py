"""The configuration of submap SLAM (``submap``): :class:`SubmapConfig` and its :class:`LoopClosureConfig`."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from ...association.ccda import CCDAConfig
from ...association.jcbb import JCBBMatchConfig
from ..ekf import EKFConfig
from .record import ClosingPolicy
from .relocalisation import RelocalisationConfig

__all__ = ["LoopClosureConfig", "SubmapConfig"]


class LoopClosureConfig(BaseModel):
    """Association between submaps.

    Attributes:
        enabled: look for loop closures at all.
        candidate_sigmas: an older submap is a candidate when its landmark footprint (a circle)
            comes within this many standard deviations of the new one's, the deviation being
            that of the relative pose composed along the submap graph.
        robust_kernel: kernel of the loop-closure factors in ``pose_graph`` mode.
        kernel_threshold: its width, in whitened units (σ).
        min_shared: landmarks two non-consecutive submaps must share (known association,
            ``pose_graph``) for a loop-closure factor.
        consecutive_confidence: χ²₂ gate when matching the landmarks of consecutive submaps (``nn``).
        matcher: how an older submap is matched (``nn``): ``ccda`` (maximum clique of
            pairwise-consistent pairings; its relative pose may be unknown) or ``jcbb`` (joint
            compatibility branch and bound under the relative-pose prior from the submap graph).
        ccda: settings of the CCDA matcher.
        jcbb: settings of the JCBB matcher.
        pcm: protect the global graph from loop closures that passed CCDA but are wrong
            (aliased places): a closure is fused only if it belongs to a maximum clique of
            mutually consistent closures (:mod:`~submap_slam.association.pcm`; ``nn`` mode).
        pcm_confidence: χ²₃ confidence of the pairwise cycle test.
        pcm_window: each new closure is compared with this many closures proposed before it.
        max_closures: loop closures accepted per new submap, its candidates matched oldest
            first; the rest are not matched (``None``: no bound). It bounds the work of a
            closing where every old submap overlaps the new one: submaps of a few scans, each
            seeing what its tens of predecessors saw (a 30 m sensor in a cluttered corridor:
            22 closures a submap, quadratic in the run). The real datasets accept at most 8,
            most submaps none.
        prior_agreement_confidence: χ²₃ confidence of the test of a match against its prior: the
            transform fitted to the pairings alone and the relative pose from the submap graph
            are two independent estimates of one pose, so their difference, under the sum of
            their covariances, must pass χ²₃ at this confidence. The pairings are each gated by
            the prior, but a handful of them can still fit a transform far from it (a grid turned
            by 180°, a shift by one lattice step under a loose prior). A wrong closure costs the
            whole map and a missed one only a constraint: hence a small false-rejection rate.
        calibrate_scale: estimate online how far the submaps' stated covariances are from the
            actual disagreement of consecutive submaps — one variance factor ``s``, the
            maximum-likelihood fit of their shared landmarks' ``d²`` as ``s·χ²₂`` truncated at
            the gate (:mod:`~submap_slam.estimators.submap.calibration`) — and gate the
            consecutive pairings at ``s ×`` the ``consecutive_confidence`` quantile. Off: ``s = 1``.
        scale_min_pairs: consecutive pairings before ``s`` departs from 1 (relative standard
            error about ``1/√n``: 22 % at 20).
        calibrate_prior: estimate the same way a variance factor ``s_p`` of the relative-pose
            priors composed along the submap graph, from the fused loop closures' disagreement
            with their priors (``d²`` as ``s_p·χ²₃`` truncated at the prior-agreement gate);
            candidates are searched under ``max(1, s_p) ×`` the prior's covariance, and one in
            which the graph's prior left too few consistent pairings is matched again under it.
            Odometry errors correlated over time (real wheels) make a long chain's covariance too small
            (MRCLAM robot 1: the true relative poses of the loop candidates at a median d² of 12,
            χ²₃'s is 2.4). The agreement test itself keeps the graph's covariance: widened, it
            let a grid shifted by a lattice step through, and the closures so let in widened it
            further (random world 29: 0.92 → 54× the batch ATE). Fitted after as many closures
            as give ``s_p`` the precision of ``scale_min_pairs`` pairings. Off: ``s_p = 1``.
    """

    model_config = ConfigDict(extra="forbid")

    enabled: bool = True
    candidate_sigmas: float = Field(3.0, gt=0)
    robust_kernel: Literal["huber", "cauchy", "dcs", "gm"] | None = "huber"
    kernel_threshold: float = Field(1.345, gt=0)
    min_shared: int = Field(3, ge=2)
    consecutive_confidence: float = Field(0.999, gt=0, lt=1)
    matcher: Literal["ccda", "jcbb"] = "ccda"
    ccda: CCDAConfig = Field(default_factory=CCDAConfig)
    jcbb: JCBBMatchConfig = Field(default_factory=JCBBMatchConfig)
    pcm: bool = True
    pcm_confidence: float = Field(0.999, gt=0, lt=1)
    pcm_window: int = Field(30, ge=1)
    max_closures: int | None = Field(8, ge=1)
    prior_agreement_confidence: float = Field(1 - 1e-6, gt=0, lt=1)
    calibrate_scale: bool = True
    scale_min_pairs: int = Field(20, ge=1)
    calibrate_prior: bool = True

    @property
    def min_matched(self) -> int:
        """Landmarks a submap needs for the configured matcher to accept a match."""
        return self.jcbb.min_pairings if self.matcher == "jcbb" else self.ccda.min_clique


class SubmapConfig(BaseModel):
    """Configuration of submap SLAM.

    Attributes:
        local: the local EKF (its ``association.mode`` is also the mode between submaps).
        closing: when a submap is closed.
        fusion: ``joint`` (submap joining with global landmarks) or ``pose_graph``
            (:mod:`~submap_slam.fusion.strategies`).
        solver: ``isam2`` feeds only the new factors at each global solve; ``lm`` re-solves in batch.
        update_every: closures between global solves (``1``: at every closure). In ``joint`` mode
            on a map revisited everywhere an iSAM2 update re-eliminates a fixed share of the
            graph, so its cost grows with the map; solving every ``k`` closures divides that
            cost by about ``k`` (``docs/methods.md``). In between, a new base is its predecessor
            composed with the submap's end pose, and matching uses those estimates.
        update_fraction, update_fraction_from: with known association (nothing but
            ``current_pose`` reads the global estimate between solves), a solve also waits until
            the closures since the last one reach ``update_fraction × (n − update_fraction_from)``,
            ``n`` the submaps fused: every closure (``update_every``) up to ``update_fraction_from``
            submaps, then at gaps that grow with the map, so that the solves' total cost is linear in
            the run instead of quadratic (35,000-step world: ``docs/speed.md``). Those solves are
            Gauss–Newton steps of the whole graph, iSAM2 freed: a solve at a long gap re-eliminates
            most of iSAM2's tree anyway, and the tree's cached marginals were two thirds of the
            memory (35,000-step world: peak 1126 → 467 MB, 14 % more CPU). The final solve reaches
            the same optimum on the procedural worlds; ``update_fraction = 0``: iSAM2 every
            ``update_every`` closures throughout. Below ``update_fraction_from`` (Victoria Park,
            I-SLSJF 8240 and DLR have 101–133 submaps) nothing changes: DLR's final Levenberg–Marquardt stops
            short of its optimum (0.09 m from it when solved at every closure), and where it stops
            depends on the start (0.4 m away with the fraction applied from the first submap).
            Unknown association ignores both (its matching reads the estimates).
        relinearize_threshold, relinearize_skip: iSAM2's relinearisation in the global solve
            (``solver="isam2"``): a variable whose update exceeds the threshold (m, rad) is
            relinearised, checked every ``relinearize_skip`` updates. The defaults 0.1 / 10 are
            GTSAM's. Relinearising is about half of the iSAM2 time on a map revisited everywhere
            (``docs/speed.md``); a larger skip or threshold is cheaper and moves the estimates
            between closures (which matching reads), not the final solve's optimum.
        refine_submaps: close each submap with a batch solve of its own odometry and detections
            (:func:`~submap_slam.fusion.smoothing.refine_submap`, pose 0 fixed) started from the
            EKF's estimate, and fuse that instead of the filtered state: the EKF linearises each
            step once, at a filtered state. Costs one small Levenberg–Marquardt solve per submap.
        final_batch: a batch Levenberg–Marquardt solve of the whole graph in ``finalize``.
        covariances: compute global covariances (GTSAM marginals) in ``finalize``.
        smooth_paths: in ``finalize``, re-solve each submap's path given the information of all
            other submaps (:mod:`~submap_slam.fusion.smoothing`); otherwise the path is the
            filtered local path composed with the optimised base. Needs ``covariances`` (its
            prior is the global joint marginal): ``smooth_paths`` without them is an error.
        merge_confidence: when a submap is closed (unknown association), two of its landmarks
            that no scan saw together, each compatible with no other, are merged into one when
            their difference passes χ²₂ at this confidence (:meth:`.local.LocalMap._merge_duplicates`).
            Wide, because a pair never seen together is rarely two objects, and filters run
            overconfident (I-SLSJF 8240: the true duplicate pairs have a median d² of 22).
        merge_duplicates: in ``finalize`` (unknown association, ``joint`` fusion, with
            ``covariances``), merge global landmarks that are one object: their difference passes
            χ²₂ at ``duplicate_confidence`` under the joint marginal of the pair, no submap holds
            both and each is compatible with no third (:mod:`.duplicates`); the graph is then
            solved again, up to ``MAX_MERGE_PASSES`` times while merges are found.
        duplicate_confidence: that test's confidence: the consecutive pairing gate's, 0.999,
            not the wide ``merge_confidence``. Two landmarks of one submap that no scan saw
            together are rarely two objects; two landmarks of different submaps often are
            (random world 4: at 1 − 10⁻⁶ two of 19 merges joined two objects, at 0.999 none of 18).
        loop_closure: association between submaps.
        relocalisation: noticing a kidnap and putting the map back together
            (:mod:`~submap_slam.estimators.submap.relocalisation`; unknown association only).
    """

    model_config = ConfigDict(extra="forbid")

    local: EKFConfig = Field(default_factory=EKFConfig)
    closing: ClosingPolicy = Field(default_factory=ClosingPolicy)
    fusion: Literal["joint", "pose_graph"] = "joint"
    solver: Literal["isam2", "lm"] = "isam2"
    update_every: int = Field(1, ge=1)
    update_fraction: float = Field(0.1, ge=0, lt=1)
    update_fraction_from: int = Field(200, ge=0)
    relinearize_threshold: float = Field(0.1, gt=0)
    relinearize_skip: int = Field(10, ge=1)
    refine_submaps: bool = True
    final_batch: bool = True
    covariances: bool = True
    smooth_paths: bool = True
    merge_confidence: float = Field(1 - 1e-6, gt=0, lt=1)
    merge_duplicates: bool = True
    duplicate_confidence: float = Field(0.999, gt=0, lt=1)
    loop_closure: LoopClosureConfig = Field(default_factory=LoopClosureConfig)
    relocalisation: RelocalisationConfig = Field(default_factory=RelocalisationConfig)

    @model_validator(mode="after")
    def _smoothing_needs_covariances(self) -> "SubmapConfig":
        if self.smooth_paths and not self.covariances:
            raise ValueError("smooth_paths = true needs covariances = true (the smoothing prior is the "
                             "global joint marginal): set covariances = true or smooth_paths = false")
        return self

    @property
    def records_paths(self) -> bool:
        """Whether the local map keeps its steps and detections (for refinement or smoothing)."""
        return self.smooth_paths or self.refine_submaps
