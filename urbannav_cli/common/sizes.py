"""The size of a dense flow split and the rule that puts a consumer on the block pool instead.

One rule, read by :func:`urbannav_cli.flow.blockflow.open_flow` (which flow a stage opens) and by
:mod:`urbannav_cli.resources` (how much memory the workflow asks for that stage): a consumer holding
``copies`` split-sized arrays gets the split in memory when they fit ``flow.dense_max_mb``, else the
block pool (``flow.pool_mb``). Here, in ``common``, so that the workflow sizes its jobs without
importing the flow package.
"""

from __future__ import annotations

import math

MIB = 2**20  # bytes per MB (the config's and the scheduler's MB are MiB)


def dense_split_mb(n_snapshots: int, shape) -> float:
    """MB of a split of ``n_snapshots`` snapshots on a grid of ``shape`` (nx, ny, nz) points as one
    float32 (T, nx, ny, nz, 3) array."""
    return n_snapshots * math.prod(shape) * 3 * 4 / MIB


def fits_dense(cfg: dict, dense_mb: float, copies: int = 1) -> bool:
    """Whether ``copies`` arrays of ``dense_mb`` MB each (a split, :func:`dense_split_mb`) fit
    ``flow.dense_max_mb``: True, the consumer loads the dense split; False, it reads the block pool."""
    return copies * dense_mb <= float(cfg["flow"]["dense_max_mb"])
