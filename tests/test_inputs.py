"""Inputs verified before use (issue 15 §2-§4): tampered files are refused with a one-line error
naming the file, corrupt files never give a traceback, interrupted or concurrent stages leave
nothing behind, and the data-versioning records stay true from any directory."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
import yaml

from flow_fixtures import build_dataset
from urbannav_cli.common.errors import UrbannavError
from urbannav_cli.flow import FlowField


def flip_byte(path, offset=None):
    """Flip one bit of ``path`` in place (default: the middle byte); the size is unchanged."""
    data = bytearray(path.read_bytes())
    k = len(data) // 2 if offset is None else offset
    data[k] ^= 0x01
    path.write_bytes(bytes(data))


@pytest.fixture(autouse=True)
def own_cache(tmp_path, monkeypatch):
    """A private $XDG_CACHE_HOME, so the remembered block checks start empty."""
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))


@pytest.fixture
def dataset(tmp_path, smoke_cfg):
    return build_dataset(tmp_path, smoke_cfg, shape=(12, 7, 5), n_snap=12, size=3), smoke_cfg


def test_flipped_byte_in_a_block_file_is_refused_by_the_flow_field(dataset):
    index, cfg = dataset
    ff = FlowField.open(index, "all", cfg=cfg, cache=False)
    pts = ff.index.block_float[:, 6:9]
    clean = ff.velocity(pts, 0.3)
    flip_byte(index.parent / "blocks" / "blocks_00004.h5")
    ff = FlowField.open(index, "all", cfg=cfg, cache=False)
    assert np.array_equal(ff.velocity(pts, 0.05), FlowField.open(index, "all", cfg=cfg, cache=False).velocity(pts, 0.05))
    with pytest.raises(UrbannavError, match=r"blocks_00004\.h5: sha256 differs from the index's record"):
        ff.velocity(pts, 0.3)  # needs snapshots 2..5
    with pytest.raises(UrbannavError, match=r"blocks_00004\.h5: sha256 differs"):
        ff.dense()
    assert clean.shape == (len(pts), 3)


def test_block_check_is_remembered_until_the_file_changes(dataset, monkeypatch):
    import os

    from urbannav_cli.common import manifest

    index, cfg = dataset
    calls = []
    real = manifest.sha256_file
    def counting(p, *a):
        if Path(p).name.startswith("blocks_"):
            calls.append(Path(p).name)
        return real(p, *a)

    monkeypatch.setattr(manifest, "sha256_file", counting)
    want = FlowField.open(index, "all", cfg=cfg).dense().data
    assert len(calls) == 12  # every block file hashed once
    calls.clear()
    assert np.array_equal(FlowField.open(index, "all", cfg=cfg).dense().data, want) and calls == []
    path = index.parent / "blocks" / "blocks_00009.h5"
    st = path.stat()
    flip_byte(path)
    os.utime(path, ns=(st.st_atime_ns, st.st_mtime_ns))  # same size and mtime: the ctime still moves
    with pytest.raises(UrbannavError, match=r"blocks_00009\.h5: sha256 differs"):
        FlowField.open(index, "all", cfg=cfg).dense()
    assert calls == ["blocks_00009.h5"]


def test_truncated_block_file_is_refused_by_size(dataset):
    index, cfg = dataset
    path = index.parent / "blocks" / "blocks_00007.h5"
    path.write_bytes(path.read_bytes()[:-16])
    with pytest.raises(UrbannavError, match=r"blocks_00007\.h5: size .* differs from the index's"):
        FlowField.open(index, "all", cfg=cfg)


def _cfg_file(tmp_path, repo):
    """A smoke profile whose manifest lives in ``tmp_path/manifest`` (the project root is ``tmp_path``)."""
    profile = yaml.safe_load((repo / "config" / "smoke.yaml").read_text())
    profile["paths"]["manifest"] = str(tmp_path / "manifest")  # a second `paths:` key is a YAML error
    path = tmp_path / "cfg.yaml"
    path.write_text(yaml.safe_dump(profile))
    return path


def test_flipped_byte_in_a_grid_file_is_refused_by_decompose(tmp_path, smoke_cfg, repo):
    from typer.testing import CliRunner

    from flow_fixtures import quadratic_field, write_grid
    from urbannav_cli.cli import app
    from urbannav_cli.common.config import load_config
    from urbannav_cli.common.manifest import write_record

    cfg_path = _cfg_file(tmp_path, repo)
    cfg = load_config(cfg_path)
    write_grid(tmp_path / "grid", (12, 7, 5), 12, quadratic_field)
    write_record(cfg, "convert", {}, inputs=[], outputs=[tmp_path / "grid"])
    flip_byte(tmp_path / "grid" / "grid_00003.h5")
    args = ["decompose", "--config", str(cfg_path), "--grid", str(tmp_path / "grid"), "--out", str(tmp_path / "blocks")]
    r = CliRunner().invoke(app, args)
    assert r.exit_code != 0
    assert "grid_00003.h5: sha256 differs from the convert record" in str(r.exception)
    assert not (tmp_path / "blocks").exists()
    write_record(cfg, "convert", {}, inputs=[], outputs=[tmp_path / "grid"])  # re-recorded: accepted again
    assert CliRunner().invoke(app, args).exit_code == 0


def _fake_checkpoint(path, **kw):
    from urbannav_cli.agents.checkpoint import write_checkpoint

    ckpt = {"variant": "lstm", "agent": {}, "env_hash": "0" * 16, "normalizer": {}, "model_cfg": {},
            "obs_dim": 53, "action_dim": 3, "action_scale": np.ones(3, np.float32), **kw}
    return write_checkpoint(path, ckpt)


def test_flipped_byte_in_a_checkpoint_is_refused(tmp_path, smoke_cfg):
    from urbannav_cli.agents.policy import load_policy
    from urbannav_cli.common.manifest import write_record

    ckpt = _fake_checkpoint(tmp_path / "checkpoint.pt")
    write_record(smoke_cfg, "train-lstm-s0", {}, inputs=[], outputs=[ckpt])
    with pytest.raises(UrbannavError, match="config hash"):  # intact: gets as far as the env-hash check
        load_policy(ckpt, smoke_cfg)
    flip_byte(ckpt, offset=ckpt.stat().st_size - 40)
    with pytest.raises(UrbannavError, match=r"checkpoint\.pt: sha256 differs from the train-lstm-s0 record"):
        load_policy(ckpt, smoke_cfg)


def test_dataset_policy_is_refused_on_another_flow_source(dataset, tmp_path):
    from urbannav_cli.agents.policy import env_config_hash, load_policy

    index, cfg = dataset
    on_data = env_config_hash(cfg, index)
    assert on_data != env_config_hash(cfg) and env_config_hash(cfg) == env_config_hash(cfg, None)
    other = build_dataset(tmp_path / "other", cfg, shape=(12, 7, 5), n_snap=12, size=3,
                          func=lambda X, Y, Z, t: (X, Y, Z + t))
    assert env_config_hash(cfg, other) != on_data
    ckpt = _fake_checkpoint(tmp_path / "checkpoint.pt", env_hash=on_data)
    with pytest.raises(UrbannavError, match=r"checkpoint\.pt: trained with .* analytic flow \(no --index\)"):
        load_policy(ckpt, cfg)
    with pytest.raises(UrbannavError, match=r"checkpoint\.pt: trained with .* on the flow index"):
        load_policy(ckpt, cfg, other)
    with pytest.raises(UrbannavError, match=r"checkpoint model does not load"):  # the hash check passes
        load_policy(ckpt, cfg, index)


def test_nan_position_is_an_error(dataset):
    index, cfg = dataset
    ff = FlowField.open(index, "all", cfg=cfg)
    pts = ff.index.block_float[:4, 6:9].copy()
    pts[2, 1] = np.nan
    with pytest.raises(UrbannavError, match=r"FlowField: NaN query position \(point 2 of 4"):
        ff.velocity(pts, 0.2)
    with pytest.raises(UrbannavError, match="FlowField: NaN query position"):
        ff.velocity_at(0.5, float("nan"), 0.0, 0.2)


@pytest.mark.parametrize("name", ["blocks.npz"])
def test_corrupt_index_arrays_give_one_line_errors(dataset, name):
    import json

    index, cfg = dataset
    target = index / name
    target.write_bytes(target.read_bytes()[: target.stat().st_size // 2])
    with pytest.raises(UrbannavError, match=rf"{name}: size \d+ bytes differs from .*index\.json"):
        FlowField.open(index, "all", cfg=cfg)
    info = json.loads((index / "index.json").read_text())  # an index without the recorded hashes (version 0)
    del info["index_files"], info["format_version"]
    (index / "index.json").write_text(json.dumps(info))
    with pytest.raises(UrbannavError, match=rf"{name}: unreadable"):
        FlowField.open(index, "all", cfg=cfg)
    (index / "index.json").write_text("{ not json")
    with pytest.raises(UrbannavError, match=r"index\.json: unreadable index"):
        FlowField.open(index, "all", cfg=cfg)


@pytest.mark.parametrize("row,message", [
    ("7,success,1,0,0,0,45,1.5", r"line 3 has 8 fields, the header has 10"),
    ("7,success,1,0,0,0,45,1.5,2.0,3.0,99", r"line 3 has 11 fields, the header has 10"),
    ("7,success,1,0,0,0,forty,1.5,2.0,3.0", r"line 3: column steps = 'forty' is not a number"),
])
def test_corrupt_eval_csv_row_is_a_one_line_error(tmp_path, row, message):
    from urbannav_cli.report.metrics import evaluation_metrics

    header = "pair_id,outcome,success,crash,out_of_bounds,timeout,steps,energy,path_length,return"
    (tmp_path / "eval").mkdir()
    table = tmp_path / "eval" / "straight.csv"
    table.write_text(f"{header}\n0,success,1,0,0,0,40,1.2,2.0,3.0\n{row}\n")
    with pytest.raises(UrbannavError, match=rf"straight\.csv: {message}"):
        evaluation_metrics(tmp_path)
    table.write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(UrbannavError, match=r"straight\.csv: "):
        evaluation_metrics(tmp_path)


# ------------------------------------------------------------------ interruptions and concurrency
HOLD = """
import sys, time
import os
from pathlib import Path
from urbannav_cli.common.atomic import atomic_dir
with atomic_dir(Path(sys.argv[1])) as tmp:
    (tmp / "part").write_bytes(b"x" * 1000)
    print("writing", flush=True)
    time.sleep(60)
"""


def _start_writer(out):
    """A process inside ``atomic_dir(out)``, returned once it has its temporary directory and lock."""
    import os
    import subprocess
    import sys

    proc = subprocess.Popen([sys.executable, "-c", HOLD, str(out)], stdout=subprocess.PIPE, text=True,
                            env={**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)})
    assert proc.stdout.readline().strip() == "writing"
    return proc


@pytest.mark.parametrize("sig", ["SIGKILL", "SIGTERM"])
def test_killed_writer_leaves_nothing_the_next_run_does_not_clean(tmp_path, sig):
    import signal

    from urbannav_cli.common.atomic import atomic_dir

    out = tmp_path / "blocks"
    proc = _start_writer(out)
    proc.send_signal(getattr(signal, sig))
    proc.wait(timeout=30)
    left = sorted(p.name for p in tmp_path.iterdir())
    assert any(n.startswith(".blocks.tmp-") for n in left), left  # what the killed stage left behind
    with atomic_dir(out) as tmp:
        (tmp / "done").write_text("ok")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["blocks"]
    assert [p.name for p in out.iterdir()] == ["done"]


def test_second_writer_is_refused_and_a_dead_writers_lock_is_not_stale(tmp_path):
    from urbannav_cli.common.atomic import atomic_dir

    out = tmp_path / "grid"
    proc = _start_writer(out)
    try:
        with pytest.raises(UrbannavError, match=rf"grid: another process \(pid {proc.pid}\) is writing this output"):
            with atomic_dir(out):
                pass
    finally:
        proc.kill()
        proc.wait(timeout=30)
    assert (tmp_path / ".grid.lock").exists()  # SIGKILL: the lock file stays, but its flock died with the process
    with atomic_dir(out) as tmp:
        (tmp / "a").write_text("second")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["grid"]


def test_convert_refuses_a_concurrent_writer_and_cleans_killed_runs(tmp_path):
    import os
    import subprocess
    import sys

    from test_convert import deformed_case
    from urbannav_cli.grid.convert import SerialComm, convert_case

    case = deformed_case(tmp_path, n=4)
    out = tmp_path / "g"
    stale = [tmp_path / ".g.tmp-0badc0de", tmp_path / ".g.tmp-999999999@x-0badc0de"]  # old and new naming
    for d in stale:
        d.mkdir()
        (d / "grid_00000.h5").write_bytes(b"partial")
    hold = ("import sys, time; from urbannav_cli.common.lock import output_lock\n"
            "with output_lock(sys.argv[1]):\n    print('locked', flush=True); time.sleep(60)")
    proc = subprocess.Popen([sys.executable, "-c", hold, str(out)], stdout=subprocess.PIPE, text=True,
                            env={**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)})
    assert proc.stdout.readline().strip() == "locked"
    try:
        with pytest.raises(UrbannavError, match=r"/g: another process .* is writing this output"):
            convert_case(case, out, [(0, 1)] * 3, (5, 5, 5), comm=SerialComm())
        assert not out.exists()
    finally:
        proc.terminate()
        proc.wait(timeout=30)
    convert_case(case, out, [(0, 1)] * 3, (5, 5, 5), comm=SerialComm())
    assert not stale[0].exists() and sorted(p.name for p in tmp_path.iterdir() if p.name.startswith(".g")) == \
        [stale[1].name]  # another host's temporary (host "x") is not judged by its pid here
    assert (out / "plan.npz").is_file()


def test_corrupt_cached_plan_is_rebuilt_but_a_named_one_is_an_error(tmp_path):
    from test_convert import deformed_case
    from urbannav_cli.grid.convert import SerialComm, convert_case
    from urbannav_cli.grid.io import read_snapshot

    case = deformed_case(tmp_path, n=4)
    out = tmp_path / "g"
    first = convert_case(case, out, [(0, 1)] * 3, (5, 5, 5), comm=SerialComm())
    want = read_snapshot(out / "grid_00000.h5").velocity
    assert not first.plan_reused
    flip_byte(out / "plan.npz")
    again = convert_case(case, out, [(0, 1)] * 3, (5, 5, 5), comm=SerialComm())
    assert not again.plan_reused and np.array_equal(read_snapshot(out / "grid_00000.h5").velocity, want)
    named = tmp_path / "plan.npz"
    named.write_bytes((out / "plan.npz").read_bytes()[:300])
    with pytest.raises(UrbannavError, match=r"plan\.npz: unreadable interpolation plan"):
        convert_case(case, tmp_path / "g2", [(0, 1)] * 3, (5, 5, 5), comm=SerialComm(), plan_path=named)
    assert not (tmp_path / "g2").exists()


def test_interrupted_forcerun_convert_is_not_nothing_to_be_done(tmp_path, repo):
    """Snakemake deletes an output before re-running its rule, so Ctrl-C during `--forcerun convert`
    leaves the grid gone and everything downstream present; a plain rerun must rebuild the grid."""
    import os
    import shutil
    import subprocess
    import sys

    snakemake = shutil.which("snakemake", path=str(Path(sys.executable).parent)) or shutil.which("snakemake")
    if snakemake is None:
        pytest.skip("snakemake not installed")
    for name in ("Snakefile", "workflow", "config"):
        (shutil.copytree if (repo / name).is_dir() else shutil.copy)(repo / name, tmp_path / name)
    env = dict(os.environ, PATH=f"{Path(sys.executable).parent}:{os.environ['PATH']}",
               PYTHONPATH=os.pathsep.join(sys.path))

    def dry_run():
        proc = subprocess.run([snakemake, "-n", "--cores", "1", "--configfile", "config/smoke.yaml"], cwd=tmp_path,
                              capture_output=True, text=True, env=env, timeout=300)
        assert proc.returncode == 0, proc.stdout + proc.stderr
        return proc.stdout

    outputs = [line.split(":", 1)[1] for line in dry_run().splitlines() if line.startswith("    output:")]
    for stamp, line in enumerate(outputs):  # a completed run: every output, each newer than its inputs
        for name in (s.strip() for s in line.split(",")):
            path = tmp_path / name
            if Path(name).suffix:
                path.parent.mkdir(parents=True, exist_ok=True)
                path.write_text("done")
            else:
                path.mkdir(parents=True, exist_ok=True)
            os.utime(path, (1e9 + 10 * stamp, 1e9 + 10 * stamp))
    assert "Nothing to be done" in dry_run()
    shutil.rmtree(tmp_path / "data" / "smoke" / "grid")  # what the interrupted forced convert leaves
    plan = dry_run()
    assert "rule convert:" in plan and "rule decompose:" in plan and "rule report:" in plan


@pytest.mark.parametrize("flip", [0xFF, 0x55])
def test_corrupt_hdf5_object_header_is_a_one_line_error(tmp_path, flip):
    import h5py

    from flow_fixtures import quadratic_field, write_grid
    from urbannav_cli.grid.io import read_snapshot, snapshot_path

    write_grid(tmp_path / "grid", (6, 5, 4), 1, quadratic_field)
    path = snapshot_path(tmp_path / "grid", 0)
    with h5py.File(path) as f:
        addr = h5py.h5o.get_info(f["velocity"].id).addr  # byte offset of the dataset's object header
    data = bytearray(path.read_bytes())
    data[addr + (0 if flip == 0xFF else 8)] ^= flip
    path.write_bytes(bytes(data))
    with pytest.raises(UrbannavError, match=r"grid_00000\.h5: corrupt or unreadable HDF5"):
        read_snapshot(path)


def test_corrupt_trajectories_npz_is_a_one_line_error(tmp_path):
    from urbannav_cli.report.metrics import read_trajectories

    path = tmp_path / "lstm_s0_trajectories.npz"
    good = {"positions": np.zeros((2, 5, 3)), "start": np.zeros((2, 3)), "target": np.ones((2, 3)),
            "outcome": np.zeros(2, np.int8), "slice_u": np.zeros((4, 3), np.float32), "slice_z": np.float64(0.0),
            "grid_origin": np.zeros(3), "grid_spacing": np.ones(3)}
    np.savez(path, **good)
    assert set(read_trajectories(path)) == set(good)
    path.write_bytes(path.read_bytes()[:200])
    with pytest.raises(UrbannavError, match=r"lstm_s0_trajectories\.npz: corrupt or unreadable trajectories file"):
        read_trajectories(path)
    np.savez(path, **{k: v for k, v in good.items() if k != "slice_u"})
    with pytest.raises(UrbannavError, match=r"trajectories\.npz: not an evaluation trajectories file: slice_u \(missing\)"):
        read_trajectories(path)


def test_a_killed_write_of_another_file_in_the_folder_is_cleaned(tmp_path):
    """train writes numbered checkpoints: a kill during ckpt 10 leaves a temporary the next run
    (writing ckpt 20) must still remove; a live process's temporary is left alone."""
    import subprocess
    import sys

    from urbannav_cli.common.atomic import atomic_file, tmp_sibling

    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    pid = int(dead.stdout)
    mine = tmp_sibling(tmp_path / "ckpt_000010.pt")
    left = mine.with_name(mine.name.replace(f"tmp-{os.getpid()}@", f"tmp-{pid}@"))
    left.write_bytes(b"half a checkpoint")
    live = tmp_path / f".progress.csv.tmp-1@{mine.name.split('@')[1]}"  # pid 1 (init) runs
    live.write_text("x")
    with atomic_file(tmp_path / "ckpt_000020.pt") as tmp:
        tmp.write_bytes(b"checkpoint")
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([live.name, "ckpt_000020.pt"])


def test_the_writing_stage_remembers_its_hashes_so_the_next_stage_only_stats(tmp_path, smoke_cfg, monkeypatch):
    from flow_fixtures import quadratic_field, write_grid
    from urbannav_cli.common import manifest

    write_grid(tmp_path / "grid", (6, 5, 4), 5, quadratic_field)
    manifest.write_record(smoke_cfg, "convert", {}, inputs=[], outputs=[tmp_path / "grid"])
    calls = []
    real = manifest.sha256_file
    monkeypatch.setattr(manifest, "sha256_file", lambda p, *a: calls.append(Path(p).name) or real(p, *a))
    assert manifest.verify_inputs(smoke_cfg, [tmp_path / "grid"]) == 5 and calls == []
    flip_byte(tmp_path / "grid" / "grid_00002.h5")
    with pytest.raises(UrbannavError, match=r"grid_00002\.h5: sha256 differs from the convert record"):
        manifest.verify_inputs(smoke_cfg, [tmp_path / "grid"])
    assert calls == ["grid_00002.h5"]
