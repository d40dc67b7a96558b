"""numba's threading layer from every entry point.

Threads: numba fixes its layer at the first parallel launch, and opening a dataset flow launched first
(FlowField.dense's block assembly), so a plain script that gave ``gym.make_vec`` an ``index_dir`` ran on
numba's default ``omp`` instead of the library's layer. Each entry point runs in a fresh process.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from flow_fixtures import build_dataset, smooth_field

from urbannav_cli.common.config import load_config
from urbannav_cli.common.runtime import THREADING_LAYER

REPO = Path(__file__).resolve().parents[1]
SMOKE = REPO / "config" / "smoke.yaml"


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    """A small dataset (smoke grid, 12 snapshots) and the smoke config."""
    root = tmp_path_factory.mktemp("pickle_data")
    cfg = load_config(SMOKE)
    return build_dataset(root, cfg, func=smooth_field), cfg


# ---------------------------------------------------------------- threading layer
ENTRY_POINTS = {
    "gym.make_vec": "venv = gym.make_vec(ENV_ID, num_envs=2, vectorization_mode='vector_entry_point', cfg=cfg, "
                    "index_dir=index)\nvenv.reset(seed=0)\nvenv.step(venv.action_space.sample())",
    # gymnasium's workers fork (Linux): on numba's omp layer a forked child that launches a parallel
    # kernel after its parent did is terminated, and here the parent opened the dataset (for the spaces)
    "gym.make_vec async": "venv = gym.make_vec(ENV_ID, num_envs=2, vectorization_mode='async', cfg=cfg, "
                          "index_dir=index)\nvenv.reset(seed=0)\nvenv.step(venv.action_space.sample())\nvenv.close()",
    "gym.make": "env = gym.make(ENV_ID, cfg=cfg, index_dir=index)\nenv.reset(seed=0)\n"
                "env.step(env.action_space.sample())",
    "UrbanFlowNavVec": "venv = UrbanFlowNavVec(2, cfg, index_dir=index)\nvenv.reset(seed=0)",
    "make_flow": "flow = make_flow(cfg, index, 'train')\nflow.velocity(np.zeros((4096, 3)), 0.0)",
    "make_flow, block pool": "flow = make_flow({**cfg, 'flow': {**cfg['flow'], 'dense_max_mb': 0}}, index)\n"
                             "flow.velocity(np.zeros((4096, 3)), 0.0)",
    "FlowField": "FlowField.open(index, 'train').dense()",
}
CHILD = """
import sys
import numpy as np, gymnasium as gym
from urbannav_cli.common.config import load_config
{imports}
cfg, index = load_config(sys.argv[1]), sys.argv[2]
{body}
import numba
numba.get_num_threads()  # launches numba's threads where the entry point has not (the block pool's queries)
print("layer", numba.threading_layer())
"""


def layer_of(script: str, *argv, chosen: str | None = None) -> str:
    """numba's threading layer at the end of ``script`` run in a fresh interpreter (``chosen``: the
    user's NUMBA_THREADING_LAYER); skips where that layer cannot be loaded."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("NUMBA_THREADING_LAYER")}
    if chosen:
        env["NUMBA_THREADING_LAYER"] = chosen
    out = subprocess.run([sys.executable, "-c", script, *map(str, argv)], env=env, capture_output=True, text=True,
                         timeout=600)
    if chosen and out.returncode != 0 and "threading layer" in out.stderr:
        pytest.skip(f"numba's {chosen} layer is not available here")
    assert out.returncode == 0, out.stderr[-3000:]
    return out.stdout.split()[-1]


def child(entry: str) -> str:
    imports = ("from urbannav_cli.flow import FlowField" if entry == "FlowField"
               else "from urbannav_cli.env import ENV_ID, UrbanFlowNavVec, make_flow")
    return CHILD.format(imports=imports, body=ENTRY_POINTS[entry])


@pytest.mark.parametrize("entry", list(ENTRY_POINTS))
def test_every_entry_point_runs_on_the_chosen_threading_layer(dataset, entry):
    """A plain script gets runtime.THREADING_LAYER whichever entry point opens the dataset first (opening
    the flow had fixed numba's default, omp, before the env asked for its layer)."""
    index, _ = dataset
    assert layer_of(child(entry), SMOKE, index) == THREADING_LAYER


@pytest.mark.parametrize("entry", ["gym.make_vec", "make_flow"])
def test_the_users_threading_layer_is_kept(dataset, entry):
    index, _ = dataset
    other = "omp" if THREADING_LAYER != "omp" else "workqueue"
    assert layer_of(child(entry), SMOKE, index, chosen=other) == other


def test_the_cli_runs_on_the_chosen_threading_layer(dataset, tmp_path):
    """``urbannav env --index`` (the CLI's process settings) on the same layer as the library."""
    import yaml

    index, _ = dataset
    profile = yaml.safe_load(SMOKE.read_text())
    profile["paths"] = {"data": str(tmp_path / "data"), "results": str(tmp_path / "results"),
                        "manifest": str(tmp_path / "manifest")}
    (tmp_path / "profile.yaml").write_text(yaml.safe_dump(profile))
    script = ("import sys, numba\nfrom urbannav_cli.cli import main\n"
              "sys.argv = ['urbannav', 'env', '--config', sys.argv[1], '--index', sys.argv[2], '--episodes', '2']\n"
              "try:\n    main()\nexcept SystemExit as exc:\n    assert not exc.code, exc.code\n"
              "print('layer', numba.threading_layer())\n")
    assert layer_of(script, tmp_path / "profile.yaml", index) == THREADING_LAYER
