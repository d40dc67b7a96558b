"""Running statistics for observation normalisation and reward scaling (numpy, float64)."""

from __future__ import annotations

import numpy as np


class RunningMeanStd:
    """Mean and variance over all samples seen so far (parallel-merge update, Chan et al.)."""

    def __init__(self, shape: tuple[int, ...] = ()):
        self.mean = np.zeros(shape, np.float64)
        self.var = np.ones(shape, np.float64)
        self.count = 1e-4

    def update(self, batch: np.ndarray) -> None:
        """Merge a batch ``(n, *shape)``."""
        batch = np.asarray(batch, np.float64)
        b_mean, b_var, b_count = batch.mean(0), batch.var(0), batch.shape[0]
        delta = b_mean - self.mean
        total = self.count + b_count
        self.mean = self.mean + delta * b_count / total
        self.var = (self.var * self.count + b_var * b_count + delta**2 * self.count * b_count / total) / total
        self.count = total

    def normalize(self, x: np.ndarray, clip: float = 10.0) -> np.ndarray:
        """``clip((x - mean) / sqrt(var + 1e-8), ±clip)`` as float32."""
        return np.clip((x - self.mean) / np.sqrt(self.var + 1e-8), -clip, clip).astype(np.float32)

    def state_dict(self) -> dict:
        return {"mean": self.mean.copy(), "var": self.var.copy(), "count": self.count}

    def load_state_dict(self, state: dict) -> None:
        self.mean, self.var, self.count = np.asarray(state["mean"]), np.asarray(state["var"]), float(state["count"])


class ObservationNormalizer:
    """Normalises the ``main_obs`` entry of an observation dict; other entries (flow, U∞) pass through."""

    def __init__(self, dim: int, enabled: bool):
        self.enabled = enabled
        self.rms = RunningMeanStd((dim,))

    def __call__(self, obs: dict[str, np.ndarray], update: bool = False,
                 rows: np.ndarray | None = None) -> dict[str, np.ndarray]:
        """``obs`` with ``main_obs`` normalised (float32); ``update`` first merges its rows (those
        where the bool mask ``rows`` (N,) holds, every row when None) into the running statistics."""
        out = {k: np.asarray(v, np.float32) for k, v in obs.items()}
        if self.enabled:
            if update and rows is None:
                self.rms.update(out["main_obs"])
            elif update and rows.any():
                self.rms.update(out["main_obs"][rows])
            out["main_obs"] = self.rms.normalize(out["main_obs"])
        return out

    def state_dict(self) -> dict:
        return {"enabled": self.enabled, **self.rms.state_dict()}

    def load_state_dict(self, state: dict) -> None:
        self.enabled = bool(state["enabled"])
        self.rms.load_state_dict(state)


class RewardScaler:
    """Divides rewards by the running std of the discounted return (as gymnasium's NormalizeReward)."""

    def __init__(self, num_envs: int, gamma: float, enabled: bool):
        self.enabled, self.gamma = enabled, gamma
        self.rms = RunningMeanStd(())
        self.discounted = np.zeros(num_envs, np.float64)

    def __call__(self, reward: np.ndarray, done: np.ndarray, rows: np.ndarray | None = None) -> np.ndarray:
        """``reward`` (N,) scaled (float32). ``rows``: bool mask (N,) of the envs that made a transition
        (None: every env); the others' discounted returns are neither advanced nor counted."""
        if not self.enabled:
            return reward.astype(np.float32)
        if rows is None:
            self.discounted = self.discounted * self.gamma + reward
            self.rms.update(self.discounted)
        else:
            self.discounted = np.where(rows, self.discounted * self.gamma + reward, self.discounted)
            if rows.any():
                self.rms.update(self.discounted[rows])
        self.discounted[done] = 0.0
        return (reward / np.sqrt(self.rms.var + 1e-8)).astype(np.float32)

    def state_dict(self) -> dict:
        return {"rms": self.rms.state_dict(), "discounted": self.discounted.copy()}

    def load_state_dict(self, state: dict) -> None:
        self.rms.load_state_dict(state["rms"])
        self.discounted = np.asarray(state["discounted"]).copy()


def as_obs_dict(obs) -> dict[str, np.ndarray]:
    """A vector-env observation (flat array or dict) as a dict with at least ``main_obs``."""
    return dict(obs) if isinstance(obs, dict) else {"main_obs": obs}
