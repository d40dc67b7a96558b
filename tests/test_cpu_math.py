"""torch's CPU math pinned to its AVX2 code paths, so training gives the same bits on every AVX2 CPU.

MKL, ATen and oneDNN pick their kernels from the CPU they run on, and kernels sum in different orders:
the same training run gave different bits on two machines. ``configure_process`` (the CLI) pins all three
through :data:`urbannav_cli.common.runtime.PORTABLE_CPU_MATH` before torch is imported.
"""

from __future__ import annotations

import json
import os
import platform
import subprocess
import sys

import pytest

from urbannav_cli.common.runtime import PORTABLE_CPU_MATH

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
    env = {k: v for k, v in os.environ.items() if k not in PORTABLE_CPU_MATH}
    env.update(env_vars)
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    return out.stdout.strip()


def test_configure_process_sets_the_paths_and_keeps_the_users_choice():
    show = CONFIGURE + "import json, os; print(json.dumps({k: os.environ.get(k) for k in %r}))" % list(PORTABLE_CPU_MATH)
    assert json.loads(_run(show)) == PORTABLE_CPU_MATH
    kept = json.loads(_run(show, MKL_CBWR="COMPATIBLE"))
    assert kept["MKL_CBWR"] == "COMPATIBLE" and kept["ATEN_CPU_CAPABILITY"] == PORTABLE_CPU_MATH["ATEN_CPU_CAPABILITY"]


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
