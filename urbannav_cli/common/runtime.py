"""Process-wide settings, in one place: offscreen VTK, numba's threading layer and target, torch's CPU
threads, and the CPU code paths of numpy's and torch's math libraries (:func:`portable_numpy_math`,
:func:`portable_cpu_math`).

These settings belong to the process, not to a library call: the ``urbannav`` CLI applies them once at
start (:func:`configure_process`); library functions take thread counts as arguments and never set
global seeds. The one choice the library makes by itself is numba's threading layer
(:data:`THREADING_LAYER`, applied by :func:`prefer_threading_layer`), because numba fixes the layer at its
first parallel launch and whichever kernel launches first decides it for the whole process: importing
``urbannav_cli.flow`` (which every env, ``make_flow``, ``FlowField`` and the CLI import) applies it before
any of the package's parallel kernels can run. Opening a dataset flow used to launch first (the block
assembly of ``FlowField.dense``, ``blocks.layout.scatter_blocks``) and fixed numba's default, ``omp``, before
the env asked for its layer.

The layer: ``workqueue``, by the median of same-run measurements and because ``omp`` breaks forked
workers. ``benchmarks/bench_env_threads.py`` (each layer in processes of its own, alternating, 3 pairs a
run; 64 UAVs, ``parallel=True``, 2 numba threads; UAV-steps/s, median of a run) on this project's 2-core
AMD EPYC (family 26, AVX-512, KVM), Dec 24 2026, 12 runs while other jobs shared the cores:

- cores busy (load average 3.2-10.8, the benchmark included), 9 runs: omp / workqueue 0.15-0.48 in every
  run, e.g. analytic flow 4.2 k against 27.4 k, a default-sized dataset (113 x 49 x 33 x 200 snapshots,
  438 MB) 8.4 k against 26.5 k, a torch policy forward between steps 1.5 k against 4.8 k;
- cores quieter (load average 1.3-3.9 at the start, 1.4-2.6 at the end), 3 runs: 1.72-1.97, analytic 57.3 k against 29.1 k,
  the dataset 48.3 k against 24.6 k, with the policy 46.5 k against 27.1 k (the ~1.6x of an earlier
  probe, 62-67 k against 37-41 k);
- the median of the 12 runs' ratios is 0.35. omp's workers spin between launches: fastest on idle cores,
  2-7x slower on shared ones (the pipeline runs two jobs on 2 cores).

``omp`` has another cost: GNU OpenMP is not fork-safe, and numba's ``omp`` layer terminates a forked child
that launches a parallel kernel after its parent did ("Terminating: fork() called from a process already
using GNU OpenMP, this is unsafe."): ``gym.make_vec(..., vectorization_mode="async", index_dir=...)``
(gymnasium forks its workers by default on Linux; its parent opens the dataset once for the spaces) died
so. On a machine of your own with idle cores and no forked workers, ``NUMBA_THREADING_LAYER=omp`` may be
about 2x faster for the env alone. A layer the process chose (``NUMBA_THREADING_LAYER``,
``NUMBA_THREADING_LAYER_PRIORITY``, or ``numba.config`` set before) is kept.
"""

from __future__ import annotations

import contextlib
import os
import sys
from typing import Any

WORKQUEUE = "workqueue"
THREADING_LAYER = WORKQUEUE
"""The numba threading layer of the package's parallel kernels (see the module docstring)."""


def offscreen_vtk() -> None:
    """Render VTK/pyvista offscreen through EGL (no display needed), unless the user chose a window class."""
    os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")


def prefer_threading_layer() -> str | None:
    """Run numba's parallel kernels on :data:`THREADING_LAYER` unless the process chose a layer.

    A layer named in ``NUMBA_THREADING_LAYER`` (or a ``NUMBA_THREADING_LAYER_PRIORITY``), or set in
    ``numba.config.THREADING_LAYER`` before, is kept. numba fixes the layer at its first parallel launch;
    after that this changes nothing. The choice is also put into ``NUMBA_THREADING_LAYER`` (numba reads
    it when imported, re-reads it whenever a ``NUMBA_*`` variable changes, and child processes inherit it).
    Returns the layer numba will use (None when it is left to numba's own order).
    """
    chosen = os.environ.get("NUMBA_THREADING_LAYER")
    if chosen:
        return chosen
    if os.environ.get("NUMBA_THREADING_LAYER_PRIORITY"):
        return None
    if "numba" not in sys.modules:
        os.environ["NUMBA_THREADING_LAYER"] = THREADING_LAYER  # read when numba is imported
        return THREADING_LAYER
    import numba
    from numba.np.ufunc import parallel

    if getattr(parallel, "_is_initialized", False):  # threads already launched: the layer is fixed
        return numba.threading_layer()
    config: Any = numba.config  # its settings are module globals made from the environment at import
    if config.THREADING_LAYER not in ("default", "", None):
        return config.THREADING_LAYER
    os.environ["NUMBA_THREADING_LAYER"] = THREADING_LAYER  # a config reload reads it again
    config.THREADING_LAYER = THREADING_LAYER
    return THREADING_LAYER



def set_torch_threads(threads: int) -> None:
    """torch's intra-op CPU threads for this process (``agents.torch_threads``; the env's numba uses the rest)."""
    import torch

    torch.set_num_threads(max(1, int(threads)))


@contextlib.contextmanager
def numba_threads(threads: int | None):
    """numba's thread count set to ``threads`` inside the block (at most numba's pool) and restored
    after it; None leaves it unchanged. For library calls that are given a thread count."""
    if threads is None:
        yield
        return
    import numba

    before = numba.get_num_threads()
    config: Any = numba.config  # its settings are module globals made from the environment at import
    numba.set_num_threads(max(1, min(int(threads), config.NUMBA_NUM_THREADS)))
    try:
        yield
    finally:
        numba.set_num_threads(before)


# torch's CPU math picks its code path from the CPU it runs on: MKL's GEMM (its "conditional numerical
# reproducibility" branch), ATen's vectorised kernels (CPU capability) and oneDNN's convolutions (ISA).
# Different paths sum in different orders, so the same training run gave different bits on two machines
# (the first rollout's mean return differed in the 8th digit; PPO amplifies that to a different policy).
# Pinning each to its AVX2 path gives the same bits on every x86-64 CPU with AVX2 (docs/architecture.md,
# "Determinism"). Measured on this project's 2-core AMD EPYC: MKL's default path, its AVX2 path and its
# COMPATIBLE path give three different first-rollout returns, so the choice is real.
PORTABLE_CPU_MATH = {
    "MKL_CBWR": "AVX2",              # MKL: the AVX2 branch of conditional numerical reproducibility
    "ATEN_CPU_CAPABILITY": "avx2",   # ATen: AVX2 kernels even on an AVX-512 CPU
    "ONEDNN_MAX_CPU_ISA": "AVX2",    # oneDNN (the flow encoder's Conv1d): at most AVX2
}


def _set_before_import(module: str, settings: dict[str, str], caller: str, unchanged: str,
                       host_ok=lambda: True) -> None:
    """Put ``settings`` into the environment, each unless already set, for ``module``, which reads them
    when it is imported; where ``host_ok()`` is false they stay unset. Once ``module`` is imported they
    would change nothing: then, if they differ, a warning names ``caller`` and says what is ``unchanged``."""
    if module in sys.modules:
        if any(os.environ.get(k) != v for k, v in settings.items()):
            import warnings

            warnings.warn(f"{caller}: {module} is already imported; {unchanged}", stacklevel=3)
        return
    if host_ok():
        for key, value in settings.items():
            os.environ.setdefault(key, value)


def portable_cpu_math() -> dict[str, str]:
    """Pin torch's CPU math libraries to their AVX2 code paths (:data:`PORTABLE_CPU_MATH`), unless the
    user set a variable already; returns the settings in effect. The libraries read these variables when
    they initialise, so this must run before torch is imported: afterwards it changes nothing and says so
    with a warning."""
    _set_before_import("torch", PORTABLE_CPU_MATH, "portable_cpu_math", "its CPU code paths are left as they are")
    return cpu_math_settings()


# numba compiles for the host CPU unless told otherwise. The kernels without fastmath give the same bits
# for any target (every operation IEEE-rounded in program order), but the two SEM interpolation kernels
# of grid/sem.py are fastmath: LLVM may reorder their sums, and how it vectorises them depends on the
# target's vector width. Measured (Dec 21 2026): the default dataset's 300 grid files, converted on an
# AVX-512 AMD EPYC (znver4), differed from the committed ones (built on AVX2 EPYCs) in every file, with
# the same sizes; the same convert with numba pinned to haswell gave all 303 outputs byte-identical to
# the committed record. The pin is applied only where the host has every haswell feature.
PORTABLE_NUMBA_TARGET = {
    "NUMBA_CPU_NAME": "haswell",     # AVX2 + FMA code for every numba kernel
    "NUMBA_CPU_FEATURES": "",        # "" = the named CPU's own feature set, not the host's
}
# LLVM's haswell feature set (llvmlite names): the host must have each one for the pinned code to run
HASWELL_FEATURES = ("avx", "avx2", "bmi", "bmi2", "cx16", "f16c", "fma", "fsgsbase", "lzcnt", "movbe",
                    "pclmul", "popcnt", "rdrnd", "sahf", "sse4.2", "xsave", "xsaveopt")


def host_runs_haswell_code() -> bool:
    """Whether this CPU can run code compiled for haswell (an x86-64 CPU with all of
    :data:`HASWELL_FEATURES`); False on other architectures."""
    import platform

    if platform.machine().lower() not in ("x86_64", "amd64"):
        return False
    from llvmlite import binding

    features = binding.get_host_cpu_features()
    return all(features.get(name, False) for name in HASWELL_FEATURES)


def portable_numba_target() -> dict[str, str]:
    """Compile numba's kernels for haswell (:data:`PORTABLE_NUMBA_TARGET`) where the host can run it,
    unless the user named a target (``NUMBA_CPU_NAME`` or ``NUMBA_CPU_FEATURES`` set); returns the
    settings in effect. numba reads them when it is imported: afterwards this changes nothing and says so.
    numba's cache keys each kernel on its target, so a pinned and a host build never mix."""
    if not any(key in os.environ for key in PORTABLE_NUMBA_TARGET):  # a target the user named is kept whole
        _set_before_import("numba", PORTABLE_NUMBA_TARGET, "portable_numba_target",
                           "its target CPU is left as it is", host_runs_haswell_code)
    return _in_environment(PORTABLE_NUMBA_TARGET)


# numpy and scipy pick their code from the CPU too: the OpenBLAS they bundle chooses its kernels at load
# time (SkylakeX on an AVX-512 EPYC, Haswell's on the AVX2 ones), and numpy dispatches its own loops
# (exp, log, trigonometry, reductions) to AVX-512 versions where the CPU has it. Measured (Dec 21 2026),
# 40 frozen-random Zermelo plans of the paper-local profile (scipy's SLSQP on numpy costs) made on the
# AVX-512 EPYC against the committed ones from an AVX2 EPYC: 0 of 40 identical on the host's paths,
# 39 of 40 with OpenBLAS on its Haswell kernels, 40 of 40 with numpy's AVX-512 loops disabled as well.
# Both are read when the libraries load, so they must be set before numpy is imported. The names of
# numpy's AVX-512 dispatch targets changed over its versions (2.4: X86_V4, AVX512_ICL, AVX512_SPR; before:
# AVX512F ... AVX512_SPR); numpy ignores the names it does not know, so the list covers both.
PORTABLE_NUMPY_MATH = {
    "OPENBLAS_CORETYPE": "Haswell",
    "NPY_DISABLE_CPU_FEATURES": ("X86_V4 AVX512_ICL AVX512_SPR AVX512F AVX512CD AVX512_KNL AVX512_KNM AVX512_SKX "
                                 "AVX512_CLX AVX512_CNL"),
}


def portable_numpy_math() -> dict[str, str]:
    """OpenBLAS on its Haswell kernels and numpy without its AVX-512 loops (:data:`PORTABLE_NUMPY_MATH`)
    where the host runs haswell code, each unless the user set it; returns the settings in effect.
    numpy reads them when it is imported: afterwards this changes nothing and says so with a warning."""
    _set_before_import("numpy", PORTABLE_NUMPY_MATH, "portable_numpy_math",
                       "its BLAS kernels and SIMD loops are left as they are", host_runs_haswell_code)
    return _in_environment(PORTABLE_NUMPY_MATH)


def _in_environment(settings: dict[str, str]) -> dict[str, str]:
    """The variables of ``settings`` as this process has them; an absent one means the library's own
    choice for the host (numba's host build, numpy's and OpenBLAS's host paths)."""
    return {key: os.environ[key] for key in settings if key in os.environ}


def cpu_math_settings() -> dict[str, str]:
    """The CPU code-path variables of :data:`PORTABLE_CPU_MATH` as this process has them ("" = unset),
    and numba's target and numpy's paths (:data:`PORTABLE_NUMBA_TARGET`, :data:`PORTABLE_NUMPY_MATH`) where set."""
    return {**{key: os.environ.get(key, "") for key in PORTABLE_CPU_MATH}, **_in_environment(PORTABLE_NUMBA_TARGET),
            **_in_environment(PORTABLE_NUMPY_MATH)}


def configure_process() -> None:
    """The CLI's process-wide settings, applied once before any stage module is imported:
    offscreen VTK, numba's threading layer (:data:`THREADING_LAYER`) and haswell target, numpy's and OpenBLAS's AVX2 paths, and
    torch's AVX2 math paths (torch threads are set per run from the config with :func:`set_torch_threads`,
    because they depend on the stage's config)."""
    offscreen_vtk()
    prefer_threading_layer()
    portable_numba_target()
    portable_numpy_math()
    portable_cpu_math()
