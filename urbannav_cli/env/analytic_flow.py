"""A small analytic unsteady urban flow that ships with the package (demos, tests, benchmarks).

It is not a Navier-Stokes solution; it has the features a navigation policy must cope with:

- a 1/7 power-law boundary layer ``U(y) = min(1, (y/δ)^(1/7))`` (streamwise, in U_inf);
- a wake behind B1 and B2: a sheltered zone (the boundary-layer speed reduced by up to 85 % over
  and behind the building, decaying over 3 building heights) and a recirculating spanwise vortex
  behind the lee face with reverse flow near the ground, pulsing in strength and swaying spanwise
  (vortex shedding);
- travelling gusts: a train of spanwise vortices (x-y plane) and vertical-axis vortices (x-z plane)
  advected downstream at 0.8 U_inf.

The vortices and gusts are curls of stream functions (exactly divergence-free); the sheltered
zone is a multiplicative deficit, so the field is divergence-free upstream of the buildings and
divergence-light in the wakes. The whole field is then multiplied by a smooth solid mask ``1 - exp(-(d/ε)²)``,
``d`` the distance to the nearest building or the ground, so the velocity is zero inside the
buildings and at the ground (divergence-light near walls). Lengths in h, velocity in U_inf,
time in h/U_inf.

:func:`analytic_dense_flow` samples it on a grid as the env's DenseFlow (computed once per process). That
flow pickles by reference, as its parameters and the CRC-32 of its data: where it is unpickled
(:func:`shared_analytic_flow`) the first process computes it again into a cache file that the others map
read-only (``flow/dense_cache.py``), so N ``AsyncVectorEnv`` workers hold one copy and compute it once. A
flow computed with other bits (numpy's math paths differ between the processes) is refused.
"""

from __future__ import annotations

import json
import zlib

import numpy as np

from ..common.errors import fail
from ..flow.dense import DenseFlow, from_function, with_recipe
from ..flow.dense_cache import cache_key, mapped_split

BOUNDARY_LAYER_DEPTH = 1.5  # δ, in h
BOUNDARY_LAYER_EXPONENT = 1.0 / 7.0
MASK_LENGTH = 0.08  # ε, in h: thickness of the no-slip layer of the solid mask
WAKE_CIRCULATION = 0.35  # Γ of a wake vortex, per unit building height (U_inf h)
WAKE_DEFICIT = 0.85  # fraction of the boundary-layer speed removed in the sheltered zone behind a building
WAKE_LENGTH = 3.0  # decay length of the deficit behind the lee face, in building heights
WAKE_PULSE = 0.3  # relative amplitude of the shedding pulsation
WAKE_FREQUENCY = 1.3  # rad per h/U_inf
GUST_SPEED = 0.8  # convection speed of the gusts, in U_inf
GUST_WAVELENGTH = 1.75  # in h
GUST_AMPLITUDE = 0.06  # stream-function amplitude (U_inf h)


def _box_distance(x, y, z, box):
    """Euclidean distance (h) from points to an axis-aligned ``box`` [[x0,x1],[y0,y1],[z0,z1]]; 0 inside."""
    (x0, x1), (y0, y1), (z0, z1) = box
    dx = np.maximum(np.maximum(x0 - x, x - x1), 0.0)
    dy = np.maximum(np.maximum(y0 - y, y - y1), 0.0)
    dz = np.maximum(np.maximum(z0 - z, z - z1), 0.0)
    return np.sqrt(dx * dx + dy * dy + dz * dz)


def solid_mask(x, y, z, buildings):
    """Smooth factor in [0, 1]: 0 inside buildings and below the ground, → 1 away from walls."""
    d = np.maximum(y, 0.0)
    for box in buildings:
        d = np.minimum(d, _box_distance(x, y, z, box))
    return 1.0 - np.exp(-((d / MASK_LENGTH) ** 2))


def _gaussian_vortex(x, y, xc, yc, radius, circulation):
    """(u, v) of stream function ψ = -Γ exp(-r²/R²) in the x-y plane: reverse flow below the centre."""
    g = circulation * np.exp(-((x - xc) ** 2 + (y - yc) ** 2) / radius**2)
    return g * 2.0 * (y - yc) / radius**2, -g * 2.0 * (x - xc) / radius**2


def steady_part(x, y, z, buildings):
    """Time-independent parts at points (h): (sheltered boundary-layer u, solid mask), both arrays."""
    x, y, z = np.broadcast_arrays(*(np.asarray(a, np.float64) for a in (x, y, z)))
    u = np.minimum(1.0, (np.maximum(y, 0.0) / BOUNDARY_LAYER_DEPTH) ** BOUNDARY_LAYER_EXPONENT)
    for box in buildings:
        (x0, x1), (y0, y1), (z0, z1) = box
        height = y1 - y0
        span = np.exp(-(((z - 0.5 * (z0 + z1)) / (0.8 * (z1 - z0))) ** 4))  # as wide as the building
        ramp = 1.0 - np.exp(-np.maximum(x - x0, 0.0) / 0.1)  # sheltered from the windward face on
        decay = np.exp(-np.maximum(x - x1, 0.0) / (WAKE_LENGTH * height))
        shelter = np.exp(-((np.maximum(y - y0, 0.0) / (1.1 * height)) ** 4))
        u = u * (1.0 - WAKE_DEFICIT * ramp * decay * shelter * span)
    return u, solid_mask(x, y, z, buildings)


def analytic_velocity(x, y, z, t, buildings, steady=None):
    """Velocity (u, v, w) in U_inf at points ``x, y, z`` (h, broadcasting arrays) and time ``t`` (h/U_inf).

    ``steady``: :func:`steady_part` of the same points, when already computed (it does not depend on t).
    """
    x, y, z = np.broadcast_arrays(*(np.asarray(a, np.float64) for a in (x, y, z)))
    yp = np.maximum(y, 0.0)
    u_base, mask = steady_part(x, y, z, buildings) if steady is None else steady
    u = u_base.copy()
    v = np.zeros_like(u)
    w = np.zeros_like(u)
    for n, box in enumerate(buildings):
        (x0, x1), (y0, y1), (z0, z1) = box
        height = y1 - y0
        half_width = 0.5 * (z1 - z0)
        zc = 0.5 * (z0 + z1) + 0.25 * half_width * np.sin(0.7 * WAKE_FREQUENCY * t + n)
        strength = WAKE_CIRCULATION * height * (1.0 + WAKE_PULSE * np.sin(WAKE_FREQUENCY * t + 1.7 * n))
        span = np.exp(-(((z - zc) / (1.6 * half_width)) ** 4))
        du, dv = _gaussian_vortex(x, y, x1 + 0.7 * height, y0 + 0.45 * height, 0.55 * height, strength)
        u += du * span
        v += dv * span

    # gust trains advected downstream: ψ = A sin(k(x - c t)) f(y) g(z) (x-y), φ likewise (x-z)
    k = 2.0 * np.pi / GUST_WAVELENGTH
    phase = k * (x - GUST_SPEED * t)
    fy = np.exp(-(((yp - 1.2) / 0.6) ** 2))
    gz = np.cos(0.5 * np.pi * z)
    u += GUST_AMPLITUDE * np.sin(phase) * gz * fy * (-2.0 * (yp - 1.2) / 0.36)
    v += -GUST_AMPLITUDE * k * np.cos(phase) * gz * fy
    fz = np.exp(-(((z - 0.3 * np.sin(0.4 * t)) / 0.5) ** 2))
    hy = np.clip(yp, 0.0, 2.0) / 2.0
    phase2 = k * (x - GUST_SPEED * t) + 1.1
    u += GUST_AMPLITUDE * np.sin(phase2) * hy * fz * (-2.0 * (z - 0.3 * np.sin(0.4 * t)) / 0.25)
    w += -GUST_AMPLITUDE * k * np.cos(phase2) * hy * fz

    return u * mask, v * mask, w * mask


# ---- the env's DenseFlow of the analytic flow ---------------------------------------------------
_FLOWS: dict[str, DenseFlow] = {}  # analytic_dense_flow's, by key (the last few)
_KEPT = 4


def _grid(spec: dict):
    """Box corners, points per axis and snapshot times of the analytic flow ``spec`` (its key, parsed)."""
    lo, hi = spec["range"]
    return (np.asarray(spec["lower"], np.float64), np.asarray(spec["upper"], np.float64), spec["shape"],
            np.arange(lo, hi) * spec["dt"])


def _computed(key: str) -> DenseFlow:
    """The analytic flow of ``key`` sampled on its grid (no recipe)."""
    spec = json.loads(key)
    steady: dict = {}  # the time-independent part, computed once for the grid

    def velocity(x, y, z, t):
        if "part" not in steady:
            steady["part"] = steady_part(x, y, z, spec["buildings"])
        return analytic_velocity(x, y, z, t, spec["buildings"], steady["part"])

    flow = from_function(velocity, *_grid(spec))
    return flow._replace(first_snapshot=spec["range"][0], dt=float(spec["dt"]))


def _crc32(data: np.ndarray) -> int:
    """CRC-32 of a C-contiguous array's bytes (``data.data``: its buffer)."""
    return zlib.crc32(data.data)


def analytic_dense_flow(key: str) -> DenseFlow:
    """The analytic flow of ``key`` (a JSON object: snapshot ``range`` and ``dt``, grid ``shape``, box
    ``lower`` and ``upper``, ``buildings``; ``episodes.analytic_flow`` writes it) as a read-only DenseFlow,
    computed once per process; it pickles as :func:`shared_analytic_flow` of ``key`` and its data's CRC-32."""
    if key not in _FLOWS:
        flow = _computed(key)
        _FLOWS[key] = with_recipe(flow, shared_analytic_flow, key, _crc32(flow.data))
        while len(_FLOWS) > _KEPT:
            _FLOWS.pop(next(iter(_FLOWS)))
    return _FLOWS[key]


def shared_analytic_flow(key: str, crc: int) -> DenseFlow:
    """The pickled analytic flow of ``key`` where it is unpickled: this process's own when it has one,
    else mapped read-only from the cache file of (``key``, ``crc``), which the first process to need it
    computes; refused with a one-line error if the computed data's CRC-32 is not ``crc``."""
    own = _FLOWS.get(key)
    if own is not None and own.__reduce__()[1] == (key, crc):
        return own
    spec = json.loads(key)
    lower, upper, shape, times = _grid(spec)

    def compute(out: np.ndarray) -> None:
        data = _computed(key).data
        if _crc32(data) != crc:
            fail(f"unpickling the analytic flow: computed here it has other bits than the pickled one (CRC-32 "
                 f"{_crc32(data):08x}, pickled {crc:08x}); numpy's math paths differ between the two processes "
                 "(urbannav_cli.common.runtime.portable_numpy_math)")
        out[...] = data

    data = mapped_split(cache_key("analytic", key, crc), (len(times), *shape, 3), compute)
    flow = DenseFlow(data, lower, (upper - lower) / (np.asarray(shape) - 1), float(times[0]), float(spec["dt"]),
                     int(spec["range"][0]))
    return with_recipe(flow, shared_analytic_flow, key, crc)
