"""A dense flow as one memory-mapped file, shared by every process that unpickles it.

The block files cannot be mapped as the dense (T, nx, ny, nz, 3) array: each stores overlapping blocks
with their ghost points, one HDF5 chunk per block. So the first process that reopens a pickled dense
split (``AsyncVectorEnv`` workers, ``multiprocessing``) assembles it once into ``<cache>/<key>.npy``,
where ``<key>`` is a sha256 of the index file (which hashes every block file) and the split; every
later one maps that file read-only, so N workers hold one copy in the page cache instead of N private
ones. The packaged analytic flow is shared the same way, computed once (``env/analytic_flow.py``).
The file is written beside its final name and renamed, under a lock that the other processes wait on,
and its sha256 is recorded beside it (``.json``) and checked like the block files (hashed again only
when the file changed, ``common.manifest.VerifiedFiles``); a changed file is rebuilt.

The cache lives in ``$URBANNAV_FLOW_CACHE`` when set, else in ``$XDG_CACHE_HOME/urbannav/flow``
(``~/.cache/urbannav/flow``); its files may be deleted at any time. Where it cannot be written (a
read-only or full disk) the flow is assembled in memory, as ``make_flow`` does.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

import numpy as np

from ..common.atomic import atomic_file
from ..common.errors import UrbannavError
from ..common.lock import output_lock
from ..common.manifest import VerifiedFiles, sha256_file, verified_cache_dir


def cache_dir() -> Path:
    """The folder of the mapped splits (see the module docstring)."""
    explicit = os.environ.get("URBANNAV_FLOW_CACHE")
    return Path(explicit).expanduser() if explicit else verified_cache_dir().parent / "flow"  # ~/.cache/urbannav


def cache_key(*parts) -> str:
    """A cache file's name (no suffix) for what ``parts`` name, e.g. an index file's sha256 and a split's
    snapshots [first, stop)."""
    return hashlib.sha256(":".join(map(str, parts)).encode()).hexdigest()[:32]


def _valid(path: Path, folder: Path) -> bool:
    try:
        expected = json.loads(path.with_suffix(".json").read_text())
        VerifiedFiles(folder).check(path, expected, f"{path.with_suffix('.json')}")
    except (OSError, ValueError, KeyError, TypeError, UrbannavError):
        return False
    return True


def mapped_split(key: str, shape: tuple, assemble) -> np.ndarray:
    """The float32 array ``shape`` of the flow ``key`` (:func:`cache_key`), read-only, mapped from the
    cache; ``assemble(out)`` fills ``out`` (float32 ``shape``) where the cache does not hold it yet. Where
    the cache cannot be written, ``assemble`` fills an array in memory."""
    folder = cache_dir()
    path = folder / f"{key}.npy"
    try:
        folder.mkdir(parents=True, exist_ok=True)
        with output_lock(path, wait=True):
            if not _valid(path, folder):
                with atomic_file(path) as tmp:
                    out = np.lib.format.open_memmap(tmp, mode="w+", dtype=np.float32, shape=tuple(shape))
                    assemble(out)
                    out.flush()
                    del out
                    sha256 = sha256_file(tmp)
                    record = {"size": tmp.stat().st_size, "sha256": sha256}
                with atomic_file(path.with_suffix(".json")) as tmp:
                    tmp.write_text(json.dumps(record))
                VerifiedFiles(folder).remember(path, sha256)
            data = np.load(path, mmap_mode="r", allow_pickle=False)
    except OSError:
        data = np.empty(tuple(shape), np.float32)
        assemble(data)
    if data.shape != tuple(shape) or data.dtype != np.float32:  # a key collision: never silently another array
        data = np.empty(tuple(shape), np.float32)
        assemble(data)
    data = np.asarray(data)  # a plain ndarray view of the mapping (numba, pickling) that keeps it open
    data.setflags(write=False)
    return data
