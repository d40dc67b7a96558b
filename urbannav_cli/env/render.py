"""Offscreen pyvista picture of an episode: buildings, trajectory, target, streamwise-velocity slice."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ..common.runtime import offscreen_vtk
from ..flow.dense import DenseFlow
from . import kernels as K
from .params import EnvSpec

WINDOW_SIZE = (800, 450)
RENDER_FPS = 10  # the envs' metadata["render_fps"]: RecordVideo's frame rate
SLICE_BEHIND = 0.15  # h: the velocity slice sits this far behind the UAV, as seen from the camera (+z)
SLICE_INSET = 0.01  # grid cells: the slice keeps this far inside the grid's z faces


def _snapshot_at(flow: DenseFlow, t: float) -> np.ndarray:
    """The snapshot (nx, ny, nz, 3) nearest to time ``t`` (clamped to the split)."""
    n = int(np.clip(np.rint((t - flow.t0) / flow.dt), 0, flow.n_times - 1))
    return flow.data[n]


def slice_z(flow: DenseFlow, z: float) -> float:
    """``z`` clamped strictly inside the grid's z range, by :data:`SLICE_INSET` of a cell: VTK's cutter
    returns no points for a plane exactly on (or outside) a face of the grid, and pyvista refuses to plot
    an empty mesh. A UAV within ``SLICE_BEHIND`` of the z-min face (or anywhere, on a grid thinner than
    that) would otherwise put its slice there."""
    inset = SLICE_INSET * float(flow.spacing[2])
    lo, hi = float(flow.lower[2]) + inset, float(flow.upper[2]) - inset
    return float(np.clip(z, lo, max(lo, hi)))


def render_rgb(spec: EnvSpec, flow: DenseFlow, trajectory: np.ndarray, target: np.ndarray, t: float) -> np.ndarray:
    """RGB image (H, W, 3) uint8: the streamwise velocity u (nearest snapshot) on the vertical x-y slice
    just behind the UAV's current z, the buildings, the trajectory so far (positions at step ends, (k, 3)) and the target."""
    offscreen_vtk()
    import pyvista as pv

    pv.OFF_SCREEN = True
    grid = pv.ImageData(dimensions=flow.data.shape[1:4], spacing=tuple(flow.spacing), origin=tuple(flow.origin))
    snap = _snapshot_at(flow, t)
    grid.point_data["u"] = snap[..., 0].ravel(order="F")
    z_uav = trajectory[-1, 2] if len(trajectory) else 0.0
    plane = grid.slice(normal="z", origin=(0.0, 0.0, slice_z(flow, z_uav - SLICE_BEHIND)))

    plotter = pv.Plotter(off_screen=True, window_size=list(WINDOW_SIZE))
    if plane.n_points:  # never empty inside the grid (slice_z); a degenerate grid still renders the rest
        plotter.add_mesh(plane, scalars="u", cmap="coolwarm", clim=(-0.5, 1.2), opacity=0.7,
                         scalar_bar_args={"title": "u / U_inf"})
    for b in spec.buildings:
        plotter.add_mesh(pv.Box(bounds=tuple(b)), color="lightgray", show_edges=True)
    plotter.add_mesh(pv.Box(bounds=(spec.lower[0], spec.upper[0], spec.lower[1], spec.upper[1],
                                    spec.lower[2], spec.upper[2])), style="wireframe", color="black")
    plotter.add_mesh(pv.Sphere(radius=float(spec.params[K.P_TARGET_RADIUS]), center=tuple(target)), color="green")
    if len(trajectory) >= 2:
        plotter.add_mesh(pv.lines_from_points(np.asarray(trajectory, np.float64)), color="yellow", line_width=6)
    if len(trajectory):
        plotter.add_mesh(pv.Sphere(radius=0.06, center=tuple(trajectory[-1])), color="red")
    plotter.camera_position = [(1.5, 4.5, 9.0), (1.5, 0.8, 0.0), (0.0, 1.0, 0.0)]
    image = plotter.screenshot(return_img=True)
    plotter.close()
    assert image is not None  # return_img=True: the picture
    return np.asarray(image[..., :3], dtype=np.uint8)


class Frames(Sequence):
    """The frames of N envs, each an (H, W, 3) uint8 :func:`render_rgb` picture drawn the first time it is
    read, from the scene it was given: ``scenes[i]`` the arguments of :func:`render_rgb` for env i (copied
    when the frames were asked for, so a later step does not change them). A read-only sequence like the
    tuple ``SyncVectorEnv.render`` returns (``len``, indexing, slicing to a tuple, iteration, ``np.array``)."""

    def __init__(self, scenes: list[tuple]):
        self._scenes = scenes
        self._frames: list[np.ndarray | None] = [None] * len(scenes)

    def __len__(self) -> int:
        return len(self._scenes)

    def __getitem__(self, index):
        if isinstance(index, slice):
            return tuple(self[i] for i in range(*index.indices(len(self))))
        i = index + len(self) if index < 0 else index
        if not 0 <= i < len(self):
            raise IndexError(f"frame {index} of {len(self)}")
        if self._frames[i] is None:
            self._frames[i] = render_rgb(*self._scenes[i])
        return self._frames[i]
