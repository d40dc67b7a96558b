"""A bounded LRU pool of blocks in memory, filled on demand from the block files."""

from __future__ import annotations

import numpy as np

from ..blocks.store import BlockFileReader, block_file
from ..common.errors import UrbannavError, fail
from .block_kernels import scan_rows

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
        self.reader: BlockFileReader | None = reader  # None: a resident pool (never reads)
        self.first_snapshot = first_snapshot
        self.times = times
        self.n_blocks = nb
        self.pool = np.zeros((n_slots, P, P, P, 3), np.float32)
        self.slot_table = np.full((n_snap, nb), -1, np.int32)
        self.slot_key = np.full(n_slots, -1, np.int64)
        self.stamps = np.zeros(n_slots, np.int64)
        self.stamp = 1
        self.loads = 0
        self.scale = np.float32(1.0)  # velocity factor applied to every block as it is read (set_scale)

    def set_scale(self, scale: float) -> None:
        """Multiply every block read from now on by ``scale`` (float32, elementwise: the same bits as
        scaling the dense split). Only before the first read, so that no resident block is unscaled."""
        if self.loads or np.any(self.slot_key >= 0):
            fail(f"BlockPool.set_scale({scale:g}): {self.loads} blocks already read unscaled (a bug: scale first)")
        self.scale = np.float32(scale)

    @classmethod
    def resident(cls, blocks: np.ndarray, n_snap: int, first_snapshot: int, times: np.ndarray) -> BlockPool:
        """A pool that holds every (snapshot, block) pair from the start and never reads: each of the
        ``n_snap`` snapshots maps to the same ``blocks`` float32 (n_blocks, P, P, P, 3), a steady flow."""
        pool = cls.__new__(cls)
        nb = blocks.shape[0]
        pool.reader = None
        pool.first_snapshot = first_snapshot
        pool.times = times
        pool.n_blocks = nb
        pool.pool = np.ascontiguousarray(blocks, np.float32)
        pool.slot_table = np.ascontiguousarray(np.broadcast_to(np.arange(nb, dtype=np.int32), (n_snap, nb)))
        pool.slot_key = np.arange(nb, dtype=np.int64)
        pool.stamps = np.zeros(nb, np.int64)
        pool.stamp = 1
        pool.loads = 0
        pool.scale = np.float32(1.0)
        return pool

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
        resident = self.slot_table[snaps, blocks]
        missing = np.sort(keys[resident < 0])
        if len(missing) == 0:
            return
        protect = self.tick()
        self.stamps[resident[resident >= 0]] = protect  # pinned: needed by this batch
        slots = self.reserve(missing, protect)
        self.fill(missing, slots)
        self.publish(missing, slots)

    def reserve(self, keys: np.ndarray, protect: int, limit: int | None = None) -> np.ndarray:
        """Slots for the sorted, non-resident ``keys``: free slots first, then the least recently used
        slots stamped before ``protect`` (those are evicted). Fails if they are too few, unless ``limit``
        is given: then at most that many (and no more than can be had) are reserved, for ``keys[:len]``.
        Reserved slots belong to their key (``slot_key``) but are not in ``slot_table`` until published.
        Never called while a :meth:`fill` is in flight on another thread (the caller joins it first)."""
        need = len(keys) if limit is None else min(len(keys), limit)
        free = np.flatnonzero(self.slot_key < 0)
        if len(free) < need:
            evictable = np.flatnonzero((self.slot_key >= 0) & (self.stamps < protect))
            more = need - len(free)
            if more < len(evictable):  # the `more` least recently used (O(n_slots), no full sort)
                evictable = evictable[np.argpartition(self.stamps[evictable], more - 1)[:more]]
            if len(evictable) < more and limit is None:
                need_mb = (len(keys) + int(np.count_nonzero(self.stamps >= protect))) * self.pool[0].nbytes / 2 ** 20
                fail(f"flow.pool_mb: the pool holds {self.n_slots} blocks "
                     f"({self.n_slots * self.pool[0].nbytes / 2 ** 20:.1f} MB), this step needs {need_mb:.1f} MB")
            victims = evictable[:more]
            vs, vb = np.divmod(self.slot_key[victims], self.n_blocks)
            self.slot_table[vs, vb] = -1
            self.slot_key[victims] = -1
            free = np.concatenate([free, victims])
        slots = free[:need]
        self.slot_key[slots] = keys[:len(slots)]
        return slots

    def fill(self, keys: np.ndarray, slots: np.ndarray) -> np.ndarray:
        """Read the sorted ``keys`` into their reserved ``slots``; returns the largest speed and the
        largest |u|, |v|, |w| read (float64 (4,), U_inf).

        Safe on a second thread (no numba thread pool). A missing, unreadable or changed block file or
        a non-finite value is a one-line error naming the file, block and snapshot; the slots are then
        released."""
        reader = self.reader
        assert reader is not None, "a resident BlockPool holds every block: nothing is read"
        nb = self.n_blocks
        snaps, blocks = np.divmod(keys, nb)
        cuts = np.flatnonzero(np.diff(snaps)) + 1  # keys are sorted: one run per snapshot file
        peak = np.zeros(4)
        for lo, hi in zip(np.r_[0, cuts].tolist(), np.r_[cuts, len(keys)].tolist()):
            s = int(snaps[lo])
            snapshot = self.first_snapshot + s
            where = f"block {int(blocks[lo])} of snapshot {snapshot} (t={self.times[s]:g})"
            try:
                rows = reader.read_raw(snapshot, blocks[lo:hi], self.pool, slots[lo:hi])
            except UrbannavError as exc:
                self.slot_key[slots] = -1
                fail(f"{exc}; needed for {where}")
            if self.scale != 1:
                self.pool[slots[lo:hi]] *= self.scale
            bad = scan_rows(rows, np.ascontiguousarray(slots[lo:hi], np.int64), peak)
            if bad >= 0:
                self.slot_key[slots] = -1
                path = block_file(reader.blocks_dir, snapshot)
                fail(f"{path}: block {int(blocks[lo + bad])} of snapshot {snapshot} has non-finite velocity "
                     f"at t={self.times[s]:g}")
        return peak

    def publish(self, keys: np.ndarray, slots: np.ndarray) -> None:
        """Enter filled ``slots`` into the slot table (after :meth:`fill`)."""
        snaps, blocks = np.divmod(keys[:len(slots)], self.n_blocks)
        self.stamps[slots] = self.stamp
        self.slot_table[snaps, blocks] = slots
        self.loads += len(slots)
