"""Sensor noise on the env observation (the zero-shot "noise" condition of ``urbannav evaluate``).

:class:`SensorNoise` perturbs what the UAV *senses*, never its true state or the reward:

- ``rays``: each ray reading (distance / ``env.ray_max_distance``, in [0, 1]) gets uniform noise in
  ±``rays`` (0.05: ±5 % of the sensor range), clipped back to [0, 1];
- ``position`` (h): one Gaussian offset of s.d. ``position`` per axis is added to the position the
  observation is computed from: the relative yaw/pitch to the target, the target distance and the
  normalised position (slots 2–7 of the flat observation) are all computed from the noisy position;
  heading and pitch (slots 0–1) stay exact;
- ``velocity`` (U_inf): every sensed flow velocity (``flow_obs`` (L, 3) and ``flow_patch`` of the
  dict observation) gets independent Gaussian noise of s.d. ``velocity``, clipped to
  ±``env.flow_obs_clip``. Every observation draws afresh, also for the history entries (a noisy
  re-reading, not a stored noisy sample). The flat observation carries no velocity.

Draws come from its own ``numpy.random.default_rng(seed)`` (not the episode RNG), in a fixed order
per observation (rays, position, velocity; one array of N rows each), so a run is deterministic.
With every s.d. 0, :func:`sensor_noise` returns None and the env is bit for bit the noise-free one.
"""

from __future__ import annotations

import math

import numpy as np

from ..common.errors import fail
from . import kernels as K


class SensorNoise:
    """Noise model (see the module docstring); ``apply(core, obs)`` returns the noisy copy of ``obs``."""

    def __init__(self, rays: float = 0.0, position: float = 0.0, velocity: float = 0.0, seed: int = 0):
        self.rays, self.position, self.velocity = float(rays), float(position), float(velocity)
        self.seed = int(seed)
        self.rng = np.random.default_rng(self.seed)

    def reseed(self) -> None:
        """Restart the noise sequence (every seeded env reset)."""
        self.rng = np.random.default_rng(self.seed)

    def apply(self, core, obs):
        """Noisy version of ``obs`` (the env's observation of all N rows: (N, D) array or dict)."""
        main = obs["main_obs"] if isinstance(obs, dict) else obs
        n, n_prop = main.shape[0], K.N_PROPRIO
        rays = core.rays
        if self.rays > 0.0:
            rays = np.clip(rays + self.rng.uniform(-self.rays, self.rays, rays.shape), 0.0, 1.0)
        if self.position > 0.0:
            offset = self.rng.normal(0.0, self.position, (n, 3))
            K.main_obs_displaced(main, core.state, core.target, offset, core.spec.params, rays)
        elif self.rays > 0.0:
            main[:, n_prop:] = rays
        if isinstance(obs, dict) and self.velocity > 0.0:
            clip = float(core.spec.params[K.P_FLOW_CLIP])
            for key in ("flow_obs", "flow_patch"):
                noisy = obs[key] + self.rng.normal(0.0, self.velocity, obs[key].shape)
                obs[key] = np.clip(noisy, -clip, clip).astype(np.float32)
        return obs


def sensor_noise(section: dict | None, where: str = "evaluate.sensor_noise") -> SensorNoise | None:
    """The :class:`SensorNoise` of a config section {rays, position, velocity, seed}; None when every
    s.d. is 0 (no noise: the env is unchanged). A negative or non-finite s.d. is a one-line error."""
    if not section:
        return None
    values = {}
    for key in ("rays", "position", "velocity"):
        v = section.get(key)
        if not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v) or v < 0:
            fail(f"{where}.{key}: expected a number >= 0, got {v!r}")
        values[key] = float(v)
    if not any(values.values()):
        return None
    seed = section.get("seed")
    if not isinstance(seed, int) or isinstance(seed, bool):
        fail(f"{where}.seed: expected an integer, got {seed!r}")
    return SensorNoise(**values, seed=seed)
