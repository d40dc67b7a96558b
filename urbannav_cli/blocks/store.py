"""On-disk block format written by ``decompose`` and read by the FlowField pool.

``<blocks_dir>/blocks_%05d.h5`` (one file per global snapshot index) holds ``velocity``, float32
``(n_blocks, P, P, P, 3)``, chunked one block per chunk (optionally compressed), and attributes
``time``, ``index``. ``<blocks_dir>/layout.json`` holds the :class:`BlockLayout`, the compression and,
per file, its snapshot index, time, size and sha256 (the index copies these hashes and the
FlowField refuses a blocks directory whose ``layout.json`` disagrees).
"""

from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np

from ..common.errors import fail
from .layout import BlockLayout

BLOCK_FILE_PATTERN = "blocks_{:05d}.h5"
LAYOUT_FILE = "layout.json"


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


class BlockFileReader:
    """Reads single blocks of the snapshot files of one blocks directory (files kept open)."""

    def __init__(self, blocks_dir: Path, indices: list[int], layout: BlockLayout, compressed: bool):
        self.blocks_dir = Path(blocks_dir)
        self.layout = layout
        self.compressed = compressed
        self._files: dict[int, h5py.File] = {}
        self._indices = indices

    def _dataset(self, snapshot: int):
        f = self._files.get(snapshot)
        if f is None:
            path = block_file(self.blocks_dir, snapshot)
            if not path.exists():
                fail(f"{path}: block file missing")
            try:
                f = h5py.File(path, "r")
            except OSError as exc:
                fail(f"{path}: unreadable HDF5 ({exc})")
            ds = f.get("velocity")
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

    def close(self) -> None:
        for f in self._files.values():
            f.close()
        self._files.clear()
