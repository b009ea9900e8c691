"""How far the submaps' covariances are from their actual disagreement: one variance factor.

The landmarks two consecutive submaps share are compared under the exact chain prior
(:meth:`~.matching.SubmapMatcher._match_consecutive`): for a true pairing, the squared Mahalanobis
distance ``d²`` of the two estimates is χ²₂ when the submaps' covariances are right. Noise models
are rarely right over a whole submap: on the DLR file the true pairings' ``d²`` have a median of
13.6 (χ²₂'s is 1.39), on the Victoria Park iSAM file 0.33, on I-SLSJF 8240 1.40. Gates built on
stated covariances then reject half of DLR's true pairings, or admit wrong ones on Victoria Park.

:class:`DisagreementScale` estimates a factor ``s`` such that the actual covariance is
``s × stated`` (the a-posteriori variance factor of least squares) from the ``d²`` of the
pairings accepted so far, and the consecutive gate uses ``s × stated``. A pairing is only seen
when it passed its gate ``g`` (in stated units), so ``d²`` is modelled as ``s·χ²₂`` — an
exponential of mean ``2s`` — truncated at ``g``, and ``s`` is its maximum-likelihood value.
The truncation matters: under a gate far too tight the accepted ``d²`` crowd below it and their
mean says little; the truncated likelihood still rises with ``s``, and the next gates widen.

``s`` is measured on, and applied to, that one test. The loop-closure tests (CCDA's internal
distances, the prior of a long chain) have other errors: scaling them by the same ``s`` was
measured worse on DLR (5.6 → 21 m from the batch: the wider gates let chance cliques through).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.optimize import minimize_scalar
from scipy.special import gammainc, gammaln, xlogy

__all__ = ["DisagreementScale"]

_LOG_SCALE_BOUNDS = (math.log(1e-2), math.log(1e2))  # search interval of the 1-D fit (s from 0.01 to 100)


class DisagreementScale:
    """A variance factor ``s``: the actual covariance is ``s ×`` the stated one, from the ``d²``
    (χ²_dof under the stated covariance when it is right) of what a gate accepted: consecutive
    pairings (2 dof), or loop closures against their relative-pose prior (3 dof).

    Args:
        min_pairs: samples needed before ``s`` departs from 1 (with ``n`` samples the
            relative standard error of ``s`` is about ``√(2/(n·dof))``: 22 % at 20 of 2 dof).
        dof: degrees of freedom of one sample.
        max_pairs: the most recent pairings the fit uses (bounds its cost per closure).
    """

    def __init__(self, min_pairs: int = 20, max_pairs: int = 2000, dof: int = 2):
        self.min_pairs = min_pairs
        self.dof = dof
        self.max_pairs = max_pairs
        self.scale = 1.0
        """The current ``s`` (1 until ``min_pairs`` pairings are in)."""
        self._d2: list[float] = []
        self._gates: list[float] = []

    def __len__(self) -> int:
        return len(self._d2)

    def add(self, d2: np.ndarray, gate: float) -> None:
        """Record pairings accepted with ``d2 (k,)`` (stated covariances) under the gate ``gate``
        (stated units: the χ² quantile times the ``s`` in force), and refit ``s``."""
        d2 = np.asarray(d2, dtype=float).ravel()
        if len(d2) == 0:
            return
        self._d2.extend(d2.tolist())
        self._gates.extend([float(gate)] * len(d2))
        del self._d2[: -self.max_pairs], self._gates[: -self.max_pairs]
        if len(self._d2) >= self.min_pairs:
            self.scale = fit_truncated_scale(np.array(self._d2), np.array(self._gates), self.dof)


def fit_truncated_scale(d2: np.ndarray, gates: np.ndarray, dof: int = 2) -> float:
    """Maximum-likelihood ``s`` for samples ``d2 (n,)`` of ``s·χ²_dof`` each seen only below its
    ``gates (n,)``; for ``dof = 2`` (an exponential of mean ``2s``)
    ``−log L = Σ log(2s) + d²/(2s) + log(1 − exp(−g/(2s)))``.

    The likelihood is evaluated from sufficient statistics (``n``, ``Σ d²``, ``Σ log d²`` and the
    distinct gates with their counts), so each of the 1-D search's evaluations costs the number
    of distinct gates, not of samples (one gate for the loop-closure prior's fit)."""
    d2 = np.asarray(d2, dtype=float)
    n, total = len(d2), float(d2.sum())
    gate_values, gate_counts = np.unique(np.asarray(gates, dtype=float), return_counts=True)
    if dof != 2:  # χ²_k's log density and log cdf from scipy.special (scipy.stats' overhead dominated)
        k = dof / 2
        log_sum = float(np.sum(xlogy(k - 1, d2)))  # Σ (k − 1) log d²
        constant = n * (k * math.log(2) + gammaln(k))

    def negative_log_likelihood(log_s: float) -> float:
        scale = math.exp(log_s)
        if dof != 2:  # Σ −[(k − 1) log(d²/s) − d²/(2s) − k log 2 − log Γ(k) − log s − log P(k, g/(2s))]
            log_pdf = log_sum - n * (k - 1) * log_s - total / (2 * scale) - constant
            return float(-(log_pdf - n * log_s - gate_counts @ np.log(gammainc(k, gate_values / (2 * scale)))))
        mean = 2.0 * scale
        return float(n * math.log(mean) + total / mean + gate_counts @ np.log(-np.expm1(-gate_values / mean)))

    result = minimize_scalar(negative_log_likelihood, bounds=_LOG_SCALE_BOUNDS, method="bounded",
                             options={"xatol": 1e-4})
    return math.exp(result.x)
