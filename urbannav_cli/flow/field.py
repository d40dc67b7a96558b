"""FlowField: u(x, y, z, t) from the overlapping blocks (paper, Algorithms 1 and 2).

Tricubic Catmull-Rom in space inside each block that contains the point, inverse-distance blend
when several do (nearest block otherwise), Catmull-Rom cubic over the 4 bracketing snapshots in
time, a quantised (t, position) cache, and a bounded LRU pool of blocks loaded on demand.

A FlowField pickles by reference: as the arguments it was opened with and the sha256 of its index file.
It is opened again where it is unpickled (an empty pool and cache: the same numbers, which never depend
on what is resident or cached), and refused with a one-line error if the index changed in between.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np

from ..blocks.index import INDEX_FILE, BlockIndex, load_index
from ..blocks.store import BlockFileReader, block_file
from ..blocks.layout import scatter_blocks
from ..common.config import defaults
from ..common.errors import fail
from . import block_kernels as bk
from .dense import DenseFlow
from .kernels import SORT_MIN, locality_order
from .pool import BlockPool

SPLITS = ("train", "test", "all")
MODES = ("tricubic", "trilinear")


class FlowField:
    """Velocity (U_inf) at positions (h) and times (h/U_inf), restricted to one snapshot split.

    **Split rule.** A field opened with ``split="train"`` never reads a snapshot outside the train
    range: the time stencil is clamped to the split's own snapshots, and a time before the split's
    first snapshot or after its last is clamped to that snapshot's time (an episode running past
    the end of its split sees the last snapshot frozen). A time outside the *whole dataset*
    ``[times[0], times[-1]]`` is clamped the same way, or raises a one-line error if the field was
    opened with ``strict=True``. NaN times and NaN positions always raise. Positions outside the
    domain are clamped.

    **Cache.** With ``flow.cache_size > 0`` a query is snapped to its bucket (t and position rounded
    to ``flow.cache_precision`` decimals) and the interpolant at the bucket point is cached, so
    results never depend on query order; the error is at most the interpolant's change over half
    a bucket. ``cache=False`` (or size 0) gives the exact interpolant at the query point.

    **Modes.** ``tricubic``: Catmull-Rom in x, y, z and t. ``trilinear``: linear in x, y, z and t.

    **Lookup.** ``lookup="regular"`` finds the containing blocks in O(1) from the regular layout;
    ``lookup="kdtree"`` takes the ``flow.k_neighbors`` nearest block centers from the cKDTree.
    Both give identical numbers.
    """

    def __init__(self, index: BlockIndex, split: str, pool_mb: float, mode: str, cache: bool,
                 cfg_flow: dict, strict: bool, lookup: str):
        if split not in SPLITS:
            fail(f"FlowField split {split!r}: expected one of {', '.join(SPLITS)}")
        if mode not in MODES:
            fail(f"FlowField mode {mode!r}: expected one of {', '.join(MODES)}")
        if lookup not in ("regular", "kdtree"):
            fail(f"FlowField lookup {lookup!r}: expected regular or kdtree")
        self.index = index
        self.split = split
        # what open() needs to open this field again where it is unpickled (__reduce__)
        self.reference = (str(Path(index.index_dir).resolve()), split, float(pool_mb), mode, bool(cache),
                          dict(cfg_flow), bool(strict), lookup, str(Path(index.blocks_dir).resolve()),
                          index_digest(index.index_dir))
        self.mode = mode
        self.strict = strict
        self.lookup = lookup
        self.k_neighbors = int(cfg_flow["k_neighbors"])
        first, stop = (int(v) for v in index.splits[split])
        self._first, self._stop = first, stop
        layout = index.layout
        self.reader = BlockFileReader(index.blocks_dir, list(range(first, stop)), layout,
                                      compressed=bool(index.compression),
                                      expected=index.expected_block_files(first, stop))
        self.pool = BlockPool(self.reader, first, stop - first, index.times[first:stop], pool_mb)
        precision = int(cfg_flow["cache_precision"])
        cache_size = int(cfg_flow["cache_size"]) if cache else 0
        self.fp = bk.pack_geometry(layout.origin, layout.spacing, index.times[first], index.dt, 10.0 ** precision)
        self.ip = bk.pack_grid(layout.shape, layout.blocks_per_axis, layout.size, stop - first,
                               linear=mode == "trilinear", cache_on=cache_size > 0)
        self.axis_bounds = layout.axis_bounds()
        self.block_int = np.ascontiguousarray(index.block_int)
        self.block_float = np.ascontiguousarray(index.block_float)
        self.ckeys = np.full((max(cache_size, 1), 4), bk.EMPTY_KEY, np.int64)
        self.cvals = np.zeros((max(cache_size, 1), 3), np.float64)
        self.counters = np.zeros(2, np.int64)  # cache hits, cache lookups
        self._origin = np.array(layout.origin, np.float64)
        self._spacing = np.array(layout.spacing, np.float64)
        self._shape = np.array(layout.shape, np.int64)
        self._no_cand = np.full((1, 1), -1, np.int64)
        # velocity_one's arguments around the pool stamp, bound once (the scalar call's fixed cost)
        self._scalar_head = (self.pool.pool, self.pool.slot_table, self.pool.stamps)
        self._scalar_tail = (self.block_int, self.block_float, self.axis_bounds, self.fp, self.ip, self.ckeys,
                             self.cvals, self.counters)
        self._no_nearest = np.full(1, -1, np.int64)

    # ------------------------------------------------------------------ construction
    @classmethod
    def open(cls, index_dir, split: str = "train", pool_mb: float | None = None, mode: str | None = None,
             cfg: dict | None = None, *, cache: bool = True, strict: bool = False, lookup: str = "regular",
             blocks_dir=None) -> "FlowField":
        """Open the index at ``index_dir`` (checked against its blocks) for one split.

        ``pool_mb``/``mode`` default to ``cfg["flow"]`` (packaged defaults if ``cfg`` is None).
        """
        flow_cfg = {**defaults()["flow"], **((cfg or {}).get("flow") or {})}
        index = load_index(Path(index_dir), blocks_dir)
        return cls(index, split, float(pool_mb if pool_mb is not None else flow_cfg["pool_mb"]),
                   mode or flow_cfg["mode"], cache, flow_cfg, strict, lookup)

    def __reduce__(self):
        return open_field, self.reference

    # ------------------------------------------------------------------ properties
    @property
    def times(self) -> np.ndarray:
        """Times (h/U_inf) of the split's snapshots, (T,)."""
        return self.index.times[self._first:self._stop]

    @property
    def snapshot_range(self) -> tuple[int, int]:
        """Global snapshot indices [first, stop) of the split."""
        return self._first, self._stop

    @property
    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Domain box (lower (3,), upper (3,)) in h; queries outside are clamped to it."""
        lay = self.index.layout
        lower = np.asarray(lay.origin, np.float64)
        return lower, lower + np.asarray(lay.spacing) * (np.asarray(lay.shape) - 1)

    @property
    def cache_hit_rate(self) -> float:
        """Cache hits / cache lookups since opening (0 if the cache is off or unused)."""
        return float(self.counters[0]) / max(int(self.counters[1]), 1)

    # ------------------------------------------------------------------ queries
    def _check_times(self, times: np.ndarray) -> None:
        if np.isnan(times).any():
            fail("FlowField: NaN query time")
        if self.strict:
            t_all = self.index.times
            bad = (times < t_all[0]) | (times > t_all[-1])
            if bad.any():
                fail(f"FlowField: time {times[bad][0]:g} outside the data [{t_all[0]:g}, {t_all[-1]:g}]")

    def velocity(self, points, t) -> np.ndarray:
        """Velocity (n, 3) float64 at ``points`` (n, 3) and time ``t`` (scalar or (n,)). Batched, numba."""
        points = np.ascontiguousarray(np.atleast_2d(points), dtype=np.float64)
        if points.ndim != 2 or points.shape[1] != 3:
            fail(f"FlowField.velocity: points must be (n, 3), got {points.shape}")
        n = points.shape[0]
        times = np.ascontiguousarray(np.broadcast_to(np.asarray(t, np.float64), (n,)))
        self._check_times(times)
        if np.isnan(points).any():
            row = int(np.argwhere(np.isnan(points))[0][0])
            fail(f"FlowField: NaN query position (point {row} of {n}: {points[row].tolist()})")
        out = np.empty((n, 3), np.float64)
        status = np.empty(n, np.int8)
        if n >= SORT_MIN:  # locality order: queries sharing blocks and snapshots run back to back
            todo = locality_order(points, times, self._origin, self._spacing, self._shape, self.fp[bk.F_T0],
                                  self.fp[bk.F_DT], int(self.ip[bk.I_NSNAP]), int(self.ip[bk.I_BLOCK]))
        else:
            todo = np.arange(n, dtype=np.int64)
        self._evaluate(points, times, todo, out, status)
        cache_on = bool(self.ip[bk.I_CACHE])
        if cache_on:
            self.counters[0] += int(np.count_nonzero(status == bk.CACHE_HIT))
            self.counters[1] += n
            bk.cache_insert(self.ckeys, self.cvals, self.fp, self.ip, points, times, out, status)
        return out

    def _candidates(self, points, times, todo):
        if self.lookup == "regular":
            return self._no_cand, self._no_nearest, False
        clamped = np.clip(points[todo], *self.bounds)
        k = min(self.k_neighbors, self.block_int.shape[0])
        _, idx = self.index.tree.query(clamped, k=k)
        idx = np.asarray(idx, np.int64).reshape(len(todo), k)
        nearest = np.ascontiguousarray(idx[:, 0])
        return np.ascontiguousarray(np.sort(idx, axis=1)), nearest, True

    def _evaluate(self, points, times, todo, out, status) -> None:
        """Evaluate ``todo``; load the blocks of the points that missed, in pool-sized chunks, and retry."""
        cand, nearest, use_tree = self._candidates(points, times, todo)
        pool = self.pool
        bk.evaluate_batch(pool.pool, pool.slot_table, pool.stamps, pool.tick(), self.block_int, self.block_float,
                          self.axis_bounds, self.fp, self.ip, cand, nearest, use_tree, self.ckeys, self.cvals,
                          points, times, todo, out, status)
        missed = np.flatnonzero(status[todo] == bk.MISSING)
        if len(missed) == 0:
            return
        retry = todo[missed]
        sub_cand = cand[missed] if use_tree else cand
        sub_nearest = nearest[missed] if use_tree else nearest
        mark = np.zeros(pool.slot_table.size, np.uint8)
        bk.mark_needed(self.block_int, self.block_float, self.axis_bounds, self.fp, self.ip, sub_cand, sub_nearest,
                       use_tree, points, times, retry, mark)
        unique = np.flatnonzero(mark)
        if len(unique) <= pool.n_slots:
            pool.ensure(unique)
            self._evaluate(points, times, retry, out, status)
        else:  # working set larger than the pool: chunks expected to fit (each splits again if not)
            n_chunks = min(len(retry), max(2, -(-2 * len(unique) // pool.n_slots)))
            for chunk in np.array_split(retry, n_chunks):
                self._evaluate(points, times, chunk, out, status)

    def velocity_at(self, x: float, y: float, z: float, t: float) -> np.ndarray:
        """Velocity (3,) at one point: the scalar convenience call (regular lookup, cache)."""
        if t != t or self.strict:
            self._check_times(np.array([t], np.float64))
        if x != x or y != y or z != z:
            fail(f"FlowField: NaN query position ({x}, {y}, {z})")
        u, v, w, st = bk.velocity_one(*self._scalar_head, self.pool.stamp, *self._scalar_tail, x, y, z, t)
        if st == bk.MISSING:
            return self.velocity(np.array([[x, y, z]]), t)[0]
        return np.array((u, v, w))

    # ------------------------------------------------------------------ whole snapshots
    def _check_range(self, first: int, stop: int) -> None:
        if not (self._first <= first < stop <= self._stop):
            fail(f"FlowField({self.split}): snapshots [{first}, {stop}) outside the split "
                 f"[{self._first}, {self._stop})")

    def snapshot_blocks(self, index: int) -> np.ndarray:
        """Every block of global snapshot ``index`` as stored, float32 (n_blocks, P, P, P, 3); a
        non-finite value is a one-line error naming the file, block and time."""
        self._check_range(int(index), int(index) + 1)
        blocks = self.reader._dataset(index)[...]
        if not np.isfinite(blocks).all():
            b = int(np.argwhere(~np.isfinite(blocks))[0][0])
            fail(f"{block_file(self.index.blocks_dir, index)}: block {b} has non-finite velocity at "
                 f"t={self.index.times[index]:g}")
        return blocks

    def assemble_blocks(self, blocks: np.ndarray, out: np.ndarray) -> None:
        """Write ``blocks`` (n_blocks, P, P, P, 3), one snapshot's blocks in this layout, into the grid ``out``."""
        ids = np.arange(self.index.layout.n_blocks, dtype=np.int64)
        scatter_blocks(blocks, ids, self.block_int[:, :3].copy(), self.block_int, out)

    def _assemble(self, index: int, out: np.ndarray) -> None:
        self.assemble_blocks(self.snapshot_blocks(index), out)

    def snapshot(self, i: int) -> np.ndarray:
        """Global snapshot ``i`` assembled from its blocks, float32 (nx, ny, nz, 3). Must lie in the split."""
        self._check_range(int(i), int(i) + 1)
        out = np.empty((*self.index.layout.shape, 3), np.float32)
        self._assemble(int(i), out)
        return out

    def dense_shape(self, first: int | None = None, stop: int | None = None) -> tuple:
        """Shape (T, nx, ny, nz, 3) of :meth:`dense` for snapshots [first, stop) (default the split)."""
        first = self._first if first is None else int(first)
        stop = self._stop if stop is None else int(stop)
        return (stop - first, *self.index.layout.shape, 3)

    def dense(self, first: int | None = None, stop: int | None = None, out: np.ndarray | None = None) -> DenseFlow:
        """The split's snapshots [first, stop) (global indices; default the whole split) in memory, or in
        ``out`` (float32 :meth:`dense_shape`, e.g. a memory-mapped file) when given."""
        first = self._first if first is None else int(first)
        stop = self._stop if stop is None else int(stop)
        self._check_range(first, stop)
        data = np.empty(self.dense_shape(first, stop), np.float32) if out is None else out
        for n in range(first, stop):
            self._assemble(n, data[n - first])
        return self.dense_flow(data, first)

    def dense_flow(self, data: np.ndarray, first: int) -> DenseFlow:
        """``data`` (float32 (T, nx, ny, nz, 3), snapshots from global index ``first``) as a DenseFlow on
        this field's grid and time axis."""
        lay = self.index.layout
        return DenseFlow(data, np.asarray(lay.origin, np.float64), np.asarray(lay.spacing, np.float64),
                         float(self.index.times[first]), self.index.dt, first)

    def close(self) -> None:
        self.reader.close()


def index_digest(index_dir) -> str:
    """sha256 of the index file of ``index_dir`` (it hashes the block files and block tables in turn)."""
    return hashlib.sha256((Path(index_dir) / INDEX_FILE).read_bytes()).hexdigest()


def open_field(index_dir: str, split: str, pool_mb: float, mode: str, cache: bool, cfg_flow: dict, strict: bool,
               lookup: str, blocks_dir: str, digest: str) -> FlowField:
    """Open a pickled :class:`FlowField` again (its ``reference``); refused if the index changed since."""
    check_digest(index_dir, digest, "a pickled FlowField")
    return FlowField.open(index_dir, split, pool_mb, mode, {"flow": cfg_flow}, cache=cache, strict=strict,
                          lookup=lookup, blocks_dir=blocks_dir)


def check_digest(index_dir, digest: str, what: str) -> None:
    """Refuse to reopen ``what`` from ``index_dir`` when its index file's sha256 is no longer ``digest``."""
    path = Path(index_dir) / INDEX_FILE
    try:
        now = index_digest(index_dir)
    except OSError as exc:
        fail(f"{path}: {what} cannot be opened again ({exc.strerror or exc})")
    if now != digest:
        fail(f"{path}: the index changed since {what} was pickled (sha256 {now[:12]}, pickled {digest[:12]})")
