"""torch's CPU math pinned to its AVX2 code paths, and numba's target to haswell, so training and
convert give the same bits on every AVX2 CPU.

MKL, ATen and oneDNN pick their kernels from the CPU they run on, and kernels sum in different orders:
the same training run gave different bits on two machines. ``configure_process`` (the CLI) pins all three
through :data:`urbannav_cli.common.runtime.PORTABLE_CPU_MATH` before torch is imported, and numba's
target through :data:`~urbannav_cli.common.runtime.PORTABLE_NUMBA_TARGET` before numba is imported (the
SEM kernels are fastmath: an AVX-512 host build gave other grid bits; ``test_convert.py`` checks the files),
and numpy's BLAS kernels and SIMD loops through :data:`~urbannav_cli.common.runtime.PORTABLE_NUMPY_MATH`
before numpy is imported (the Zermelo plans of an AVX-512 host differed from an AVX2 host's without it).
"""

from __future__ import annotations

import json
import os
import platform
import subprocess
import sys

import pytest

from urbannav_cli.common.runtime import (PORTABLE_CPU_MATH, PORTABLE_NUMBA_TARGET, PORTABLE_NUMPY_MATH,
                                         host_runs_haswell_code)

# a policy-sized GEMM + tanh (MKL, ATen) and the flow encoder's Conv1d (oneDNN); prints a digest of each
MATH = """
import hashlib, torch
torch.set_num_threads(1)
g = torch.Generator().manual_seed(0)
y = torch.tanh(torch.randn(1024, 67, generator=g) @ torch.randn(67, 64, generator=g))
c = torch.nn.functional.conv1d(torch.randn(64, 3, 8, generator=g), torch.randn(16, 3, 3, generator=g))
print(hashlib.sha256(y.numpy().tobytes()).hexdigest(), hashlib.sha256(c.numpy().tobytes()).hexdigest())
"""
CONFIGURE = "from urbannav_cli.common.runtime import configure_process; configure_process()\n"


def _run(code: str, **env_vars: str) -> str:
    pinned = {**PORTABLE_CPU_MATH, **PORTABLE_NUMBA_TARGET, **PORTABLE_NUMPY_MATH}
    env = {k: v for k, v in os.environ.items() if k not in pinned}
    env.update(env_vars)
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    return out.stdout.strip()


def test_configure_process_sets_the_paths_and_keeps_the_users_choice():
    show = CONFIGURE + "import json, os; print(json.dumps({k: os.environ.get(k) for k in %r}))" % list(PORTABLE_CPU_MATH)
    assert json.loads(_run(show)) == PORTABLE_CPU_MATH
    kept = json.loads(_run(show, MKL_CBWR="COMPATIBLE"))
    assert kept["MKL_CBWR"] == "COMPATIBLE" and kept["ATEN_CPU_CAPABILITY"] == PORTABLE_CPU_MATH["ATEN_CPU_CAPABILITY"]


def test_configure_process_pins_numba_to_haswell_where_the_host_runs_it_and_keeps_the_users_target():
    show = CONFIGURE + "import json, os; print(json.dumps({k: os.environ.get(k) for k in %r}))" % list(PORTABLE_NUMBA_TARGET)
    expected = PORTABLE_NUMBA_TARGET if host_runs_haswell_code() else dict.fromkeys(PORTABLE_NUMBA_TARGET)
    assert json.loads(_run(show)) == expected
    assert json.loads(_run(show, NUMBA_CPU_NAME="x86-64")) == {"NUMBA_CPU_NAME": "x86-64", "NUMBA_CPU_FEATURES": None}
    assert json.loads(_run(show, NUMBA_CPU_FEATURES="+avx2")) == {"NUMBA_CPU_NAME": None, "NUMBA_CPU_FEATURES": "+avx2"}
    # and numba compiles for the pinned target: its codegen reports it
    target = _run(CONFIGURE + "from numba.core.registry import cpu_target\n"
                  "print(cpu_target.target_context.codegen()._get_host_cpu_name())")
    assert (target == "haswell") == host_runs_haswell_code()


# what numpy and its OpenBLAS actually run: the OpenBLAS kernel family and numpy's enabled AVX-512 dispatch targets
NUMPY_PATHS = """
import json, numpy as np
from threadpoolctl import threadpool_info
umath = np._core._multiarray_umath  # numpy >= 2 (the project's); the dispatch targets numpy found on this CPU
found = [f for f in umath.__cpu_dispatch__ if umath.__cpu_features__.get(f)]
print(json.dumps({"blas": sorted({i.get("architecture") for i in threadpool_info() if i["internal_api"] == "openblas"}),
                  "avx512_loops": sorted(f for f in found if "512" in f or f == "X86_V4")}))
"""


@pytest.mark.skipif(not host_runs_haswell_code(), reason="the pin applies where the host runs haswell code")
def test_configure_process_puts_numpy_and_openblas_on_their_avx2_paths_and_keeps_the_users_choice():
    """OpenBLAS (numpy's and scipy's) runs its Haswell kernels and numpy none of its AVX-512 loops, on
    every such host. An AVX2 EPYC's OpenBLAS picks Zen (reported as Haswell) by itself, so there this
    holds either way; on an AVX-512 EPYC the host's own paths are SkylakeX and numpy's X86_V4 and
    AVX512_ICL loops, and the assertion fails without the pin."""
    pytest.importorskip("threadpoolctl")
    pinned = json.loads(_run(CONFIGURE + "import scipy.linalg\n" + NUMPY_PATHS))
    assert pinned == {"blas": ["Haswell"], "avx512_loops": []}, pinned
    kept = json.loads(_run(CONFIGURE + NUMPY_PATHS, OPENBLAS_CORETYPE="Sandybridge"))
    assert kept["blas"] == ["Sandybridge"], kept
    show = CONFIGURE + "import json, os; print(json.dumps({k: os.environ.get(k) for k in %r}))" % list(PORTABLE_NUMPY_MATH)
    assert json.loads(_run(show)) == PORTABLE_NUMPY_MATH


def test_configure_process_after_numpy_warns_and_changes_nothing():
    code = ("import warnings, os, numpy\nwarnings.simplefilter('error')\n"
            "from urbannav_cli.common.runtime import portable_numpy_math\n"
            "try:\n    portable_numpy_math()\n"
            "except UserWarning as w:\n    print('warned', os.environ.get('OPENBLAS_CORETYPE'))")
    assert _run(code) == "warned None"


@pytest.mark.skipif(platform.machine() not in ("x86_64", "AMD64"), reason="haswell is an x86-64 target")
def test_host_runs_haswell_code_reads_the_hosts_features():
    from llvmlite import binding

    features = binding.get_host_cpu_features()
    assert host_runs_haswell_code() == all(features.get(f, False) for f in ("avx2", "fma", "bmi2", "movbe", "f16c"))


def test_configure_process_after_numba_warns_and_changes_nothing():
    code = ("import warnings, os, numba\nwarnings.simplefilter('error')\n"
            "from urbannav_cli.common.runtime import portable_numba_target\n"
            "try:\n    portable_numba_target()\n"
            "except UserWarning as w:\n    print('warned', os.environ.get('NUMBA_CPU_NAME'))")
    assert _run(code) == "warned None"


def test_configure_process_after_torch_warns_and_changes_nothing():
    code = ("import warnings, os, torch\nwarnings.simplefilter('error')\n"
            "from urbannav_cli.common.runtime import portable_cpu_math\n"
            "try:\n    portable_cpu_math()\nexcept UserWarning as w:\n    print('warned', os.environ.get('MKL_CBWR'))")
    assert _run(code) == "warned None"


@pytest.mark.skipif(platform.machine() not in ("x86_64", "AMD64"), reason="the pinned paths are x86-64's")
def test_the_cli_process_computes_the_pinned_paths_bits():
    """configure_process gives the bits of a process started with the variables set, and those
    variables reach the libraries (their SSE/default paths give other bits)."""
    pinned = _run(MATH, **PORTABLE_CPU_MATH)
    assert _run(CONFIGURE + MATH) == pinned
    other = _run(MATH, MKL_CBWR="COMPATIBLE", ATEN_CPU_CAPABILITY="default", ONEDNN_MAX_CPU_ISA="SSE41")
    assert other.split()[0] != pinned.split()[0]
