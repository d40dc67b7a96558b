"""Same bits from a cold and a warm numba cache for every stage (issue 15, section 5).

The smoke profile's stages run twice, each in its own scratch folder, with one fresh
``URBANNAV_NUMBA_CACHE``: the first run compiles every kernel into it (cold), the second loads them
(warm). Every output must have the same content. Wall-clock fields (``wall_time``, ``sps``,
``seconds`` ...) are the only values left out of the comparison; files are compared byte for byte
except where they carry such fields (CSV columns, npz arrays, checkpoint entries).
"""

from __future__ import annotations

import csv
import hashlib
import io
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml


ROOT = Path(__file__).resolve().parents[1]
TIMING = {"wall_time", "sps", "seconds", "wall_s", "wall_s_per_plan", "plans_npz_sha256"}  # wall-clock values
SKIP_SUFFIXES = {".log", ".json", ".lock"}  # stage logs, manifest records and plans.json metadata


def _digest_value(h, value) -> None:
    """Feed ``value`` (a checkpoint entry: tensors, arrays, containers, scalars) into ``h``, leaving
    out dict entries named in :data:`TIMING`."""
    import torch

    if isinstance(value, dict):
        for key in sorted(value, key=str):
            if key not in TIMING:
                h.update(f"<{key}>".encode())
                _digest_value(h, value[key])
    elif isinstance(value, (list, tuple)):
        for item in value:
            _digest_value(h, item)
    elif isinstance(value, torch.Tensor):
        h.update(value.detach().cpu().contiguous().numpy().tobytes())
    elif isinstance(value, np.ndarray):
        h.update(np.ascontiguousarray(value).tobytes())
    else:
        h.update(repr(value).encode())


def content_digest(path: Path) -> str:
    """sha256 of what ``path`` says, wall-clock fields left out; plain bytes for every other format."""
    h = hashlib.sha256()
    if path.suffix == ".csv":
        rows = list(csv.DictReader(io.StringIO(path.read_text())))
        for row in rows:
            h.update(repr(sorted((k, v) for k, v in row.items() if k not in TIMING)).encode())
    elif path.suffix == ".npz":
        with np.load(path, allow_pickle=False) as data:
            for key in sorted(data.files):
                if key not in TIMING:
                    h.update(key.encode() + np.ascontiguousarray(data[key]).tobytes())
    elif path.suffix == ".pt":
        from urbannav_cli.agents.checkpoint import load_checkpoint

        _digest_value(h, load_checkpoint(path))
    else:
        h.update(path.read_bytes())
    return h.hexdigest()


def _outputs(run: Path) -> dict[str, str]:
    return {p.relative_to(run).as_posix(): content_digest(p) for p in sorted(run.rglob("*"))
            if p.is_file() and p.suffix not in SKIP_SUFFIXES and "data_manifest" not in p.parts}


STAGES = [
    ["simulate", "--out", "data/case"],
    ["convert", "--case", "data/case/urban.nek5000", "--out", "data/grid"],
    ["decompose", "--grid", "data/grid", "--out", "data/blocks"],
    ["index", "--blocks", "data/blocks", "--out", "data/index"],
    ["train", "--variant", "lstm", "--seed", "0", "--index", "data/index", "--out", "results/train/lstm_s0"],
    ["zermelo", "--index", "data/index", "--out", "results/zermelo_plans"],
    ["evaluate", "--method", "straight", "--index", "data/index", "--out", "results/eval/straight.csv"],
    ["evaluate", "--method", "zermelo", "--index", "data/index", "--plans", "results/zermelo_plans",
     "--out", "results/eval/zermelo.csv"],
    ["evaluate", "--method", "lstm", "--index", "data/index", "--checkpoint", "results/train/lstm_s0/checkpoint.pt",
     "--out", "results/eval/lstm_s0.csv"],
]


def _pipeline(run: Path, config: Path, cache: Path) -> None:
    """Every stage of the smoke profile, in order, in ``run`` (its own manifest and hash cache)."""
    run.mkdir()
    env = dict(os.environ, URBANNAV_NUMBA_CACHE=str(cache), XDG_CACHE_HOME=str(run / ".cache"),
               PYTHONPATH=str(ROOT),
               VTK_DEFAULT_OPENGL_WINDOW="vtkEGLRenderWindow")
    for stage in STAGES:
        proc = subprocess.run([sys.executable, "-m", "urbannav_cli.cli", stage[0], "--config", str(config),
                               *stage[1:]], cwd=run, env=env, capture_output=True, text=True, timeout=1200)
        assert proc.returncode == 0, f"{stage[0]}: {proc.stderr[-3000:]}"


def _cache_files(cache: Path) -> dict[str, int]:
    return {p.relative_to(cache).as_posix(): p.stat().st_mtime_ns for p in cache.rglob("*") if p.is_file()}


def test_the_index_is_the_same_bits_when_written_again(tmp_path, smoke_cfg):
    """Found by the cold/warm test below: ``kdtree.pkl`` held a pickled cKDTree, whose node array
    carries uninitialised padding, so one index written twice from the same blocks differed (in 10
    of 1249 bytes), and with it index.json's hash of it. The tree is now rebuilt from blocks.npz on load."""
    from flow_fixtures import build_dataset
    from urbannav_cli.blocks.index import load_index

    index = build_dataset(tmp_path, smoke_cfg)
    runs = []
    for _ in range(2):  # two processes (in one process the padding happened to repeat)
        proc = subprocess.run([sys.executable, "-m", "urbannav_cli.cli", "index", "--config",
                               str(ROOT / "config" / "smoke.yaml"), "--blocks", str(tmp_path / "blocks"),
                               "--out", str(index)], cwd=tmp_path, capture_output=True, text=True, timeout=600,
                              env=dict(os.environ, PYTHONPATH=str(ROOT)))
        assert proc.returncode == 0, proc.stderr
        runs.append({p.name: p.read_bytes() for p in index.iterdir()})
    assert runs[0] == runs[1], [name for name in runs[0] if runs[0][name] != runs[1].get(name)]
    loaded = load_index(index)
    _, nearest = loaded.tree.query(loaded.block_float[:, 6:9])
    assert np.array_equal(nearest, np.arange(loaded.layout.n_blocks))


@pytest.mark.slow  # the smoke stages twice, one of them compiling every kernel: minutes
@pytest.mark.timeout(3000)
def test_every_stage_gives_the_same_bits_from_a_cold_and_a_warm_cache(tmp_path):
    """simulate, convert, decompose, index, train (2 iterations), zermelo and evaluate (straight,
    zermelo, lstm) on the smoke profile (fewer pairs and steps): a cold-cache run and a warm-cache
    run write the same content, and the warm run compiled nothing."""
    smoke = yaml.safe_load((ROOT / "config" / "smoke.yaml").read_text())
    smoke["agents"]["ppo"]["total_timesteps"] = 512  # 2 iterations of 8 envs x 32 steps
    smoke["evaluate"] = {**smoke.get("evaluate", {}), "n_pairs": 4, "n_trajectories": 2}
    smoke["zermelo"] = {**smoke.get("zermelo", {}), "max_iterations": 5}
    config = tmp_path / "smoke.yaml"
    config.write_text(yaml.safe_dump(smoke))
    cache = tmp_path / "numba-cache"  # fresh: the first run compiles every kernel
    _pipeline(tmp_path / "cold", config, cache)
    compiled = _cache_files(cache)
    assert any(name.endswith(".nbc") for name in compiled), "the cold run saved no kernels"
    _pipeline(tmp_path / "warm", config, cache)
    assert _cache_files(cache) == compiled, "the warm run compiled (saved) kernels again"
    cold, warm = _outputs(tmp_path / "cold"), _outputs(tmp_path / "warm")
    assert sorted(cold) == sorted(warm)
    for stage_dir in ("data/case", "data/grid", "data/blocks", "data/index", "results/train", "results/zermelo_plans",
                      "results/eval"):
        assert any(name.startswith(stage_dir + "/") for name in cold), f"{stage_dir}: no outputs compared"
    differ = [name for name in cold if cold[name] != warm[name]]
    assert not differ, f"cold and warm numba cache differ in: {differ}"
