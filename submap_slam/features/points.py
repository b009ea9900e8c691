"""Point features of one scan: reflectors from the intensity channel, poles (trees) as circles.

Both return :class:`PointFeatures` in the sensor frame: ``range`` and ``bearing`` of the
object's centre (the beam angles' frame) and its ``diameter``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from .fitting import fit_circle
from .scan import check_scan, scan_points, split_runs

__all__ = [
    "PointFeatures",
    "ReflectorConfig",
    "PoleConfig",
    "extract_reflectors",
    "extract_poles",
    "segment_by_jumps",
]


@dataclass(frozen=True)
class PointFeatures:
    """Point features of one scan, sensor frame.

    Attributes:
        range: ``(k,)`` m, to the object's centre.
        bearing: ``(k,)`` rad, of the centre.
        diameter: ``(k,)`` m, the object's size (0 where not measured).
        beams: ``(k, 2)`` int, first and last beam of the object.
    """

    range: np.ndarray
    bearing: np.ndarray
    diameter: np.ndarray
    beams: np.ndarray

    def __len__(self) -> int:
        return len(self.range)

    @property
    def xy(self) -> np.ndarray:
        """``(k, 2)`` m, the centres."""
        return np.column_stack([self.range * np.cos(self.bearing), self.range * np.sin(self.bearing)])

    @staticmethod
    def from_lists(rng: list, brg: list, dia: list, beams: list) -> "PointFeatures":
        return PointFeatures(np.asarray(rng, float), np.asarray(brg, float), np.asarray(dia, float),
                             np.asarray(beams, dtype=np.int64).reshape(-1, 2))


class ReflectorConfig(BaseModel):
    """Reflectors: runs of beams whose intensity exceeds ``min_intensity``.

    Attributes:
        min_intensity: a beam above it hit a reflector (the car park's laser: 0 or multiples of 8192).
        max_gap: beams; a run continues across at most this many non-reflective beams (the
            public car-park filter ends a beacon after 3 zero beams, i.e. ``max_gap = 2``).
        max_range: m; beams at or beyond it are ignored (30 m, as that filter).
        radius: m, the reflector's radius, added to the mean range (a post's centre lies behind
            its face); 0 for a flat tape.
        max_range_spread: m; a run whose ranges spread more than this is two objects and is split
            at its largest range jump.
    """

    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)

    min_intensity: float = Field(0.0, ge=0)
    max_gap: int = Field(2, ge=0)
    max_range: float = Field(30.0, gt=0)
    radius: float = Field(0.0, ge=0)
    max_range_spread: float = Field(1.0, gt=0)


def extract_reflectors(ranges, angles, intensity, config: ReflectorConfig = ReflectorConfig()) -> PointFeatures:
    """The reflectors of one scan (see :class:`ReflectorConfig`): each run's mean range (plus
    ``radius``) at its mean angle; ``diameter`` is the width its beams span, ``r̄·(Δθ + one beam)`` (m)."""
    r, a, inten = check_scan(ranges, angles, intensity)
    if inten is None:
        raise ValueError("extract_reflectors needs the scan's intensity")
    step = float(np.median(np.diff(a))) if len(a) > 1 else 0.0
    hit = np.flatnonzero((inten > config.min_intensity) & (r < config.max_range))
    rng, brg, dia, beams = [], [], [], []
    runs = split_runs(hit, np.diff(hit, prepend=-10**9) > config.max_gap + 1)
    for run in runs:
        for part in _split_spread(run, r, config.max_range_spread):
            rr, aa = r[part], a[part]
            rng.append(float(rr.mean()) + config.radius)
            brg.append(float(aa.mean()))
            dia.append(float(rr.mean() * (aa[-1] - aa[0] + step)))
            beams.append((int(part[0]), int(part[-1])))
    return PointFeatures.from_lists(rng, brg, dia, beams)


def _split_spread(run: np.ndarray, r: np.ndarray, spread: float) -> list[np.ndarray]:
    """``run`` cut recursively at its largest range jump while its ranges spread more than ``spread``."""
    if len(run) < 2 or np.ptp(r[run]) <= spread:
        return [run]
    cut = int(np.argmax(np.abs(np.diff(r[run])))) + 1
    return _split_spread(run[:cut], r, spread) + _split_spread(run[cut:], r, spread)


class PoleConfig(BaseModel):
    """Poles and tree trunks: short segments standing in front of their surroundings.

    Attributes:
        max_range: m; beams at or beyond it are no return.
        jump: m; consecutive beams whose ranges differ by more than ``jump + jump_per_m·r``
            belong to different objects (range-jump segmentation).
        jump_per_m: the part of that threshold that grows with range (beam spacing).
        min_points, max_points: beams of a pole segment.
        min_diameter, max_diameter: m, the diameters kept.
        circle_min_points: segments with at least this many beams get a circle fit; shorter ones
            the width estimate ``d = r̄·Δθ`` (chord of the beams' span plus one beam).
        max_circle_residual: m; a circle fit whose RMS residual exceeds it is rejected (a corner,
            a piece of wall).
        occlusion: the segment must be nearer than both neighbouring beams by at least ``jump``,
            or they must be no return (an object standing free); a segment at the scan's edge
            fails it. Off, any short segment is a candidate.
    """

    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)

    max_range: float = Field(30.0, gt=0)
    jump: float = Field(0.5, gt=0)
    jump_per_m: float = Field(0.02, ge=0)
    min_points: int = Field(2, ge=1)
    max_points: int = Field(60, ge=1)
    min_diameter: float = Field(0.05, ge=0)
    max_diameter: float = Field(1.5, gt=0)
    circle_min_points: int = Field(5, ge=3)
    max_circle_residual: float = Field(0.05, gt=0)
    occlusion: bool = True


def segment_by_jumps(ranges: np.ndarray, max_range: float, jump: float, jump_per_m: float) -> list[np.ndarray]:
    """Beam-index runs of consecutive returns (range < ``max_range``) whose neighbours differ by at
    most ``jump + jump_per_m·min(r_i, r_{i+1})`` m; a beam without return also ends a run."""
    idx = np.flatnonzero(ranges < max_range)
    if len(idx) == 0:
        return []
    rr = ranges[idx]
    near = np.minimum(rr[1:], rr[:-1])
    breaks = np.concatenate([[True], (np.diff(idx) > 1) | (np.abs(np.diff(rr)) > jump + jump_per_m * near)])
    return split_runs(idx, breaks)


def extract_poles(ranges, angles, config: PoleConfig = PoleConfig()) -> PointFeatures:
    """The poles of one scan (see :class:`PoleConfig`).

    Centre: a circle fit's centre; a short segment's (width estimate) at the mean bearing and at
    the nearest range plus the radius, i.e. corrected from the visible face to the centre.
    """
    r, a, _ = check_scan(ranges, angles)
    n = len(r)
    step = float(np.median(np.diff(a))) if n > 1 else 0.0
    pts = scan_points(r, a)
    rng, brg, dia, beams = [], [], [], []
    for seg in segment_by_jumps(r, config.max_range, config.jump, config.jump_per_m):
        if not config.min_points <= len(seg) <= config.max_points:
            continue
        lo, hi = int(seg[0]), int(seg[-1])
        if config.occlusion and not (_stands_in_front(r, lo - 1, seg, config) and _stands_in_front(r, hi + 1, seg, config)):
            continue
        if len(seg) >= config.circle_min_points:
            try:
                centre, radius, rms = fit_circle(pts[seg])
            except ValueError:
                continue
            if rms > config.max_circle_residual or np.hypot(*centre) <= r[seg].min():
                continue  # a poor fit, or concave towards the sensor (a corner seen from inside)
            diameter, rc, bc = 2 * radius, float(np.hypot(*centre)), float(math.atan2(centre[1], centre[0]))
        else:
            rbar = float(r[seg].mean())
            diameter = rbar * (a[hi] - a[lo] + step)
            rc, bc = float(r[seg].min()) + diameter / 2, float(a[seg].mean())
        if config.min_diameter <= diameter <= config.max_diameter:
            rng.append(rc)
            brg.append(bc)
            dia.append(diameter)
            beams.append((lo, hi))
    return PointFeatures.from_lists(rng, brg, dia, beams)


def _stands_in_front(r: np.ndarray, j: int, seg: np.ndarray, config: PoleConfig) -> bool:
    """Whether neighbouring beam ``j`` is behind ``seg`` or is no return (off the scan: unknown, no)."""
    if j < 0 or j >= len(r):
        return False
    if r[j] >= config.max_range:
        return True
    return bool(r[j] > r[seg].max() + config.jump)
