"""Total-least-squares line fit with its covariance in (ρ, α), and the circle fit.

A line is in normal form ``x cos α + y sin α = ρ`` with ``ρ ≥ 0`` (m) and ``α`` in ``[-π, π)``
(rad), both in the frame of the points (the sensor's, for a scan).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.optimize

from ..geometry import wrap_angle

__all__ = ["LineFit", "tls_line", "fit_line_tls", "fit_circle", "point_line_distance"]


@dataclass(frozen=True)
class LineFit:
    """A TLS line through points.

    Attributes:
        rho: m, distance of the line from the origin (≥ 0).
        alpha: rad, direction of the line's normal from the origin.
        cov: ``(2, 2)`` covariance of ``(ρ, α)`` (m², m·rad, rad²), first order.
        endpoints: ``(2, 2)`` m, the first and last point projected onto the line.
        residual_rms: m, RMS orthogonal distance of the points.
    """

    rho: float
    alpha: float
    cov: np.ndarray
    endpoints: np.ndarray
    residual_rms: float

    @property
    def length(self) -> float:
        return float(np.linalg.norm(self.endpoints[1] - self.endpoints[0]))


def point_line_distance(points: np.ndarray, rho: float, alpha: float) -> np.ndarray:
    """``(n,)`` m, unsigned orthogonal distance of ``points (n, 2)`` from the line ``(ρ, α)``."""
    return np.abs(points[:, 0] * math.cos(alpha) + points[:, 1] * math.sin(alpha) - rho)


def tls_line(points: np.ndarray) -> tuple[float, float]:
    """``(ρ, α)`` of the total-least-squares line of ``points (n, 2)`` (m), without covariance
    (:func:`fit_line_tls` for the formulas); NaN when there is no direction (coincident points)."""
    mean = points.mean(axis=0)
    d = points - mean
    num, den = -2.0 * float(d[:, 0] @ d[:, 1]), float(d[:, 1] @ d[:, 1] - d[:, 0] @ d[:, 0])
    if num * num + den * den <= 1e-24:
        return float("nan"), float("nan")
    alpha = 0.5 * math.atan2(num, den)
    return float(mean[0] * math.cos(alpha) + mean[1] * math.sin(alpha)), alpha


def fit_line_tls(points: np.ndarray, point_covs: np.ndarray) -> LineFit:
    """The total-least-squares line of ``points (n, 2)`` (m), n ≥ 2, and its covariance.

    ``α = ½ atan2(−2 S_xy, S_yy − S_xx)`` and ``ρ = x̄ cos α + ȳ sin α`` over the centred sums
    ``S`` (the line through the centroid along the principal axis, minimising the orthogonal
    distances). The covariance propagates each point's ``point_covs (n, 2, 2)`` (m²) through the
    analytic Jacobians ``∂(ρ, α)/∂(x_i, y_i)`` (first order, points independent):
    ``Σ = Σ_i J_i C_i J_iᵀ``.

    Raises:
        ValueError: fewer than 2 points, or all points coincident.
    """
    p = np.asarray(points, dtype=float)
    if p.ndim != 2 or p.shape[1] != 2 or len(p) < 2:
        raise ValueError(f"a line needs (n, 2) points with n >= 2, got {p.shape}")
    mean = p.mean(axis=0)
    d = p - mean
    sxx, syy, sxy = float(d[:, 0] @ d[:, 0]), float(d[:, 1] @ d[:, 1]), float(d[:, 0] @ d[:, 1])
    num, den = -2.0 * sxy, syy - sxx
    norm2 = num * num + den * den
    if norm2 <= 1e-24:
        raise ValueError("the points are coincident or isotropic: no line direction")
    alpha = 0.5 * math.atan2(num, den)
    rho = mean[0] * math.cos(alpha) + mean[1] * math.sin(alpha)
    # ∂α/∂x_i, ∂α/∂y_i from α = ½ atan2(N, D), N = −2 S_xy, D = S_yy − S_xx
    dN_dx, dD_dx = -2.0 * d[:, 1], -2.0 * d[:, 0]
    dN_dy, dD_dy = -2.0 * d[:, 0], 2.0 * d[:, 1]
    da_dx = 0.5 * (den * dN_dx - num * dD_dx) / norm2
    da_dy = 0.5 * (den * dN_dy - num * dD_dy) / norm2
    c, s = math.cos(alpha), math.sin(alpha)
    tangent = -mean[0] * s + mean[1] * c  # ∂ρ/∂α at the centroid
    n = len(p)
    dr_dx = c / n + tangent * da_dx
    dr_dy = s / n + tangent * da_dy
    if rho < 0:
        rho, alpha, dr_dx, dr_dy = -rho, alpha + math.pi, -dr_dx, -dr_dy
    J = np.stack([np.column_stack([dr_dx, dr_dy]), np.column_stack([da_dx, da_dy])], axis=1)  # (n, 2, 2)
    cov = np.einsum("nij,njk,nlk->il", J, np.asarray(point_covs, dtype=float), J)
    normal = np.array([math.cos(alpha), math.sin(alpha)])
    dist = p @ normal - rho
    ends = p[[0, -1]] - np.outer(dist[[0, -1]], normal)
    return LineFit(float(rho), float(wrap_angle(alpha)), 0.5 * (cov + cov.T), ends, float(np.sqrt(np.mean(dist**2))))


def fit_circle(points: np.ndarray) -> tuple[np.ndarray, float, float]:
    """The circle through ``points (n, 2)`` (m), n ≥ 3: ``(centre (2,), radius, residual RMS)``, m.

    The algebraic (Kåsa) fit ``x² + y² + D x + E y + F = 0`` by linear least squares starts a
    geometric fit (``Σ (‖p_i − c‖ − r)²``, :func:`scipy.optimize.least_squares`).

    Raises:
        ValueError: fewer than 3 points, or collinear points (no finite circle).
    """
    p = np.asarray(points, dtype=float)
    if p.ndim != 2 or p.shape[1] != 2 or len(p) < 3:
        raise ValueError(f"a circle needs (n, 2) points with n >= 3, got {p.shape}")
    A = np.column_stack([p, np.ones(len(p))])
    b = -(p**2).sum(axis=1)
    (D, E, F), _, rank, _ = np.linalg.lstsq(A, b, rcond=None)
    if rank < 3:
        raise ValueError("the points are collinear: no circle")
    centre = np.array([-D / 2, -E / 2])
    r2 = centre @ centre - F
    if not (np.isfinite(r2) and r2 > 0):
        raise ValueError("the points are collinear: no circle")

    def residuals(x):
        return np.hypot(p[:, 0] - x[0], p[:, 1] - x[1]) - x[2]

    fit = scipy.optimize.least_squares(residuals, np.array([*centre, math.sqrt(r2)]), method="lm")
    cx, cy, r = fit.x
    return np.array([cx, cy]), float(abs(r)), float(np.sqrt(np.mean(fit.fun**2)))
