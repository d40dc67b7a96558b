"""Format versions (urbannav_cli/common/formats.py): every checkpoint, block index, plans file and
manifest record carries a ``format_version``; each type's ``migrate()`` reads every older version (a
file without one is version 0: those committed today) in the current shape, with the same results;
a version newer than the code is a one-line error naming the file and the version."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from urbannav_cli.common.errors import UrbannavError
from flow_fixtures import build_dataset

REPO = Path(__file__).resolve().parents[1]


def one_line_error(info, path: Path, *words: str) -> str:
    """The message of a raised :class:`UrbannavError`: one line naming ``path`` and every one of ``words``."""
    message = str(info.value)
    assert "\n" not in message and str(path) in message, message
    assert all(word in message for word in words), message
    return message


def test_format_version_reads_absent_as_0_and_refuses_newer_and_non_integers(tmp_path):
    from urbannav_cli.common.formats import format_version

    path = tmp_path / "x.json"
    assert format_version({}, 2, path, "thing") == 0
    assert format_version({"format_version": 2}, 2, path, "thing") == 2
    with pytest.raises(UrbannavError) as info:
        format_version({"format_version": 3}, 2, path, "thing")
    one_line_error(info, path, "thing format_version 3 is newer", "(2)")
    for bad in ("1", True, -1, 1.0, None):
        with pytest.raises(UrbannavError) as info:
            format_version({"format_version": bad}, 2, path, "thing")
        one_line_error(info, path, "not a readable thing")


# -- checkpoints -----------------------------------------------------------------------------------

def _current_lstm() -> dict:
    """A checkpoint's content as ``train`` writes it now (the keys migrate reads)."""
    from urbannav_cli.agents.policy import model_config
    from urbannav_cli.common.config import load_config

    cfg = load_config(REPO / "config" / "smoke.yaml")
    return {"format_version": 2, "variant": "lstm-long", "arch": "lstm", "flow_input": "zero",
            "model_cfg": model_config(cfg), "obs_dim": 53, "action_dim": 3}


def test_checkpoint_migrate_fills_what_older_releases_left_out_and_keeps_current_ones():
    from urbannav_cli.agents.checkpoint import LSTM_ENCODER_DIM_BEFORE_KEY, migrate
    from urbannav_cli.agents.policy import build_agent

    current = _current_lstm()
    assert migrate(current) is current
    agents = current["model_cfg"]["agents"]
    old_agents = {**agents, "ppo": {k: v for k, v in agents["ppo"].items() if k != "thrust_init"},
                  "lstm": {k: v for k, v in agents["lstm"].items() if k != "encoder_dim"},
                  "flow_gtrxl": {k: v for k, v in agents["flow_gtrxl"].items() if k != "flow_input"}}
    old = {k: v for k, v in current.items() if k not in ("arch", "flow_input")}
    old = {**old, "variant": "lstm", "model_cfg": {**current["model_cfg"], "agents": old_agents}}
    snapshot = json.dumps(old, sort_keys=True)
    new = migrate(old)
    assert json.dumps(old, sort_keys=True) == snapshot  # nothing changed in place
    assert (new["arch"], new["flow_input"]) == ("lstm", "simulated")
    assert new["model_cfg"]["agents"]["ppo"]["thrust_init"] == 0.0
    assert new["model_cfg"]["agents"]["lstm"]["encoder_dim"] == LSTM_ENCODER_DIM_BEFORE_KEY
    assert type(build_agent(new)).__name__ == "LSTMAgent"
    assert migrate(new) is new  # the current shape


@pytest.mark.parametrize("rel", ["results/study-thrust0/train/lstm_s0/checkpoint.pt",
                                 "results/study-thrust0/train/mlp_s0/checkpoint.pt"])
def test_committed_checkpoints_without_thrust_init_build_strictly_and_their_content_is_unchanged(rel):
    """The committed checkpoints trained before agents.ppo.thrust_init (model_cfg without it): the
    content as read stays as stored (tests/test_untrusted_files.py checks its digest), the migrated
    one builds the network its weights fit."""
    from urbannav_cli.agents.checkpoint import load_checkpoint
    from urbannav_cli.agents.policy import build_agent, read_checkpoint

    path = REPO / rel
    if not path.is_file():
        pytest.skip(f"{rel} not committed")
    raw = load_checkpoint(path)
    assert "thrust_init" not in raw["model_cfg"]["agents"]["ppo"]
    saved = read_checkpoint(path)
    assert saved["model_cfg"]["agents"]["ppo"]["thrust_init"] == 0.0 and "thrust_init" not in raw["model_cfg"]["agents"]["ppo"]
    agent = build_agent(saved)
    agent.load_state_dict(saved["agent"])  # strict: every tensor matches
    assert torch.isfinite(agent.step({"main_obs": torch.zeros(2, saved["obs_dim"])}, agent.initial_state(2),
                                     torch.ones(2, dtype=torch.bool))[0].mean).all()


def test_a_checkpoint_of_a_newer_format_is_one_line_naming_it(tmp_path):
    from urbannav_cli.agents.checkpoint import FORMAT_VERSION
    from urbannav_cli.agents.policy import read_checkpoint

    path = tmp_path / "c.pt"
    torch.save({"format_version": FORMAT_VERSION + 1, "variant": "lstm"}, path)
    with pytest.raises(UrbannavError) as info:
        read_checkpoint(path)
    one_line_error(info, path, f"format_version {FORMAT_VERSION + 1} is newer")


# -- block indices ---------------------------------------------------------------------------------

def _as_version_0(index: Path, blocks: Path | None = None, **changes) -> dict:
    """Rewrite ``index``'s index.json as version 0 (no format_version, index_files, compression; an
    absolute ``blocks_dir`` when ``blocks`` is given); ``changes`` replace keys."""
    info = json.loads((index / "index.json").read_text())
    old = {k: v for k, v in info.items() if k not in ("format_version", "index_files", "compression")}
    if blocks is not None:
        old["blocks_dir"] = str(blocks.resolve())
    old.update(changes)
    (index / "index.json").write_text(json.dumps(old, indent=1) + "\n")
    return info


def test_an_index_is_written_in_the_current_version(tmp_path, smoke_cfg):
    from urbannav_cli.blocks.index import INDEX_VERSION, migrate

    index = build_dataset(tmp_path, smoke_cfg, shape=(12, 7, 5), n_snap=12, size=3)
    info = json.loads((index / "index.json").read_text())
    assert next(iter(info)) == "format_version" and info["format_version"] == INDEX_VERSION
    assert migrate(info, index) is info


def test_a_version_0_index_loads_the_same_and_has_the_same_flow_source(tmp_path, smoke_cfg):
    """A version-0 index, also one moved away from its blocks (found through its absolute path), loads
    the same tables, blocks, splits and times, and ties a policy to the same flow (env hash)."""
    from urbannav_cli.agents.policy import env_config_hash
    from urbannav_cli.blocks.index import load_index

    index = build_dataset(tmp_path, smoke_cfg, shape=(12, 7, 5), n_snap=12, size=3)
    before = load_index(index)
    hash_before = env_config_hash(smoke_cfg, index)
    _as_version_0(index, tmp_path / "blocks")
    for where in (index, tmp_path / "moved" / "index"):
        if where != index:  # the same index moved: blocks_dir_relative (../blocks) now finds nothing
            where.parent.mkdir()
            shutil.move(index, where)
        after = load_index(where)
        assert after.blocks_dir.resolve() == before.blocks_dir.resolve()
        assert after.compression == before.compression and after.splits == before.splits
        assert np.array_equal(after.times, before.times) and after.block_files == before.block_files
        assert np.array_equal(after.block_int, before.block_int)
        assert np.array_equal(after.block_float, before.block_float)
        assert env_config_hash(smoke_cfg, where) == hash_before


def test_an_index_of_a_newer_version_or_a_current_one_missing_keys_is_refused(tmp_path, smoke_cfg):
    from urbannav_cli.blocks.index import INDEX_VERSION, load_index

    index = build_dataset(tmp_path, smoke_cfg, shape=(12, 7, 5), n_snap=12, size=3)
    path = index / "index.json"
    info = json.loads(path.read_text())
    path.write_text(json.dumps({**info, "format_version": INDEX_VERSION + 1}))
    with pytest.raises(UrbannavError) as raised:
        load_index(index)
    one_line_error(raised, path, f"format_version {INDEX_VERSION + 1} is newer")
    path.write_text(json.dumps({k: v for k, v in info.items() if k != "index_files"}))
    with pytest.raises(UrbannavError) as raised:
        load_index(index)
    one_line_error(raised, path, "missing index_files")


def test_the_committed_version_0_index_gives_the_committed_checkpoints_env_hash():
    from urbannav_cli.agents.checkpoint import load_checkpoint
    from urbannav_cli.agents.policy import env_config_hash
    from urbannav_cli.common.config import load_config

    index, ckpt = REPO / "data" / "default" / "index", REPO / "results" / "default" / "train" / "lstm_s0" / "checkpoint.pt"
    if not (index / "index.json").is_file() or not ckpt.is_file():
        pytest.skip("no default dataset or checkpoint in this checkout")
    if "format_version" in json.loads((index / "index.json").read_text()):
        pytest.skip(f"{index} was rebuilt in the current version")
    assert env_config_hash(load_config(REPO / "config" / "config.yaml"), index) == load_checkpoint(ckpt)["env_hash"]


# -- Zermelo plans ---------------------------------------------------------------------------------

def _plans(plans_dir: Path, **meta) -> Path:
    from urbannav_cli.zermelo.plans import ARRAYS, write_plans

    plans_dir.mkdir(parents=True)
    arrays = {name: np.zeros(2) for name in ARRAYS}
    write_plans(plans_dir, arrays, {"config_hash": "0" * 16, **meta})
    return plans_dir


def test_plans_are_written_in_the_current_version_and_version_0_reads_as_frozen_random(tmp_path):
    from urbannav_cli.zermelo.plans import PLANS_VERSION, read_plans

    plans = _plans(tmp_path / "plans", model="clairvoyant")
    stored = json.loads((plans / "plans.json").read_text())
    assert stored["format_version"] == PLANS_VERSION
    assert read_plans(plans)[1] == stored
    old = {k: v for k, v in stored.items() if k not in ("format_version", "model")}  # the first plans
    (plans / "plans.json").write_text(json.dumps(old))
    arrays, meta = read_plans(plans)
    assert meta == {**old, "format_version": PLANS_VERSION, "model": "frozen-random"}
    assert set(arrays) and all(np.array_equal(a, np.zeros(2)) for a in arrays.values())


def test_plans_of_a_newer_version_are_one_line_naming_the_file(tmp_path):
    from urbannav_cli.zermelo.plans import PLANS_VERSION, read_plans

    plans = _plans(tmp_path / "plans", model="frozen-random")
    stored = json.loads((plans / "plans.json").read_text())
    (plans / "plans.json").write_text(json.dumps({**stored, "format_version": PLANS_VERSION + 1}))
    with pytest.raises(UrbannavError) as info:
        read_plans(plans)
    one_line_error(info, plans / "plans.json", f"format_version {PLANS_VERSION + 1} is newer")


def test_the_committed_version_0_plans_read_in_the_current_shape():
    from urbannav_cli.zermelo.plans import PLANS_VERSION, read_plans

    dirs = sorted(p.parent for p in (REPO / "results").glob("*/zermelo_plans*/plans.json"))
    if not dirs:
        pytest.skip("no committed plans in this checkout")
    for plans in dirs:
        stored = json.loads((plans / "plans.json").read_text())
        arrays, meta = read_plans(plans)
        assert meta == {**stored, "format_version": PLANS_VERSION}, plans  # version 0 recorded its model
        with np.load(plans / "plans.npz", allow_pickle=False) as f:
            assert all(np.array_equal(arrays[name], f[name]) for name in arrays), plans


# -- manifest records ------------------------------------------------------------------------------

def test_records_are_written_in_the_current_version_and_older_ones_read_as_stored(tmp_path):
    from urbannav_cli.common.manifest import RECORD_VERSION, load_records, record_digest, write_record

    out = tmp_path / "out.txt"
    out.write_text("x")
    cfg = {"profile": "p", "paths": {"manifest": str(tmp_path / "manifest")}}
    path = write_record(cfg, "stage", {}, [], [out])
    record = json.loads(path.read_text())
    assert record["format_version"] == RECORD_VERSION and "record_version" not in record
    for old in ({**record, "record_version": 2}, {**record, "record_version": 1}, dict(record)):
        old.pop("format_version")
        path.write_text(json.dumps(old))
        loaded = load_records(path.parent)["stage"]
        assert loaded == old and record_digest(loaded) == record_digest(old)  # cited by this digest


@pytest.mark.parametrize("key", ["format_version", "record_version"])
def test_a_record_of_a_newer_version_is_one_line_naming_the_file(tmp_path, key):
    from urbannav_cli.common.manifest import RECORD_VERSION, load_records

    path = tmp_path / "p" / "stage.json"
    path.parent.mkdir()
    path.write_text(json.dumps({key: RECORD_VERSION + 1, "outputs": []}))
    with pytest.raises(UrbannavError) as info:
        load_records(path.parent)
    one_line_error(info, path, f"{key} {RECORD_VERSION + 1} is newer")


def test_the_committed_records_load_as_stored():
    from urbannav_cli.common.manifest import load_records

    dirs = sorted(p for p in (REPO / "data_manifest").glob("*") if p.is_dir())
    if not dirs:
        pytest.skip("no committed records in this checkout")
    for profile in dirs:
        for stage, record in load_records(profile).items():
            assert record == json.loads((profile / f"{stage}.json").read_text()), (profile, stage)
