"""An in-memory, uniform space-time flow that numba consumers (the batched env, Zermelo) sample.

A :class:`DenseFlow` is the plain-array form of a flow: it can be assembled from blocks by
``FlowField.dense(...)``, from grid files, or from an analytic function (the env's demo flow).
Sample it with :func:`urbannav_cli.flow.kernels.velocity_at` (numba) or :meth:`DenseFlow.velocity`.

**Pickling by reference.** A DenseFlow that knows how it was made (:func:`with_recipe`: the packaged
analytic flow from its parameters, a dataset split from its index) pickles as that recipe, a few hundred
bytes instead of the split (58 MB for the analytic flow, 438 MB for the default dataset's train split),
and is rebuilt from it where it is unpickled (``AsyncVectorEnv`` workers, ``multiprocessing``), mapped
read-only from one cache file that every process unpickling it shares (``dense_cache.py``). The rebuilt
flow has the same bits: a dataset split is read from the block files its index verifies, the analytic
flow is checked against the CRC-32 of the pickled one's data (``env/analytic_flow.py``). Its arrays are
read-only from then on, so the recipe stays true. A flow made any other way, or changed with ``_replace``,
has no recipe and pickles its arrays.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .kernels import velocity_batch


class _DenseFields(NamedTuple):
    data: np.ndarray  # float32 (T, nx, ny, nz, 3): velocity in U_inf
    origin: np.ndarray  # float64 (3,): position of grid point (0, 0, 0), in h
    spacing: np.ndarray  # float64 (3,): grid spacing, in h
    t0: float  # time of data[0], in h/U_inf
    dt: float  # time between snapshots, in h/U_inf
    first_snapshot: int = 0  # global index of data[0] in the dataset


class DenseFlow(_DenseFields):
    """The flow as arrays (fields ``data``, ``origin``, ``spacing``, ``t0``, ``dt``, ``first_snapshot``;
    see the module docstring for how it pickles). A subclass of the named tuple without ``__slots__``,
    so that an instance can carry its recipe; ``_replace`` gives a new instance without one.

    It implements the flow-source protocol (``source.py``) with residency as a no-op: every value is
    in memory, so a kernel runs once and there is nothing to prefetch or count."""

    bounded_residency = False  # a kernel can read the whole split

    @property
    def kernel_source(self) -> np.ndarray:
        """The ``data`` argument of the kernels: ``data`` as float32 C-contiguous, read-only (the same
        array when it already is one, which is then made read-only)."""
        data = np.ascontiguousarray(self.data, dtype=np.float32)
        data.setflags(write=False)
        return data

    def check_capacity(self, n_queries: int, reach, t_span: float, what: str) -> None:
        """Nothing to refuse: the whole split is in memory."""

    def run_resident(self, kernel, neighbourhood, count_retries: bool = True) -> None:
        """Run ``kernel()`` once: every query is answerable (``neighbourhood`` is never asked)."""
        kernel()

    def prefetch(self, ahead) -> None:
        """Nothing to read ahead (``ahead`` is never asked)."""

    def stats(self) -> dict:
        """No residency counters: empty."""
        return {}

    def __reduce__(self):
        return self.__dict__.get("_recipe") or (DenseFlow, tuple(self))

    def __copy__(self):
        return self  # immutable: its arrays are shared by every copy anyway

    def __deepcopy__(self, memo):
        import copy

        return DenseFlow._make(copy.deepcopy(tuple(self), memo))  # new arrays: no recipe

    @property
    def n_times(self) -> int:
        return self.data.shape[0]

    @property
    def t_end(self) -> float:
        return self.t0 + (self.n_times - 1) * self.dt

    @property
    def lower(self) -> np.ndarray:
        return np.asarray(self.origin, dtype=np.float64)

    @property
    def upper(self) -> np.ndarray:
        return self.lower + self.spacing * (np.array(self.data.shape[1:4]) - 1)

    def velocity(self, points: np.ndarray, t) -> np.ndarray:
        """Tricubic/cubic velocity at ``points`` (n, 3) and time(s) ``t`` (scalar or (n,)) → (n, 3)."""
        points = np.ascontiguousarray(np.atleast_2d(points), dtype=np.float64)
        times = np.broadcast_to(np.asarray(t, dtype=np.float64), (points.shape[0],)).copy()
        out = np.empty((points.shape[0], 3), dtype=np.float64)
        velocity_batch(self.data, np.asarray(self.origin, np.float64), np.asarray(self.spacing, np.float64),
                       float(self.t0), float(self.dt), points, times, out)
        return out


def with_recipe(flow: DenseFlow, rebuild, *args) -> DenseFlow:
    """``flow`` marked as made by ``rebuild(*args)`` (a module-level function, pickled by name, that
    returns the same flow with its recipe, and checks that it has the same bits): it pickles as that call
    from now on. The flow's arrays are made read-only; a new flow (the same arrays) is returned."""
    data, origin, spacing = np.asarray(flow.data), np.array(flow.origin, np.float64), np.array(flow.spacing, np.float64)
    for a in (data, origin, spacing):
        a.setflags(write=False)
    marked = DenseFlow(data, origin, spacing, float(flow.t0), float(flow.dt), int(flow.first_snapshot))
    marked.__dict__["_recipe"] = (rebuild, tuple(args))
    return marked


def from_function(func, lower, upper, shape, times) -> DenseFlow:
    """Sample ``func(x, y, z, t) -> (u, v, w)`` (numpy-broadcasting) on a uniform grid.

    ``lower``/``upper``: box corners (3,), ``shape``: points per axis (3,), ``times``: uniform (T,).
    """
    lower = np.asarray(lower, np.float64)
    upper = np.asarray(upper, np.float64)
    axes = [np.linspace(lower[a], upper[a], shape[a]) for a in range(3)]
    X, Y, Z = np.meshgrid(*axes, indexing="ij")
    times = np.asarray(times, np.float64)
    data = np.empty((len(times), *shape, 3), np.float32)
    for n, t in enumerate(times):
        u, v, w = func(X, Y, Z, t)
        data[n, ..., 0], data[n, ..., 1], data[n, ..., 2] = u, v, w
    spacing = (upper - lower) / (np.asarray(shape) - 1)
    dt = float(times[1] - times[0]) if len(times) > 1 else 1.0
    return DenseFlow(data, lower, spacing, float(times[0]), dt)
