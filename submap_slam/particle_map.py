"""Landmark maps of many particles, stored in shared copy-on-write blocks.

A Rao-Blackwellised particle filter (``estimators/fastslam.py``) gives each particle its own map
of landmark EKFs (a 2-vector and a 2×2 covariance each). Resampling duplicates particles; copying
their maps would cost O(M·n) per resampling (M particles, n landmarks). Here a particle's map is a
row of a block table: slot ``j`` of particle ``i`` lives in block ``table[i, j // B]`` at offset
``j % B``. Blocks are reference-counted and shared; resampling copies only the table rows
(``n / B`` integers per particle), and a write to a shared block first copies that block
(``B`` landmarks), so a step costs O(M·(k·B + n/B)) for k touched blocks, not O(M·n).

Every block also keeps the bounding box of its landmarks' means: :meth:`ParticleMaps.near`
tests the boxes (O(M·n/B) comparisons, vectorised) and gathers only the slots of overlapping
blocks. Landmarks are born in the order the robot meets them, so a block's landmarks are
usually close together and its box small.

Units: world frame, metres (means) and m² (covariances).
"""

from __future__ import annotations

import numpy as np

__all__ = ["ParticleMaps"]

# name -> (trailing shape, dtype, fill value of a fresh block)
_FIELDS: dict[str, tuple[tuple[int, ...], type, float | int | bool]] = {
    "mean": ((2,), np.float64, np.nan),
    "cov": ((2, 2), np.float64, 0.0),
    "label": ((), np.int64, -1),
    "hits": ((), np.int32, 0),
    "misses": ((), np.int32, 0),
    "alive": ((), np.bool_, False),
    "used": ((), np.bool_, False),
}
WRITABLE = ("mean", "cov", "hits", "misses", "alive")
"""Fields :meth:`ParticleMaps.set` may change (``label`` and ``used`` are set at birth)."""


class ParticleMaps:
    """The landmark maps of ``n_particles`` particles.

    Slot ``j`` of a particle is its ``j``-th landmark ever born; pruned landmarks keep their slot
    with ``alive`` false. Per slot: ``mean (2,)``, ``cov (2, 2)``, ``label`` (int), ``hits``
    (scans that observed it), ``misses`` (scans that predicted it in view and did not see it).

    Args:
        n_particles: M.
        block_size: B, landmarks per block.
        initial_blocks: block storage allocated up front (grows by doubling).
    """

    def __init__(self, n_particles: int, block_size: int = 16, initial_blocks: int = 64):
        if n_particles < 1 or block_size < 1 or initial_blocks < 1:
            raise ValueError("ParticleMaps: n_particles, block_size and initial_blocks must be positive")
        self.block_size = block_size
        self.size = np.zeros(n_particles, dtype=np.int64)
        self.table = np.full((n_particles, 4), -1, dtype=np.int64)
        self.data = {name: np.full((initial_blocks, block_size, *shape), fill, dtype=dtype)
                     for name, (shape, dtype, fill) in _FIELDS.items()}
        self.lo = np.full((initial_blocks, 2), np.inf)
        self.hi = np.full((initial_blocks, 2), -np.inf)
        self.refs = np.zeros(initial_blocks, dtype=np.int64)
        self._allocated = 0  # blocks 0 … _allocated-1 have been handed out at least once
        self._free: list[int] = []
        self.block_copies = 0

    @property
    def n_particles(self) -> int:
        return len(self.size)

    @property
    def blocks_in_use(self) -> int:
        return int(np.count_nonzero(self.refs))

    # ------------------------------------------------------------------ storage

    def _grow(self, needed: int) -> None:
        cap = len(self.refs)
        if needed <= cap:
            return
        new_cap = max(needed, 2 * cap)
        for name, (shape, dtype, fill) in _FIELDS.items():
            extra = np.full((new_cap - cap, self.block_size, *shape), fill, dtype=dtype)
            self.data[name] = np.concatenate([self.data[name], extra])
        self.lo = np.concatenate([self.lo, np.full((new_cap - cap, 2), np.inf)])
        self.hi = np.concatenate([self.hi, np.full((new_cap - cap, 2), -np.inf)])
        self.refs = np.concatenate([self.refs, np.zeros(new_cap - cap, dtype=np.int64)])

    def _allocate(self, n: int) -> np.ndarray:
        """``n`` block ids with reference count 1 (contents undefined)."""
        reuse = min(n, len(self._free))
        blocks = [self._free.pop() for _ in range(reuse)]
        fresh = n - reuse
        self._grow(self._allocated + fresh)
        blocks.extend(range(self._allocated, self._allocated + fresh))
        self._allocated += fresh
        out = np.array(blocks, dtype=np.int64)
        self.refs[out] = 1
        return out

    def _release(self, blocks: np.ndarray) -> None:
        """Decrement the references of ``blocks`` (repeats allowed); free those that reach 0."""
        np.subtract.at(self.refs, blocks, 1)
        dead = np.unique(blocks[self.refs[blocks] == 0])
        self._free.extend(dead.tolist())

    def _writable(self, particles: np.ndarray, cols: np.ndarray) -> np.ndarray:
        """Block ids of ``table[particles, cols]`` after copying the shared ones (copy-on-write).

        ``(particles, cols)`` pairs may repeat; each distinct pair gets its own block.
        """
        key = particles * self.table.shape[1] + cols
        _, first = np.unique(key, return_index=True)
        p, c = particles[first], cols[first]
        b = self.table[p, c]
        shared = self.refs[b] > 1
        if shared.any():
            ps, cs, old = p[shared], c[shared], b[shared]
            new = self._allocate(len(old))
            for arr in self.data.values():
                arr[new] = arr[old]
            self.lo[new], self.hi[new] = self.lo[old], self.hi[old]
            self._release(old)
            self.table[ps, cs] = new
            self.block_copies += len(new)
        return self.table[particles, cols]

    def _refresh_boxes(self, blocks: np.ndarray) -> None:
        blocks = np.unique(blocks)
        used = self.data["used"][blocks][..., None]
        mean = self.data["mean"][blocks]
        self.lo[blocks] = np.where(used, mean, np.inf).min(axis=1)
        self.hi[blocks] = np.where(used, mean, -np.inf).max(axis=1)

    # ------------------------------------------------------------------ public operations

    def get(self, particles: np.ndarray, slots: np.ndarray) -> dict[str, np.ndarray]:
        """Every field of the landmarks ``(particles[i], slots[i])``: ``mean (P, 2)`` etc."""
        b = self.table[particles, slots // self.block_size]
        o = slots % self.block_size
        return {name: arr[b, o] for name, arr in self.data.items()}

    def set(self, particles: np.ndarray, slots: np.ndarray, **values: np.ndarray) -> None:
        """Write fields (:data:`WRITABLE`) of existing landmarks ``(particles[i], slots[i])``,
        copying shared blocks first. Pairs must not repeat."""
        if len(particles) == 0:
            return
        unknown = set(values) - set(WRITABLE)
        if unknown:
            raise ValueError(f"ParticleMaps.set: fields {sorted(unknown)} are not writable")
        B = self.block_size
        b = self._writable(particles, slots // B)
        o = slots % B
        for name, value in values.items():
            self.data[name][b, o] = value
        if "mean" in values:
            self._refresh_boxes(b)

    def append(self, particles: np.ndarray, mean: np.ndarray, cov: np.ndarray, label: np.ndarray) -> np.ndarray:
        """A new landmark for each of the distinct ``particles`` ``(P,)``: ``mean (P, 2)``,
        ``cov (P, 2, 2)``, ``label (P,)``; one hit, alive. Returns the slots ``(P,)``."""
        if len(particles) == 0:
            return np.zeros(0, dtype=np.int64)
        B = self.block_size
        slots = self.size[particles].copy()
        cols = slots // B
        if cols.max() >= self.table.shape[1]:
            width = max(int(cols.max()) + 1, 2 * self.table.shape[1])
            grown = np.full((self.n_particles, width), -1, dtype=np.int64)
            grown[:, : self.table.shape[1]] = self.table
            self.table = grown
        opening = slots % B == 0
        if opening.any():
            new = self._allocate(int(np.count_nonzero(opening)))
            for name, (_, _, fill) in _FIELDS.items():
                self.data[name][new] = fill
            self.table[particles[opening], cols[opening]] = new
        b = self._writable(particles, cols)
        o = slots % B
        d = self.data
        d["mean"][b, o], d["cov"][b, o], d["label"][b, o] = mean, cov, label
        d["hits"][b, o], d["misses"][b, o], d["alive"][b, o], d["used"][b, o] = 1, 0, True, True
        self._refresh_boxes(b)
        self.size[particles] += 1
        return slots

    def resample(self, index: np.ndarray) -> None:
        """Particle ``i`` becomes a copy of particle ``index[i]``: the table rows are copied, the
        blocks shared."""
        self.table = self.table[index]
        self.size = self.size[index]
        rows = self.table[self.table >= 0]
        self.refs = np.bincount(rows, minlength=len(self.refs)).astype(np.int64)
        self._free = np.flatnonzero(self.refs[: self._allocated] == 0).tolist()

    def near(self, centres: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray]:
        """Alive landmarks of each particle in blocks whose box comes within ``radius`` (m) of
        the particle's ``centres[i]`` (``(M, 2)``): ``slots (M, C)`` padded with 0 and
        ``valid (M, C)`` bool, ``C`` the largest count."""
        M, B = self.n_particles, self.block_size
        width = int(-(-self.size.max() // B)) if len(self.size) else 0
        if width == 0:
            return np.zeros((M, 0), dtype=np.int64), np.zeros((M, 0), dtype=bool)
        table = self.table[:, :width]
        present = table >= 0
        t = np.where(present, table, 0)
        c = centres[:, None, :]
        overlap = present & np.all(self.lo[t] <= c + radius, axis=2) & np.all(self.hi[t] >= c - radius, axis=2)
        pi, ci = np.nonzero(overlap)
        b = t[pi, ci]
        keep = self.data["used"][b] & self.data["alive"][b]  # (pairs, B)
        rows = np.broadcast_to(pi[:, None], keep.shape)[keep]
        slots = (ci[:, None] * B + np.arange(B))[keep]
        counts = np.bincount(rows, minlength=M)
        C = int(counts.max()) if len(counts) else 0
        start = np.concatenate([[0], np.cumsum(counts)[:-1]])
        pos = np.arange(len(rows)) - start[rows]
        out = np.zeros((M, C), dtype=np.int64)
        valid = np.zeros((M, C), dtype=bool)
        out[rows, pos] = slots
        valid[rows, pos] = True
        return out, valid

    def landmarks_of(self, particle: int) -> dict[str, np.ndarray]:
        """Every field of the alive landmarks of one particle, in slot order, with ``slot``."""
        slots = np.arange(self.size[particle])
        fields = self.get(np.full(len(slots), particle), slots)
        alive = fields["alive"]
        out = {name: value[alive] for name, value in fields.items()}
        out["slot"] = slots[alive]
        return out
