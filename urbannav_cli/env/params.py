"""The env's constants, read once from the config's ``domain``, ``env`` and ``reward`` sections."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..common.config import check_airspace, load_config, validate_sections
from ..common.errors import fail
from . import airspace_kernels as AK
from . import kernels as K

NEIGHBOUR_FEATURES = AK.NEIGHBOUR_FEATURES  # per neighbour in the observation: present, relative position and velocity


@dataclass(frozen=True)
class AirspaceSpec:
    """``env.airspace``: N UAVs in one flow (docs/multi.md); one UAV (``n_uavs`` 1) is the env as it was."""

    n_uavs: int
    separation: float  # h: conflict radius, and the radius of the spheres the rays see
    on_conflict: str  # "end" | "penalty"
    conflict_penalty: float  # r_conflict
    neighbours: int  # k nearest UAVs in the observation

    @property
    def shared(self) -> bool:
        """True when UAVs share an airspace (n_uavs > 1)."""
        return self.n_uavs > 1


@dataclass(frozen=True)
class EnvSpec:
    """Everything the kernels and the episode sampler need, as arrays (units: h, U_inf, h/U_inf, rad)."""

    params: np.ndarray  # float64 (N_PARAMS,), slots P_* of kernels.py
    buildings: np.ndarray  # float64 (nb, 6): [x0, x1, y0, y1, z0, z1]
    lower: np.ndarray  # (3,) domain corner
    upper: np.ndarray  # (3,)
    elevations: np.ndarray  # (n_elev,) ray elevation offsets from the pitch, [-π/2, π/2]
    azimuths: np.ndarray  # (n_azim,) ray azimuth offsets from the yaw, full circle, 0 = forward
    start_box: np.ndarray  # (3, 2)
    target_box: np.ndarray  # (3, 2)
    start_pitch_max: float
    max_steps: int
    flow_history: int  # L
    patch_channels: int  # C
    patch_size: int  # P
    airspace: AirspaceSpec

    @property
    def n_rays(self) -> int:
        return self.elevations.size * self.azimuths.size

    @property
    def obs_dim(self) -> int:
        """8 proprioceptive values, the rays, then :data:`NEIGHBOUR_FEATURES` per observed neighbour."""
        return K.N_PROPRIO + self.n_rays + NEIGHBOUR_FEATURES * self.airspace.neighbours

    @property
    def speed_max(self) -> float:
        return float(self.params[K.P_SPEED_MAX])

    @property
    def pitch_max(self) -> float:
        return float(self.params[K.P_PITCH_MAX])

    @property
    def turn_max(self) -> float:
        return float(self.params[K.P_TURN_MAX])


def _finite(section: dict, key: str, where: str) -> float:
    """``section[key]`` as a float, refused unless finite: the schema has checked its type and range (the
    integer keys are read as they are), but a JSON Schema number lets ``.inf`` and ``.nan`` through."""
    value = float(section[key])
    if not math.isfinite(value):
        fail(f"{where}.{key}: expected a finite number, got {section[key]!r}")
    return value


def _box(value, where: str, lower, upper) -> np.ndarray:
    box = np.asarray(value, dtype=np.float64)
    if box.shape != (3, 2) or not np.all(box[:, 0] < box[:, 1]):
        fail(f"{where}: expected [[x0, x1], [y0, y1], [z0, z1]] with x0 < x1, got {value!r}")
    if np.any(box[:, 0] < lower) or np.any(box[:, 1] > upper):
        fail(f"{where}: {value!r} leaves the domain {np.stack([lower, upper], 1).tolist()}")
    return box


def env_spec(cfg: dict | None = None) -> EnvSpec:
    """Build the :class:`EnvSpec` of ``cfg`` (``None``: the packaged defaults); bad values → UrbannavError.

    The ``env`` and ``reward`` sections are checked against the config schema (types and ranges, the
    one place they are stated: ``cfg`` may be a dict that did not come through ``load_config``); here
    only what the schema cannot say: finite numbers, boxes ordered and inside the domain."""
    if cfg is None:
        cfg = load_config()
    validate_sections(cfg, ("env", "reward"))
    env = cfg["env"]
    reward = cfg["reward"]
    dom = cfg["domain"]
    lower = np.array([dom["x"][0], dom["y"][0], dom["z"][0]], np.float64)
    upper = np.array([dom["x"][1], dom["y"][1], dom["z"][1]], np.float64)
    buildings = np.array([[b[0][0], b[0][1], b[1][0], b[1][1], b[2][0], b[2][1]] for b in dom["buildings"]],
                         np.float64).reshape(-1, 6)
    p = np.zeros(K.N_PARAMS, np.float64)
    p[K.P_DT] = _finite(env, "dt", "env")
    p[K.P_SUBSTEPS] = int(env["substeps"])
    p[K.P_TARGET_RADIUS] = _finite(env, "target_radius", "env")
    p[K.P_SPEED_MAX] = _finite(env, "speed_max", "env")
    p[K.P_TURN_MAX] = _finite(env, "turn_max", "env")
    p[K.P_XLO:K.P_ZLO + 1] = lower
    p[K.P_XHI:K.P_ZHI + 1] = upper
    p[K.P_RAY_MAX] = _finite(env, "ray_max_distance", "env")
    p[K.P_MAX_STEPS] = int(env["max_steps"])
    p[K.P_PATCH_SPACING] = _finite(env, "flow_patch_spacing", "env")
    p[K.P_FLOW_CLIP] = _finite(env, "flow_obs_clip", "env")
    p[K.P_PITCH_MAX] = _finite(env, "pitch_max", "env")
    for key, slot in K.REWARD_KEYS.items():  # every reward term's keys (kernels.REWARD_TERMS)
        p[slot] = _finite(reward, key, "reward")
    n_elev = int(env["rays_elevation"])
    n_azim = int(env["rays_azimuth"])
    elevations = np.linspace(-0.5 * np.pi, 0.5 * np.pi, n_elev) if n_elev > 1 else np.zeros(1)
    azimuths = (np.arange(n_azim) - (n_azim - 1) / 2.0) * (2.0 * np.pi / n_azim)
    channels = int(env["flow_patch_channels"])
    check_airspace(env, "config")
    air = env["airspace"]
    airspace = AirspaceSpec(n_uavs=int(air["n_uavs"]), separation=_finite(air, "separation", "env.airspace"),
                            on_conflict=str(air["on_conflict"]),
                            conflict_penalty=_finite(air, "conflict_penalty", "env.airspace"),
                            neighbours=int(air["neighbours"]))
    return EnvSpec(
        params=p, buildings=buildings, lower=lower, upper=upper, elevations=elevations, azimuths=azimuths,
        start_box=_box(env["start_box"], "env.start_box", lower, upper),
        target_box=_box(env["target_box"], "env.target_box", lower, upper),
        start_pitch_max=float(env["start_pitch_max"]), max_steps=int(p[K.P_MAX_STEPS]),
        flow_history=int(env["flow_history"]), patch_channels=channels,
        patch_size=int(env["flow_patch_size"]), airspace=airspace,
    )
