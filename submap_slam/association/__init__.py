"""Data association between detections and the landmarks of an EKF-SLAM state.

One small interface, :class:`Associator`, behind every mode; :func:`make_associator` builds the
one named in an :class:`AssociationConfig`. Modes: ``known`` (the dataset's landmark ids) and
``nn`` (nearest neighbour with individual-compatibility χ² gating). Between two maps,
:func:`~submap_slam.association.ccda.match_maps` (CCDA: the maximum clique of pairwise-consistent
pairings) works with or without a relative-pose prior.
"""

from __future__ import annotations

from .base import Association, AssociationConfig, Associator
from .ccda import CCDAConfig, MapMatch, match_maps
from .known import KnownAssociator
from .nn import NearestNeighbourAssociator

__all__ = [
    "Association",
    "AssociationConfig",
    "Associator",
    "KnownAssociator",
    "NearestNeighbourAssociator",
    "CCDAConfig",
    "MapMatch",
    "match_maps",
    "ASSOCIATORS",
    "make_associator",
]

ASSOCIATORS: dict[str, type[Associator]] = {
    KnownAssociator.name: KnownAssociator,
    NearestNeighbourAssociator.name: NearestNeighbourAssociator,
}


def make_associator(config: AssociationConfig) -> Associator:
    """The associator named by ``config.mode``."""
    return ASSOCIATORS[config.mode](config)
