"""numba's threading layer from every entry point, and envs whose flows pickle by reference.

Threads: numba fixes its layer at the first parallel launch, and opening a dataset flow launched first
(FlowField.dense's block assembly), so a plain script that gave ``gym.make_vec`` an ``index_dir`` ran on
numba's default ``omp`` instead of the library's layer. Each entry point runs in a fresh process.

Pickling: a pickled env carried its flow (58 MB for the analytic flow, the whole split for a dataset; a
block-pool flow carried its whole pool, and could not be pickled once it had read a block). Now the flows
pickle by reference (flow/dense.py, field.py, blockflow.py) and an unpickled env continues bit for bit.
"""

from __future__ import annotations

import json
import os
import pickle
import shutil
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from flow_fixtures import build_dataset, smooth_field

from urbannav_cli.common.config import load_config
from urbannav_cli.common.errors import UrbannavError
from urbannav_cli.common.runtime import THREADING_LAYER
from urbannav_cli.env import UrbanFlowNav, UrbanFlowNavVec, make_flow
from urbannav_cli.env.analytic_flow import shared_analytic_flow
from urbannav_cli.flow import FlowField
from urbannav_cli.flow.blockflow import BlockFlow
from urbannav_cli.flow.dense import DenseFlow

REPO = Path(__file__).resolve().parents[1]
SMOKE = REPO / "config" / "smoke.yaml"


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    """A small dataset (smoke grid, 12 snapshots) and the smoke config, with a flow cache of its own."""
    root = tmp_path_factory.mktemp("pickle_data")
    cfg = load_config(SMOKE)
    return build_dataset(root, cfg, func=smooth_field), cfg


@pytest.fixture(autouse=True)
def flow_cache(tmp_path, monkeypatch):
    """Mapped splits in this test's own folder (child processes inherit the variable)."""
    monkeypatch.setenv("URBANNAV_FLOW_CACHE", str(tmp_path / "flow_cache"))
    return tmp_path / "flow_cache"


def block_cfg(cfg: dict) -> dict:
    return {**cfg, "flow": {**cfg["flow"], "dense_max_mb": 0}}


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


def fast_tier(values, keep: tuple) -> list:
    """``values`` as parameters, those not in ``keep`` marked slow: each case spawns an interpreter
    (~2 s warm, tens of seconds on a cold numba cache); the fast tier keeps the representative ones."""
    return [v if v in keep else pytest.param(v, marks=pytest.mark.slow) for v in values]


@pytest.mark.parametrize("entry", fast_tier(ENTRY_POINTS, keep=("gym.make_vec", "make_flow")))
def test_every_entry_point_runs_on_the_chosen_threading_layer(dataset, entry):
    """A plain script gets runtime.THREADING_LAYER whichever entry point opens the dataset first (opening
    the flow had fixed numba's default, omp, before the env asked for its layer)."""
    index, _ = dataset
    assert layer_of(child(entry), SMOKE, index) == THREADING_LAYER


@pytest.mark.parametrize("entry", fast_tier(["gym.make_vec", "make_flow"], keep=("gym.make_vec",)))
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


# ---------------------------------------------------------------- pickling by reference
def bits(x):
    """``x`` (nested dicts, tuples and lists of arrays and scalars) as a canonical value: equal bits
    compare equal (NaN included), different bits or types never do."""
    if isinstance(x, dict):
        return ("dict", tuple((k, bits(v)) for k, v in x.items()))
    if isinstance(x, (tuple, list)):
        return (type(x).__name__, tuple(bits(v) for v in x))
    if isinstance(x, (np.ndarray, np.generic, float)):
        a = np.asarray(x)
        return (type(x).__name__, a.dtype.str, a.shape, np.ascontiguousarray(a).tobytes())
    return (type(x).__name__, x)


def fly(env, actions) -> list:
    """Every output of stepping ``env`` (single, reset when its episode ends, or batched, which resets
    itself) with ``actions``, as :func:`bits`."""
    out = []
    for a in actions:
        result = env.step(a)
        out.append(bits(result))
        if isinstance(env, UrbanFlowNav) and (result[2] or result[3]):
            out.append(bits(env.reset()))
    return out


def assert_same_flight(a, b, actions):
    for k, (x, y) in enumerate(zip(fly(a, actions), fly(b, actions))):
        if x != y:
            pytest.fail(f"output {k}: the unpickled env differs")


def actions_for(env, steps: int, seed: int = 0) -> np.ndarray:
    space = env.action_space
    rng = np.random.default_rng(seed)
    return rng.uniform(space.low, space.high, (steps, *space.shape)).astype(np.float32)


def envs_on(flow, cfg: dict) -> dict:
    """A single env and a batched env (dict observations, the flow patch included) on ``flow``, each
    stepped a little so that pickling catches a running episode."""
    single = UrbanFlowNav(cfg, flow=flow, obs_mode="dict")
    single.reset(seed=3)
    batched = UrbanFlowNavVec(3, cfg, flow=flow, obs_mode="dict")
    batched.reset(seed=4)
    for env in (single, batched):
        fly(env, actions_for(env, 5, seed=1))
    return {"single": single, "batched": batched}


FLOWS = ["analytic", "dataset", "block pool"]


def flow_of(kind: str, dataset) -> tuple:
    index, cfg = dataset
    if kind == "analytic":
        return make_flow(cfg), cfg
    c = cfg if kind == "dataset" else block_cfg(cfg)
    return make_flow(c, index, "train"), c


@pytest.mark.parametrize("kind", FLOWS)
def test_a_pickled_env_is_small_and_continues_bit_for_bit(dataset, kind):
    """UrbanFlowNav and UrbanFlowNavVec pickle their flow by reference (< 64 kB, and far below the
    flow's arrays); the unpickled env flies on exactly as the original: observations, rewards, ends and
    info, the running episode and the RNGs included."""
    flow, cfg = flow_of(kind, dataset)
    for name, env in envs_on(flow, cfg).items():
        blob = pickle.dumps(env)
        assert len(blob) < 64_000, f"{name} env on the {kind} flow pickles to {len(blob)} bytes"
        if isinstance(flow, DenseFlow):
            assert len(blob) < flow.data.nbytes / 10
        copy = pickle.loads(blob)
        assert_same_flight(env, copy, actions_for(env, 40, seed=2))


@pytest.mark.parametrize("kind", fast_tier(FLOWS, keep=("dataset",)))
def test_an_env_unpickled_in_a_fresh_process_flies_the_same_bits(dataset, kind, tmp_path, flow_cache):
    """A fresh interpreter rebuilds the flow from its reference (the analytic flow computed again, the
    dataset split assembled from its blocks, both into one cache file that later processes map; the block
    pool reopened) and the env flies the same bits as the original."""
    flow, cfg = flow_of(kind, dataset)
    env = envs_on(flow, cfg)["batched"]
    actions = actions_for(env, 30, seed=5)
    (tmp_path / "env.pkl").write_bytes(pickle.dumps((env, actions)))
    script = ("import pickle, sys\n"
              "env, actions = pickle.loads(open(sys.argv[1], 'rb').read())\n"
              "out = [env.step(a) for a in actions]\n"
              "open(sys.argv[2], 'wb').write(pickle.dumps((out, type(env.flow).__name__)))\n")
    done = subprocess.run([sys.executable, "-c", script, str(tmp_path / "env.pkl"), str(tmp_path / "out.pkl")],
                          capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    theirs, flow_type = pickle.loads((tmp_path / "out.pkl").read_bytes())
    assert flow_type == type(flow).__name__
    assert len(list(flow_cache.glob("*.npy"))) == (kind != "block pool")
    assert [bits(env.step(a)) for a in actions] == [bits(r) for r in theirs]


def test_the_unpickled_dataset_split_is_mapped_from_one_shared_file(dataset, flow_cache):
    """Every unpickled copy of a dense dataset split maps the same read-only cache file, written once."""
    flow, _ = flow_of("dataset", dataset)
    first, second = pickle.loads(pickle.dumps(flow)), pickle.loads(pickle.dumps(flow))
    files = sorted(flow_cache.glob("*.npy"))
    assert len(files) == 1
    for copy in (first, second):
        assert isinstance(copy, DenseFlow) and not copy.data.flags.writeable
        base = copy.data
        while not isinstance(base, np.memmap) and base is not None:
            base = base.base
        assert isinstance(base, np.memmap) and Path(base.filename) == files[0].resolve()
        np.testing.assert_array_equal(copy.data, flow.data)
        for field in ("origin", "spacing", "t0", "dt", "first_snapshot"):
            np.testing.assert_array_equal(getattr(copy, field), getattr(flow, field))
    assert len(pickle.dumps(first)) < 1000  # and pickles by reference again


def test_a_changed_cache_file_is_rebuilt(dataset, flow_cache):
    flow, _ = flow_of("dataset", dataset)
    blob = pickle.dumps(flow)
    pickle.loads(blob)
    (path,) = flow_cache.glob("*.npy")
    with open(path, "r+b") as f:
        f.seek(-4, os.SEEK_END)
        f.write(b"\xff\xff\xff\x7f")  # a NaN in the last value
    np.testing.assert_array_equal(pickle.loads(blob).data, flow.data)


def test_a_flow_whose_index_changed_since_it_was_pickled_is_refused(dataset, tmp_path):
    index, cfg = dataset
    root = tmp_path / "copy"
    shutil.copytree(index.parent, root)
    for kind_cfg in (cfg, block_cfg(cfg)):
        blob = pickle.dumps(make_flow(kind_cfg, root / "index", "train"))
        info = json.loads((root / "index" / "index.json").read_text())
        (root / "index" / "index.json").write_text(json.dumps(info, indent=2))  # the same index, other bytes
        with pytest.raises(UrbannavError, match="the index changed since .* was pickled"):
            pickle.loads(blob)
        (root / "index" / "index.json").write_text(json.dumps(info, indent=1) + "\n")


def test_the_analytic_flow_computed_with_other_bits_is_refused(dataset):
    """Unpickled where the process has it, the analytic flow is that very flow; computed again (another
    process) with a CRC-32 other than the pickled one, it is refused with a one-line error."""
    flow = make_flow(dataset[1])
    rebuild, (key, crc) = flow.__reduce__()
    assert rebuild is shared_analytic_flow and pickle.loads(pickle.dumps(flow)) is flow
    with pytest.raises(UrbannavError, match="computed here it has other bits than the pickled one"):
        shared_analytic_flow(key, crc ^ 1)


def test_a_changed_flow_pickles_its_arrays(dataset):
    """_replace (a scaled wind, a variant) gives a flow without a recipe: it pickles by value."""
    flow = make_flow(dataset[1])
    scaled = flow._replace(data=flow.data * np.float32(1.5))
    copy = pickle.loads(pickle.dumps(scaled))
    np.testing.assert_array_equal(copy.data, scaled.data)
    assert len(pickle.dumps(scaled)) > scaled.data.nbytes


def test_field_and_block_flow_variants_pickle_by_reference(dataset):
    """FlowField, a scaled BlockFlow and a steady BlockFlow come back with the same numbers."""
    index, cfg = dataset
    rng = np.random.default_rng(0)
    points, times = rng.uniform([-2, 0, -1], [5, 3, 1], (500, 3)), rng.uniform(0, 0.6, 500)
    field = FlowField.open(index, "train", cfg=cfg)
    blob = pickle.dumps(field)
    assert len(blob) < 2000
    np.testing.assert_array_equal(pickle.loads(blob).velocity(points, times), field.velocity(points, times))
    flow = make_flow(block_cfg(cfg), index, "train")
    scaled = make_flow(block_cfg(cfg), index, "train").scaled(1.2)
    steady = flow.steady(flow.time_mean_blocks())
    for variant in (flow, scaled, steady):
        copy = pickle.loads(pickle.dumps(variant))
        assert isinstance(copy, BlockFlow)
        np.testing.assert_array_equal(copy.velocity(points, times), variant.velocity(points, times))


@pytest.mark.parametrize("kind", fast_tier(FLOWS, keep=("dataset",)))
def test_async_vector_env_with_two_spawned_workers_flies_like_the_envs_it_holds(dataset, kind):
    """gymnasium's AsyncVectorEnv (spawned workers: the env functions are pickled, by cloudpickle) over
    UrbanFlowNav on a flow this process has already flown (its block files open) gives the bits of the
    same envs stepped here, and what it sends each worker is small."""
    import functools

    import cloudpickle

    flow, cfg = flow_of(kind, dataset)
    make = functools.partial(UrbanFlowNav, cfg, flow=flow)
    here = gym.vector.SyncVectorEnv([make, make])
    b = here.reset(seed=11)
    assert len(cloudpickle.dumps(make)) < 64_000
    venv = gym.vector.AsyncVectorEnv([make, make], context="spawn")
    try:
        actions = actions_for(venv, 12, seed=7)
        a = venv.reset(seed=11)
        np.testing.assert_array_equal(a[0], b[0])
        for act in actions:
            for x, y in zip(venv.step(act)[:4], here.step(act)[:4]):
                np.testing.assert_array_equal(x, y)
    finally:
        venv.close()
        here.close()
