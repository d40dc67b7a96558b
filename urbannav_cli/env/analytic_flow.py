"""A small analytic unsteady urban flow that ships with the package (demos, tests, benchmarks).

It is not a Navier-Stokes solution; it has the features a navigation policy must cope with:

- a 1/7 power-law boundary layer ``U(y) = min(1, (y/δ)^(1/7))`` (streamwise, in U_inf);
- a recirculating wake behind B1 and B2: a spanwise vortex whose centre sits one half building
  height behind the lee face, with reverse flow near the ground, pulsing in strength and swaying
  spanwise (vortex shedding);
- travelling gusts: a train of spanwise vortices (x-y plane) and vertical-axis vortices (x-z plane)
  advected downstream at 0.8 U_inf.

Every perturbation is the curl of a stream function, so before masking the flow is exactly
divergence-free. The whole field is then multiplied by a smooth solid mask ``1 - exp(-(d/ε)²)``,
``d`` the distance to the nearest building or the ground, so the velocity is zero inside the
buildings and at the ground (divergence-light near walls). Lengths in h, velocity in U_inf,
time in h/U_inf.
"""

from __future__ import annotations

import numpy as np

BOUNDARY_LAYER_DEPTH = 1.5  # δ, in h
BOUNDARY_LAYER_EXPONENT = 1.0 / 7.0
MASK_LENGTH = 0.08  # ε, in h: thickness of the no-slip layer of the solid mask
WAKE_CIRCULATION = 0.22  # Γ of a wake vortex, per unit building height (U_inf h)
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


def analytic_velocity(x, y, z, t, buildings):
    """Velocity (u, v, w) in U_inf at points ``x, y, z`` (h, broadcasting arrays) and time ``t`` (h/U_inf)."""
    x, y, z = np.broadcast_arrays(*(np.asarray(a, np.float64) for a in (x, y, z)))
    yp = np.maximum(y, 0.0)
    u = np.minimum(1.0, (yp / BOUNDARY_LAYER_DEPTH) ** BOUNDARY_LAYER_EXPONENT)
    v = np.zeros_like(u)
    w = np.zeros_like(u)

    for n, box in enumerate(buildings):
        (x0, x1), (y0, y1), (z0, z1) = box
        height = y1 - y0
        half_width = 0.5 * (z1 - z0)
        zc = 0.5 * (z0 + z1) + 0.25 * half_width * np.sin(0.7 * WAKE_FREQUENCY * t + n)
        strength = WAKE_CIRCULATION * height * (1.0 + WAKE_PULSE * np.sin(WAKE_FREQUENCY * t + 1.7 * n))
        span = np.exp(-(((z - zc) / (1.6 * half_width)) ** 4))  # wake as wide as the building
        du, dv = _gaussian_vortex(x, y, x1 + 0.9 * height, y0 + 0.5 * height, 0.6 * height, strength)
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

    mask = solid_mask(x, y, z, buildings)
    return u * mask, v * mask, w * mask
