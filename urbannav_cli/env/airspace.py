"""The shared airspace of a :class:`~urbannav_cli.env.core.BatchCore` (``env.airspace.n_uavs`` > 1;
docs/multi.md): the episode draws that keep the starts apart, the step's conflicts, the other UAVs in
the rays and the neighbour observation (:mod:`urbannav_cli.env.airspace_kernels`), and which rows an
autoreset restarts.

Rows are grouped in airspaces of N = ``n_uavs`` consecutive rows (row i is UAV ``i % N`` of airspace
``i // N``). An airspace's UAVs start together on one snapshot and fly at the same times. A UAV
whose episode ends leaves the airspace (it is no longer flown, seen by the rays or in conflict) and
waits, idle, until every UAV of its airspace has ended; then the whole airspace starts anew. With
N = 1 none of this module runs: a core without a shared airspace is the env as it was.
"""

from __future__ import annotations

import numpy as np

from ..common.errors import fail
from . import airspace_kernels as AK
from .params import NEIGHBOUR_FEATURES, EnvSpec

# Each UAV after the first of an airspace draws its episode again (start, target, snapshot, heading,
# as a UAV alone does, then the airspace's snapshot) until its start is at least the separation from
# the starts already drawn, at most this often; the config check (common.config.check_airspace)
# refuses an airspace whose starts could not fit the start box.
START_DRAWS = 1000
# The airspace's arrays of a core, part of its episode state (get_state/set_state):
# conflict (N,) bool (in conflict in the last step), r_conflict (N,) (its reward term), conflicts (N,)
# int64 (steps in conflict in the running episode).
STATE_FIELDS = ("conflict", "r_conflict", "conflicts")
INFO_KEYS = ("r_conflict", "conflict")  # per-step info keys a shared airspace adds


def neighbour_low(spec: EnvSpec) -> np.ndarray:
    """Lower bounds of the neighbour observation (k · 7,): 0 for the present flag, -1 otherwise."""
    low = -np.ones((spec.airspace.neighbours, NEIGHBOUR_FEATURES), np.float32)
    low[:, 0] = 0.0
    return low.reshape(-1)


def attach(core) -> None:
    """Give ``core`` (N rows, a multiple of n_uavs) its airspace arrays (:data:`STATE_FIELDS`)."""
    n_uavs = core.spec.airspace.n_uavs
    if core.n % n_uavs:
        fail(f"num_envs: {core.n} is not a multiple of env.airspace.n_uavs = {n_uavs} (whole airspaces)")
    core.conflict = np.zeros(core.n, np.bool_)
    core.r_conflict = np.zeros(core.n)
    core.conflicts = np.zeros(core.n, np.int64)


def airspace_rows(n_uavs: int, rows: np.ndarray) -> np.ndarray:
    """Every row of the airspaces that hold any of ``rows`` (sorted, int64)."""
    first = np.unique(np.asarray(rows, np.int64) // n_uavs) * n_uavs
    return (first[:, None] + np.arange(n_uavs)).reshape(-1)


def check_whole(n_uavs: int, mask: np.ndarray, where: str) -> None:
    """Refuse a row mask that splits an airspace."""
    groups = mask.reshape(-1, n_uavs)
    split = np.flatnonzero(groups.any(axis=1) & ~groups.all(axis=1))
    if split.size:
        fail(f"{where}: resets part of airspace {int(split[0])} (rows {int(split[0]) * n_uavs} to "
             f"{int(split[0]) * n_uavs + n_uavs - 1}); an airspace of env.airspace.n_uavs UAVs resets whole")


def finished(core, ended: np.ndarray) -> np.ndarray:
    """The rows to restart after the rows ``ended`` ended (and were deactivated): every row of each
    airspace of an ended row whose UAVs have now all ended."""
    if core.airspace is None:
        return ended
    n_uavs = core.spec.airspace.n_uavs
    rows = airspace_rows(n_uavs, ended)
    idle = ~core.active[rows].reshape(-1, n_uavs).any(axis=1)
    return rows.reshape(-1, n_uavs)[idle].reshape(-1)


def draw_episodes(core, rngs, rows: np.ndarray, options: dict | None) -> list[dict]:
    """The episodes of ``rows`` (whole airspaces), each row from its own generator ``rngs[row]``: the
    first UAV of an airspace as a UAV alone, the others redrawn until their starts keep the separation
    (:data:`START_DRAWS`) and on the first one's snapshot (``options`` may fix any of them, per row)."""
    n_uavs, sep = core.spec.airspace.n_uavs, core.spec.airspace.separation
    check_whole(n_uavs, np.isin(np.arange(core.n), rows), "reset")
    fixed_start = options is not None and options.get("start") is not None
    episodes: list[dict] = []
    for row in rows:
        first = row - row % n_uavs
        placed = episodes[len(episodes) - row % n_uavs:] if row % n_uavs else []
        for _ in range(START_DRAWS):
            episode = core.draw_episode(rngs[row], options, row)
            if all(np.linalg.norm(episode["start"] - other["start"]) >= sep for other in placed):
                break
            if fixed_start:
                fail(f"reset options start: rows {first} to {row} of one airspace start closer than "
                     f"env.airspace.separation = {sep:g}")
        else:
            fail(f"env.airspace.n_uavs: no start for UAV {row % n_uavs} of airspace {row // n_uavs} at least "
                 f"env.airspace.separation = {sep:g} from the others in {START_DRAWS} draws")
        if placed:
            if options and options.get("snapshot") is not None and episode["snapshot"] != placed[0]["snapshot"]:
                fail(f"reset options snapshot: rows {first} and {row} of one airspace start on different snapshots")
            episode["snapshot"] = placed[0]["snapshot"]
        episodes.append(episode)
    return episodes


def before_step(core):
    """What :func:`after_step` needs from before the step: positions (N, 3) and episode returns (N,)."""
    if core.airspace is None:
        return None
    return core.state[:, :3].copy(), core.ep_totals[:, 0].copy()


def _kernel_args(core) -> tuple:
    s = core.spec
    return s.buildings, s.params, s.elevations, s.azimuths, s.airspace.separation, s.airspace.neighbours


def after_step(core, saved) -> None:
    """Conflicts, the rays with the other UAVs and the neighbours of the rows just flown (in place)."""
    if saved is None:
        return
    pos0, ret0 = saved
    air = core.spec.airspace
    kernel = AK.after_step if core.parallel else AK.after_step_serial
    buildings, p, elevations, azimuths, separation, k = _kernel_args(core)
    kernel(air.n_uavs, core.active, pos0, core.state, core.ground_velocity, buildings, p, elevations, azimuths,
           separation, k, air.on_conflict == "end", air.conflict_penalty, core.rays, core.obs, core.terms,
           core.reward, core.outcome, ret0, core.ep_totals, core.conflict, core.r_conflict, core.conflicts)


def after_reset(core, rows: np.ndarray) -> None:
    """The first observation of ``rows`` (whole airspaces) with the other UAVs in view."""
    if core.airspace is None:
        return
    buildings, p, elevations, azimuths, separation, k = _kernel_args(core)
    AK.after_reset(np.asarray(rows, np.int64), core.spec.airspace.n_uavs, core.active, core.state,
                   core.ground_velocity, buildings, p, elevations, azimuths, separation, k, core.rays, core.obs,
                   core.conflict, core.r_conflict, core.conflicts)


def step_info(core, info: dict) -> None:
    """Add the airspace's per-step keys (:data:`INFO_KEYS`) to ``info`` (copies)."""
    if core.airspace is not None:
        info.update(r_conflict=core.r_conflict.copy(), conflict=core.conflict.copy())


def episode_totals(core, totals: dict) -> None:
    """Add ``conflicts`` (N,) int64, the steps in conflict of the running episodes, to ``totals``."""
    if core.airspace is not None:
        totals["conflicts"] = core.conflicts.copy()
