"""The bound on the loop closures accepted per new submap (``loop_closure.max_closures``)."""

from __future__ import annotations

import dataclasses
import warnings

import numpy as np
import pytest

from submap_slam.datasets import load_dataset
from submap_slam.evaluation import evaluate
from submap_slam.runner import run

NN = {"local": {"association": {"mode": "nn"}}}


@pytest.fixture(scope="module")
def cluttered_corridor():
    """A 30 m sensor in a corridor with clutter: submaps of a few scans, each overlapping tens of
    older ones (the first 150 steps)."""
    data = load_dataset("sim:corridor", 2, {"sensor": {"clutter_rate": 3.0, "p_detect": 0.7}})
    n = 150
    truth = dataclasses.replace(data.truth, poses=data.truth.poses[: n + 1])
    return dataclasses.replace(data, steps=data.steps[:n], truth=truth)


def _closures_per_submap(result) -> np.ndarray:
    edges = np.asarray(result.diagnostics["loop_edges"]).reshape(-1, 2)
    return np.bincount(edges[:, 1]) if len(edges) else np.zeros(1, dtype=np.int64)


def test_no_submap_accepts_more_closures_than_the_bound(cluttered_corridor):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        free = run("submap", cluttered_corridor, {**NN, "loop_closure": {"max_closures": None}})
        bounded = run("submap", cluttered_corridor, {**NN, "loop_closure": {"max_closures": 3}})
    assert _closures_per_submap(free).max() > 3  # the bound binds on this world
    assert _closures_per_submap(bounded).max() <= 3
    assert bounded.diagnostics["loop_candidates_not_matched (max_closures)"] > 0
    assert bounded.diagnostics["loop_candidates"] < free.diagnostics["loop_candidates"]
    # the closures left out are to old submaps the accepted ones already tie the new one to
    truth = evaluate(free, cluttered_corridor)["ate"]
    assert evaluate(bounded, cluttered_corridor)["ate"] < 2 * truth + 0.05
