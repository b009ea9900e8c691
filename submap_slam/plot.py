"""Axis-first plotting: every function draws on a given matplotlib ``Axes`` and returns it.

Frames: everything is drawn in the world frame, metres, with equal axis scales.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from matplotlib.collections import EllipseCollection
from scipy.stats import chi2

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

    from .runner import Result
    from .stream import Dataset

__all__ = ["plot_trajectory", "plot_landmarks", "plot_covariance_ellipses", "plot_submap_graph", "plot_results"]


def plot_trajectory(ax: "Axes", poses: np.ndarray, **style) -> "Axes":
    """Draw the path of ``(N, 3)`` poses."""
    ax.plot(poses[:, 0], poses[:, 1], **style)
    return ax


def plot_landmarks(ax: "Axes", xy: np.ndarray, **style) -> "Axes":
    """Scatter ``(M, 2)`` landmark positions."""
    ax.scatter(xy[:, 0], xy[:, 1], **style)
    return ax


def plot_covariance_ellipses(
    ax: "Axes", means: np.ndarray, covs: np.ndarray, confidence: float = 0.95, **style
) -> "Axes":
    """Draw the ``confidence`` ellipses of 2D Gaussians ``means (M, 2)``, ``covs (M, 2, 2)``.

    The ellipse is ``{x : (x − μ)ᵀ Σ⁻¹ (x − μ) ≤ χ²₂(confidence)}``: axes along the
    eigenvectors of Σ, semi-axes ``sqrt(χ² λ)``.
    """
    if len(means) == 0:
        return ax
    scale = chi2.ppf(confidence, 2)
    eigval, eigvec = np.linalg.eigh(covs)
    eigval = np.clip(eigval, 0.0, None)
    widths = 2.0 * np.sqrt(scale * eigval[:, 1])
    heights = 2.0 * np.sqrt(scale * eigval[:, 0])
    angles = np.degrees(np.arctan2(eigvec[:, 1, 1], eigvec[:, 0, 1]))
    style = {"facecolors": "none", "edgecolors": "tab:red", "linewidths": 0.8} | style
    ax.add_collection(
        EllipseCollection(widths, heights, angles, units="xy", offsets=means, offset_transform=ax.transData, **style)
    )
    return ax


def plot_submap_graph(ax: "Axes", bases: np.ndarray, loop_edges: np.ndarray, arrow: float = 6.0) -> "Axes":
    """Draw submap base frames ``(n, 3)`` as arrows of length ``arrow`` m along their x axes, and
    loop-closure edges ``(L, 2)`` (pairs of base indices) as dashed lines between the bases."""
    ax.quiver(bases[:, 0], bases[:, 1], np.cos(bases[:, 2]), np.sin(bases[:, 2]), color="tab:green",
              angles="xy", scale_units="xy", scale=1.0 / arrow, width=0.004, label="submap frames")
    for n, (i, j) in enumerate(loop_edges.tolist()):
        ax.plot(bases[[i, j], 0], bases[[i, j], 1], color="tab:purple", ls=":", lw=1.0,
                label="loop closures" if n == 0 else None)
    return ax


def plot_results(
    dataset: "Dataset", results: list["Result"], odometry: np.ndarray | None = None, title: str | None = None
) -> "Figure":
    """One panel per result: truth, odometry, the estimated path and map with 95% ellipses."""
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(results), figsize=(6.5 * len(results), 6), squeeze=False)
    truth = dataset.truth
    for ax, result in zip(axes[0], results):
        if truth is not None:
            plot_landmarks(ax, truth.landmarks, marker="+", c="0.5", s=25, label="true landmarks")
            plot_trajectory(ax, truth.poses, color="k", lw=1.0, label="truth")
        if odometry is not None:
            plot_trajectory(ax, odometry, color="tab:orange", lw=0.8, ls="--", label="odometry")
        plot_trajectory(ax, result.poses, color="tab:blue", lw=1.2, label="estimate")
        lm = result.landmarks
        plot_landmarks(ax, lm.xy, marker=".", c="tab:red", s=12, label="estimated landmarks")
        plot_covariance_ellipses(ax, lm.xy, lm.cov)
        if "submap_bases" in result.diagnostics:
            plot_submap_graph(ax, result.diagnostics["submap_bases"], result.diagnostics["loop_edges"])
        ends = result.poses[-1:, :2]
        plot_covariance_ellipses(ax, ends, result.pose_covs[-1:, :2, :2], edgecolors="tab:blue")
        mode = result.association
        ax.set_title(f"{result.method}" + (f" ({mode} association)" if mode else ""))
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.grid(alpha=0.3)
    for ax in axes[0]:
        ax.legend(loc="best", fontsize=7)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return fig
