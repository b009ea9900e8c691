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
        # a pass over the scan's detections (a dozen or so) in Python costs less than the array
        # operations it replaces
        slot_of = ekf.slot_of_label
        matched_obs, matched_slots, new_obs, new_ids = [], [], [], []
        for i, label in enumerate(ids.tolist()):
            if label == UNKNOWN_ID:
                continue
            slot = slot_of.get(label)
            if slot is not None:
                matched_obs.append(i)
                matched_slots.append(slot)
            elif label not in new_ids:  # an unseen id twice in one scan: the first starts it
                new_obs.append(i)
                new_ids.append(label)
        return Association(
            matched_obs=np.array(matched_obs, dtype=np.int64),
            matched_slots=np.array(matched_slots, dtype=np.int64),
            new_obs=np.array(new_obs, dtype=np.int64),
            new_labels=np.array(new_ids, dtype=np.int64),
        )
