"""The divergence guard: does a finished run look wrong, judged by its own statistics (no truth)?

Two checks of what an estimator reports in its diagnostics and its map:

- **χ² of the final global solve** (:func:`chi_square_check`): twice the final error of the
  factor graph (``final_error``, ½χ², and ``dof``: residual minus variable dimensions; the
  submap, batch and iSAM2 methods), or for the plain EKF the sum of its NIS over the run
  (``nis``, ``nis_dof``). If the noise models were exact, χ² would follow χ²(dof). Those of real
  data are approximations (with the ids, the shared datasets' solves reach χ²/dof from 0.8 to
  about 20), so the test allows every noise standard deviation to be :data:`NOISE_SCALE` times
  too small: it flags χ² above ``NOISE_SCALE² · χ²_dof⁻¹(CONFIDENCE)``. A solve whose landmarks
  were associated wrongly, pulled apart by factors that cannot all hold, is far above that.
- **Self-consistency of the map** (:func:`duplicate_check`): pairs of landmarks that sit inside
  each other's association gate — ``Δᵀ (Σ_a + Σ_b − C_ab − C_abᵀ)⁻¹ Δ`` below the χ²₂ quantile of
  the match confidence, with the cross-covariance ``C_ab`` where the estimator reports it and
  ``C_ab = 0`` otherwise (conservative: nearby landmarks mapped together are positively
  correlated, so leaving ``C_ab`` out makes a pair look more alike). Each landmark is compared
  with its :data:`NEIGHBOURS` nearest (a KD-tree, O(n log n)). The groups of such pairs
  (connected components) are likely one object each; the map is flagged when the landmarks
  beyond one per group exceed :data:`DUPLICATE_SHARE` of the map. The χ² test alone misses
  this: a map whose loop closures were never made has many duplicates and a small χ².

:func:`check_health` runs both on a run's diagnostics and map; the runner stores the verdict in
``Result.diagnostics["health"]`` (:meth:`Health.as_dict`) and warns with :meth:`Health.message`.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree
from scipy.stats import chi2

from ..association import AssociationConfig

__all__ = ["CONFIDENCE", "DUPLICATE_SHARE", "NEIGHBOURS", "NOISE_SCALE", "ChiSquareCheck", "DuplicateCheck",
           "Health", "check_health", "chi_square_check", "duplicate_check"]

CONFIDENCE = 1 - 1e-6
"""Confidence of the χ² test: a consistent solve is flagged once in 10⁶ runs."""

NOISE_SCALE = 10.0
"""How many times too small the noise models' standard deviations may be before a solve is
called divergent (χ² is divided by its square)."""

DUPLICATE_CONFIDENCE = AssociationConfig.model_fields["match_confidence"].default
"""χ²₂ confidence of the gate two landmarks of one object fall into (the match gate's default, 0.95)."""

DUPLICATE_SHARE = 0.25
"""Share of the map's landmarks that may be redundant (beyond one per group of mutually
gated landmarks) before the map is flagged. A correct map has a few such landmarks: distinct
ones closer than their uncertainty whose cross-covariance is not known (up to 6% of the shared
datasets' submap maps made with the ids, where the test does not run: :func:`check_health`);
a map whose loops were never closed has most of its landmarks twice or more."""

NEIGHBOURS = 8
"""Nearest neighbours each landmark is compared with."""


@dataclass(frozen=True)
class ChiSquareCheck:
    """The χ² test of a run's final solve.

    Attributes:
        source: ``"global solve"`` (½χ² = ``final_error``) or ``"NIS"`` (the EKF's innovations).
        chi2: the statistic (χ², not ½χ²).
        dof: its degrees of freedom.
        quantile: ``χ²_dof⁻¹(confidence)``.
        threshold: ``noise_scale² · quantile``: flagged above it.
        confidence, noise_scale: the test's settings.
        flagged: ``chi2 > threshold``.
    """

    source: str
    chi2: float
    dof: int
    quantile: float
    threshold: float
    confidence: float
    noise_scale: float
    flagged: bool

    @property
    def ratio(self) -> float:
        """χ² per degree of freedom (1 when the noise models are right)."""
        return self.chi2 / self.dof


@dataclass(frozen=True)
class DuplicateCheck:
    """The self-consistency test of a run's map.

    Attributes:
        landmarks: landmarks tested (those with a finite covariance).
        pairs: pairs inside the gate.
        redundant: landmarks beyond one per connected group of gated pairs.
        share: ``redundant / landmarks``.
        gate: the squared Mahalanobis bound (χ²₂ quantile of ``confidence``).
        with_cross_covariances: pairs whose cross-covariance was known (the others used 0).
        confidence, bound: the test's settings.
        flagged: ``share > bound``.
    """

    landmarks: int
    pairs: int
    redundant: int
    share: float
    gate: float
    with_cross_covariances: int
    confidence: float
    bound: float
    flagged: bool


@dataclass(frozen=True)
class Health:
    """The verdict on one run: either check is ``None`` where it does not apply."""

    chi_square: ChiSquareCheck | None
    duplicates: DuplicateCheck | None

    @property
    def flagged(self) -> bool:
        return any(c is not None and c.flagged for c in (self.chi_square, self.duplicates))

    def as_dict(self, method: str | None = None, association: str | None = None) -> dict[str, Any]:
        """JSON-able: ``flagged``, ``message`` (:meth:`message`; ``None`` when nothing is wrong),
        and each check's fields."""
        out: dict[str, Any] = {"flagged": self.flagged, "message": self.message(method, association)}
        for name, check in (("chi_square", self.chi_square), ("duplicates", self.duplicates)):
            out[name] = None if check is None else {**asdict(check), **({"ratio": check.ratio} if name == "chi_square" else {})}
        return out

    def message(self, method: str | None, association: str | None) -> str | None:
        """One line: what looks wrong and what to try (for the ``method`` and its ``association``
        mode, when given); ``None`` when nothing is flagged."""
        problems = []
        c, d = self.chi_square, self.duplicates
        if c is not None and c.flagged:
            problems.append(f"the {c.source} χ² is {c.chi2:.3g} for {c.dof} dof ({c.ratio:.3g} per dof; bound "
                            f"{c.threshold:.3g}: the {c.confidence} quantile with noise σ {c.noise_scale:g}× "
                            f"larger): the estimate has likely diverged")
        if d is not None and d.flagged:
            problems.append(f"{d.redundant} of the map's {d.landmarks} landmarks ({100 * d.share:.0f}%, bound "
                            f"{100 * d.bound:.0f}%) sit inside another's association gate: likely duplicates")
        if not problems:
            return None
        return f"{'; '.join(problems)}. Try: {_advice(method, association)}"


def _advice(method: str | None, association: str | None) -> str:
    """What to try, for the method and association mode that were run."""
    tips = []
    if association not in (None, "known"):
        tips.append("known association (--association known) if the data has landmark ids")
        if association != "jcbb":
            tips.append("--association jcbb")
        tips.append("stricter gates (a higher new_confidence, a lower match_confidence)")
    if method == "submap" and association not in (None, "known"):
        tips.append("relocalisation off ([estimator.relocalisation] enabled = false) if the robot is never kidnapped")
    tips.append("checking the dataset's noise models")
    return "; ".join(tips)


def chi_square_check(chi2_value: float, dof: int, source: str, confidence: float = CONFIDENCE,
                     noise_scale: float = NOISE_SCALE) -> ChiSquareCheck | None:
    """The χ² test (module docstring); ``None`` when there is nothing to test (``dof < 1``)."""
    if dof < 1 or not np.isfinite(chi2_value):
        return None
    quantile = float(chi2.ppf(confidence, dof))
    threshold = noise_scale**2 * quantile
    return ChiSquareCheck(source, float(chi2_value), int(dof), quantile, threshold, confidence, noise_scale,
                          bool(chi2_value > threshold))


def duplicate_check(labels: np.ndarray, xy: np.ndarray, cov: np.ndarray, pairs: np.ndarray | None = None,
                    cross: np.ndarray | None = None, confidence: float = DUPLICATE_CONFIDENCE,
                    bound: float = DUPLICATE_SHARE, neighbours: int = NEIGHBOURS) -> DuplicateCheck | None:
    """The map self-consistency test (module docstring).

    Args:
        labels: ``(M,)`` landmark labels; xy: ``(M, 2)`` m; cov: ``(M, 2, 2)`` marginal covariances, m².
        pairs, cross: ``(P, 2)`` label pairs and their cross-covariances ``(P, 2, 2)``
            ``Cov(l_a, l_b)``, where known (either order).

    Returns ``None`` when fewer than two landmarks have a finite covariance.
    """
    finite = np.isfinite(cov).all(axis=(1, 2)) & np.isfinite(xy).all(axis=1)
    labels, xy, cov = np.asarray(labels)[finite], np.asarray(xy, float)[finite], np.asarray(cov, float)[finite]
    m = len(xy)
    if m < 2:
        return None
    gate = float(chi2.ppf(confidence, 2))
    _, near = cKDTree(xy).query(xy, k=min(neighbours + 1, m))
    found = np.stack([np.repeat(np.arange(m), near.shape[1]), near.ravel()], axis=1)
    found = np.unique(np.sort(found[found[:, 0] != found[:, 1]], axis=1), axis=0)  # each unordered pair once
    a, b = found[:, 0], found[:, 1]
    S = cov[a] + cov[b]
    known = np.zeros(len(a), dtype=bool)
    if pairs is not None and len(pairs):
        row = {int(lb): r for r, lb in enumerate(labels.tolist())}
        lookup = {}
        for (la, lb), c in zip(np.asarray(pairs).tolist(), np.asarray(cross, float)):
            if la in row and lb in row:
                lookup[(row[la], row[lb])] = c
                lookup[(row[lb], row[la])] = c.T
        for n, (i, j) in enumerate(zip(a.tolist(), b.tolist())):
            c = lookup.get((i, j))
            if c is not None:
                S[n] -= c + c.T
                known[n] = True
    delta = xy[a] - xy[b]
    d2 = np.full(len(a), np.inf)
    definite = np.linalg.eigvalsh(S)[:, 0] > 0 if len(a) else np.zeros(0, dtype=bool)
    d2[definite] = np.einsum("ni,nij,nj->n", delta[definite], np.linalg.inv(S[definite]), delta[definite])
    inside = d2 < gate
    groups, _ = connected_components(coo_matrix((np.ones(inside.sum()), (a[inside], b[inside])), shape=(m, m)),
                                     directed=False)
    redundant = m - groups
    share = redundant / m
    return DuplicateCheck(m, int(inside.sum()), int(redundant), float(share), gate, int(known.sum()),
                          float(confidence), float(bound), bool(share > bound))


def check_health(diagnostics: dict[str, Any], labels: np.ndarray, xy: np.ndarray, cov: np.ndarray,
                 association: str | None = None) -> Health:
    """Both checks on one run's ``diagnostics`` and map (``labels`` ``(M,)``, ``xy`` ``(M, 2)``,
    ``cov`` ``(M, 2, 2)``), with the module's defaults. The map test runs only when the run
    associated without ids (``association`` neither ``None`` nor ``"known"``): with the ids, one
    landmark per id is what the map is, and nearby landmarks are distinct by construction.

    The χ² test reads ``final_error`` and ``dof`` (a factor-graph solve) or ``nis`` and
    ``nis_dof`` (per-update arrays, the EKF); the map test the optional ``landmark_pairs``
    ``(P, 2)`` and ``landmark_pair_cross_covs`` ``(P, 2, 2)``.
    """
    chi_square = None
    if "final_error" in diagnostics and "dof" in diagnostics:
        chi_square = chi_square_check(2.0 * float(diagnostics["final_error"]), int(diagnostics["dof"]), "global solve")
    elif diagnostics.get("nis") is not None and len(diagnostics["nis"]):
        chi_square = chi_square_check(float(np.sum(diagnostics["nis"])), int(np.sum(diagnostics["nis_dof"])), "NIS")
    duplicates = None
    if association not in (None, "known"):
        duplicates = duplicate_check(labels, xy, cov, diagnostics.get("landmark_pairs"),
                                     diagnostics.get("landmark_pair_cross_covs"))
    return Health(chi_square, duplicates)
