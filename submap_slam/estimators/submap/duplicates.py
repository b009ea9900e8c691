"""Global landmarks that are one object, found after the global solve (unknown association).

Matching between submaps pairs landmarks only where two submaps can be matched: consecutive
ones, and loop closures of at least a few landmarks. Where the submaps hold one or two
landmarks each (a camera with a narrow view: MRCLAM robot 1, 169 of 252 submaps without a
landmark), an object seen again after a while gets a second global landmark, and nothing joins
the two. The global solution can: two global landmarks ``a`` and ``b`` are one object when

- no submap holds both (a local map keeps two landmarks apart only when it has seen them apart,
  and the merge at closing, :meth:`~.local.LocalMap.close`, has already tested those it has not);
- ``L_a − L_b`` is zero within χ²₂ at ``duplicate_confidence``, under its covariance from the joint
  marginal of the pair (cross-covariance included: two copies of one object seen from nearby
  poses are strongly correlated, and ``Σ_a + Σ_b`` alone would make the test far too loose);
- each is so compatible with no third landmark (an ambiguous pair is left apart).

The exact test needs the pair's joint marginal, so candidates are first bounded by the marginals
alone: ``|L_a − L_b|² ≤ gate (σ_a + σ_b)²``, ``σ`` a landmark's largest standard deviation, holds
for any pair that can pass (``Var(u·(a − b)) ≤ (σ_a + σ_b)²`` for every unit ``u``).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from scipy.spatial import cKDTree

__all__ = ["duplicate_pairs"]


def duplicate_pairs(
    gids: np.ndarray,
    xy: np.ndarray,
    covs: np.ndarray,
    held_together: Callable[[int, int], bool],
    difference_covariances: Callable[[np.ndarray], np.ndarray | None],
    gate: float,
) -> np.ndarray:
    """Pairs ``(k, 2)`` of global ids found to be one object (the rules above), each id in one pair.

    Args:
        gids: ``(M,)`` global landmark ids.
        xy: ``(M, 2)`` their estimates, m, world frame.
        covs: ``(M, 2, 2)`` their marginal covariances, m².
        held_together: whether one submap holds both ids.
        difference_covariances: ``(k, 2)`` id pairs → ``(k, 2, 2)`` covariance of ``L_a − L_b``
            (``None``: not available, nothing is merged).
        gate: the χ²₂ quantile of the test.
    """
    if len(gids) < 2:
        return np.zeros((0, 2), dtype=np.int64)
    sigma = np.sqrt(np.linalg.eigvalsh(covs)[:, -1])
    reach = np.sqrt(gate) * (sigma + sigma.max())
    tree = cKDTree(xy)
    candidates = []
    for a, near in enumerate(tree.query_ball_point(xy, reach)):
        for b in near:
            if b > a and np.sum((xy[a] - xy[b]) ** 2) <= gate * (sigma[a] + sigma[b]) ** 2 \
                    and not held_together(int(gids[a]), int(gids[b])):
                candidates.append((a, b))
    if not candidates:
        return np.zeros((0, 2), dtype=np.int64)
    rows = np.array(candidates, dtype=np.int64)
    cov = difference_covariances(gids[rows])
    if cov is None:
        return np.zeros((0, 2), dtype=np.int64)
    delta = xy[rows[:, 0]] - xy[rows[:, 1]]
    d2 = np.einsum("ki,ki->k", delta, np.linalg.solve(cov, delta[..., None])[..., 0])
    compatible = rows[d2 <= gate]
    partners = np.bincount(compatible.ravel(), minlength=len(gids))
    unique = compatible[(partners[compatible[:, 0]] == 1) & (partners[compatible[:, 1]] == 1)]
    return gids[unique].reshape(-1, 2)
