"""``BlockFlow``: the env's flow read from the bounded block pool, for splits too large for memory.

It has the geometry attributes of :class:`~urbannav_cli.flow.dense.DenseFlow` (``origin``,
``spacing``, ``t0``, ``dt``, ``first_snapshot``, ``n_times``, ``t_end``, ``lower``, ``upper``) and
gives the same numbers, bit for bit: numba kernels sample it through
:func:`~urbannav_cli.flow.block_kernels.flow_sample` with :attr:`kernel_source`, which reads each
query from the block owning its cell (docs/architecture.md, "Flow sources").

It implements the flow-source protocol (``source.py``) for real. Before a kernel runs
(:meth:`run_resident`), :meth:`prepare` makes the blocks of the coming queries resident: every
block within ``reach`` of each position at every snapshot of the time stencil over the coming
interval (one small numba call; nothing to do in a warm pool). When a step is done, :meth:`prefetch` reserves
slots for the blocks the caller expects next (the env's next step, from where each UAV now is, and
its flow patch around where it is predicted to end) and reads them on a background thread while the
policy runs, so the steady state seldom waits on disk. A query that still finds a block missing (a
flow faster than the reach assumed) sets :attr:`flag`; :meth:`run_resident` then lets the caller discard
the kernel's results, calls :meth:`prepare` with a larger reach and reruns, so results never depend on
what was resident.

Pickling is by reference: a BlockFlow pickles as its FlowField (the index path and open arguments,
``field.py``), its wind scale and, for a steady variant, its one snapshot's blocks; it is opened again,
with an empty pool, where it is unpickled. The dense split of :func:`open_flow` pickles as its index and
split, and is mapped from a file shared by every process that unpickles it (``dense_cache.py``).
"""

from __future__ import annotations

import math
from concurrent.futures import Future, ThreadPoolExecutor

import numpy as np

from ..common.errors import fail
from ..common.sizes import dense_split_mb, fits_dense
from . import block_kernels as bk
from .dense import DenseFlow, with_recipe
from .dense_cache import cache_key, mapped_split
from .field import FlowField, check_digest
from .pool import BlockPool
from .source import MISS_RETRIES, AheadFn, NeighbourhoodFn



def axis_reach(reach) -> np.ndarray:
    """A reach (h) as float64 (3,) per axis x, y, z: one number is the same along every axis."""
    return np.ascontiguousarray(np.broadcast_to(np.asarray(reach, np.float64), (3,)))


def row_reach(reach, n: int) -> np.ndarray:
    """A reach (h) as float64 (n, 3), per position and axis x, y, z: one number, a (3,) per axis or an
    (n, 3) per position."""
    return np.ascontiguousarray(np.broadcast_to(np.asarray(reach, np.float64), (n, 3)))


def dense_megabytes(field: FlowField) -> float:
    """MB (2**20 bytes) of the split as one float32 (T, nx, ny, nz, 3) array."""
    first, stop = field.snapshot_range
    return dense_split_mb(stop - first, field.index.layout.shape)


class SnapshotArray:
    """Read-only stand-in for ``DenseFlow.data`` (T, nx, ny, nz, 3): ``a[n]`` or ``a[n, ...]`` assembles
    split-local snapshot n from its blocks (one snapshot is small); the whole array is refused."""

    def __init__(self, flow: "BlockFlow"):
        self._flow = flow
        self.shape = (flow.n_times, *flow.field.index.layout.shape, 3)
        self.dtype = np.dtype(np.float32)
        self.ndim = 5

    def __len__(self) -> int:
        return self.shape[0]

    def __getitem__(self, key):
        head, rest = (key[0], key[1:]) if isinstance(key, tuple) else (key, ())
        if not isinstance(head, (int, np.integer)):
            self._refuse(f"indexing by {type(head).__name__}")
        n = int(head) + (self.shape[0] if int(head) < 0 else 0)
        if not 0 <= n < self.shape[0]:
            fail(f"BlockFlow: snapshot {int(head)} outside the split's {self.shape[0]} snapshots")
        grid = self._flow.snapshot(n)
        return grid[rest] if rest else grid

    def _refuse(self, what: str):
        self._flow.refuse_whole_split(what)

    def __array__(self, dtype=None, copy=None):
        self._refuse("this consumer")


class BlockFlow:
    """The flow of one split served from the FlowField's block pool (see the module docstring)."""

    bounded_residency = True  # a kernel reads only the blocks its neighbourhood made resident (source.py)

    def __init__(self, field: FlowField, dense_max_mb: float, pool: BlockPool | None = None):
        lay = field.index.layout
        self.field = field
        self.pool = field.pool if pool is None else pool  # another pool: a steady variant (steady())
        self.origin = np.asarray(lay.origin, np.float64)
        self.spacing = np.asarray(lay.spacing, np.float64)
        first, stop = field.snapshot_range
        self.first_snapshot = first
        self.n_times = stop - first
        self.t0 = float(field.index.times[first])
        self.dt = float(field.index.dt)
        self.dense_max_mb = float(dense_max_mb)
        self.dense_mb = dense_megabytes(field)
        self.fg = bk.pack_geometry(self.origin, self.spacing, self.t0, self.dt)
        self.gp = bk.pack_grid(lay.shape, lay.blocks_per_axis, lay.size, self.n_times)
        self.block_int = np.ascontiguousarray(field.block_int)
        self.flag = np.zeros(1, np.int64)
        n_keys = self.pool.slot_table.size
        self._seen = np.zeros(n_keys, np.int64)
        self._missing = np.empty(n_keys, np.int64)
        self._executor: ThreadPoolExecutor | None = None
        self._inflight: Future[None] | None = None  # the prefetch being read on the executor
        # largest flow speed |u| and largest |u|, |v|, |w| (U_inf) at the points of the blocks read so far
        self.flow_peak = np.zeros(4)
        self.counts = {"needed": 0, "hits": 0, "stall_loads": 0, "prefetch_loads": 0, "prepares": 0, "step_retries": 0}
        self.data = SnapshotArray(self)

    def __reduce__(self):
        steady = None if self.pool is self.field.pool else self.pool.pool  # a steady variant's own blocks
        return reopen_block_flow, (self.field, self.dense_max_mb, float(self.pool.scale), steady)

    def refuse_whole_split(self, what: str):
        """The one-line error for a consumer ``what`` that needs the whole split as one array."""
        fail(f"{self.field.index.blocks_dir}: {what} needs the whole {self.field.split} split in memory "
             f"({self.dense_mb:.0f} MB > flow.dense_max_mb={self.dense_max_mb:g}); raise flow.dense_max_mb")

    # ---- DenseFlow's geometry ------------------------------------------------------------------
    @property
    def t_end(self) -> float:
        return self.t0 + (self.n_times - 1) * self.dt

    @property
    def lower(self) -> np.ndarray:
        return self.origin.copy()

    @property
    def upper(self) -> np.ndarray:
        return self.origin + self.spacing * (np.asarray(self.field.index.layout.shape) - 1)

    @property
    def kernel_source(self) -> tuple:
        """The tuple the numba kernels sample (``data`` argument of :func:`block_kernels.flow_sample`)."""
        return (self.pool.pool, self.pool.slot_table, self.block_int, self.gp, self.flag)

    @property
    def block_bytes(self) -> int:
        return self.pool.pool[0].nbytes

    def u_bound(self) -> float:
        """The flow speed (U_inf) a step's reach allows for: the largest |u| at the grid points read so
        far. Not a strict bound (the cubic interpolants can overshoot their points a little): a faster
        query misses and the env reruns the step with a doubled reach, so results never depend on it."""
        return float(self.flow_peak[0])

    def component_bound(self) -> np.ndarray:
        """The largest |u|, |v|, |w| (U_inf, float64 (3,)) at the grid points read so far: how far the
        flow can carry a UAV along each axis per unit time (as loose as :meth:`u_bound`)."""
        return self.flow_peak[1:].copy()

    # ---- residency -----------------------------------------------------------------------------
    def blocks_within(self, reach) -> int:
        """Most blocks the cells within ``reach`` (h; one number, or (3,) per axis) of one position can span."""
        lay = self.field.index.layout
        reach = axis_reach(reach)
        n = 1
        for a in range(3):
            cells = 2.0 * reach[a] / lay.spacing[a] + 2
            n *= min(int(math.ceil(cells / lay.size)) + 1, lay.blocks_per_axis[a])
        return n

    def levels_within(self, t_span: float) -> int:
        """Most snapshots the cubic time stencil reads over an interval of ``t_span``."""
        return min(self.n_times, int(math.ceil(t_span / self.dt)) + 4)

    def check_capacity(self, n_queries: int, reach, t_span: float, what: str) -> None:
        """Refuse, before the first read, a pool smaller than one time level of the blocks ``n_queries``
        positions can touch within ``reach`` (the most blocks one snapshot of a step can need). A pool
        between that and a whole step's need (× the stencil's snapshots) fails later, at the step
        that does not fit, also naming its size: the real working set is usually far smaller."""
        lay = self.field.index.layout
        per_level = min(lay.n_blocks, n_queries * self.blocks_within(reach))
        if per_level > self.pool.n_slots:
            fail(f"flow.pool_mb={self.pool.n_slots * self.block_bytes / 2 ** 20:g}: too small for {what}: one "
                 f"time level of the blocks they can touch in a step is {per_level} blocks; the pool needs at "
                 f"least {per_level * self.block_bytes / 2 ** 20:.2f} MB (a whole step up to "
                 f"{per_level * self.levels_within(t_span) * self.block_bytes / 2 ** 20:.2f} MB)")

    def _join(self) -> None:
        if self._inflight is not None:
            job, self._inflight = self._inflight, None
            job.result()  # re-raises the reader's one-line error on this thread

    def prepare(self, rows: np.ndarray, pos: np.ndarray, time: np.ndarray, reach, t_span: float) -> None:
        """Make resident the blocks rows ``rows`` of ``pos`` (n, ≥3) at ``time`` (n,) can read within
        ``reach`` (h; one number, (3,) per axis x, y, z, or (n, 3) per row and axis) over
        [time, time + t_span], reading the missing ones now (stall loads)."""
        self._join()
        pool = self.pool
        rows = np.ascontiguousarray(rows, np.int64)
        tick = pool.tick()
        needed, n_missing = bk.neighbourhood_keys(rows, pos, time, self.fg, self.gp, row_reach(reach, len(pos)), 0.0,
                                                  float(t_span), pool.slot_table, pool.stamps, tick, self._seen,
                                                  self._missing)
        c = self.counts
        c["prepares"] += 1
        c["needed"] += needed
        c["hits"] += needed - n_missing
        if n_missing:
            keys = np.sort(self._missing[:n_missing])
            slots = pool.reserve(keys, tick)
            self.flow_peak = np.maximum(self.flow_peak, pool.fill(keys, slots))
            pool.publish(keys, slots)
            c["stall_loads"] += n_missing

    def run_resident(self, kernel, neighbourhood: NeighbourhoodFn, count_retries: bool = True) -> None:
        """Run ``kernel()`` on the blocks of ``neighbourhood(attempt, bound)`` made resident (:meth:`prepare`;
        ``bound`` :meth:`component_bound`), rerunning it while a query met a block that was not, at most
        :data:`~urbannav_cli.flow.source.MISS_RETRIES` tries (the caller widens the neighbourhood per try and
        undoes a failed try's writes); a rerun counts in ``flow_step_retries`` when ``count_retries``.
        Still missing after the last try: the one-line error naming the blocks directory."""
        for attempt in range(MISS_RETRIES):
            if attempt and count_retries:
                self.counts["step_retries"] += 1
            rows, pos, time, reach, t_span = neighbourhood(attempt, self.component_bound())
            self.prepare(rows, pos, time, reach, t_span)
            kernel()
            if not self.missed():
                return
        fail(f"{self.field.index.blocks_dir}: the env's flow queries still miss blocks after "
             f"{MISS_RETRIES} larger prefetches (position or time outside the grid?)")

    def missed(self) -> bool:
        """True (and the flag cleared) if a kernel since the last call met a block that was not resident."""
        if not self.flag[0]:
            return False
        self.flag[0] = 0
        return True

    def prefetch(self, ahead: AheadFn) -> None:
        """Start reading what ``ahead(bound)`` (``bound`` :meth:`component_bound`) expects next,
        ``(rows, time, requests)``, on the prefetch thread (:meth:`read_ahead`)."""
        rows, time, requests = ahead(self.component_bound())
        self.read_ahead(rows, time, requests)

    def read_ahead(self, rows: np.ndarray, time: np.ndarray, requests) -> None:
        """Start reading on the prefetch thread, as far as the pool has room without evicting what the
        last :meth:`prepare` pinned, the blocks of each neighbourhood ``(pos, t_ahead, reach, t_span)`` of
        ``requests``: those within ``reach`` of ``pos[rows]`` (k, ≥3) over [time + t_ahead, time + t_ahead
        + t_span]. Returns at once; the next :meth:`prepare` waits for the reads to land."""
        self._join()
        pool = self.pool
        rows = np.ascontiguousarray(rows, np.int64)
        tick = pool.stamp  # the last prepare's: its blocks stay pinned, resident ones met here join them
        n_ahead = 0
        for pos, t_ahead, reach, t_span in requests:  # a key met by an earlier request is not listed again
            n_ahead += bk.neighbourhood_keys(rows, pos, time, self.fg, self.gp, row_reach(reach, len(pos)), float(t_ahead),
                                             float(t_span), pool.slot_table, pool.stamps, tick, self._seen,
                                             self._missing[n_ahead:])[1]
        if not n_ahead:
            return
        keys = np.sort(self._missing[:n_ahead])
        slots = pool.reserve(keys, tick, limit=pool.n_slots)
        if len(slots):
            self._inflight = self._prefetcher().submit(self._prefetch, keys[:len(slots)], slots)

    def _prefetcher(self) -> ThreadPoolExecutor:
        if self._executor is None:
            self._executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="urbannav-prefetch")
        return self._executor

    def _prefetch(self, keys: np.ndarray, slots: np.ndarray) -> None:
        peak = self.pool.fill(keys, slots)
        self.pool.publish(keys, slots)
        self.flow_peak = np.maximum(self.flow_peak, peak)
        self.counts["prefetch_loads"] += len(slots)

    def stats(self) -> dict:
        """Counters since opening: ``flow_hit_rate`` (blocks needed by a step that were resident when it
        was prepared, prefetched ones included), stall and prefetch loads, steps rerun on a wider box
        after a miss, pool size and fill (MB)."""
        c = self.counts
        return {"flow_hit_rate": c["hits"] / max(c["needed"], 1), "flow_stall_loads": c["stall_loads"],
                "flow_prefetch_loads": c["prefetch_loads"], "flow_step_retries": c["step_retries"],
                "flow_pool_mb": self.pool.n_slots * self.block_bytes / 2 ** 20,
                "flow_resident_mb": int(np.count_nonzero(self.pool.slot_key >= 0)) * self.block_bytes / 2 ** 20}

    # ---- queries outside the env ----------------------------------------------------------------
    def velocity(self, points, t) -> np.ndarray:
        """Velocity (n, 3) at ``points`` (n, 3) and time(s) ``t``: equal to ``DenseFlow.velocity``."""
        points = np.ascontiguousarray(np.atleast_2d(points), dtype=np.float64)
        times = np.ascontiguousarray(np.broadcast_to(np.asarray(t, np.float64), (points.shape[0],)))
        out = np.empty((points.shape[0], 3), np.float64)
        chunk = max(1, self.pool.n_slots // (8 * self.levels_within(0.0)))  # 8 blocks x 4 levels per point, at most
        for lo in range(0, len(points), chunk):
            sl = slice(lo, lo + chunk)
            self.prepare(np.arange(len(points[sl])), points[sl], times[sl], 0.0, 0.0)
            bk.block_velocity_batch(*self.kernel_source, self.fg, points[sl], times[sl], out[sl])
        if self.missed():
            fail("BlockFlow.velocity: a block was not resident after prepare (a bug)")
        return out

    def snapshot(self, n: int) -> np.ndarray:
        """Split-local snapshot ``n`` assembled from its blocks, float32 (nx, ny, nz, 3), times the
        pool's velocity scale (:meth:`scaled`)."""
        self._join()
        if self.pool is not self.field.pool:  # a steady variant: its own blocks, the same at every time
            if not 0 <= int(n) < self.n_times:
                fail(f"BlockFlow: snapshot {int(n)} outside the split's {self.n_times} snapshots")
            grid = np.empty((*self.field.index.layout.shape, 3), np.float32)
            self.field.assemble_blocks(self.pool.pool, grid)
            return grid
        grid = self.field.snapshot(self.first_snapshot + int(n))
        if self.pool.scale != 1:
            grid *= self.pool.scale
        return grid

    def scaled(self, scale: float) -> BlockFlow:
        """This flow with its velocity multiplied by ``scale`` (a stronger or weaker wind, mean and
        gusts alike): every block is scaled as the pool reads it, in float32, so the numbers are the
        bits of the dense split scaled elementwise. Called on a fresh flow, before its first read."""
        self._join()
        self.pool.set_scale(scale)
        return self

    # ---- steady variants (the flow-influence diagnostic) ---------------------------------------
    @property
    def blocks_shape(self) -> tuple:
        """Shape of one snapshot's blocks: (n_blocks, P, P, P, 3)."""
        return (self.field.index.layout.n_blocks, *self.pool.pool.shape[1:])

    def steady(self, blocks: np.ndarray) -> BlockFlow:
        """A steady flow on this flow's grid, time axis and split whose every snapshot holds ``blocks``
        float32 (:attr:`blocks_shape`), all resident in a pool of its own (nothing is read from disk,
        this flow's pool is untouched). Its numbers are those of the dense split with every snapshot
        replaced by the grid the blocks hold, bit for bit: the kernels read the same values at every
        time level either way. Memory: one snapshot's blocks."""
        self._join()
        blocks = np.ascontiguousarray(blocks, np.float32)
        if blocks.shape != self.blocks_shape:
            fail(f"BlockFlow.steady: blocks of shape {blocks.shape}, this layout's are {self.blocks_shape}")
        pool = BlockPool.resident(blocks, self.n_times, self.first_snapshot, self.field.index.times)
        flow = BlockFlow(self.field, self.dense_max_mb, pool)
        rows = blocks.reshape(blocks.shape[0], -1)
        if bk.scan_rows(rows, np.arange(blocks.shape[0], dtype=np.int64), flow.flow_peak) >= 0:
            fail("BlockFlow.steady: non-finite velocity in the steady blocks")
        return flow

    def time_mean_blocks(self) -> np.ndarray:
        """The blocks of the split's time-mean field, float32 :attr:`blocks_shape`: summed in float64
        over the snapshots in order and divided by their count (the bits of numpy's
        ``data.mean(axis=0, dtype=float64)`` on the dense split), one snapshot's blocks in memory at a time."""
        self._join()
        total = np.zeros(self.blocks_shape, np.float64)
        for n in range(self.n_times):
            total += self.field.snapshot_blocks(self.first_snapshot + n)
        return (total / self.n_times).astype(np.float32)

    def close(self) -> None:
        self._join()
        if self._executor is not None:
            self._executor.shutdown()
            self._executor = None
        if self.pool is self.field.pool:  # a steady variant shares the real flow's field: left open
            self.field.close()


def open_flow(index_dir, split: str, cfg: dict, copies: int = 1):
    """The split's flow: a :class:`DenseFlow` when ``copies`` of it fit ``flow.dense_max_mb``
    (:func:`~urbannav_cli.common.sizes.fits_dense`), else a :class:`BlockFlow` on a pool of ``flow.pool_mb``."""
    limit = float(cfg["flow"]["dense_max_mb"])
    field = FlowField.open(index_dir, split=split, cfg=cfg, cache=False)
    if fits_dense(cfg, dense_megabytes(field), copies):
        try:
            flow = field.dense()
        finally:
            field.close()
        return with_recipe(flow, open_dense_split, *dense_reference(field))
    return BlockFlow(field, limit)


def dense_reference(field: FlowField) -> tuple:
    """What :func:`open_dense_split` needs to open ``field``'s dense split again: index and blocks
    directories, split and the index file's sha256."""
    index_dir, split, *_, blocks_dir, digest = field.reference
    return index_dir, split, blocks_dir, digest


def open_dense_split(index_dir: str, split: str, blocks_dir: str, digest: str) -> DenseFlow:
    """The dense split of :func:`open_flow`, opened again where it is unpickled: mapped read-only from the
    shared cache file (``dense_cache.py``), assembled there from the blocks by the first process; refused
    if the index changed since it was pickled. Its pickle is the same reference."""
    check_digest(index_dir, digest, f"the {split} split")
    field = FlowField.open(index_dir, split=split, cache=False, blocks_dir=blocks_dir)
    try:
        first, stop = field.snapshot_range
        data = mapped_split(cache_key(digest, first, stop), field.dense_shape(),
                            lambda out: field.dense(out=out))
        flow = field.dense_flow(data, first)
    finally:
        field.close()
    return with_recipe(flow, open_dense_split, index_dir, split, blocks_dir, digest)


def reopen_block_flow(field: FlowField, dense_max_mb: float, scale: float, steady) -> BlockFlow:
    """A pickled :class:`BlockFlow` opened again on ``field`` (itself reopened): its wind ``scale`` and,
    for a steady variant, the ``steady`` blocks it holds."""
    flow = BlockFlow(field, dense_max_mb)
    if steady is not None:
        return flow.steady(steady)
    return flow.scaled(scale) if scale != 1 else flow


def require_dense(flow, what: str):
    """``flow`` itself when its split is in memory (a DenseFlow); for a :class:`BlockFlow`, the one-line
    error naming ``what``, the consumer that needs the whole split as one array (the clairvoyant
    Zermelo model, the influence diagnostic's steady fields, a scaled wind), and the key to raise."""
    if isinstance(flow, BlockFlow):
        flow.refuse_whole_split(what)
    return flow
