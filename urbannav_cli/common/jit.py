"""The numba jit option sets of the package: every ``@njit`` / ``@overload`` names one of these.

A kernel adds only what is its own (``parallel=True``, ``inline="always"``, ``nogil=True``,
``NOALIAS``) to one set:

- :data:`EXACT`: no fastmath, so every floating-point operation is IEEE-rounded in program order (no
  reassociation, no reciprocal, no FMA contraction) and the same inputs give the same bits whatever
  LLVM does to the code: cold or warm numba cache, any thread count, any x86-64 target. numpy's error
  model: a division by zero gives inf/nan without a check on every division. The env, flow, block,
  Zermelo and lattice kernels.
- :data:`CHECKED`: no fastmath either, with numba's default (Python) error model, under which an
  integer or float division by zero raises ``ZeroDivisionError``. The block layout and store kernels,
  the SEM geometry kernels, the inflow's helpers; the ``jit_options`` of the ``@overload`` stubs.
- :data:`FAST`: fastmath, the SEM interpolation kernels of ``grid/sem.py`` only: LLVM may reorder
  their sums, so their bits depend on the target's vector width (the reason for the pinned target,
  ``common/runtime.PORTABLE_NUMBA_TARGET``). No other kernel may use it.

All three cache: numba's on-disk cache is keyed by :mod:`urbannav_cli.common.numba_cache` on the
bytes of the kernel's file and of every package module it imports, this one included, so editing a
set here recompiles every kernel that uses it (the cache cannot go stale).
"""

from __future__ import annotations

from typing import Any

EXACT: dict[str, Any] = {"cache": True, "fastmath": False, "error_model": "numpy"}
CHECKED: dict[str, Any] = {"cache": True}
FAST: dict[str, Any] = {"cache": True, "fastmath": True, "error_model": "numpy", "nogil": True}
