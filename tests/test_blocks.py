"""decompose and index: layout coverage, CLI records, and bad input."""

from __future__ import annotations

import json

import h5py
import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

from flow_fixtures import build_dataset, quadratic_field, write_grid
from urbannav_cli.blocks.index import load_index
from urbannav_cli.blocks.layout import BlockLayout
from urbannav_cli.cli import app
from urbannav_cli.common.errors import UrbannavError
from urbannav_cli.flow import FlowField
from urbannav_cli.grid.io import read_snapshot, snapshot_path, write_snapshot

runner = CliRunner()


@pytest.mark.parametrize("shape,size", [((43, 19, 13), 10), ((12, 7, 5), 3), ((11, 11, 11), 10)])
def test_layout_stencils_lie_inside_their_blocks(shape, size):
    """Every owned cell's 4-point stencil (clamped at the domain edge) is stored in its block."""
    lay = BlockLayout(shape, (0.0, 0.0, 0.0), (1.0, 1.0, 1.0), size)
    ints, floats = lay.block_table()
    for b in range(lay.n_blocks):
        for a in range(3):
            lo, hi = int(floats[b, a]), int(floats[b, 3 + a])
            cells = np.arange(lo, max(hi, lo + 1))
            stencil = np.clip(np.concatenate([cells - 1, cells + 2, [hi + 2]]), 0, shape[a] - 1)
            assert stencil.min() >= ints[b, a]
            assert stencil.max() <= ints[b, a] + ints[b, 3 + a] - 1
            assert ints[b, 3 + a] <= lay.block_points
    # owned boxes tile the domain
    assert np.isclose(np.prod(floats[:, 3:6] - floats[:, 0:3], axis=1).sum(), np.prod(np.array(shape) - 1))


def test_cli_decompose_index_and_manifest(tmp_path, smoke_cfg, repo):
    write_grid(tmp_path / "grid", (43, 19, 13), 12, quadratic_field)
    cfg_path = tmp_path / "cfg.yaml"
    profile = yaml.safe_load((repo / "config" / "smoke.yaml").read_text())
    profile["paths"]["manifest"] = str(tmp_path / "manifest")  # a second `paths:` key is a YAML error
    cfg_path.write_text(yaml.safe_dump(profile))
    r = runner.invoke(app, ["decompose", "--config", str(cfg_path), "--grid", str(tmp_path / "grid"),
                            "--out", str(tmp_path / "blocks")])
    assert r.exit_code == 0, r.output
    r = runner.invoke(app, ["index", "--config", str(cfg_path), "--blocks", str(tmp_path / "blocks"),
                            "--out", str(tmp_path / "index")])
    assert r.exit_code == 0, r.output
    rec = json.loads((tmp_path / "manifest" / "smoke" / "index.json").read_text())
    assert rec["stage"] == "index" and rec["input_records"][0]["stage"] == "decompose"
    with h5py.File(tmp_path / "blocks" / "blocks_00000.h5") as f:
        ds = f["velocity"]
        assert ds.chunks == (1, *ds.shape[1:])  # one block per chunk
    index = load_index(tmp_path / "index")
    assert index.splits["train"] == [0, 8] and index.splits["test"] == [8, 12]
    assert np.allclose(index.times, np.arange(12) * 0.0875)
    # the KD-tree's nearest center of each block center is the block itself
    _, nearest = index.tree.query(index.block_float[:, 6:9])
    assert np.array_equal(nearest, np.arange(index.layout.n_blocks))


def test_snapshot_and_dense_reassemble_the_grid(tmp_path, smoke_cfg):
    index = build_dataset(tmp_path, smoke_cfg)
    ff = FlowField.open(index, "test", cfg=smoke_cfg)
    for i in (8, 11):
        assert np.array_equal(ff.snapshot(i), read_snapshot(snapshot_path(tmp_path / "grid", i)).velocity)
    dense = ff.dense()
    assert dense.first_snapshot == 8 and dense.n_times == 4
    assert np.array_equal(dense.data[1], ff.snapshot(9))
    with pytest.raises(UrbannavError, match="outside the split"):
        ff.snapshot(3)


def test_index_is_the_same_bits_wherever_it_is_built(tmp_path, smoke_cfg):
    """The same grid decomposed and indexed in two directories gives identical files: no absolute
    path and no pickled cKDTree (whose pickle differs between two dumps of one tree)."""
    index_a = build_dataset(tmp_path / "a", smoke_cfg)
    build_dataset(tmp_path / "b", smoke_cfg)
    names = sorted(p.name for p in index_a.iterdir())
    assert names == sorted(p.name for p in (tmp_path / "b" / "index").iterdir())
    for name in names:
        assert (index_a / name).read_bytes() == (tmp_path / "b" / "index" / name).read_bytes(), name
    assert str(tmp_path) not in (index_a / "index.json").read_text()
    # the tree rebuilt at load time finds the same neighbours from either copy
    pts = np.random.default_rng(0).uniform(-1.0, 2.0, (64, 3))
    near_a = load_index(index_a).tree.query(pts, k=4)[1]
    assert np.array_equal(near_a, load_index(tmp_path / "b" / "index").tree.query(pts, k=4)[1])


def test_decompose_bad_inputs_leave_no_output(tmp_path, smoke_cfg, repo):
    cfg = str(repo / "config" / "smoke.yaml")
    r = runner.invoke(app, ["decompose", "--config", cfg, "--grid", str(tmp_path / "nogrid"),
                            "--out", str(tmp_path / "blocks")])
    assert r.exit_code != 0 and "nogrid" in str(r.exception)
    write_grid(tmp_path / "grid", (12, 7, 5), 3, quadratic_field)
    snap = read_snapshot(snapshot_path(tmp_path / "grid", 1))
    snap.velocity[3, 2, 1, 0] = np.nan
    write_snapshot(snapshot_path(tmp_path / "grid", 1), snap)
    r = runner.invoke(app, ["decompose", "--config", cfg, "--grid", str(tmp_path / "grid"),
                            "--out", str(tmp_path / "blocks")])
    assert r.exit_code != 0
    assert "grid_00001.h5" in str(r.exception) and "t=0.0875" in str(r.exception)
    assert not (tmp_path / "blocks").exists()
    assert not list(tmp_path.glob(".blocks*"))


@pytest.mark.slow  # about 50 s
def test_index_mismatch_missing_file_and_nan_block(tmp_path, smoke_cfg):
    index = build_dataset(tmp_path, smoke_cfg, shape=(12, 7, 5), n_snap=12, size=3)
    other = build_dataset(tmp_path / "other", smoke_cfg, shape=(12, 7, 5), n_snap=12, size=3,
                          func=lambda X, Y, Z, t: (X, Y, Z + t))
    with pytest.raises(UrbannavError, match="does not match blocks"):
        FlowField.open(index, blocks_dir=tmp_path / "other" / "blocks")
    # a NaN planted into a block after indexing: detected when the block is loaded, naming block and time
    path = tmp_path / "blocks" / "blocks_00002.h5"
    with h5py.File(path, "r+") as f:
        f["velocity"][5, 1, 1, 1, 0] = np.nan
    ff = FlowField.open(index, "train", cfg=smoke_cfg, cache=False)
    with pytest.raises(UrbannavError, match=r"blocks_00002.h5: sha256 differs from the index's record"):
        ff.velocity(ff.index.block_float[5:6, 6:9], 0.175)
    ff = FlowField.open(index, "train", cfg=smoke_cfg, cache=False)
    ff.reader.expected.clear()  # past the hash check, the NaN itself is still found when the block loads
    with pytest.raises(UrbannavError, match=r"blocks_00002.h5: block 5 of snapshot 2 has non-finite velocity at t=0.175"):
        ff.velocity(ff.index.block_float[5:6, 6:9], 0.175)
    (tmp_path / "blocks" / "blocks_00003.h5").unlink()
    with pytest.raises(UrbannavError, match="blocks_00003.h5: block file missing"):
        FlowField.open(index)
    r = runner.invoke(app, ["index", "--config", str(tmp_path / "none.yaml"), "--blocks", str(tmp_path / "blocks"),
                            "--out", str(tmp_path / "i2")])
    assert r.exit_code != 0 and "none.yaml" in str(r.exception) and not (tmp_path / "i2").exists()
    with pytest.raises(UrbannavError, match="layout not found"):
        from urbannav_cli.blocks.index import build_index
        build_index(smoke_cfg, tmp_path / "grid", tmp_path / "i3")
    assert not (tmp_path / "i3").exists()
    assert other.exists()


def test_index_rejects_split_that_does_not_fit(tmp_path, smoke_cfg):
    from urbannav_cli.blocks.index import build_index
    write_grid(tmp_path / "grid", (12, 7, 5), 6, quadratic_field)
    from urbannav_cli.blocks.decompose import decompose
    decompose(tmp_path / "grid", tmp_path / "blocks", 3)
    with pytest.raises(UrbannavError, match=r"snapshots.train: range \[0, 8\) does not fit the 6"):
        build_index(smoke_cfg, tmp_path / "blocks", tmp_path / "index")
    assert not (tmp_path / "index").exists()
