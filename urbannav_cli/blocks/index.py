"""``index``: block bounds and centers, time axis, train/test split and a cKDTree over block centers.

``<index_dir>/index.json`` holds its ``format_version`` (:data:`INDEX_VERSION`), the layout, the
blocks directory (relative to the index), the time axis, the splits, the sha256 of every block file
and of ``blocks.npz``, the block tables of :meth:`BlockLayout.block_table`. Indices of an older
version are read through :func:`migrate`. The ``scipy.spatial.cKDTree`` over the block centers (one tree
serves every snapshot: the layout is the same for all) is rebuilt from ``blocks.npz`` when the
index is loaded (milliseconds even for the paper's 15 625 blocks): a pickled cKDTree differs
between two pickles of the same tree, and an absolute path differs between checkouts, so the index
written here is the same bits for the same blocks wherever and whenever it is built.
"""

from __future__ import annotations

import json
import os
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from ..common.atomic import atomic_dir
from ..common.config import check_snapshot_count
from ..common.errors import fail
from ..common.formats import format_version
from ..common.manifest import check_file, sha256_file
from .layout import BlockLayout
from .store import LAYOUT_FILE, read_layout

INDEX_FILE = "index.json"
INDEX_ARRAYS = ("blocks.npz",)  # hashed into index.json, checked before they are loaded
# 1: format_version, index_files and compression always present, no absolute blocks_dir.
# 0 (no format_version, the indices committed under data_manifest/ and built before): index_files
# absent in the oldest, compression absent before it was recorded, and an absolute blocks_dir
# beside blocks_dir_relative before the index was made location-free.
INDEX_VERSION = 1
INDEX_KEYS = ("blocks_dir_relative", "layout", "times", "splits", "block_files")  # in every version


def split_ranges(cfg: dict, n_snapshots: int, source: str = "blocks") -> dict[str, list[int]]:
    """``{"train": [a, b], "test": [c, d], "all": [0, N]}`` from ``cfg["snapshots"]``, checked against
    the N snapshots of the data in ``source`` (N must equal ``snapshots.count``)."""
    snaps = cfg["snapshots"]
    out = {"all": [0, n_snapshots]}
    for name in ("train", "test"):
        a, b = (int(v) for v in snaps[name])
        if not 0 <= a < b <= n_snapshots:
            fail(f"config snapshots.{name}: range [{a}, {b}) does not fit the {n_snapshots} block snapshots")
        out[name] = [a, b]
    check_snapshot_count(cfg, n_snapshots, source)
    return out


def build_index(cfg: dict, blocks_dir: Path, out_dir: Path) -> dict:
    """Write the index of ``blocks_dir`` to ``out_dir``; returns the index metadata."""
    layout, meta = read_layout(blocks_dir)
    files = meta["files"]
    indices = [int(f["index"]) for f in files]
    if indices != list(range(len(files))):
        fail(f"{Path(blocks_dir) / LAYOUT_FILE}: snapshot indices are not 0..{len(files) - 1}")
    for f in files:
        path = Path(blocks_dir) / f["name"]
        if not path.exists():
            fail(f"{path}: block file missing")
        if path.stat().st_size != f["size"]:
            fail(f"{path}: size {path.stat().st_size} differs from layout.json's {f['size']}")
    times = np.array([float(f["time"]) for f in files])
    if len(times) > 1:
        dts = np.diff(times)
        if not np.allclose(dts, dts[0], rtol=1e-6, atol=1e-9) or dts[0] <= 0:
            fail(f"{blocks_dir}: snapshot times are not uniformly increasing (dt from {dts.min():g} to {dts.max():g})")
    ints, floats = layout.block_table()
    blocks_abs = Path(blocks_dir).resolve()
    out_abs = Path(out_dir).resolve()
    info = {
        "format_version": INDEX_VERSION,
        "blocks_dir_relative": os.path.relpath(blocks_abs, out_abs),
        "layout": {"shape": list(layout.shape), "origin": list(layout.origin), "spacing": list(layout.spacing),
                   "size": layout.size},
        "compression": meta.get("compression"),
        "n_blocks": layout.n_blocks,
        "times": times.tolist(),
        "splits": split_ranges(cfg, len(files), str(blocks_dir)),
        "block_files": [{"name": f["name"], "sha256": f["sha256"], "size": f["size"]} for f in files],
    }
    with atomic_dir(out_dir) as tmp:
        np.savez(tmp / "blocks.npz", block_int=ints, block_float=floats)
        info["index_files"] = {name: {"size": (tmp / name).stat().st_size, "sha256": sha256_file(tmp / name)}
                               for name in INDEX_ARRAYS}
        (tmp / INDEX_FILE).write_text(json.dumps(info, indent=1) + "\n")
    return info


@dataclass
class BlockIndex:
    """A loaded, verified index: layout, block tables, tree, times, splits and its blocks directory."""

    index_dir: Path
    blocks_dir: Path
    layout: BlockLayout
    compression: str | None
    block_int: np.ndarray  # int64 (nb, 6)
    block_float: np.ndarray  # float64 (nb, 9)
    tree: cKDTree
    times: np.ndarray  # float64 (N,)
    splits: dict
    block_files: list[dict] = field(default_factory=list)  # per snapshot: name, size, sha256

    def expected_block_files(self, first: int, stop: int) -> dict[int, dict]:
        """``{snapshot: {"name", "size", "sha256"}}`` for the snapshots [first, stop) (what readers check)."""
        return {i: self.block_files[i] for i in range(first, stop) if i < len(self.block_files)}

    @property
    def dt(self) -> float:
        return float(self.times[1] - self.times[0]) if len(self.times) > 1 else 1.0


def migrate(info: dict, index_dir: Path) -> dict:
    """The index content ``info`` read from ``index_dir`` (any version up to :data:`INDEX_VERSION`,
    with the keys :data:`INDEX_KEYS`) in the shape of version :data:`INDEX_VERSION`. From version 0:
    no ``index_files`` is an empty table (nothing recorded to check), no ``compression`` is None
    (uncompressed), and an absolute ``blocks_dir`` is kept only where the relative path finds no
    directory (the index was moved away from its blocks): ``blocks_dir_relative`` then points there."""
    if info.get("format_version", 0) == INDEX_VERSION:
        return info
    out = {"format_version": INDEX_VERSION, **{k: v for k, v in info.items() if k not in ("format_version", "blocks_dir")}}
    out["index_files"] = info.get("index_files") or {}
    out["compression"] = info.get("compression")
    if "blocks_dir" in info and not (index_dir / info["blocks_dir_relative"]).resolve().is_dir():
        out["blocks_dir_relative"] = os.path.relpath(Path(info["blocks_dir"]), index_dir.resolve())
    return out


def read_index_info(index_dir: str | Path) -> dict:
    """The content of ``index_dir``'s ``index.json`` in the current version's shape (:func:`migrate`);
    a one-line error naming the file when it is absent, unreadable, not an index or of a newer version."""
    index_dir = Path(index_dir)
    path = index_dir / INDEX_FILE
    if not path.exists():
        fail(f"{path}: index not found (is {index_dir} a `urbannav index` output?)")
    try:
        info = json.loads(path.read_text())
        if not isinstance(info, dict):
            raise ValueError("not a JSON object")
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        fail(f"{path}: unreadable index ({exc})")
    version = format_version(info, INDEX_VERSION, path, "block index")
    missing = [k for k in INDEX_KEYS + (("index_files", "compression") if version >= 1 else ()) if k not in info]
    if missing:
        fail(f"{path}: not a urbannav index (missing {', '.join(missing)})")
    return migrate(info, index_dir)


def load_index(index_dir: Path, blocks_dir: Path | None = None) -> BlockIndex:
    """Load ``index_dir`` and check it against its blocks directory (hashes, files, layout)."""
    index_dir = Path(index_dir)
    path = index_dir / INDEX_FILE
    info = read_index_info(index_dir)
    for name, expected in info["index_files"].items():
        check_file(index_dir / name, expected, f"{path} (the index changed after it was written; rerun `urbannav index`)")
    try:
        with np.load(index_dir / "blocks.npz", allow_pickle=False) as arrays:
            block_int, block_float = arrays["block_int"], arrays["block_float"]
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as exc:
        fail(f"{index_dir / 'blocks.npz'}: unreadable block table ({type(exc).__name__}: {exc})")
    try:
        nb = BlockLayout(tuple(info["layout"]["shape"]), (0.0,) * 3, (1.0,) * 3, int(info["layout"]["size"])).n_blocks
    except (KeyError, TypeError, ValueError) as exc:
        fail(f"{path}: malformed index layout ({type(exc).__name__}: {exc})")
    if block_int.shape != (nb, 6) or block_float.shape != (nb, 9):
        fail(f"{index_dir / 'blocks.npz'}: block tables {block_int.shape}/{block_float.shape}, expected "
             f"({nb}, 6)/({nb}, 9) for the index layout")
    if not np.isfinite(block_float).all():
        fail(f"{index_dir / 'blocks.npz'}: non-finite block bounds or centres")
    tree = cKDTree(block_float[:, 6:9])
    blocks = Path(blocks_dir) if blocks_dir is not None else (index_dir / info["blocks_dir_relative"]).resolve()
    layout, meta = read_layout(blocks)
    recorded = {f["name"]: f["sha256"] for f in info["block_files"]}
    actual = {f["name"]: f["sha256"] for f in meta["files"]}
    if recorded != actual:
        names = sorted(n for n in set(recorded) | set(actual) if recorded.get(n) != actual.get(n))
        fail(f"{index_dir}: index does not match blocks {blocks} (hashes differ for {names[0]}"
             f"{f' and {len(names) - 1} more' if len(names) > 1 else ''}); rerun `urbannav index`")
    lay = info["layout"]
    if (list(layout.shape), layout.size) != (lay["shape"], lay["size"]):
        fail(f"{index_dir}: index layout {lay['shape']}/{lay['size']} differs from blocks {blocks}")
    for f in info["block_files"]:
        p = Path(blocks) / f["name"]
        if not p.exists():
            fail(f"{p}: block file missing")
        if p.stat().st_size != f["size"]:
            fail(f"{p}: size {p.stat().st_size} differs from the index's {f['size']} (blocks changed after indexing)")
    return BlockIndex(index_dir, blocks, layout, info["compression"], block_int, block_float, tree,
                      np.asarray(info["times"], np.float64), info["splits"], info["block_files"])
