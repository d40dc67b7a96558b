"""Files a user may be sent (a checkpoint, a run folder to resume, Zermelo plans, a flow index, an npz,
a config, a grid file) are read without running code from them: a crafted payload (a pickle whose
``__reduce__`` creates a marker file) is refused with a one-line error naming the file, and the
marker never appears. Checkpoints are in format 2 (``urbannav_cli/agents/checkpoint.py``), which
``torch.load(weights_only=True)`` reads; ``urbannav data convert-checkpoint`` converts the old
pickled format of trusted files, bit for bit, and keeps the manifest records true."""

from __future__ import annotations

import hashlib
import json
import os
import pickle
import subprocess
import sys
from collections import OrderedDict
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml
from typer.testing import CliRunner

from urbannav_cli.cli import app
from urbannav_cli.common.errors import UrbannavError

REPO = Path(__file__).resolve().parents[1]
DIGESTS = Path(__file__).resolve().parent / "checkpoint_digests.json"


class Payload:
    """Unpickling this creates ``marker``: what a crafted file would do instead (run any code)."""

    def __init__(self, marker: Path):
        self.marker = str(marker)

    def __reduce__(self):
        return open, (self.marker, "w")


@pytest.fixture(autouse=True)
def own_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))


@pytest.fixture
def marker(tmp_path):
    path = tmp_path / "PAYLOAD_RAN"
    yield path
    assert not path.exists(), "the payload ran"


@pytest.fixture
def cfg_file(tmp_path):
    """The smoke profile with its manifest in ``tmp_path`` (no records: nothing is verified by hash)."""
    profile = yaml.safe_load((REPO / "config" / "smoke.yaml").read_text())
    profile["paths"]["manifest"] = str(tmp_path / "manifest")
    path = tmp_path / "cfg.yaml"
    path.write_text(yaml.safe_dump(profile))
    return path


def evil_checkpoint(path: Path, marker: Path) -> Path:
    """A checkpoint-shaped pickle (what ``torch.save`` wrote before format 2) carrying a payload."""
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save({"variant": "lstm", "agent": {}, "env_hash": "0" * 16, "normalizer": {}, "model_cfg": {},
                "action_scale": np.ones(3, np.float32), "payload": Payload(marker)}, path)
    return path


def refusal(result, path: Path) -> str:
    """The one-line error of a CliRunner result (or an exception) that names ``path``."""
    exc = result if isinstance(result, BaseException) else result.exception
    assert isinstance(exc, UrbannavError), getattr(result, "output", exc)
    message = str(exc)
    assert "\n" not in message and str(path) in message, message
    return message


def invoke(args: list) -> object:
    return CliRunner().invoke(app, [str(a) for a in args])


def tiny_run(run_dir: Path, variant: str, seed: int, **kwargs) -> dict:
    """Train ``variant`` for two iterations in the stand-in env (no flow data) into ``run_dir``; its config."""
    from urbannav_cli.agents.standin import StandInNavVec
    from urbannav_cli.agents.train import train
    from urbannav_cli.common.config import deep_merge, load_config

    cfg = deep_merge(load_config(REPO / "config" / "smoke.yaml"),
                     {"agents": {"ppo": {"num_envs": 4, "num_steps": 8, "total_timesteps": 64, "num_minibatches": 2,
                                         "checkpoint_every": 1}}})
    train(cfg, variant, seed, run_dir, show_progress=False, **kwargs,
          env_factory=lambda c, arch, n: StandInNavVec(n, obs_mode="flat", flow_history=c["env"]["flow_history"]))
    return cfg


def to_old_format(path: Path) -> None:
    """Rewrite a checkpoint as ``train`` wrote it before format 2 (torch.save of numpy objects)."""
    from urbannav_cli.agents.checkpoint import load_checkpoint

    content = load_checkpoint(path)
    del content["format_version"]
    torch.save(content, path)


# -- checkpoints -----------------------------------------------------------------------------------

def test_evaluate_refuses_a_pickled_checkpoint_without_running_it(tmp_path, cfg_file, marker):
    ckpt = evil_checkpoint(tmp_path / "evil.pt", marker)
    result = invoke(["evaluate", "--config", cfg_file, "--method", "lstm", "--checkpoint", ckpt,
                     "--out", tmp_path / "eval" / "lstm.csv"])
    message = refusal(result, ckpt)
    assert "io.open" in message and "urbannav data convert-checkpoint" in message  # names what it would run
    assert not (tmp_path / "eval" / "lstm.csv").exists()


def test_the_cli_exits_1_with_one_line_naming_the_file(tmp_path, cfg_file, marker):
    ckpt = evil_checkpoint(tmp_path / "evil.pt", marker)
    env = dict(os.environ, PYTHONPATH=str(REPO), XDG_CACHE_HOME=str(tmp_path / "cache"))
    proc = subprocess.run([sys.executable, "-m", "urbannav_cli.cli", "evaluate", "--config", str(cfg_file),
                           "--method", "lstm", "--checkpoint", str(ckpt), "--out", str(tmp_path / "lstm.csv")],
                          cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 1, proc.stderr
    errors = [line for line in proc.stderr.splitlines() if line.startswith("error:")]
    assert len(errors) == 1 and str(ckpt) in errors[0] and "refused unread" in errors[0], proc.stderr
    assert not (tmp_path / "lstm.csv").exists()


def test_influence_refuses_a_pickled_checkpoint_without_running_it(tmp_path, cfg_file, marker):
    ckpt = evil_checkpoint(tmp_path / "lstm_s0" / "checkpoint.pt", marker)
    result = invoke(["influence", "--config", cfg_file, "--run", ckpt.parent, "--out", tmp_path / "lstm_s0.json"])
    refusal(result, ckpt)
    assert not (tmp_path / "lstm_s0.json").exists()


@pytest.mark.parametrize("where", ["run", "partial"])
def test_train_resume_refuses_a_pickled_periodic_checkpoint(tmp_path, cfg_file, marker, where):
    """``train --resume`` of a run folder, and the automatic resume of an interrupted (partial) run:
    the periodic checkpoint holds env and RNG states, and is read the same safe way."""
    out = tmp_path / "run"
    folder = out if where == "run" else tmp_path / ".run.partial"
    ckpt = evil_checkpoint(folder / "checkpoints" / "iter_000002.pt", marker)
    args = ["train", "--config", cfg_file, "--variant", "lstm", "--seed", "0", "--out", out]
    refusal(invoke(args + (["--resume"] if where == "run" else [])), ckpt)
    assert not (out / "checkpoint.pt").exists()


def test_a_checkpoint_in_the_old_format_says_how_to_convert_it_and_converts_bit_for_bit(tmp_path):
    """A trusted pre-format-2 file (numpy arrays pickled as numpy objects, as ``train`` wrote them) is
    refused with the conversion command; converted, it holds the same values and loads as a policy,
    and its bytes are those the trainer writes now."""
    from urbannav_cli.agents import load_policy
    from urbannav_cli.agents.checkpoint import load_checkpoint

    cfg = tiny_run(tmp_path / "run", "lstm", 0)
    new = tmp_path / "run" / "checkpoint.pt"
    written = new.read_bytes()
    content = load_checkpoint(new)
    assert isinstance(content["action_scale"], np.ndarray) and isinstance(content["normalizer"]["mean"], np.ndarray)
    old = tmp_path / "old" / "checkpoint.pt"
    old.parent.mkdir()
    old.write_bytes(written)
    to_old_format(old)  # the old writer: torch.save of the same dict, numpy arrays and all
    with pytest.raises(UrbannavError) as info:
        load_policy(old, cfg)
    assert f"`urbannav data convert-checkpoint {old}`" in refusal(info.value, old)
    assert "numpy" in str(info.value)
    result = invoke(["data", "convert-checkpoint", old, "--manifest", tmp_path / "none"])
    assert result.exit_code == 0, result.output
    assert old.read_bytes() == written  # the trainer's bytes, so a converted run and a new one agree
    assert load_policy(old, cfg).variant == "lstm"
    result = invoke(["data", "convert-checkpoint", old, "--manifest", tmp_path / "none"])
    assert result.exit_code == 0 and "already in format 2" in result.output


def test_a_periodic_checkpoint_in_the_old_format_resumes_bit_for_bit_once_converted(tmp_path):
    """The trainer state (optimiser, normalisers, numpy and torch RNG states, numpy scalars, env state) of
    an interrupted run trained before format 2: refused unread, then converted, then resumed to the very
    weights of the uninterrupted run."""
    from train_hooks import Interrupt, stop_after

    tiny_run(tmp_path / "full", "gtrxl", 2)
    with pytest.raises(Interrupt):
        tiny_run(tmp_path / "cut", "gtrxl", 2, on_iteration=stop_after(1))
    periodic = tmp_path / "cut" / "checkpoints" / "iter_000001.pt"
    to_old_format(periodic)
    with pytest.raises(UrbannavError) as info:
        tiny_run(tmp_path / "cut", "gtrxl", 2, resume=True)
    assert "convert-checkpoint" in refusal(info.value, periodic)
    result = invoke(["data", "convert-checkpoint", tmp_path / "cut", "--manifest", tmp_path / "none"])
    assert result.exit_code == 0, result.output
    tiny_run(tmp_path / "cut", "gtrxl", 2, resume=True)
    assert (tmp_path / "cut" / "checkpoint.pt").read_bytes() == (tmp_path / "full" / "checkpoint.pt").read_bytes()


def test_same_config_same_checkpoint_bits(tmp_path):
    for name in ("a", "b"):
        tiny_run(tmp_path / name, "gtrxl", 1)
    assert (tmp_path / "a" / "checkpoint.pt").read_bytes() == (tmp_path / "b" / "checkpoint.pt").read_bytes()


def test_the_format_round_trips_numpy_exactly_and_the_writer_refuses_objects(tmp_path, marker):
    from urbannav_cli.agents.checkpoint import CheckpointContentError, load_checkpoint, write_checkpoint

    state = OrderedDict(w=torch.arange(6, dtype=torch.float32).reshape(2, 3))
    state._metadata = OrderedDict({"": {"version": 1}})
    payload = {"f64": np.array([0.1, np.nan, -0.0]), "f32": np.ones((2, 2), np.float32)[:, :1],
               "i64": np.arange(3), "bool": np.array([True, False]), "zero_d": np.array(2.5),
               "scalar": np.float64(1 / 3), "s32": np.float32(0.1), "flag": np.bool_(True),
               "big_int": 2 ** 127 + 5, "tuple": (1.5, None, "x"), "agent": state, "keys": {0: [1, 2]},
               "big_endian": np.arange(4, dtype=">i4")}
    path = write_checkpoint(tmp_path / "c.pt", payload)
    back = load_checkpoint(path)
    assert list(back) == ["format_version", *payload]
    for key, value in payload.items():
        got = back[key]
        assert type(got) is type(value) or key == "big_endian", key
        if isinstance(value, (np.ndarray, np.generic)):
            assert got.dtype == value.dtype.newbyteorder("=") and got.shape == np.shape(value), key
            assert np.array_equal(got, value, equal_nan=True) and np.asarray(got).tobytes() == \
                np.asarray(value, got.dtype).tobytes(), key
    assert back["agent"]._metadata == state._metadata and torch.equal(back["agent"]["w"], state["w"])
    assert back["tuple"] == (1.5, None, "x") and back["keys"] == {0: [1, 2]} and back["big_int"] == 2 ** 127 + 5
    for bad in (Payload(marker), np.array([Payload(marker)], dtype=object), np.array(["text"]), {(1, 2): 0},
                {"__ndarray__": 1}):
        with pytest.raises(CheckpointContentError):
            write_checkpoint(tmp_path / "bad.pt", {"x": bad})
    assert not (tmp_path / "bad.pt").exists()


@pytest.mark.parametrize("content, problem", [(b"not a checkpoint", "neither a torch archive nor a pickle"),
                                              (None, "format_version None")])
def test_other_files_are_one_line_errors(tmp_path, content, problem):
    from urbannav_cli.agents.checkpoint import load_checkpoint

    path = tmp_path / "c.pt"
    if content is None:
        torch.save({"weights": torch.ones(2)}, path)  # safe to read, but not an urbannav checkpoint
    else:
        path.write_bytes(content)
    with pytest.raises(UrbannavError) as info:
        load_checkpoint(path)
    assert problem in refusal(info.value, path)


# -- converting with the manifest -----------------------------------------------------------------

def _old_run(root: Path) -> Path:
    """``root/results/train/lstm_s0/checkpoint.pt`` in the old format (a committed default checkpoint
    as 9409dcf stored it, or a small stand-in where it is absent)."""
    path = root / "results" / "train" / "lstm_s0" / "checkpoint.pt"
    path.parent.mkdir(parents=True)
    torch.save({"variant": "lstm", "agent": OrderedDict(w=torch.ones(3)), "normalizer": {"mean": np.zeros(2)},
                "action_scale": np.ones(3, np.float32), "env_hash": "0" * 16}, path)
    return path


def _records(root: Path, ckpt: Path) -> None:
    """train → evaluate → report records of a profile in ``root/data_manifest``, as the stages write them."""
    from urbannav_cli.common.manifest import write_record

    cfg = {"profile": "p", "paths": {"manifest": str(root / "data_manifest")}}
    table = root / "results" / "eval" / "lstm_s0.csv"
    table.parent.mkdir(parents=True)
    table.write_text("pair_id\n0\n")
    write_record(cfg, "train-lstm-s0", {}, inputs=[], outputs=[ckpt])
    write_record(cfg, "evaluate-lstm-s0", {}, inputs=[ckpt], outputs=[table])
    report = root / "results" / "report.md"
    report.write_text("report\n")
    write_record(cfg, "report", {}, inputs=[table], outputs=[report])


def test_converting_updates_every_record_and_keeps_times(tmp_path):
    from urbannav_cli.common.manifest import sha256_file
    from urbannav_cli.data import checks

    ckpt = _old_run(tmp_path)
    _records(tmp_path, ckpt)
    past = 1_600_000_000_000_000_000
    for p in (ckpt, ckpt.parent):
        os.utime(p, ns=(past, past))
    old_sha = sha256_file(ckpt)
    result = invoke(["data", "convert-checkpoint", tmp_path / "results", "--manifest", tmp_path / "data_manifest"])
    assert result.exit_code == 0, result.output
    assert ckpt.stat().st_mtime_ns == past and ckpt.parent.stat().st_mtime_ns == past  # Snakemake sees no change
    profile = tmp_path / "data_manifest" / "p"
    assert checks.verify(profile)[1] == [] and set(checks.status(profile).values()) == {"ok"}
    train = json.loads((profile / "train-lstm-s0.json").read_text())
    assert train["outputs"][0]["sha256"] == sha256_file(ckpt) != old_sha
    assert train["outputs"][0]["converted_from_sha256"] == old_sha
    assert [r["stage"] for r in checks.lineage([profile], tmp_path / "results" / "report.md")] == \
        ["report", "evaluate-lstm-s0", "train-lstm-s0"]  # every link found by its (new) digest


def test_converting_refuses_a_file_changed_since_its_record_and_completes_after_a_kill(tmp_path, monkeypatch):
    from urbannav_cli.data import checks, convert

    ckpt = _old_run(tmp_path)
    _records(tmp_path, ckpt)
    manifest = tmp_path / "data_manifest"
    before = {p: p.read_bytes() for p in manifest.rglob("*.json")}
    pristine = ckpt.read_bytes()
    torch.save({"variant": "lstm", "agent": {}, "action_scale": np.zeros(3)}, ckpt)  # not what train wrote
    result = invoke(["data", "convert-checkpoint", ckpt, "--manifest", manifest])
    assert "differs from the train-lstm-s0 record" in refusal(result, ckpt) and "not converted" in str(result.exception)
    assert {p: p.read_bytes() for p in manifest.rglob("*.json")} == before  # nothing written
    assert sorted(p.name for p in ckpt.parent.iterdir()) == ["checkpoint.pt"]
    ckpt.write_bytes(pristine)

    real = os.replace

    def killed(src, dst):  # killed after the records were written, before the file was replaced
        if Path(dst) == ckpt:
            raise KeyboardInterrupt
        return real(src, dst)

    monkeypatch.setattr(convert.os, "replace", killed)
    with pytest.raises(KeyboardInterrupt):
        convert.convert_checkpoints([ckpt], manifest)
    assert ckpt.read_bytes() == pristine and sorted(p.name for p in ckpt.parent.iterdir()) == ["checkpoint.pt"]
    monkeypatch.setattr(convert.os, "replace", real)
    converted, _, _ = convert.convert_checkpoints([ckpt], manifest)  # run again: completes
    assert [c[0] for c in converted] == [ckpt]
    assert checks.verify(manifest / "p")[1] == [] and set(checks.status(manifest / "p").values()) == {"ok"}


def test_the_convert_command_says_it_is_only_for_trusted_files():
    result = invoke(["data", "convert-checkpoint", "--help"])
    assert result.exit_code == 0 and "ONLY FOR FILES YOU TRUST" in " ".join(result.output.split())


# -- the committed checkpoints --------------------------------------------------------------------

def checkpoint_digest(value) -> str:
    """sha256 over everything a checkpoint holds, in order: keys, container kinds, every tensor's and
    numpy array's dtype, shape and bytes, numpy scalars' dtype and bytes, and the repr of every other
    value (``format_version`` left out): equal digests mean equal bits, whichever format holds them.
    :data:`DIGESTS` holds the digests of the committed checkpoints as 9409dcf stored them (pickled)."""
    h = hashlib.sha256()

    def feed(x):
        if isinstance(x, dict):
            h.update(f"{type(x).__name__}{{".encode())
            for key, item in x.items():
                if key != "format_version":
                    h.update(f"<{key!r}>".encode())
                    feed(item)
            if isinstance(x, OrderedDict) and hasattr(x, "_metadata"):
                h.update(b"_metadata")
                feed(x._metadata)
            h.update(b"}")
        elif isinstance(x, (list, tuple)):
            h.update(f"{type(x).__name__}[".encode())
            for item in x:
                feed(item)
            h.update(b"]")
        elif isinstance(x, torch.Tensor):
            h.update(f"tensor {x.dtype} {tuple(x.shape)}".encode() + x.detach().cpu().contiguous().numpy().tobytes())
        elif isinstance(x, np.ndarray):
            h.update(f"ndarray {x.dtype} {x.shape}".encode() + np.ascontiguousarray(x).tobytes())
        elif isinstance(x, np.generic):
            h.update(f"scalar {x.dtype}".encode() + x.tobytes())
        else:
            h.update(f"{type(x).__name__} {x!r}".encode())

    feed(value)
    return h.hexdigest()


def test_the_committed_checkpoints_are_converted_bit_for_bit_and_their_records_agree():
    from urbannav_cli.agents.checkpoint import load_checkpoint
    from urbannav_cli.common.manifest import sha256_file

    expected = json.loads(DIGESTS.read_text())
    present = {p: digest for p, digest in expected.items() if (REPO / p).is_file()}
    if not present:
        pytest.skip("no committed checkpoints in this checkout")
    for rel, digest in present.items():
        assert checkpoint_digest(load_checkpoint(REPO / rel)) == digest, rel
    recorded = {}
    for record in (REPO / "data_manifest").glob("*/*.json"):
        for entry in json.loads(record.read_text())["outputs"]:
            if entry["path"] in present:
                recorded[entry["path"]] = entry
    assert recorded  # the pipeline's runs; results/recipe/runs/* were trained by hand and have no record
    for rel, entry in recorded.items():
        assert (sha256_file(REPO / rel), (REPO / rel).stat().st_size) == (entry["sha256"], entry["size"]), rel


# -- npz, yaml, HDF5 ------------------------------------------------------------------------------

def evil_npz(path: Path, marker: Path, name: str = "x", **arrays) -> Path:
    """An npz whose array ``name`` is an object array: loading it with allow_pickle would run the payload."""
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez(path, **{name: np.array([Payload(marker)], dtype=object)}, **arrays)
    return path


def test_zermelo_plans_holding_a_pickle_are_refused(tmp_path, cfg_file, marker):
    from urbannav_cli.common.manifest import sha256_file

    plans = tmp_path / "plans"
    npz = evil_npz(plans / "plans.npz", marker, "pair_id")
    (plans / "plans.json").write_text(json.dumps({"plans_npz_sha256": sha256_file(npz), "model": "frozen-random"}))
    result = invoke(["evaluate", "--config", cfg_file, "--method", "zermelo", "--plans", plans,
                     "--out", tmp_path / "zermelo.csv"])
    refusal(result, npz)


def test_a_block_index_holding_a_pickle_is_refused(tmp_path, marker):
    from urbannav_cli.blocks.index import load_index

    index = tmp_path / "index"
    npz = evil_npz(index / "blocks.npz", marker, "block_int", block_float=np.zeros((1, 9)))
    (index / "index.json").write_text(json.dumps({"blocks_dir_relative": "../blocks", "times": [0.0], "splits": {},
                                                  "layout": {"shape": [1, 1, 1], "size": 10}, "block_files": []}))
    with pytest.raises(UrbannavError) as info:
        load_index(index)
    refusal(info.value, npz)


@pytest.mark.parametrize("kind", ["restart", "interpolation-plan", "trajectories"])
def test_other_npz_files_holding_a_pickle_are_refused(tmp_path, marker, kind):
    """The flow solver's restart (``simulate --resume``), convert's cached interpolation plan and an
    evaluation's trajectories (read by ``report``)."""
    if kind == "restart":
        from urbannav_cli.simulate.run import RESTART_NAME, _load_restart

        npz = evil_npz(tmp_path / RESTART_NAME, marker, "key")
        load = lambda: _load_restart(tmp_path, None, "key")  # noqa: E731
    elif kind == "interpolation-plan":
        from urbannav_cli.grid.sem import InterpolationPlan

        npz = evil_npz(tmp_path / "plan.npz", marker, "meta")
        load = lambda: InterpolationPlan.load(npz)  # noqa: E731
    else:
        from urbannav_cli.report.metrics import read_trajectories

        npz = evil_npz(tmp_path / "lstm_trajectories.npz", marker, "positions")
        load = lambda: read_trajectories(npz)  # noqa: E731
    with pytest.raises(UrbannavError) as info:
        load()
    refusal(info.value, npz)


def test_a_yaml_config_with_python_tags_is_refused(tmp_path, marker):
    config = tmp_path / "evil.yaml"
    config.write_text(f"profile: smoke\nagents: !!python/object/apply:builtins.open [{str(marker)!r}, w]\n")
    result = invoke(["evaluate", "--config", config, "--method", "straight", "--out", tmp_path / "straight.csv"])
    assert "not valid YAML" in refusal(result, config)


def test_a_grid_file_with_a_pickled_attribute_is_refused(tmp_path, marker):
    """HDF5 attributes never unpickle; an opaque one holding a pickle is just bytes the reader rejects."""
    import h5py

    from urbannav_cli.grid.io import read_snapshot

    path = tmp_path / "grid_00000.h5"
    with h5py.File(path, "w") as f:
        for axis in "xyz":
            f[axis] = np.linspace(0.0, 1.0, 3)
        f["velocity"] = np.zeros((3, 3, 3, 3), np.float32)
        f["solid"] = np.zeros((3, 3, 3), np.uint8)
        f.attrs["time"] = np.void(pickle.dumps(Payload(marker)))
        f.attrs["index"] = 0
    with pytest.raises(UrbannavError) as info:
        read_snapshot(path)
    refusal(info.value, path)
