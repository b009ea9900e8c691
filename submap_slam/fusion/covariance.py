"""Joint marginal covariances of many small variable sets, in one pass over a Bayes tree.

``gtsam.Marginals.jointMarginalCovariance`` of more than two variables re-eliminates the
whole linearised graph for each query, so asking it for one joint per submap costs O(n) per
query and O(n²) in all. Here the graph is eliminated once into a Bayes tree and the tree is
walked from the roots. A clique holds the Gaussian conditional ``R x_F + S x_S = d``
(frontal variables ``F``, separator ``S``), so with ``G = R⁻¹ S``

    Σ_FF = R⁻¹ R⁻ᵀ + G Σ_SS Gᵀ,    Σ_FS = −G Σ_SS,

and ``Σ_SS`` is a block of the parent clique's joint covariance over its ``F ∪ S`` (the
separator of a clique always lies there). Each clique costs O(|F ∪ S|³), so the pass is linear
in the number of cliques when they stay small, as they do for submaps of bounded size.

The variables of one factor always lie together in one clique's ``F ∪ S`` (the clique where
the first of them was eliminated), so the joint covariance of every factor's variables can be
read off: exactly what :func:`factor_joint_covariances` returns.
"""

from __future__ import annotations

from collections.abc import Sequence
from functools import lru_cache

import gtsam
import numpy as np
from scipy.linalg import solve_triangular

__all__ = ["factor_joint_covariances", "key_dim"]


@lru_cache(maxsize=None)
def key_dim(key: int) -> int:
    """Tangent dimension of a project variable: 3 for a pose (``x``, ``b``), 2 for a landmark (``l``).
    Cached: the covariance pass asks it for every key of every clique (a ``gtsam.Symbol`` each)."""
    return 3 if gtsam.Symbol(key).chr() in (ord("x"), ord("b")) else 2


class _CliqueJoint:
    """One clique's variables ``F ∪ S`` (frontals first) and their joint covariance."""

    def __init__(self, keys: list[int], cov: np.ndarray):
        self.keys = keys
        self.cov = cov
        self.offsets: dict[int, int] = {}
        offset = 0
        for key in keys:
            self.offsets[key] = offset
            offset += key_dim(key)

    def indices(self, keys: Sequence[int]) -> np.ndarray:
        """Rows of ``keys`` (each with its tangent dimension) in :attr:`cov`."""
        return np.concatenate([np.arange(self.offsets[k], self.offsets[k] + key_dim(k)) for k in keys])


def _frontal_count(conditional: gtsam.GaussianConditional) -> int:
    dim, count = conditional.R().shape[0], 0
    keys = conditional.keys()
    while dim > 0:
        dim -= key_dim(keys[count])
        count += 1
    return count


def _clique_joint(conditional: gtsam.GaussianConditional, parent: _CliqueJoint | None) -> _CliqueJoint:
    keys = list(conditional.keys())
    nf = _frontal_count(conditional)
    R = np.asarray(conditional.R())
    R_inv = solve_triangular(R, np.eye(len(R)))
    cov_ff = R_inv @ R_inv.T
    separator = keys[nf:]
    if not separator:
        return _CliqueJoint(keys, cov_ff)
    sep = parent.indices(separator)
    cov_ss = parent.cov[np.ix_(sep, sep)]
    G = R_inv @ np.asarray(conditional.S())
    cov_fs = -G @ cov_ss
    cov = np.block([[cov_ff - cov_fs @ G.T, cov_fs], [cov_fs.T, cov_ss]])
    return _CliqueJoint(keys, cov)


def factor_joint_covariances(
    graph: gtsam.NonlinearFactorGraph, values: gtsam.Values, key_sets: Sequence[Sequence[int]]
) -> list[np.ndarray]:
    """The joint marginal covariance of each key set, linearised at ``values``.

    Args:
        graph: the factor graph; its variables are project keys (see :func:`key_dim`).
        values: the linearisation point (normally the optimum).
        key_sets: keys whose joint is wanted; each set must be the keys (or a subset of the keys)
            of one factor of ``graph``, so that the set lies in one clique.

    Returns:
        One ``(d, d)`` covariance per key set, in GTSAM's tangent coordinates (poses: body frame,
        as ``gtsam.Marginals``), rows in the order of the set's keys.

    Raises:
        RuntimeError: from GTSAM when the linear system is indefinite (ill-conditioned graph).
        ValueError: a key set does not lie in one clique (not the keys of one factor).
    """
    tree = graph.linearize(values).eliminateMultifrontal()
    sets_of: dict[int, list[int]] = {}
    for n, keys in enumerate(key_sets):
        for key in keys:
            sets_of.setdefault(key, []).append(n)
    out: list[np.ndarray | None] = [None] * len(key_sets)
    stack = [(root, None) for root in tree.roots()]
    while stack:
        clique, parent_joint = stack.pop()
        conditional = clique.conditional()
        joint = _clique_joint(conditional, parent_joint)
        for key in list(conditional.keys())[: _frontal_count(conditional)]:
            for n in sets_of.get(key, ()):
                if out[n] is None and all(k in joint.offsets for k in key_sets[n]):
                    rows = joint.indices(key_sets[n])
                    out[n] = joint.cov[np.ix_(rows, rows)]
        stack.extend((clique[c], joint) for c in range(clique.nrChildren()))
    missing = [n for n, cov in enumerate(out) if cov is None]
    if missing:
        keys = [gtsam.DefaultKeyFormatter(k) for k in key_sets[missing[0]]]
        raise ValueError(f"key set {keys} lies in no single clique: a key set must be the keys of one factor")
    return out  # type: ignore[return-value]

