"""Every script in examples/ runs, and what it prints holds up."""

import re
import subprocess
import sys
from pathlib import Path

import pytest

EXAMPLES = sorted((Path(__file__).parents[1] / "examples").glob("*.py"))


def run_example(path: Path) -> str:
    done = subprocess.run([sys.executable, str(path)], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    return done.stdout


CHECKS = {
    # EKF-SLAM must beat dead reckoning by far on the two-loop world.
    "compare_methods.py": lambda out: (
        float(re.search(r"ekf/known +ATE ([\d.]+)", out).group(1))
        < 0.3 * float(re.search(r"odometry +ATE ([\d.]+)", out).group(1))
    ),
    # With clutter and unknown association the final pose stays within a metre of the truth.
    "online_estimation.py": lambda out: float(re.search(r"final position error ([\d.]+) m", out).group(1)) < 1.0,
}


def test_every_example_has_a_check():
    assert {p.name for p in EXAMPLES} == set(CHECKS)


@pytest.mark.parametrize("path", EXAMPLES, ids=lambda p: p.name)
def test_example(path):
    assert CHECKS[path.name](run_example(path))
