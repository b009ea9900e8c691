"""Line segments of one scan by four classic extractors, each ending in a TLS fit with its
covariance in (ρ, α) (:func:`~submap_slam.features.fitting.fit_line_tls`).

* **split-and-merge**: a segment (range-jump cut) is split at its point farthest from the
  chord while that distance exceeds ``threshold``; adjacent collinear pieces are merged.
* **incremental** (line tracking): points are added to the current line while the refitted
  line keeps every point within ``threshold``; otherwise a new line starts.
* **RANSAC**: lines through two random points of the scan, the one with most points within
  ``threshold`` kept, refitted and cut into contiguous pieces; repeated on the remaining points.
* **Hough**: every point votes in a (ρ, α) grid; the strongest cell's points within
  ``threshold`` of it are refitted and cut into pieces; repeated while a cell has enough votes.

Every extractor takes ``(ranges (n,), angles (n,), config)`` and returns :class:`LineFeatures`
in the sensor frame. A line keeps at least ``min_points`` beams and ``min_length`` metres.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from .fitting import LineFit, fit_line_tls, point_line_distance, tls_line
from .points import segment_by_jumps
from .scan import check_scan, point_covariances, scan_points, split_runs

__all__ = [
    "LineConfig",
    "LineFeatures",
    "LINE_EXTRACTORS",
    "split_and_merge",
    "incremental",
    "ransac",
    "hough",
]


class LineConfig(BaseModel):
    """Parameters shared by the line extractors (lengths in m, angles in rad).

    Attributes:
        max_range: beams at or beyond it are no return.
        sigma_range, sigma_angle: the laser's noise, for the lines' covariances (and nothing else).
        threshold: m, largest distance of a point from its line (split, track, inlier).
        min_points, min_length: the smallest line kept.
        jump, jump_per_m: range-jump segmentation (see :func:`~submap_slam.features.points.segment_by_jumps`)
            for split-and-merge and incremental, and the largest gap inside a RANSAC/Hough line
            (between consecutive inliers: ``jump + jump_per_m·r``).
        merge_angle: rad; split-and-merge merges neighbours whose union stays within ``threshold``
            and whose directions differ by less than this.
        ransac_iterations: hypotheses per RANSAC line; ``seed`` fixes the draws.
        hough_rho_step, hough_alpha_step: the Hough grid's cells.
    """

    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)

    max_range: float = Field(30.0, gt=0)
    sigma_range: float = Field(0.02, gt=0)
    sigma_angle: float = Field(math.radians(0.1), ge=0)
    threshold: float = Field(0.08, gt=0)
    min_points: int = Field(8, ge=2)
    min_length: float = Field(0.5, ge=0)
    jump: float = Field(0.3, gt=0)
    jump_per_m: float = Field(0.05, ge=0)
    merge_angle: float = Field(math.radians(5.0), gt=0)
    ransac_iterations: int = Field(200, ge=1)
    seed: int = 0
    hough_rho_step: float = Field(0.05, gt=0)
    hough_alpha_step: float = Field(math.radians(1.0), gt=0)


@dataclass(frozen=True)
class LineFeatures:
    """Line segments of one scan, sensor frame.

    Attributes:
        rho: ``(k,)`` m; alpha: ``(k,)`` rad — normal form ``x cos α + y sin α = ρ``, ρ ≥ 0.
        cov: ``(k, 2, 2)`` covariance of ``(ρ, α)``.
        endpoints: ``(k, 2, 2)`` m, each segment's ends.
        beams: ``(k, 2)`` int, the first and last beam of each line's points.
        num_points: ``(k,)`` int.
    """

    rho: np.ndarray
    alpha: np.ndarray
    cov: np.ndarray
    endpoints: np.ndarray
    beams: np.ndarray
    num_points: np.ndarray

    def __len__(self) -> int:
        return len(self.rho)

    @staticmethod
    def from_fits(fits: list[tuple[LineFit, np.ndarray]]) -> "LineFeatures":
        fits = sorted(fits, key=lambda f: int(f[1][0]))
        return LineFeatures(
            rho=np.array([f.rho for f, _ in fits]),
            alpha=np.array([f.alpha for f, _ in fits]),
            cov=np.array([f.cov for f, _ in fits]).reshape(-1, 2, 2),
            endpoints=np.array([f.endpoints for f, _ in fits]).reshape(-1, 2, 2),
            beams=np.array([(int(i[0]), int(i[-1])) for _, i in fits], dtype=np.int64).reshape(-1, 2),
            num_points=np.array([len(i) for _, i in fits], dtype=np.int64),
        )


class _Scan:
    """A scan's valid points and their covariances, shared by one extraction."""

    def __init__(self, ranges, angles, config: LineConfig):
        self.r, self.a, _ = check_scan(ranges, angles)
        self.config = config
        self.points = scan_points(self.r, self.a)
        self.covs = point_covariances(self.r, self.a, config.sigma_range, config.sigma_angle)
        self.valid = np.flatnonzero(self.r < config.max_range)

    def fit(self, idx: np.ndarray) -> LineFit:
        return fit_line_tls(self.points[idx], self.covs[idx])

    def is_line(self, idx: np.ndarray) -> bool:
        """Whether the TLS line of beams ``idx`` keeps every point within the threshold."""
        rho, alpha = tls_line(self.points[idx])
        return bool(np.isfinite(rho) and point_line_distance(self.points[idx], rho, alpha).max() <= self.config.threshold)

    def keep(self, idx: np.ndarray) -> tuple[LineFit, np.ndarray] | None:
        """The fit of beams ``idx`` if it is long and dense enough."""
        if len(idx) < self.config.min_points:
            return None
        try:
            line = self.fit(idx)
        except ValueError:
            return None
        return (line, idx) if line.length >= self.config.min_length else None

    def segments(self) -> list[np.ndarray]:
        c = self.config
        return segment_by_jumps(self.r, c.max_range, c.jump, c.jump_per_m)

    def contiguous(self, idx: np.ndarray) -> list[np.ndarray]:
        """Sorted beams ``idx`` cut where consecutive points are farther apart than the jump."""
        if len(idx) == 0:
            return []
        p, r = self.points[idx], self.r[idx]
        gap = np.linalg.norm(np.diff(p, axis=0), axis=1)
        limit = self.config.jump + self.config.jump_per_m * np.minimum(r[1:], r[:-1])
        return split_runs(idx, np.concatenate([[True], gap > limit]))

    def pieces(self, inliers: np.ndarray) -> list[tuple[LineFit, np.ndarray]]:
        return [k for k in (self.keep(run) for run in self.contiguous(np.sort(inliers))) if k is not None]


def _chord_farthest(p: np.ndarray) -> tuple[int, float]:
    """Index and distance of the point of ``p (n, 2)`` farthest from the chord of its ends."""
    d = p[-1] - p[0]
    norm = float(np.hypot(*d))
    if norm == 0.0:
        dist = np.linalg.norm(p - p[0], axis=1)
    else:
        dist = np.abs(d[0] * (p[:, 1] - p[0, 1]) - d[1] * (p[:, 0] - p[0, 0])) / norm
    i = int(np.argmax(dist))
    return i, float(dist[i])


def split_and_merge(ranges, angles, config: LineConfig = LineConfig()) -> LineFeatures:
    """Split-and-merge lines of one scan (see the module docstring)."""
    scan = _Scan(ranges, angles, config)
    lines: list[tuple[LineFit, np.ndarray]] = []
    for seg in scan.segments():
        pieces, stack = [], [seg]
        while stack:
            idx = stack.pop()
            if len(idx) < config.min_points:
                continue
            i, dist = _chord_farthest(scan.points[idx])
            if dist > config.threshold and 0 < i < len(idx) - 1:
                stack += [idx[i + 1:], idx[: i + 1]]
            else:
                pieces.append(idx)
        pieces.sort(key=lambda x: int(x[0]))
        merged = _merge(scan, [k for k in (scan.keep(p) for p in pieces) if k is not None])
        lines += merged
    return LineFeatures.from_fits(lines)


def _merge(scan: _Scan, fits: list[tuple[LineFit, np.ndarray]]) -> list[tuple[LineFit, np.ndarray]]:
    """Adjacent fits merged while their union is one line within the threshold."""
    out: list[tuple[LineFit, np.ndarray]] = []
    for fit in fits:
        if out:
            prev_fit, prev_idx = out[-1]
            if abs(math.remainder(prev_fit.alpha - fit[0].alpha, 2 * math.pi)) < scan.config.merge_angle:
                union = np.union1d(prev_idx, fit[1])
                if scan.is_line(union):
                    out[-1] = (scan.fit(union), union)
                    continue
        out.append(fit)
    return out


def incremental(ranges, angles, config: LineConfig = LineConfig()) -> LineFeatures:
    """Incremental (line-tracking) lines of one scan (see the module docstring)."""
    scan = _Scan(ranges, angles, config)
    lines = []
    for seg in scan.segments():
        start = 0
        while len(seg) - start >= config.min_points:
            end = start + config.min_points  # the line is seg[start:end]
            if not scan.is_line(seg[start:end]):
                start += 1  # no line starts here
                continue
            while end < len(seg):
                if not scan.is_line(seg[start:end + 1]):
                    break
                end += 1
            kept = scan.keep(seg[start:end])
            if kept is not None:
                lines.append(kept)
            start = end
    return LineFeatures.from_fits(lines)


def ransac(ranges, angles, config: LineConfig = LineConfig()) -> LineFeatures:
    """RANSAC lines of one scan (see the module docstring); draws from ``config.seed``."""
    scan = _Scan(ranges, angles, config)
    rng = np.random.default_rng(config.seed)
    left = scan.valid.copy()
    lines = []
    while len(left) >= config.min_points:
        pairs = rng.integers(0, len(left), size=(config.ransac_iterations, 2))
        pairs = pairs[pairs[:, 0] != pairs[:, 1]]
        if len(pairs) == 0:
            break
        p, q = scan.points[left[pairs[:, 0]]], scan.points[left[pairs[:, 1]]]
        d = q - p
        norm = np.hypot(d[:, 0], d[:, 1])
        ok = norm > 0
        if not ok.any():
            break  # every drawn pair is one point twice
        normal = np.column_stack([-d[ok, 1], d[ok, 0]]) / norm[ok, None]  # (h, 2)
        offset = np.einsum("hi,hi->h", normal, p[ok])
        dist = np.abs(scan.points[left] @ normal.T - offset)  # (m, h)
        votes = (dist <= config.threshold).sum(axis=0)
        best = int(np.argmax(votes))
        if votes[best] < config.min_points:
            break
        inliers = left[dist[:, best] <= config.threshold]
        found = _refit_pieces(scan, inliers, left)
        if not found:
            left = np.setdiff1d(left, inliers)  # a cloud of scattered points: drop it
            continue
        lines += found
        left = np.setdiff1d(left, np.concatenate([i for _, i in found]))
    return LineFeatures.from_fits(lines)


def _refit_pieces(scan: _Scan, inliers: np.ndarray, pool: np.ndarray) -> list[tuple[LineFit, np.ndarray]]:
    """The contiguous pieces of ``inliers``, each refitted by TLS with the points of ``pool``
    within the threshold of the refitted line (one refinement)."""
    out = []
    for fit, idx in scan.pieces(inliers):
        lo, hi = idx[0], idx[-1]
        near = pool[(pool >= lo) & (pool <= hi)]
        near = near[point_line_distance(scan.points[near], fit.rho, fit.alpha) <= scan.config.threshold]
        kept = scan.keep(near) if len(near) >= len(idx) else (fit, idx)
        if kept is not None:
            out.append(kept)
    return out


def hough(ranges, angles, config: LineConfig = LineConfig()) -> LineFeatures:
    """Hough-transform lines of one scan (see the module docstring)."""
    scan = _Scan(ranges, angles, config)
    alphas = np.arange(-math.pi, math.pi, config.hough_alpha_step)
    c, s = np.cos(alphas), np.sin(alphas)
    rho_max = config.max_range
    n_rho = int(math.ceil(rho_max / config.hough_rho_step)) + 1
    left = scan.valid.copy()
    lines = []
    while len(left) >= config.min_points:
        p = scan.points[left]
        rho = p[:, :1] * c + p[:, 1:] * s  # (m, A)
        cell = np.round(rho / config.hough_rho_step).astype(np.int64)
        vote = cell >= 0
        acc = np.zeros((n_rho, len(alphas)), dtype=np.int64)
        np.add.at(acc, (np.minimum(cell[vote], n_rho - 1), np.nonzero(vote)[1]), 1)
        ri, ai = np.unravel_index(int(np.argmax(acc)), acc.shape)
        if acc[ri, ai] < config.min_points:
            break
        inliers = left[point_line_distance(p, ri * config.hough_rho_step, float(alphas[ai])) <= config.threshold]
        found = _refit_pieces(scan, inliers, left)
        if not found:
            left = np.setdiff1d(left, inliers)
            continue
        lines += found
        left = np.setdiff1d(left, np.concatenate([i for _, i in found]))
    return LineFeatures.from_fits(lines)


LINE_EXTRACTORS: dict[str, Callable[..., LineFeatures]] = {
    "split_and_merge": split_and_merge,
    "incremental": incremental,
    "ransac": ransac,
    "hough": hough,
}
"""Name → line extractor ``(ranges, angles, config) → LineFeatures``."""
