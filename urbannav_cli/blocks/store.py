"""On-disk block format written by ``decompose`` and read by the FlowField pool.

``<blocks_dir>/blocks_%05d.h5`` (one file per global snapshot index) holds ``velocity``, float32
``(n_blocks, P, P, P, 3)``, chunked one block per chunk (optionally compressed), and attributes
``time``, ``index``. ``<blocks_dir>/layout.json`` holds the :class:`BlockLayout`, the compression and,
per file, its snapshot index, time, size and sha256 (the index copies these hashes and the
FlowField refuses a blocks directory whose ``layout.json`` disagrees).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import h5py
import numpy as np

from numba import njit, prange

from ..common.errors import fail
from ..common.jit import CHECKED
from ..common.manifest import VerifiedFiles
from .layout import BlockLayout

BLOCK_FILE_PATTERN = "blocks_{:05d}.h5"
LAYOUT_FILE = "layout.json"
# Before the synchronous reads of a batch, tell the kernel every run of blocks it is about to read
# (POSIX_FADV_WILLNEED), so that a cold page cache is filled by many reads in flight at once instead
# of one 33 KB read after another. Paper-local, 64 UAVs from a cold page cache, 3.7 GB of blocks
# (benchmarks/bench_cold_pool.py, passes alternating): the first 64 steps 30.5 / 29.7 s with the hints
# against 45.3 / 44.8 s without (1.50x); the reset before them 11.0 / 12.4 s against 9.5 / 10.0 s.
# Residency only: the same bytes land in the same slots.
READ_AHEAD_HINTS = hasattr(os, "posix_fadvise")
IOV_RUN = 512  # most pool slots filled by one os.preadv call (below the usual IOV_MAX of 1024)


def block_file(blocks_dir: Path, index: int) -> Path:
    return Path(blocks_dir) / BLOCK_FILE_PATTERN.format(index)


def write_block_file(path: Path, blocks: np.ndarray, time: float, index: int, compression: str | None) -> None:
    """Write one snapshot's blocks (nb, P, P, P, 3) float32, one block per HDF5 chunk."""
    kw = dict(track_times=False, chunks=(1, *blocks.shape[1:]))
    if compression:
        kw.update(compression=compression, shuffle=True)
    with h5py.File(path, "w") as f:
        f.create_dataset("velocity", data=blocks, **kw)
        f.attrs["time"] = float(time)
        f.attrs["index"] = int(index)


def write_layout(blocks_dir: Path, layout: BlockLayout, compression: str | None, files: list[dict]) -> None:
    meta = {"shape": list(layout.shape), "origin": list(layout.origin), "spacing": list(layout.spacing),
            "size": layout.size, "compression": compression, "files": files}
    (Path(blocks_dir) / LAYOUT_FILE).write_text(json.dumps(meta, indent=1) + "\n")


def read_layout(blocks_dir: Path) -> tuple[BlockLayout, dict]:
    """The layout and raw metadata of a blocks directory; one-line error if absent or malformed."""
    path = Path(blocks_dir) / LAYOUT_FILE
    if not path.exists():
        fail(f"{path}: blocks layout not found (is {blocks_dir} a `urbannav decompose` output?)")
    try:
        meta = json.loads(path.read_text())
        layout = BlockLayout(tuple(meta["shape"]), tuple(meta["origin"]), tuple(meta["spacing"]), int(meta["size"]))
        files = meta["files"]
    except (ValueError, KeyError, TypeError) as exc:
        fail(f"{path}: malformed blocks layout ({exc})")
    if not files:
        fail(f"{path}: lists no block files")
    return layout, meta


@njit(parallel=True, **CHECKED)
def first_nonfinite(dest, slots):
    """First row q of ``slots`` whose block ``dest[slots[q]]`` (float32 rows) holds a non-finite value, or -1."""
    first_bad = slots.shape[0]
    for q in prange(slots.shape[0]):
        row = dest[slots[q]]
        for e in range(row.shape[0]):
            if not np.isfinite(row[e]):
                first_bad = min(first_bad, q)
                break
    return first_bad if first_bad < slots.shape[0] else -1


class BlockFileReader:
    """Reads blocks of the snapshot files of one blocks directory (files kept open).

    For uncompressed files the chunk byte offsets are read once, and :meth:`read_many` reads runs
    of adjacent chunks straight into the pool slots with one ``os.preadv`` call per run.
    """

    def __init__(self, blocks_dir: Path, indices: list[int], layout: BlockLayout, compressed: bool,
                 expected: dict[int, dict] | None = None):
        """``expected``: per global snapshot index, the ``{"size", "sha256"}`` recorded by the index; each
        file is checked against it when first opened (a changed byte is refused, not read), and the
        pass is remembered by :class:`VerifiedFiles` until the file changes."""
        self.blocks_dir = Path(blocks_dir)
        self.layout = layout
        self.compressed = compressed
        self.expected = expected or {}
        self._verified = VerifiedFiles(self.blocks_dir) if self.expected else None
        self._files: dict[int, h5py.File] = {}
        self._maps: dict[int, tuple[int, np.ndarray] | None] = {}
        self._indices = indices

    def _dataset(self, snapshot: int):
        f = self._files.get(snapshot)
        if f is None:
            path = block_file(self.blocks_dir, snapshot)
            if not path.exists():
                fail(f"{path}: block file missing")
            if snapshot in self.expected:
                self._verified.check(path, self.expected[snapshot], "the index's record (blocks changed after "
                                     "indexing; rerun `urbannav decompose` and `urbannav index`)")
            try:
                f = h5py.File(path, "r")
                ds = f.get("velocity")
            except (OSError, KeyError, RuntimeError, ValueError) as exc:  # KeyError: a corrupt object header
                fail(f"{path}: corrupt or unreadable HDF5 ({type(exc).__name__}: {exc})")
            P = self.layout.block_points
            if ds is None or ds.shape != (self.layout.n_blocks, P, P, P, 3) or ds.dtype != np.float32:
                fail(f"{path}: velocity dataset missing or not float32 {(self.layout.n_blocks, P, P, P, 3)}")
            self._files[snapshot] = f
        return f["velocity"]

    def read(self, snapshot: int, block: int, out: np.ndarray) -> None:
        """Read block ``block`` of global snapshot ``snapshot`` into ``out`` (P, P, P, 3) float32."""
        ds = self._dataset(snapshot)
        if self.compressed:
            ds.read_direct(out[np.newaxis], np.s_[block:block + 1])
        else:
            _, raw = ds.id.read_direct_chunk((block, 0, 0, 0, 0))
            out[...] = np.frombuffer(raw, dtype=np.float32).reshape(out.shape)

    def _chunk_offsets(self, snapshot: int):
        """(OS file descriptor, chunk byte offsets (nb,)) of an uncompressed file, or None if not readable so."""
        if snapshot not in self._maps:
            ds = self._dataset(snapshot)
            nbytes = self.layout.block_points ** 3 * 12
            offsets = np.full(self.layout.n_blocks, -1, np.int64)

            def visit(info):
                if info.filter_mask == 0 and info.size == nbytes:
                    offsets[info.chunk_offset[0]] = info.byte_offset

            try:
                ds.id.chunk_iter(visit)
            except (AttributeError, RuntimeError, ValueError):
                offsets[:] = -1
            got = None
            if not (offsets < 0).any():
                got = (os.open(block_file(self.blocks_dir, snapshot), os.O_RDONLY), offsets)
            self._maps[snapshot] = got
        return self._maps[snapshot]

    def read_many(self, snapshot: int, blocks: np.ndarray, dest: np.ndarray, slots: np.ndarray) -> int:
        """Read blocks ``blocks`` (m,) of global ``snapshot`` into ``dest[slots]`` (dest: (n_slots, P,P,P,3) f32).

        Returns the first position q whose block holds a non-finite value, or -1.
        """
        rows = self.read_raw(snapshot, blocks, dest, slots)
        return int(first_nonfinite(rows, np.ascontiguousarray(slots, np.int64)))

    def read_raw(self, snapshot: int, blocks: np.ndarray, dest: np.ndarray, slots: np.ndarray) -> np.ndarray:
        """:meth:`read_many` without the finiteness check (no numba thread pool: safe on a second
        thread); returns ``dest`` as rows (n_slots, P³·3)."""
        rows = dest.reshape(dest.shape[0], -1)
        blocks = np.ascontiguousarray(blocks, np.int64)
        slots = np.ascontiguousarray(slots, np.int64)
        mapped = None if self.compressed else self._chunk_offsets(snapshot)
        if mapped is None:
            for b, slot in zip(blocks.tolist(), slots.tolist()):
                self.read(snapshot, b, dest[slot])
        else:
            fd, offsets = mapped
            nbytes = rows.shape[1] * 4
            offs = offsets[blocks]
            breaks = np.flatnonzero(np.diff(offs) != nbytes) + 1
            starts = np.unique(np.r_[0, breaks, np.arange(0, len(blocks), IOV_RUN)])
            stops = np.r_[starts[1:], len(blocks)]
            slot_list = slots.tolist()
            if READ_AHEAD_HINTS and len(starts) > 1:
                for lo, hi in zip(starts.tolist(), stops.tolist()):
                    os.posix_fadvise(fd, int(offs[lo]), (hi - lo) * nbytes, os.POSIX_FADV_WILLNEED)
            for lo, hi in zip(starts.tolist(), stops.tolist()):
                bufs = [rows[k] for k in slot_list[lo:hi]]
                got = os.preadv(fd, bufs, int(offs[lo]))
                if got != (hi - lo) * nbytes:
                    fail(f"{block_file(self.blocks_dir, snapshot)}: short read of blocks ({got} bytes)")
        return rows

    def close(self) -> None:
        for got in self._maps.values():
            if got is not None:
                os.close(got[0])
        self._maps.clear()
        for f in self._files.values():
            f.close()
        self._files.clear()
