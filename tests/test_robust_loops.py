"""The robust global level: wrong loop closures injected among correct ones must not bend the map."""

import dataclasses

import numpy as np
import pytest

from submap_slam.evaluation import evaluate
from submap_slam.runner import run
from submap_slam.estimators.submap.matching import SubmapMatcher

CCDA = {"local": {"association": {"mode": "nn"}}, "closing": {"max_landmarks": 12}}
ALIAS_SHIFT = np.array([6.0, -4.0, 0.15])  # a look-alike place 7 m away, turned by 9°


def _inject_aliases(monkeypatch, every: int = 3) -> list[int]:
    """Every ``every``-th match (after the first two) is replaced by an aliased one: its
    transform moved by :data:`ALIAS_SHIFT` and each landmark of the new submap paired with the
    old submap's landmark nearest to where that transform puts it (a wrong, self-consistent
    association, as two look-alike places give)."""
    from submap_slam.geometry import compose, transform_points

    match = SubmapMatcher.match
    injected: list[int] = []
    count = [0]

    def aliased(self, old, new, prior, prior_cov, search_scale=1.0):
        result, info = match(self, old, new, prior, prior_cov, search_scale)
        if result is None:
            return result, info
        count[0] += 1
        if count[0] <= 2 or count[0] % every:
            return result, info
        transform = compose(result.transform, ALIAS_SHIFT)
        moved = transform_points(transform, new.landmarks)
        nearest = np.argmin(np.hypot(*(old.landmarks[None] - moved[:, None]).transpose(2, 0, 1)), axis=1)
        _, first = np.unique(nearest, return_index=True)
        pairs = np.column_stack([nearest[first], first])
        injected.append(count[0])
        return dataclasses.replace(result, transform=transform, pairs=pairs), info

    monkeypatch.setattr(SubmapMatcher, "match", aliased)
    return injected


@pytest.mark.parametrize("fusion", ["joint", "pose_graph"])
def test_pcm_rejects_injected_wrong_closures_and_the_map_stays_accurate(two_loops, monkeypatch, fusion):
    clean = evaluate(run("submap", two_loops, {**CCDA, "fusion": fusion}), two_loops)
    injected = _inject_aliases(monkeypatch)
    protected = run("submap", two_loops, {**CCDA, "fusion": fusion})
    rejected = protected.diagnostics.get("loop_rejected: inconsistent with other closures (PCM)", 0)
    assert len(injected) >= 4 and rejected >= len(injected)
    assert protected.diagnostics["loop_accepted"] >= 8  # the correct closures still go in
    assert evaluate(protected, two_loops)["ate"] <= 1.25 * clean["ate"]


def test_without_pcm_the_same_wrong_closures_bend_the_map(two_loops, batch_optimum, monkeypatch):
    _inject_aliases(monkeypatch)
    unprotected = run("submap", two_loops, {**CCDA, "loop_closure": {"pcm": False}})
    assert evaluate(unprotected, two_loops)["ate"] > 3.0 * batch_optimum["ate"]
