"""One laser scan and its points: the input every extractor of :mod:`submap_slam.features` takes.

A scan is ``ranges (n,)`` m and ``angles (n,)`` rad in the sensor frame (x ahead, y left,
counter-clockwise positive), beam ``i`` at ``angles[i]`` (increasing), and optionally
``intensity (n,)`` (a reflector's return is non-zero). A beam with no return carries a range at
or beyond the extractor's ``max_range`` (the car park's laser writes 81.91 m) and is ignored.
"""

from __future__ import annotations

import numpy as np

__all__ = ["check_scan", "scan_points", "point_covariances", "split_runs"]


def check_scan(ranges, angles, intensity=None) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """``(ranges, angles, intensity)`` as float arrays of one length ``n``.

    Raises:
        ValueError: naming the argument, for a shape mismatch, a non-finite angle, angles not
            increasing, or a negative or NaN range.
    """
    r = np.asarray(ranges, dtype=float)
    a = np.asarray(angles, dtype=float)
    if r.ndim != 1 or a.shape != r.shape:
        raise ValueError(f"ranges and angles must both be (n,), got {r.shape} and {a.shape}")
    if not np.isfinite(a).all():
        raise ValueError(f"angles: non-finite value at beam {int(np.flatnonzero(~np.isfinite(a))[0])}")
    if len(a) > 1 and np.any(np.diff(a) <= 0):
        raise ValueError(f"angles must be strictly increasing; beam {int(np.flatnonzero(np.diff(a) <= 0)[0]) + 1} is not")
    bad = np.isnan(r) | (r < 0)
    if bad.any():
        raise ValueError(f"ranges: negative or NaN value {r[bad][0]!r} at beam {int(np.flatnonzero(bad)[0])}")
    inten = None
    if intensity is not None:
        inten = np.asarray(intensity, dtype=float)
        if inten.shape != r.shape:
            raise ValueError(f"intensity must be (n,) like ranges, got {inten.shape} for {r.shape}")
    return r, a, inten


def scan_points(ranges: np.ndarray, angles: np.ndarray) -> np.ndarray:
    """``(n, 2)`` Cartesian points (m, sensor frame) of the beams."""
    return np.column_stack([ranges * np.cos(angles), ranges * np.sin(angles)])


def point_covariances(ranges: np.ndarray, angles: np.ndarray, sigma_range: float, sigma_angle: float) -> np.ndarray:
    """``(n, 2, 2)`` m² covariance of each point from independent range (m) and angle (rad) noise:
    ``J diag(σ_r², σ_a²) Jᵀ`` with ``J = ∂(r cos a, r sin a)/∂(r, a)``."""
    c, s = np.cos(angles), np.sin(angles)
    vr, va = sigma_range**2, (ranges * sigma_angle) ** 2
    cov = np.empty((len(ranges), 2, 2))
    cov[:, 0, 0] = vr * c * c + va * s * s
    cov[:, 1, 1] = vr * s * s + va * c * c
    cov[:, 0, 1] = cov[:, 1, 0] = (vr - va) * c * s
    return cov


def split_runs(index: np.ndarray, breaks: np.ndarray) -> list[np.ndarray]:
    """``index`` (sorted beam indices) cut before every position ``j`` where ``breaks[j]`` is true
    (``breaks`` is ``(len(index),)``; ``breaks[0]`` is ignored)."""
    if len(index) == 0:
        return []
    cuts = np.flatnonzero(breaks[1:]) + 1
    return np.split(index, cuts)
