"""XDMF time series over the per-snapshot HDF5 files, for ParaView.

XDMF reads a structured array with its last index fastest as the x direction, while the grid files
store (nx, ny, nz) with z fastest. To keep the axes right the series uses a curvilinear
``3DSMesh`` whose point coordinates (stored once in ``xdmf_points.h5``, C order over (nx, ny, nz))
say where each value lies, so ParaView shows x, y, z and (u, v, w) where they belong.
"""

from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np

POINTS_FILE = "xdmf_points.h5"


def write_points(path: Path, x, y, z) -> None:
    """(npts, 3) float32 point coordinates in C order over (nx, ny, nz). Filled by broadcasting the
    float32 axes into one array (the same values as a float64 meshgrid cast to float32, without
    the 3·npts float64 temporaries)."""
    xyz = np.empty((len(x), len(y), len(z), 3), np.float32)
    xyz[..., 0] = np.asarray(x, np.float32)[:, None, None]
    xyz[..., 1] = np.asarray(y, np.float32)[None, :, None]
    xyz[..., 2] = np.asarray(z, np.float32)[None, None, :]
    with h5py.File(path, "w") as f:
        f.create_dataset("xyz", data=xyz.reshape(-1, 3), track_times=False)


def write_xdmf(path: Path, files: list[str], times: list[float], shape, has_pressure: bool = False) -> None:
    """Write ``path`` (XDMF 2) referencing ``files`` (names relative to its folder) at ``times``."""
    nx, ny, nz = shape
    dims = f"{nx} {ny} {nz}"
    grids = []
    for name, t in zip(files, times):
        attrs = [
            f'<Attribute Name="velocity" AttributeType="Vector" Center="Node"><DataItem Dimensions="{dims} 3" '
            f'NumberType="Float" Precision="4" Format="HDF">{name}:/velocity</DataItem></Attribute>',
            f'<Attribute Name="solid" AttributeType="Scalar" Center="Node"><DataItem Dimensions="{dims}" '
            f'NumberType="UChar" Precision="1" Format="HDF">{name}:/solid</DataItem></Attribute>',
        ]
        if has_pressure:
            attrs.append(f'<Attribute Name="pressure" AttributeType="Scalar" Center="Node"><DataItem '
                         f'Dimensions="{dims}" NumberType="Float" Precision="4" Format="HDF">{name}:/pressure'
                         f'</DataItem></Attribute>')
        grids.append(
            f'   <Grid Name="{Path(name).stem}" GridType="Uniform">\n'
            f'    <Time Value="{t!r}"/>\n'
            f'    <Topology TopologyType="3DSMesh" Dimensions="{dims}"/>\n'
            f'    <Geometry GeometryType="XYZ"><DataItem Dimensions="{nx * ny * nz} 3" NumberType="Float" '
            f'Precision="4" Format="HDF">{POINTS_FILE}:/xyz</DataItem></Geometry>\n'
            + "".join(f"    {a}\n" for a in attrs) + "   </Grid>\n")
    text = ('<?xml version="1.0" ?>\n<!DOCTYPE Xdmf SYSTEM "Xdmf.dtd" []>\n<Xdmf Version="2.0">\n <Domain>\n'
            '  <Grid Name="grid" GridType="Collection" CollectionType="Temporal">\n'
            + "".join(grids) + "  </Grid>\n </Domain>\n</Xdmf>\n")
    Path(path).write_text(text)
