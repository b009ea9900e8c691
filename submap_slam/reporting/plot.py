"""Axis-first plotting: every ``plot_*`` function draws on a given matplotlib ``Axes`` and returns it.

Frames: everything is drawn in one world frame per figure, metres, with equal axis scales.
:func:`plot_results` draws in the truth's frame (or, without truth, the position reference's)
and moves each estimate there by the SE(2) least-squares alignment its ATE uses
(:func:`~submap_slam.evaluation.metrics.ate`,
:func:`~submap_slam.evaluation.metrics.reference_ate`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from matplotlib.collections import EllipseCollection, LineCollection
from matplotlib.lines import Line2D
from scipy.spatial import cKDTree
from scipy.stats import chi2

from ..evaluation import metrics
from ..geometry import compose, inverse, rotation, transform_points

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

    from ..runner import Result
    from ..stream import Dataset

__all__ = ["plot_trajectory", "plot_landmarks", "plot_covariance_ellipses", "plot_submap_graph", "plot_scan_lines",
           "plot_results"]

ARROW_FRACTION = 0.04
"""Submap frame arrows are this fraction of the map's larger side long."""
MAX_LOOP_LINES = 60
"""At most this many loop-closure lines are drawn (evenly subsampled); the legend gives the count."""
ELLIPSE_LW = (0.5, 1.2)
"""Line widths (points) of the covariance ellipses: thinnest (dense maps) and thickest (sparse)."""
MIN_ELLIPSE_FRACTION = 0.04
"""Ellipses whose median diameter is below this fraction of the map's larger side are enlarged."""


def plot_trajectory(ax: "Axes", poses: np.ndarray, **style) -> "Axes":
    """Draw the path of ``(N, 3)`` (or ``(N, 2)``) poses."""
    ax.plot(poses[:, 0], poses[:, 1], **style)
    return ax


def plot_landmarks(ax: "Axes", xy: np.ndarray, **style) -> "Axes":
    """Scatter ``(M, 2)`` landmark positions."""
    ax.scatter(xy[:, 0], xy[:, 1], **style)
    return ax


def plot_covariance_ellipses(
    ax: "Axes", means: np.ndarray, covs: np.ndarray, confidence: float = 0.95, magnify: float = 1.0, **style
) -> "Axes":
    """Draw the ``confidence`` ellipses of 2D Gaussians ``means (M, 2)``, ``covs (M, 2, 2)``
    as one ``EllipseCollection`` with ``M`` ellipses (rows with a non-finite covariance skipped).

    The ellipse is ``{x : (x − μ)ᵀ Σ⁻¹ (x − μ) ≤ χ²₂(confidence)}``: axes along the
    eigenvectors of Σ, semi-axes ``sqrt(χ² λ)``, times ``magnify`` (for visibility; say so).
    """
    finite = np.isfinite(covs).all(axis=(1, 2)) & np.isfinite(means).all(axis=1)
    means, covs = means[finite], covs[finite]
    if len(means) == 0:
        return ax
    scale = chi2.ppf(confidence, 2)
    eigval, eigvec = np.linalg.eigh(covs)
    eigval = np.clip(eigval, 0.0, None)
    widths = 2.0 * magnify * np.sqrt(scale * eigval[:, 1])
    heights = 2.0 * magnify * np.sqrt(scale * eigval[:, 0])
    angles = np.degrees(np.arctan2(eigvec[:, 1, 1], eigvec[:, 0, 1]))
    style = {"facecolors": "none", "edgecolors": "firebrick", "linewidths": ELLIPSE_LW[1], "zorder": 3} | style
    ax.add_collection(
        EllipseCollection(widths, heights, angles, units="xy", offsets=means, offset_transform=ax.transData, **style)
    )
    return ax


def plot_submap_graph(
    ax: "Axes", bases: np.ndarray, loop_edges: np.ndarray, arrow: float, max_loops: int = MAX_LOOP_LINES
) -> "Axes":
    """Draw submap base frames ``(n, 3)`` as arrows of length ``arrow`` m along their x axes, and
    loop-closure edges ``(L, 2)`` (pairs of base indices) as thin translucent lines between the
    bases: at most ``max_loops`` of them, evenly subsampled, the legend label giving the count."""
    ax.quiver(bases[:, 0], bases[:, 1], np.cos(bases[:, 2]), np.sin(bases[:, 2]), color="tab:green",
              angles="xy", scale_units="xy", scale=1.0 / arrow, width=0.0035, zorder=4, label="submap frames")
    total = len(loop_edges)
    if total:
        shown = loop_edges[np.unique(np.linspace(0, total - 1, min(total, max_loops)).round().astype(int))]
        label = f"loop closures ({total})" if len(shown) == total else f"loop closures ({len(shown)} of {total} drawn)"
        ax.add_collection(LineCollection(bases[shown][:, :, :2], colors="tab:purple", linewidths=0.6,
                                         alpha=0.5, zorder=1, label=label))
    return ax


@dataclass(frozen=True)
class _Panel:
    """One result moved into the figure's frame by the rigid transform ``alignment`` (``(3,)``)."""

    result: "Result"
    alignment: np.ndarray
    aligned_to: str | None

    def poses(self, poses: np.ndarray) -> np.ndarray:
        """``(N, 3)`` poses of the estimator's world frame in the figure's frame."""
        return compose(self.alignment, poses)

    def points(self, xy: np.ndarray) -> np.ndarray:
        return transform_points(self.alignment, xy)

    def covs(self, covs: np.ndarray) -> np.ndarray:
        """``(M, 2, 2)`` position covariances rotated into the figure's frame."""
        r = rotation(self.alignment[2])
        return r @ covs @ r.T


def _panel(dataset: "Dataset", result: "Result") -> _Panel:
    """The result with the alignment of its ATE: onto the truth, else onto the reference, else none."""
    if dataset.truth is not None:
        return _Panel(result, metrics.ate(result.poses, dataset.truth.poses).alignment, "truth")
    ref = dataset.reference
    if ref is not None:
        error = metrics.reference_ate(result.times, result.poses, ref.times, ref.xy)
        return _Panel(result, error.alignment, ref.name)
    return _Panel(result, np.zeros(3), None)


def _reference_xy(dataset: "Dataset", panel: _Panel) -> np.ndarray:
    """``(g, 2)`` finite reference positions in the figure's frame (the truth's frame when there is one)."""
    ref = dataset.reference
    xy = ref.xy[np.isfinite(ref.xy).all(axis=1)]
    if dataset.truth is None:
        return xy
    to_reference = metrics.reference_ate(panel.result.times, panel.result.poses, ref.times, ref.xy).alignment
    return transform_points(compose(panel.alignment, inverse(to_reference)), xy)


def _limits(point_sets: list[np.ndarray]) -> tuple[tuple[float, float], tuple[float, float]]:
    """x and y limits around every finite point of ``point_sets`` (each ``(n, ≥2)``), 4 % margin."""
    xy = np.concatenate([p[:, :2] for p in point_sets])
    xy = xy[np.isfinite(xy).all(axis=1)]
    lo, hi = xy.min(axis=0), xy.max(axis=0)
    pad = 0.04 * max(float(np.max(hi - lo)), 1e-6)
    return (lo[0] - pad, hi[0] + pad), (lo[1] - pad, hi[1] + pad)


def _spacing(xy: np.ndarray) -> float:
    """Median distance (m) from each of the ``(M, 2)`` points to its nearest neighbour; inf below 2 points."""
    xy = xy[np.isfinite(xy).all(axis=1)]
    return float(np.median(cKDTree(xy).query(xy, k=2)[0][:, 1])) if len(xy) >= 2 else math.inf


def _marker_area(spacing: float, span: float, axes_points: float, largest: float) -> float:
    """Scatter area (points²) of a marker about half the landmark ``spacing`` wide, in ``[3, largest]``;
    ``span`` metres are shown across ``axes_points`` points."""
    return float(np.clip((0.5 * spacing / span * axes_points) ** 2, 3.0, largest))


def _magnification(covs: np.ndarray, span: float, spacing: float, confidence: float = 0.95) -> float:
    """How much to enlarge the ``confidence`` ellipses of ``covs (M, 2, 2)`` for visibility.

    The smallest of 1, 2, 5, 10, 20, … (at most 10⁶) that makes the median ellipse at least
    ``MIN_ELLIPSE_FRACTION`` of ``span`` metres long, but never so much that it grows beyond half
    the landmark ``spacing`` (m): enlarged ellipses must not merge into one another.
    """
    covs = covs[np.isfinite(covs).all(axis=(1, 2))]
    if len(covs) == 0:
        return 1.0
    major = float(np.median(2.0 * np.sqrt(chi2.ppf(confidence, 2) * np.clip(np.linalg.eigvalsh(covs)[:, 1], 0, None))))
    if major <= 0.0:
        return 1.0
    factors = [m * 10.0**e for e in range(7) for m in (1, 2, 5)]
    fits = [f for f in factors if f == 1.0 or f * major <= 0.5 * spacing]
    return next((f for f in fits if f * major >= MIN_ELLIPSE_FRACTION * span), fits[-1])


@dataclass(frozen=True)
class _Glyphs:
    """Sizes shared by the panels of a figure: landmark ``marker`` area (points²), ellipse
    enlargement ``magnify`` and submap frame ``arrow`` length (m)."""

    marker: float
    magnify: float
    arrow: float


def plot_scan_lines(ax: "Axes", poses: np.ndarray, scan_lines, **style) -> "Axes":
    """Draw the line segments of scans (walls) in the world frame: ``scan_lines[i].endpoints``
    (``(k, 2, 2)`` m, sensor frame, e.g. :class:`~submap_slam.features.LineFeatures`) placed by
    ``poses[i]`` (``(m, 3)``, the sensor's pose at scan ``i``), as one ``LineCollection``."""
    segments = [transform_points(pose, lines.endpoints.reshape(-1, 2)).reshape(-1, 2, 2)
                for pose, lines in zip(poses, scan_lines) if len(lines.endpoints)]
    if segments:
        ax.add_collection(LineCollection(np.concatenate(segments), **{"colors": "0.35", "linewidths": 0.4,
                                                                      "alpha": 0.4, **style}))
    return ax


def _draw_scan_features(ax: "Axes", dataset: "Dataset", panel: _Panel) -> None:
    """The walls of a dataset that keeps its scans' lines (``scan_lines`` at ``scan_times``, the car
    park's), placed by the estimate's nearest pose, and its surveyed ``beacons`` (the reference's frame)."""
    lines, times = getattr(dataset, "scan_lines", ()), getattr(dataset, "scan_times", None)
    if lines and times is not None:
        nearest = np.clip(np.searchsorted(panel.result.times, times), 0, len(panel.result.times) - 1)
        plot_scan_lines(ax, panel.poses(panel.result.poses[nearest]), lines, zorder=0.5)
        ax.plot([], [], color="0.35", lw=0.8, alpha=0.6, label="scan lines (walls)")
    beacons = getattr(dataset, "beacons", None)
    if beacons is not None and dataset.truth is None:
        plot_landmarks(ax, beacons, marker="*", c="k", s=60, lw=0, zorder=2.5, label="surveyed beacons")


def _draw_panel(ax: "Axes", dataset: "Dataset", panel: _Panel, odometry: np.ndarray | None, glyphs: _Glyphs) -> None:
    """Draw one result, moved into the figure's frame, over the truth and the reference."""
    result, truth, ref = panel.result, dataset.truth, dataset.reference
    if ref is not None:
        gps = _reference_xy(dataset, panel)
        plot_landmarks(ax, gps, s=3, c="0.6", marker="o", lw=0, zorder=0, label=f"{ref.name} ({len(gps)} fixes)")
    if truth is not None:
        plot_landmarks(ax, truth.landmarks, marker="+", c="0.45", s=glyphs.marker, lw=0.8, zorder=1,
                       label="true landmarks")
        plot_trajectory(ax, truth.poses, color="0.55", lw=3.0, alpha=0.6, zorder=1.5, label="truth")
    _draw_scan_features(ax, dataset, panel)
    if odometry is not None:
        plot_trajectory(ax, panel.poses(odometry), color="tab:orange", lw=0.8, ls="--", zorder=2, label="odometry")
    aligned = f", aligned to {panel.aligned_to}" if panel.aligned_to else ""
    poses = panel.poses(result.poses)
    plot_trajectory(ax, poses, color="tab:blue", lw=1.0, zorder=2, label=f"estimate{aligned}")
    lm = result.landmarks
    xy = panel.points(lm.xy)
    plot_landmarks(ax, xy, marker=".", c="firebrick", s=glyphs.marker / 3, lw=0, zorder=3, label="estimated landmarks")
    lw = float(np.clip(ELLIPSE_LW[1] * np.sqrt(150.0 / max(len(lm), 1)), *ELLIPSE_LW))
    plot_covariance_ellipses(ax, xy, panel.covs(lm.cov), magnify=glyphs.magnify, linewidths=lw)
    if "submap_bases" in result.diagnostics:
        plot_submap_graph(ax, panel.poses(result.diagnostics["submap_bases"]), result.diagnostics["loop_edges"],
                          arrow=glyphs.arrow)
    plot_covariance_ellipses(ax, poses[-1:, :2], panel.covs(result.pose_covs[-1:, :2, :2]), magnify=glyphs.magnify,
                             edgecolors="tab:blue", zorder=4)
    mode = result.association
    ax.set_title(f"{result.method}" + (f" ({mode} association)" if mode else ""))
    ax.set(xlabel="x [m]", ylabel="y [m]")
    ax.grid(alpha=0.3)


def plot_results(
    dataset: "Dataset", results: list["Result"], odometry: np.ndarray | None = None, title: str | None = None
) -> "Figure":
    """One panel per result (up to three a row, equal limits): truth, the reference positions,
    odometry, the estimated path and map with 95 % ellipses, submap frames and loop closures.

    Each panel is drawn in the truth's frame (else the reference's): the estimate, its map and
    ``odometry`` (``(K + 1, 3)``, in the estimators' world frame) are moved there by the
    estimate's ATE alignment. Glyphs follow the map: arrows are ``ARROW_FRACTION`` of its larger
    side, markers scale with the landmark spacing, ellipse lines thin out on dense maps, and
    ellipses too small to see are enlarged by one factor for all panels, stated in the legend.
    One legend for the figure, outside the panels (right of a single panel, below several).
    ``fig.axes[i]`` is the panel of ``results[i]``.
    """
    import matplotlib.pyplot as plt

    if not results:
        raise ValueError("plot_results needs at least one result")
    panels = [_panel(dataset, r) for r in results]
    truth, ref = dataset.truth, dataset.reference
    extent = [p.poses(p.result.poses) for p in panels] + [p.points(p.result.landmarks.xy) for p in panels]
    if truth is not None:
        extent += [truth.poses, truth.landmarks]
    if ref is not None:  # the reference's stray fixes (the 0.1 % farthest out on either axis) may fall outside
        gps = _reference_xy(dataset, panels[0])
        lo, hi = np.percentile(gps, [0.1, 99.9], axis=0)
        extent.append(gps[((gps >= lo) & (gps <= hi)).all(axis=1)])
    xlim, ylim = _limits(extent)
    span = max(xlim[1] - xlim[0], ylim[1] - ylim[0])

    n = len(results)
    ncols = min(n, 3)
    nrows = math.ceil(n / ncols)
    box = 7.0 if n == 1 else 5.0
    aspect = float(np.clip((ylim[1] - ylim[0]) / (xlim[1] - xlim[0]), 0.4, 2.5))
    width, height = (box, box * aspect) if aspect <= 1.0 else (box / aspect, box)
    legend_room = (2.8, 0.0) if n == 1 else (0.0, 0.8)
    fig, axes = plt.subplots(nrows, ncols, squeeze=False, layout="constrained",
                             figsize=((width + 0.8) * ncols + legend_room[0],
                                      (height + 0.8) * nrows + legend_room[1] + (0.4 if title else 0.0)))
    for ax in axes.flat[n:]:
        ax.remove()
    spacing = min(_spacing(p.result.landmarks.xy) for p in panels)
    marker = _marker_area(_spacing(truth.landmarks) if truth is not None else spacing, span, 72.0 * width, largest=30.0)
    magnify = _magnification(np.concatenate([p.result.landmarks.cov for p in panels]), span, spacing)
    enlarged = f", ×{magnify:g}" if magnify != 1.0 else ""

    glyphs = _Glyphs(marker, magnify, ARROW_FRACTION * span)
    handles: dict[str, object] = {}
    for ax, panel in zip(axes.flat, panels):
        _draw_panel(ax, dataset, panel, odometry, glyphs)
        ax.set(xlim=xlim, ylim=ylim)
        ax.set_aspect("equal", adjustable="box")
        for handle, label in zip(*ax.get_legend_handles_labels()):
            handles.setdefault(label, handle)
    ring = {"ls": "none", "marker": "o", "ms": 8, "mfc": "none", "mew": ELLIPSE_LW[1]}
    handles[f"95 % ellipses, landmarks{enlarged}"] = Line2D([], [], mec="firebrick", **ring)
    handles[f"95 % ellipse, last pose{enlarged}"] = Line2D([], [], mec="tab:blue", **ring)
    if n == 1:
        fig.legend(handles.values(), handles.keys(), loc="outside right center", fontsize=8)
    else:
        fig.legend(handles.values(), handles.keys(), loc="outside lower center", fontsize=8,
                   ncols=min(len(handles), 5))
    if title:
        fig.suptitle(title)
    return fig
