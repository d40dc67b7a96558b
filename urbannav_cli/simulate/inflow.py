"""Turbulent inflow: a power-law boundary layer plus divergence-free random Fourier modes.

The fluctuation is a sum of ``n_modes`` frozen Fourier modes convected at U∞ through the inlet plane
(Taylor's hypothesis), u'(y, z, t) = Σ_k a_k σ_k cos(k_y y + k_z z - k_x U∞ t + φ_k), with σ_k ⊥ k
(divergence-free), a von Kármán-shaped energy spectrum, spanwise wavenumbers that fit the periodic
span, and amplitudes scaled so the rms streamwise fluctuation is ``ti`` U∞. The spatial factors are
precomputed, so a step costs one complex multiply-add per mode and inlet node.
"""

from __future__ import annotations

import numba as nb
import numpy as np


class TurbulentInflow:
    """Inlet velocity (ny, nz, 3), in units of U∞, at nodes ``y`` (ny,) and ``z`` (nz,) in h.

    ``delta``: boundary-layer thickness (h) of the 1/``exponent`` power law; ``ti``: target
    streamwise turbulence intensity; ``length_scale``: integral length (h); ``span``: periodic
    spanwise length (h).
    """

    def __init__(self, y, z, *, ti, exponent, delta, length_scale, span, seed, n_modes=48, dx=None):
        rng = np.random.default_rng(seed)
        y, z = np.asarray(y, float), np.asarray(z, float)
        self.mean = np.clip(y / delta, 0.0, 1.0) ** exponent                                 # (ny,)
        k_e = 1.0 / length_scale
        k_max = np.pi / (2.0 * (dx if dx is not None else (y[1] - y[0])))
        k_mag = np.geomspace(0.2 * k_e, k_max, n_modes)
        direction = rng.normal(size=(n_modes, 3))
        direction /= np.linalg.norm(direction, axis=1, keepdims=True)
        k_vec = direction * k_mag[:, None]
        k_vec[:, 2] = np.round(k_vec[:, 2] * span / (2 * np.pi)) * 2 * np.pi / span  # periodic span
        sigma = np.cross(k_vec, rng.normal(size=(n_modes, 3)))
        sigma /= np.linalg.norm(sigma, axis=1, keepdims=True)
        spectrum = (k_mag / k_e) ** 4 / (1.0 + (k_mag / k_e) ** 2) ** (17.0 / 6.0)
        dk = np.gradient(k_mag)
        amplitude = np.sqrt(spectrum * dk)
        phase = rng.uniform(0, 2 * np.pi, n_modes)
        # Spatial factor A_k(y, z) = exp(i (k_y y + k_z z + φ)), complex64 (n_modes, ny, nz).
        arg = k_vec[:, 1, None, None] * y[None, :, None] + k_vec[:, 2, None, None] * z[None, None, :] + phase[:, None, None]
        spatial = np.exp(1j * arg).astype(np.complex64)
        self.spatial_re = np.ascontiguousarray(spatial.real.reshape(n_modes, -1))   # (n_modes, ny·nz)
        self.spatial_im = np.ascontiguousarray(spatial.imag.reshape(n_modes, -1))
        self.shape = (y.size, z.size)
        self.omega = k_vec[:, 0].astype(np.float64)                   # rad per (h/U∞), convected at U∞
        # Scale so that the streamwise rms over modes equals ti: <u'^2> = Σ (a σ_x)^2 / 2.
        a = amplitude[:, None] * sigma
        a *= ti / np.sqrt(0.5 * np.sum(a[:, 0] ** 2))
        self.mode_amplitude = a.astype(np.float32)                     # (n_modes, 3)
        # Fluctuations fade to zero at the ground, like the mean profile.
        self.envelope = np.minimum(1.0, y / (0.1 * delta)).astype(np.float32)
        self._mean32 = self.mean.astype(np.float32)

    def velocity(self, t: float, out: np.ndarray | None = None) -> np.ndarray:
        """Inlet velocity at time ``t`` (h/U∞): float32 (ny, nz, 3) in U∞."""
        ny, nz = self.shape
        if out is None:
            out = np.empty((ny, nz, 3), np.float32)
        rotor = np.exp(-1j * self.omega * t).astype(np.complex64)
        _modes_sum(self.spatial_re, self.spatial_im, rotor.real.copy(), rotor.imag.copy(), self.mode_amplitude,
                   self._mean32, self.envelope, out.reshape(ny, nz, 3))
        return out


@nb.njit(cache=True, error_model="numpy")
def _modes_sum(spatial_re, spatial_im, rotor_re, rotor_im, amplitude, mean, envelope, out):
    """out (ny, nz, 3) = mean + envelope · Σ_m amplitude_m Re(spatial_m · rotor_m); modes outer, nodes
    inner (contiguous, vectorised), each node summed over m in order."""
    n_modes, n_nodes = spatial_re.shape
    ny, nz = out.shape[0], out.shape[1]
    acc = np.zeros((3, n_nodes), np.float32)
    for m in range(n_modes):
        rr, ri = rotor_re[m], rotor_im[m]
        ax, ay, az = amplitude[m, 0], amplitude[m, 1], amplitude[m, 2]
        for p in range(n_nodes):
            c = spatial_re[m, p] * rr - spatial_im[m, p] * ri
            acc[0, p] += ax * c
            acc[1, p] += ay * c
            acc[2, p] += az * c
    for j in range(ny):
        e = envelope[j]
        for k in range(nz):
            p = j * nz + k
            out[j, k, 0] = mean[j] + e * acc[0, p]
            out[j, k, 1] = e * acc[1, p]
            out[j, k, 2] = e * acc[2, p]
