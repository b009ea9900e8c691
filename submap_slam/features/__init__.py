"""Features of raw range scans: point landmarks (reflectors, poles) and line segments.

Every extractor is a function over one scan — ``ranges (n,)`` m, ``angles (n,)`` rad in the
sensor frame, increasing, and for reflectors ``intensity (n,)`` — with its parameters in a
pydantic configuration; it returns :class:`PointFeatures` or :class:`LineFeatures`. Imports only
numpy, scipy, pydantic and :mod:`submap_slam.geometry`.
"""

from .fitting import LineFit, fit_circle, fit_line_tls, point_line_distance, tls_line
from .lines import (
    LINE_EXTRACTORS,
    LineConfig,
    LineFeatures,
    hough,
    incremental,
    ransac,
    split_and_merge,
)
from .points import (
    PointFeatures,
    PoleConfig,
    ReflectorConfig,
    extract_poles,
    extract_reflectors,
    segment_by_jumps,
)
from .scan import check_scan, point_covariances, scan_points

__all__ = [
    "LineFit",
    "fit_line_tls",
    "tls_line",
    "fit_circle",
    "point_line_distance",
    "LINE_EXTRACTORS",
    "LineConfig",
    "LineFeatures",
    "split_and_merge",
    "incremental",
    "ransac",
    "hough",
    "PointFeatures",
    "PoleConfig",
    "ReflectorConfig",
    "extract_poles",
    "extract_reflectors",
    "segment_by_jumps",
    "check_scan",
    "point_covariances",
    "scan_points",
]
