"""Unknown association on the shared real datasets, at the defaults, against the known-id batch
optimum of the same data (issue 11's bound: ATE within 1.5× of it).

A dataset that does not reach the bound yet is a strict expected failure: the day it does, the
test fails and must move into the passing list. MRCLAM is left to the benchmark
(``benchmarks/generalisation.py``): its batch reference takes 3 to 13 minutes a robot."""

from __future__ import annotations

import warnings

import pytest

from submap_slam.datasets import load_dataset
from submap_slam.evaluation import evaluate
from submap_slam.runner import run

BOUND = 1.5
NN = {"local": {"association": {"mode": "nn"}}}


def _ratio(path) -> float:
    """ATE of ``submap`` with the ids withheld ÷ ATE of the known-id batch, on an I-SLSJF folder."""
    data = load_dataset(f"islsjf:{path}")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        optimum = evaluate(run("batch", data, {"covariances": False, "initialisation": "isam2"}), data)["ate"]
        unknown = evaluate(run("submap", data, NN), data)["ate"]
    return unknown / optimum


def test_islsjf_535_without_ids_is_within_the_bound(datasets_dir):
    assert _ratio(datasets_dir / "islsjf" / "535_data_5_local_maps") <= BOUND


@pytest.mark.slow
@pytest.mark.xfail(strict=True, reason="issue 11: 13x; a 3 m lattice, whose final loop closure is one lattice "
                                       "step from a rival as large (rejected as ambiguous), so the loop stays open")
def test_islsjf_8240_without_ids_is_within_the_bound(datasets_dir):
    assert _ratio(datasets_dir / "islsjf" / "8240_data_50_local_maps") <= BOUND
