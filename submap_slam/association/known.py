"""Known data association: the dataset's landmark ids decide."""

from __future__ import annotations

import numpy as np

from ..stream import UNKNOWN_ID
from .base import Association, Associator

__all__ = ["KnownAssociator"]


class KnownAssociator(Associator):
    """Pairs each detection with the landmark of the same id; unseen ids start landmarks.

    Detections with ``UNKNOWN_ID`` (clutter) are dropped. If an unseen id appears twice in
    one scan, the first detection initialises it and the others are dropped.
    """

    name = "known"
    confirms_immediately = True

    def associate(self, ekf, sensor, z, ids):
        slot = ekf.slots_of(ids)
        has_id = ids != UNKNOWN_ID
        known = has_id & (slot >= 0)
        new_obs = np.flatnonzero(has_id & (slot < 0))
        if len(new_obs) > 1:
            _, first = np.unique(ids[new_obs], return_index=True)
            new_obs = new_obs[np.sort(first)]
        matched_obs = np.flatnonzero(known)
        return Association(
            matched_obs=matched_obs,
            matched_slots=slot[matched_obs],
            new_obs=new_obs,
            new_labels=ids[new_obs].astype(np.int64),
        )
