"""A bounded LRU pool of blocks in memory, filled on demand from the block files."""

from __future__ import annotations

import numpy as np

from ..blocks.store import BlockFileReader, block_file
from ..common.errors import fail

MIN_SLOTS = 64  # > 32 = the most (snapshot, block) pairs one query needs


class BlockPool:
    """``pool`` float32 (n_slots, P, P, P, 3) holding (split-local snapshot, block) pairs.

    ``slot_table`` int32 (n_snap, nb) maps a pair to its slot (-1: not resident); ``stamps`` int64
    (n_slots,) are last-use stamps written by the kernels; the least recently used slots are
    evicted first. ``first_snapshot`` is the global index of split-local snapshot 0.
    """

    def __init__(self, reader: BlockFileReader, first_snapshot: int, n_snap: int, times: np.ndarray,
                 pool_mb: float):
        layout = reader.layout
        P = layout.block_points
        nb = layout.n_blocks
        block_bytes = P ** 3 * 3 * 4
        n_slots = min(int(pool_mb * 2 ** 20 // block_bytes), n_snap * nb)
        if n_slots < min(MIN_SLOTS, n_snap * nb):
            fail(f"flow.pool_mb={pool_mb}: too small, the pool needs at least "
                 f"{MIN_SLOTS * block_bytes / 2 ** 20:.2f} MB ({MIN_SLOTS} blocks of {block_bytes} bytes)")
        self.reader = reader
        self.first_snapshot = first_snapshot
        self.times = times
        self.n_blocks = nb
        self.pool = np.zeros((n_slots, P, P, P, 3), np.float32)
        self.slot_table = np.full((n_snap, nb), -1, np.int32)
        self.slot_key = np.full(n_slots, -1, np.int64)
        self.stamps = np.zeros(n_slots, np.int64)
        self.stamp = 1
        self.loads = 0

    @property
    def n_slots(self) -> int:
        return self.pool.shape[0]

    def tick(self) -> int:
        self.stamp += 1
        return self.stamp

    def ensure(self, keys: np.ndarray) -> None:
        """Make every (snapshot * nb + block) key in ``keys`` (unique, ≤ n_slots) resident."""
        nb = self.n_blocks
        snaps, blocks = np.divmod(keys, nb)
        missing = np.sort(keys[self.slot_table[snaps, blocks] < 0])
        if len(missing) == 0:
            return
        free = np.flatnonzero(self.slot_key < 0)
        if len(free) < len(missing):
            resident = self.slot_table[snaps, blocks]
            evictable_mask = self.slot_key >= 0
            evictable_mask[resident[resident >= 0]] = False  # pinned: needed by this batch
            evictable = np.flatnonzero(evictable_mask)
            need = len(missing) - len(free)
            if need < len(evictable):  # the `need` least recently used (O(n_slots), no full sort)
                evictable = evictable[np.argpartition(self.stamps[evictable], need - 1)[:need]]
            victims = evictable[:need]
            vs, vb = np.divmod(self.slot_key[victims], nb)
            self.slot_table[vs, vb] = -1
            self.slot_key[victims] = -1
            free = np.concatenate([free, victims])
        slots = free[:len(missing)]
        snaps, blocks = np.divmod(missing, nb)
        cuts = np.flatnonzero(np.diff(snaps)) + 1  # keys are sorted: one run per snapshot file
        for lo, hi in zip(np.r_[0, cuts].tolist(), np.r_[cuts, len(missing)].tolist()):
            s = int(snaps[lo])
            bad = self.reader.read_many(self.first_snapshot + s, blocks[lo:hi], self.pool, slots[lo:hi])
            if bad >= 0:
                self.slot_table[snaps[lo:hi], blocks[lo:hi]] = -1
                path = block_file(self.reader.blocks_dir, self.first_snapshot + s)
                fail(f"{path}: block {int(blocks[lo + bad])} has non-finite velocity at t={self.times[s]:g}")
        self.slot_table[snaps, blocks] = slots
        self.slot_key[slots] = missing
        self.stamps[slots] = self.stamp
        self.loads += len(missing)
