"""Fixtures shared by the submap SLAM tests."""

import pytest

from submap_slam.datasets import ToolboxWorldConfig, simulate
from submap_slam.runner import evaluate, run


@pytest.fixture(scope="session")
def two_loops():
    """The toolbox world driven twice around: the second lap closes loops with the first."""
    return simulate(ToolboxWorldConfig(loops=2), seed=3)


@pytest.fixture(scope="session")
def batch_optimum(two_loops):
    """``runner.evaluate`` of the batch optimum on :func:`two_loops`."""
    return evaluate(run("batch", two_loops), two_loops)
