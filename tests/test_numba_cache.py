"""The numba cache cannot go stale, and an edit recompiles only the kernels that depend on it: each
kernel file's cache folder is keyed by a digest of the file and of every package module it imports."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

import urbannav_cli
from urbannav_cli.common import numba_cache

PACKAGE = Path(urbannav_cli.__file__).resolve().parent

DEP = "from numba import njit\n\n\n@njit(cache=True)\ndef offset():\n    return {value}\n"
KERNEL = ("from numba import njit\n\nfrom .probe_dep import offset\n\n\n"
          "@njit(cache=True)\ndef shifted(x):\n    return x + offset()\n")
UNRELATED = "from numba import njit\n\n\n@njit(cache=True)\ndef doubled(x):\n    return 2.0 * x\n"
PROBE = ("import json, urbannav_cli.probe_kernel as k, urbannav_cli.probe_unrelated as u\n"
         "out = {}\n"
         "for name, f, x in (('kernel', k.shifted, 1.0), ('unrelated', u.doubled, 1.0)):\n"
         "    v = f(x)\n"
         "    out[name] = {'value': v, 'hits': sum(f.stats.cache_hits.values()),"
         " 'misses': sum(f.stats.cache_misses.values()), 'dir': f.stats.cache_path}\n"
         "print(json.dumps(out))\n")


def _run(root: Path, cache: Path) -> dict:
    env = {**os.environ, "PYTHONPATH": str(root), "URBANNAV_NUMBA_CACHE": str(cache)}
    for key in ("NUMBA_CACHE_DIR", "NUMBA_CACHE_LOCATOR_CLASSES"):
        env.pop(key, None)
    proc = subprocess.run([sys.executable, "-c", PROBE], cwd=root, env=env, capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout.strip().splitlines()[-1])


@pytest.fixture
def package_copy(tmp_path) -> Path:
    """A copy of the package with three probe kernel files: ``probe_kernel`` inlines ``probe_dep``,
    ``probe_unrelated`` imports neither."""
    root = tmp_path / "copy"
    shutil.copytree(PACKAGE, root / "urbannav_cli", ignore=shutil.ignore_patterns("__pycache__"))
    (root / "urbannav_cli" / "probe_dep.py").write_text(DEP.format(value=1.0))
    (root / "urbannav_cli" / "probe_kernel.py").write_text(KERNEL)
    (root / "urbannav_cli" / "probe_unrelated.py").write_text(UNRELATED)
    return root


def test_changing_an_inlined_dependency_recompiles_its_callers_only(package_copy, tmp_path):
    """A kernel in one file inlines a jitted function of another file (as env/kernels.py does with
    flow/kernels.py). numba alone keys the caller's cache on the caller's file and would return the
    stale 2.0 after the dependency changes; keyed by the import closure, the caller recompiles, and a
    kernel of a file that imports neither stays cached."""
    cache = tmp_path / "cache"
    cold = _run(package_copy, cache)
    assert cold["kernel"]["value"] == 2.0 and cold["kernel"]["hits"] == 0 and cold["kernel"]["misses"] == 1
    assert Path(cold["kernel"]["dir"]).parent == cache
    assert Path(cold["kernel"]["dir"]).name.startswith("probe_kernel-")
    warm = _run(package_copy, cache)  # unchanged sources: the same folders, loaded from the cache
    assert warm["kernel"]["hits"] == 1 and warm["unrelated"]["hits"] == 1
    assert warm["kernel"]["dir"] == cold["kernel"]["dir"]

    time.sleep(0.01)
    (package_copy / "urbannav_cli" / "probe_dep.py").write_text(DEP.format(value=5.0))  # not the caller's file
    changed = _run(package_copy, cache)
    assert changed["kernel"]["value"] == 6.0, "the caller kept the stale inlined dependency"
    assert changed["kernel"]["dir"] != cold["kernel"]["dir"] and changed["kernel"]["hits"] == 0
    assert changed["unrelated"]["hits"] == 1 and changed["unrelated"]["dir"] == cold["unrelated"]["dir"], \
        "a kernel that does not import the changed file was recompiled"


def test_same_bytes_with_a_new_mtime_reuse_the_cache(package_copy, tmp_path):
    """The source stamp is the content digest: a fresh clone (new mtimes, same bytes) loads the cache."""
    cache = tmp_path / "cache"
    _run(package_copy, cache)
    time.sleep(0.01)
    for name in ("probe_dep.py", "probe_kernel.py"):
        path = package_copy / "urbannav_cli" / name
        path.write_bytes(path.read_bytes())
    assert _run(package_copy, cache)["kernel"]["hits"] == 1


def test_digest_covers_the_import_closure_and_only_it(tmp_path):
    """Editing flow/kernels.py changes the digests of the files that import it (directly or not) and
    of no other kernel file; a file outside every closure changes none."""
    root = tmp_path / "urbannav_cli"
    shutil.copytree(PACKAGE, root, ignore=shutil.ignore_patterns("__pycache__"))
    closure = {p.relative_to(root.resolve()).as_posix() for p in numba_cache.import_closure(root / "env" / "kernels.py", root)}
    assert {"env/kernels.py", "flow/kernels.py", "flow/block_kernels.py"} <= closure
    kernel_files = ["flow/kernels.py", "flow/block_kernels.py", "env/kernels.py", "zermelo/rollout.py",
                    "simulate/lattice.py", "grid/sem.py", "blocks/layout.py"]

    def digests() -> dict:
        numba_cache._digest.cache_clear()
        return {f: numba_cache.file_digest(root / f, root) for f in kernel_files}

    before = digests()
    (root / "agents" / "ppo.py").write_text((root / "agents" / "ppo.py").read_text() + "\n# no kernel\n")
    assert digests() == before
    (root / "flow" / "kernels.py").write_text((root / "flow" / "kernels.py").read_text() + "\n# changed\n")
    after = digests()
    numba_cache._digest.cache_clear()
    changed = {f for f in kernel_files if after[f] != before[f]}
    assert changed == {"flow/kernels.py", "flow/block_kernels.py", "env/kernels.py", "zermelo/rollout.py"}


def test_numba_uses_the_keyed_folder():
    import numba

    assert os.environ["NUMBA_CACHE_LOCATOR_CLASSES"].split(",")[0] == numba_cache.LOCATOR
    assert numba.config.CACHE_LOCATOR_CLASSES == os.environ["NUMBA_CACHE_LOCATOR_CLASSES"]
    from urbannav_cli.flow import kernels

    expected = numba_cache.cache_folder(Path(kernels.__file__))
    assert kernels.velocity_at.stats.cache_path == str(expected)
    assert expected.parent == numba_cache.cache_root()


ENV_RUN = """
import hashlib, json, numpy as np
from urbannav_cli.common.config import load_config
from urbannav_cli.env import UrbanFlowNavVec, kernels
cfg = load_config("config/smoke.yaml")
venv = UrbanFlowNavVec(4, cfg=cfg)
obs, _ = venv.reset(seed=3)
h = hashlib.sha256(np.ascontiguousarray(obs).tobytes())
rng = np.random.default_rng(0)
for _ in range(30):
    a = rng.uniform(venv.action_space.low, venv.action_space.high).astype(np.float32)
    obs, reward, term, trunc, info = venv.step(a)
    for x in (obs, reward, term, trunc):
        h.update(np.ascontiguousarray(x).tobytes())
hits = sum(f.stats.cache_hits.get(s, 0) for f in (kernels.step_batch, kernels.step_batch_serial)
           for s in f.signatures)
print(json.dumps({"digest": h.hexdigest(), "hits": hits}))
"""


@pytest.mark.slow
def test_env_gives_the_same_bits_from_a_cold_and_a_warm_cache(tmp_path, repo):
    """30 batched env steps (RK4, rays, rewards, observations) compiled afresh and loaded from the
    cache give identical bytes."""
    env = {**os.environ, "URBANNAV_NUMBA_CACHE": str(tmp_path / "cache")}
    env.pop("NUMBA_CACHE_LOCATOR_CLASSES", None)
    runs = []
    for _ in range(2):
        proc = subprocess.run([sys.executable, "-c", ENV_RUN], cwd=repo, env=env, capture_output=True, text=True,
                              timeout=600)
        assert proc.returncode == 0, proc.stderr
        runs.append(json.loads(proc.stdout.strip().splitlines()[-1]))
    cold, warm = runs
    assert cold["hits"] == 0 and warm["hits"] >= 1, runs
    assert cold["digest"] == warm["digest"]


def test_every_package_kernel_uses_one_option_set_of_common_jit_and_fastmath_only_in_sem():
    """Each package kernel's jit options are one set of common/jit.py plus what is its own (parallel,
    inline, nogil, noalias): the env, flow, block, Zermelo and simulate kernels can never be compiled
    with fastmath by a stray option, and the SEM interpolation kernels keep theirs (their bits are
    the committed grids')."""
    import importlib
    import pkgutil

    from numba.core.registry import CPUDispatcher

    from urbannav_cli.common import jit

    from numba.core.caching import NullCache

    own = {"parallel", "inline", "nogil", "noalias", "nopython", "boundscheck"}  # the last two: njit's own
    sets = [{k: v for k, v in s.items() if k not in ("cache", "nogil")}
            for name, s in vars(jit).items() if name.isupper()]
    fast, kernels = set(), 0
    for info in pkgutil.walk_packages(urbannav_cli.__path__, "urbannav_cli."):
        module = importlib.import_module(info.name)
        for name, value in vars(module).items():
            if not isinstance(value, CPUDispatcher) or value.py_func.__module__ != info.name:
                continue
            kernels += 1
            options = {key: v for key, v in value.targetoptions.items() if key not in own}
            assert options in sets and not isinstance(value._cache, NullCache), (info.name, name, value.targetoptions)
            if options.get("fastmath"):
                fast.add(info.name)
    assert kernels > 100 and fast == {"urbannav_cli.grid.sem"}
