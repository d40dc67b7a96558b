"""The flow-source protocol: what a kernel caller (the env) asks of the flow its kernels sample.

Two flow sources implement it, with the same numbers bit for bit:

- :class:`~urbannav_cli.flow.dense.DenseFlow`, the split in memory: every query is answerable, so
  residency is a no-op (:meth:`FlowSource.run_resident` calls the kernel once, :meth:`FlowSource.prefetch`
  does nothing, :meth:`FlowSource.stats` is empty);
- :class:`~urbannav_cli.flow.blockflow.BlockFlow`, the block pool: before a kernel runs it makes the
  blocks of the caller's neighbourhood resident, and reruns the kernel on a wider one while a query
  still met a block that was not (the retry loop below); between steps it reads the caller's expected
  next neighbourhood on a background thread.

The caller says *where* its queries can lie (a :data:`Neighbourhood`, asked for lazily, so that a
dense flow never computes one); the source decides what that costs. Units: positions and reaches
in h, times in h/U_inf, flow speeds in U_inf. Nothing here imports the env: data flows one way.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Protocol

import numpy as np

from .block_kernels import pack_geometry

# A kernel that met a block not resident is rerun with the reach widened, at most this often.
MISS_RETRIES = 8
# The margin on the reach of a prefetch that is a guess: the env's flow patch around where it predicts
# each UAV to end its next step (the flight's own box needs none: env.core.flight_box bounds every action).
# When it scaled a cube around the present position (Dec 21 2026, commit 32d856c, paper-local 250^3 pool, 100 steps of 64
# UAVs): 2.0 took 76.4 s, 1.25 took 32.4 s at the same hit rate (0.961), 1.0 fell to 0.914.
# Residency only: results are the same bits.
AHEAD_FACTOR = 1.25

# Where the queries of one kernel call can lie: ``(rows, pos, time, reach, t_span)``, the rows (k,)
# int64 of ``pos`` (n, >=3; h) and ``time`` (n,; h/U_inf) that query, each within ``reach`` (h; one
# number, (3,) per axis x, y, z, or (n, 3) per row and axis) over [time, time + t_span].
Neighbourhood = tuple[np.ndarray, np.ndarray, np.ndarray, object, float]
# ``neighbourhood(attempt, bound)``: the neighbourhood of try ``attempt`` (0, then one per rerun: the
# caller widens it), given ``bound`` float64 (3,), the largest |u|, |v|, |w| (U_inf) the source has
# read so far (how far the flow can carry a query point per unit time; not a strict bound). A caller
# that must undo a failed try's writes before the rerun does so here, when ``attempt`` > 0.
NeighbourhoodFn = Callable[[int, np.ndarray], Neighbourhood]
# One guessed neighbourhood ahead: ``(pos, t_ahead, reach, t_span)``, the rows' ``pos`` (n, >=3) within
# ``reach`` over [time + t_ahead, time + t_ahead + t_span].
Request = tuple[np.ndarray, float, object, float]
# ``ahead(bound)``: ``(rows, time, requests)``, what the caller expects to query next.
AheadFn = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray, Sequence[Request]]]


class FlowSource(Protocol):
    """A flow the env's kernels sample: the geometry of the split and the residency protocol."""

    @property
    def origin(self) -> np.ndarray: ...  # float64 (3,): position of grid point (0, 0, 0), h
    @property
    def spacing(self) -> np.ndarray: ...  # float64 (3,): grid spacing, h
    @property
    def t0(self) -> float: ...  # time of the split's first snapshot, h/U_inf
    @property
    def dt(self) -> float: ...  # time between snapshots, h/U_inf
    @property
    def first_snapshot(self) -> int: ...  # global index of the split's first snapshot
    @property
    def n_times(self) -> int: ...  # snapshots in the split

    @property
    def kernel_source(self):
        """The ``data`` argument the kernels sample through (:func:`~urbannav_cli.flow.block_kernels.flow_sample`)."""

    @property
    def bounded_residency(self) -> bool:
        """True when a kernel call may only read what one residency set holds: a caller that queries
        two far-apart places in one step (the flight and the flow patch at its end) then runs them as
        two kernel calls, each with its own neighbourhood (the same numbers as one call)."""

    def check_capacity(self, n_queries: int, reach, t_span: float, what: str) -> None:
        """Refuse, before the first read, a source too small for ``n_queries`` positions within
        ``reach`` (h) over ``t_span`` (h/U_inf); ``what`` names them in the one-line error."""

    def run_resident(self, kernel: Callable[[], object], neighbourhood: NeighbourhoodFn,
                     count_retries: bool = True) -> None:
        """Run ``kernel()`` with every flow value it can read available: on the block pool, the blocks of
        ``neighbourhood(attempt, bound)`` resident, rerun (at most :data:`MISS_RETRIES` tries) while a query
        still missed; ``count_retries``: whether a rerun counts in ``stats()["flow_step_retries"]``. The
        kernel must write every output of the rows it is given (a rerun overwrites a failed try)."""

    def prefetch(self, ahead: AheadFn) -> None:
        """Start making resident, in the background, what ``ahead`` says the caller queries next
        (residency only: never changes a number)."""

    def stats(self) -> dict:
        """Residency counters (the block pool's hit rate, loads, retries, pool size); empty when none."""


def kernel_geometry(flow: FlowSource) -> np.ndarray:
    """The ``fg`` argument (float64 (FG_SIZE,): origin, spacing in h; t0, dt in h/U_inf) with which the
    kernels sample ``flow``'s :attr:`~FlowSource.kernel_source` (:func:`~urbannav_cli.flow.block_kernels.pack_geometry`)."""
    return pack_geometry(flow.origin, flow.spacing, flow.t0, flow.dt)
