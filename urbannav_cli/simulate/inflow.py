"""Turbulent inflows: ``fourier`` (below) and ``sem`` (:class:`SyntheticEddyInflow`); :func:`make_inflow`
picks one from ``simulate.inflow_model``.

``fourier``: a power-law boundary layer plus divergence-free random Fourier modes.

The fluctuation is a sum of ``n_modes`` frozen Fourier modes convected at U∞ through the inlet plane
(Taylor's hypothesis), u'(y, z, t) = Σ_k a_k σ_k cos(k_y y + k_z z - k_x U∞ t + φ_k), with σ_k ⊥ k
(divergence-free), a von Kármán-shaped energy spectrum, spanwise wavenumbers that fit the periodic
span, and amplitudes scaled so the rms streamwise fluctuation is ``ti`` U∞. The spatial factors are
precomputed, so a step costs one complex multiply-add per mode and inlet node.
"""

from __future__ import annotations

import numba as nb
import numpy as np

from ..common.errors import fail
from ..common.jit import CHECKED, EXACT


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


@nb.njit(**EXACT)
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


# --------------------------------------------------------------------------------------------------
# Synthetic-eddy method (Jarrin et al. 2006) with a rough-wall boundary layer (docs/simulate.md).
# --------------------------------------------------------------------------------------------------

KAPPA = 0.41                     # von Kármán constant of the log law
SEM_SHAPE_TO_INTEGRAL = 0.75     # integral length of the tent-function eddy / its half-size σ


class SyntheticEddyInflow:
    """Inlet velocity (ny, nz, 3), in units of U∞, from the synthetic-eddy method of Jarrin et al.
    (2006) with Lund et al. (1998) scaling to a target Reynolds-stress profile.

    Mean profile: a rough-wall log law U(y)/U∞ = ln(y/z0)/ln(δ/z0) below ``delta`` (h), 1 above
    (clipped at 0 below z0). Reynolds stresses R_ij(y) = σ_u(y)² c_ij, with the shape
    c = [[1, ρ_uv s_v, 0], [ρ_uv s_v, s_v², 0], [0, 0, s_w²]] from ``stress_ratios`` = (σ_u, σ_v, σ_w)/u*
    (surface-layer values; ρ_uv = -1/(r_u r_v), i.e. -<u'v'> = u*²), a level set by ``ti`` = σ_u/U at
    y = ``ti_height`` and a linear decay of the stresses to 0 at y = δ (σ ∝ √(1 - y/δ)).

    Eddies: ``n_eddies`` = ⌈V/σ³⌉ (V the eddy box, x ∈ [-σ, σ] about the inlet plane, y ∈ [-σ, y_top + σ],
    the periodic span) of half-size σ = ``length_scale`` / 0.75 (so the integral length of the tent
    shape function is ``length_scale``), capped at a quarter of the span. They are convected through
    the inlet plane at the bulk speed U_c of the mean profile (Taylor's hypothesis). The field is a
    pure function of time: eddy i passes the box once per ``2σ/U_c``; on its pass c its (y, z, signs)
    are a counter-based hash of (seed, i, c). So ``velocity(t)`` needs no state (restarts are exact)
    and each seed gives an independent realisation.
    """

    def __init__(self, y, z, *, ti, ti_height, z0, delta, length_scale, span, stress_ratios, seed, y_top=None):
        y, z = np.asarray(y, float), np.asarray(z, float)
        self.shape = (y.size, z.size)
        ratio_u, ratio_v, ratio_w = (float(r) for r in stress_ratios)
        self.delta, self.z0 = float(delta), float(z0)
        self.mean = log_law_profile(y, z0=z0, delta=delta)                              # (ny,)
        # Stress level: σ_u(y) = A √(1 - y/δ)⁺ with σ_u(ti_height) = ti · U(ti_height).
        decay = np.sqrt(np.clip(1.0 - y / delta, 0.0, 1.0))
        ref = float(log_law_profile(np.array([ti_height]), z0=z0, delta=delta)[0])
        ref_decay = np.sqrt(max(1.0 - ti_height / delta, 1e-12))
        sigma_u = ti * ref / ref_decay * decay                                          # (ny,)
        s_v, s_w, rho_uv = ratio_v / ratio_u, ratio_w / ratio_u, -1.0 / (ratio_u * ratio_v)
        # Cholesky factor of R = σ_u² c (lower triangular; a_21 = ρ s_v σ_u, a_22 = s_v √(1-ρ²) σ_u).
        self.cholesky = np.zeros((y.size, 4), np.float32)                                # a11, a21, a22, a33
        self.cholesky[:, 0] = sigma_u
        self.cholesky[:, 1] = rho_uv * s_v * sigma_u
        self.cholesky[:, 2] = s_v * np.sqrt(1.0 - rho_uv ** 2) * sigma_u
        self.cholesky[:, 3] = s_w * sigma_u
        self.target_stress = np.stack([sigma_u ** 2, (s_v * sigma_u) ** 2, (s_w * sigma_u) ** 2,
                                       rho_uv * s_v * sigma_u ** 2], axis=1)            # (ny, 4): uu, vv, ww, uv
        top = float(y_top) if y_top is not None else float(y[-1] + 0.5 * (y[1] - y[0]))
        self.sigma = min(length_scale / SEM_SHAPE_TO_INTEGRAL, 0.25 * span)
        s = self.sigma
        self.box = np.array([2.0 * s, top + 2.0 * s, span])          # x, y, z extent of the eddy box (h)
        self.y_lo = -s
        self.z_lo = float(z[0] - 0.5 * (z[1] - z[0])) if z.size > 1 else -0.5 * span
        volume = float(np.prod(self.box))
        self.n_eddies = int(np.ceil(volume / s ** 3))
        # Bulk convection speed: mean of U over the inlet height.
        self.u_convect = float(self.mean.mean())
        self.y, self.z = y.astype(np.float64), z.astype(np.float64)
        self.span = float(span)
        self.seed = np.uint64(seed)
        # Eddy i's phase along its pass, fixed per eddy (from the seed): offset in [0, 1) of a pass.
        self.phase = _hash_uniform(self.seed, np.arange(self.n_eddies, dtype=np.uint64),
                                   np.full(self.n_eddies, 2**32 - 1, np.uint64), np.uint64(0))
        # Normalisation of Jarrin's shape function: f_σ(x) = √(V/σ³) Π √(3/2)(1 - |x_k|/σ), sum / √N.
        self.norm = np.float32(np.sqrt(volume / s ** 3) * (1.5 ** 1.5) / np.sqrt(self.n_eddies))
        self._mean32 = self.mean.astype(np.float32)

    def velocity(self, t: float, out: np.ndarray | None = None) -> np.ndarray:
        """Inlet velocity at time ``t`` (h/U∞): float32 (ny, nz, 3) in U∞."""
        ny, nz = self.shape
        if out is None:
            out = np.empty((ny, nz, 3), np.float32)
        _sem_sum(float(t), self.seed, self.phase, self.n_eddies, self.sigma, self.box[1], self.y_lo,
                 self.z_lo, self.span, self.u_convect, self.y, self.z, self.norm, self.cholesky,
                 self._mean32, out)
        return out


def log_law_profile(y: np.ndarray, *, z0: float, delta: float) -> np.ndarray:
    """Rough-wall log law U/U∞ = ln(y/z0)/ln(δ/z0) for z0 < y < δ, 0 below z0, 1 above δ; (ny,)."""
    y = np.asarray(y, float)
    return np.clip(np.log(np.maximum(y, z0) / z0) / np.log(delta / z0), 0.0, 1.0)


@nb.njit(**CHECKED)
def _splitmix64(x):
    """One splitmix64 round of uint64 ``x`` (Steele et al. 2014): a fixed bijective hash."""
    x = (x + np.uint64(0x9E3779B97F4A7C15))
    x = (x ^ (x >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    x = (x ^ (x >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return x ^ (x >> np.uint64(31))


@nb.njit(**CHECKED)
def _hash_one(seed, eddy, cycle, draw):
    """Uniform float64 in [0, 1) from the counter (seed, eddy, cycle, draw)."""
    h = _splitmix64(seed)
    h = _splitmix64(h ^ eddy)
    h = _splitmix64(h ^ cycle)
    h = _splitmix64(h ^ draw)
    return (h >> np.uint64(11)) * (1.0 / 9007199254740992.0)


@nb.njit(**CHECKED)
def _hash_uniform(seed, eddies, cycles, draw):
    out = np.empty(eddies.size)
    for i in range(eddies.size):
        out[i] = _hash_one(seed, eddies[i], cycles[i], draw)
    return out


@nb.njit(**EXACT)
def _sem_sum(t, seed, phase, n_eddies, sigma, box_y, y_lo, z_lo, span, u_convect, y, z, norm, chol, mean, out):
    """out (ny, nz, 3) = U(y) e_x + a(y) · (1/√N) Σ_i ε_i f_σ(x - x_i): eddies in index order, serial,
    float32 accumulation per node (the same bits for any thread count or cache state)."""
    ny, nz = out.shape[0], out.shape[1]
    acc = np.zeros((ny, nz, 3), np.float32)
    dy = y[1] - y[0] if ny > 1 else 1.0
    dz = z[1] - z[0] if nz > 1 else 1.0
    passage = 2.0 * sigma / u_convect                           # time for one pass of the box
    for i in range(n_eddies):
        s = t / passage + phase[i]                               # passes completed + fraction
        cycle = np.uint64(np.int64(np.floor(s)) + 1)             # +1: pass 0 is the phase draw's slot
        frac = s - np.floor(s)
        xe = sigma * (1.0 - 2.0 * frac)                          # eddy x relative to the inlet: σ → -σ
        fx = np.float32(1.0 - abs(xe) / sigma)
        ye = y_lo + box_y * _hash_one(seed, np.uint64(i), cycle, np.uint64(1))
        ze = z_lo + span * _hash_one(seed, np.uint64(i), cycle, np.uint64(2))
        ex = np.float32(1.0) if _hash_one(seed, np.uint64(i), cycle, np.uint64(3)) < 0.5 else np.float32(-1.0)
        ey = np.float32(1.0) if _hash_one(seed, np.uint64(i), cycle, np.uint64(4)) < 0.5 else np.float32(-1.0)
        ez = np.float32(1.0) if _hash_one(seed, np.uint64(i), cycle, np.uint64(5)) < 0.5 else np.float32(-1.0)
        j0 = max(0, int(np.ceil((ye - sigma - y[0]) / dy)))
        j1 = min(ny - 1, int(np.floor((ye + sigma - y[0]) / dy)))
        nk = int(np.floor(2.0 * sigma / dz)) + 1
        k_start = int(np.ceil((ze - sigma - z[0]) / dz))
        for j in range(j0, j1 + 1):
            fy = 1.0 - abs(y[j] - ye) / sigma
            if fy <= 0.0:
                continue
            for kk in range(nk):
                k_abs = k_start + kk
                zk = z[0] + k_abs * dz
                fz = 1.0 - abs(zk - ze) / sigma
                if fz <= 0.0:
                    continue
                k = k_abs % nz
                w = fx * np.float32(fy * fz)
                acc[j, k, 0] += ex * w
                acc[j, k, 1] += ey * w
                acc[j, k, 2] += ez * w
    for j in range(ny):
        a11, a21, a22, a33 = chol[j, 0], chol[j, 1], chol[j, 2], chol[j, 3]
        for k in range(nz):
            u1, u2, u3 = norm * acc[j, k, 0], norm * acc[j, k, 1], norm * acc[j, k, 2]
            out[j, k, 0] = mean[j] + a11 * u1
            out[j, k, 1] = a21 * u1 + a22 * u2
            out[j, k, 2] = a33 * u3


INFLOW_MODELS = ("fourier", "sem")


def make_inflow(cfg: dict, spec):
    """The inflow of ``cfg['simulate']`` (``inflow_model``: fourier | sem) on the inlet nodes of the
    lattice ``spec`` (a :class:`~urbannav_cli.simulate.solver.LatticeSpec`)."""
    sim = cfg["simulate"]
    model = sim["inflow_model"]
    y = spec.node_coords(1) - spec.lower[1]
    z = spec.node_coords(2)
    span = float(cfg["domain"]["z"][1] - cfg["domain"]["z"][0])
    if model == "fourier":
        return TurbulentInflow(y, z, ti=float(sim["inflow_ti"]), exponent=float(sim["boundary_layer_exponent"]),
                               delta=float(sim["boundary_layer_delta"]), length_scale=float(sim["inflow_length_scale"]),
                               span=span, seed=int(sim["seed"]), dx=spec.dx)
    if model == "sem":
        _check_sem(sim)
        return SyntheticEddyInflow(y, z, ti=float(sim["inflow_ti"]), ti_height=float(sim["inflow_ti_height"]),
                                   z0=float(sim["inflow_z0"]), delta=float(sim["boundary_layer_delta"]),
                                   length_scale=float(sim["inflow_length_scale"]), span=span,
                                   stress_ratios=sim["inflow_stress_ratios"], seed=int(sim["seed"]),
                                   y_top=float(cfg["domain"]["y"][1] - cfg["domain"]["y"][0]))
    fail(f"config simulate.inflow_model: {model!r} is not one of {', '.join(INFLOW_MODELS)}")


def _check_sem(sim: dict) -> None:
    """One-line errors for sem settings the boundary layer cannot have."""
    z0, delta, height = float(sim["inflow_z0"]), float(sim["boundary_layer_delta"]), float(sim["inflow_ti_height"])
    if not z0 < delta:
        fail(f"config simulate.inflow_z0 = {z0:g} h: must be below boundary_layer_delta = {delta:g} h")
    if not z0 < height < delta:
        fail(f"config simulate.inflow_ti_height = {height:g} h: must lie between inflow_z0 = {z0:g} h and "
             f"boundary_layer_delta = {delta:g} h")
    ratios = sim["inflow_stress_ratios"]
    if len(ratios) != 3 or float(ratios[0]) * float(ratios[1]) <= 1.0:
        fail(f"config simulate.inflow_stress_ratios = {ratios}: need 3 values with sigma_u/u* * sigma_v/u* > 1 "
             f"(else -<u'v'> = u*^2 is not a valid Reynolds stress)")
