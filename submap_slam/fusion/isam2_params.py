"""The one builder of ``gtsam.ISAM2Params`` for every iSAM2 in the package, and the hold on an
iSAM2's linearisation point that spares its Python factors a copy of every variable."""

from __future__ import annotations

from typing import Literal

import gtsam

__all__ = ["hold_linearization_point", "isam2_params"]


def isam2_params(
    factorization: Literal["qr", "cholesky"],
    relinearize_threshold: float = 0.1,
    relinearize_skip: int = 10,
    wildfire_threshold: float | None = None,
    relinearize: bool = True,
) -> gtsam.ISAM2Params:
    """iSAM2's parameters.

    Args:
        factorization: its linear solver, ``"qr"`` or ``"cholesky"`` (either case).
        relinearize_threshold: relinearise a variable whose delta (tangent, m and rad) exceeds
            this; GTSAM's default 0.1.
        relinearize_skip: look for variables to relinearise every this many updates; GTSAM's
            default 10.
        wildfire_threshold: back-substitute into a clique only while the change exceeds this
            (Gauss–Newton parameters); ``None``: GTSAM's default, 0.001.
        relinearize: ``False`` keeps every variable at its first linearisation point (for
            marginals of one linearisation).

    Raises:
        ValueError: an unknown factorisation.
    """
    if factorization.lower() not in ("qr", "cholesky"):
        raise ValueError(f"unknown iSAM2 factorization {factorization!r}; choose qr or cholesky")
    params = gtsam.ISAM2Params()
    params.setFactorization(factorization.upper())
    params.setRelinearizeThreshold(relinearize_threshold)
    params.relinearizeSkip = relinearize_skip
    params.enableRelinearization = relinearize
    if wildfire_threshold is not None:
        gauss_newton = gtsam.ISAM2GaussNewtonParams()
        gauss_newton.setWildfireThreshold(wildfire_threshold)
        params.setOptimizationParams(gauss_newton)
    return params


def hold_linearization_point(isam: gtsam.ISAM2) -> gtsam.Values:
    """A Python handle on ``isam``'s linearisation point (its ``theta_``, by reference); keep it
    as long as ``isam`` is used.

    A ``CustomFactor`` is called with the ``Values`` it is linearised at. pybind11 hands Python a
    C++ object that no Python handle refers to as a *copy*: inside iSAM2 that is a copy of every
    variable at each call of a Python factor, O(map) per relinearised factor (6.5 ms a call with
    10,000 variables, against 0.06 ms with the handle held: 200 calls in one update took 1291 ms
    and 11 ms). With a handle on ``theta_`` alive, pybind11 passes that object itself: the same
    values, not a copy, so the same result. ``theta_`` is one object for the instance's life
    (variables are inserted into it in place).
    """
    return isam.getLinearizationPoint()
