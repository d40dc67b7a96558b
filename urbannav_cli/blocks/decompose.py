"""``decompose``: split every grid snapshot into overlapping blocks (see :mod:`.layout`)."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from ..common.atomic import atomic_dir
from ..common.errors import fail
from ..common.manifest import sha256_file
from ..common.progress import make_progress
from ..grid.io import list_snapshots, read_snapshot
from .layout import BlockLayout, gather_blocks
from .store import block_file, write_block_file, write_layout


def check_finite(velocity: np.ndarray, where: str, time_value: float) -> None:
    """Fail naming ``where``, the time and the first non-finite grid point of ``velocity``."""
    bad = ~np.isfinite(velocity)
    if bad.any():
        loc = tuple(int(v) for v in np.argwhere(bad)[0])
        fail(f"{where}: non-finite velocity at t={time_value:g} (index {loc})")


def decompose(grid_dir: Path, out_dir: Path, size: int, compression: str | None = None) -> dict:
    """Write ``out_dir`` = blocks of every snapshot of ``grid_dir``; returns a summary dict."""
    files = list_snapshots(grid_dir)
    first = read_snapshot(files[0], velocity=False)
    if min(first.shape) < 2:
        fail(f"{files[0]}: grid shape {first.shape} needs at least 2 points per axis")
    layout = BlockLayout(first.shape, tuple(map(float, first.origin)), tuple(map(float, first.spacing)), int(size))
    ints, _ = layout.block_table()
    starts = np.ascontiguousarray(ints[:, :3])
    P = layout.block_points
    buf = np.empty((layout.n_blocks, P, P, P, 3), np.float32)
    records = []
    t_start = time.perf_counter()
    with atomic_dir(out_dir) as tmp, make_progress() as progress:
        task = progress.add_task("decompose", total=len(files))
        for path in files:
            snap = read_snapshot(path)
            if snap.shape != layout.shape or not np.allclose(snap.origin, layout.origin) \
                    or not np.allclose(snap.spacing, layout.spacing):
                fail(f"{path}: grid {snap.shape} differs from {files[0].name}'s {layout.shape}")
            check_finite(snap.velocity, str(path), snap.time)
            gather_blocks(np.ascontiguousarray(snap.velocity, np.float32), starts, ints, buf)
            out = block_file(tmp, snap.index)
            if out.exists():
                fail(f"{path}: duplicate snapshot index {snap.index}")
            write_block_file(out, buf, snap.time, snap.index, compression)
            records.append({"name": out.name, "index": snap.index, "time": snap.time,
                            "size": out.stat().st_size, "sha256": sha256_file(out)})
            progress.advance(task)
        records.sort(key=lambda r: r["index"])
        write_layout(tmp, layout, compression, records)
    return {"snapshots": len(records), "blocks_per_snapshot": layout.n_blocks,
            "bytes": sum(r["size"] for r in records), "seconds": time.perf_counter() - t_start}
