"""``urbannav convert``: accuracy against analytic fields (affine and deformed meshes), the real
hemisphere flow, MPI = serial bit for bit, plan reuse, and every bad-input rejection."""

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from urbannav_cli.cli import app
from urbannav_cli.grid.io import read_snapshot, to_pyvista
from urbannav_cli.nek import gll_points, write_series, write_std

from nek_samples import HEMI, IO_TEST, needs_samples
from test_nek_reader import io_test_fields

ROOT = Path(__file__).resolve().parents[1]
SMOKE = ROOT / "config" / "smoke.yaml"
runner = CliRunner()


def flat(text):
    """Output with rich's line wrapping undone."""
    return " ".join(text.split())


@pytest.fixture(autouse=True)
def in_tmp(tmp_path, monkeypatch):
    """Run in tmp_path so the relative data_manifest/ of the profile lands there."""
    monkeypatch.chdir(tmp_path)


def run_convert(tmp_path, case, out, *extra):
    return runner.invoke(app, ["convert", "--config", str(SMOKE), "--case", str(case), "--out", str(out), *extra])


def io_series(tmp_path, stem, step):
    path = tmp_path / f"{stem}_{step}.nek5000"
    write_series(path, str(IO_TEST / f"{stem}%01d.f%05d"), step, 1)
    return path


def grid_points(snap):
    return np.meshgrid(snap.x, snap.y, snap.z, indexing="ij")


@needs_samples
@pytest.mark.parametrize("stem,step,tol", [("m22io_test", 1, 1.5e-3), ("m12io_test", 1, 3e-2),
                                           ("m22io_test", 2, 3e-2), ("m22io_test", 3, 3e-2)])
def test_io_test_grids_match_analytic_fields(tmp_path, stem, step, tol):
    """lx1 = 10 reaches the ~1e-3 spectral error of the data itself; lx1 = 6 is coarser."""
    out = tmp_path / "grid"
    res = run_convert(tmp_path, io_series(tmp_path, stem, step), out, "--shape", "39", "19", "19",
                      "--bounds", "0.1", "2", "0.1", "1", "0.1", "1")
    assert res.exit_code == 0, res.output
    snap = read_snapshot(out / "grid_00000.h5")
    assert snap.solid.sum() == 0 and abs(snap.time - np.pi) < 1e-12
    x, y, z = grid_points(snap)
    u = np.moveaxis(io_test_fields(x, y, z)[0], 1, -1)
    err = np.abs(snap.velocity - u).max()
    assert err < tol
    assert (tmp_path / "data_manifest" / "smoke" / "convert.json").exists()
    assert {p.name for p in out.iterdir()} == {"grid_00000.h5", "grid.xdmf", "plan.npz", "xdmf_points.h5"}


def deformed_case(tmp_path, n=8, nel_side=2):
    """A box [0, 1]^3 of nel_side^3 elements, interior nodes displaced smoothly (non-affine)."""
    g = (gll_points(n) + 1) / 2
    elements, ids = [], []
    for ex in range(nel_side):
        for ey in range(nel_side):
            for ez in range(nel_side):
                Z, Y, X = np.meshgrid((ez + g) / nel_side, (ey + g) / nel_side, (ex + g) / nel_side, indexing="ij")
                bump = 0.06 * np.sin(np.pi * X) * np.sin(np.pi * Y) * np.sin(np.pi * Z)
                elements.append(np.stack([X + bump, Y + 0.5 * bump, Z - bump]))
                ids.append(len(ids) + 1)
    coords = np.array(elements)
    x, y, z = coords[:, 0], coords[:, 1], coords[:, 2]
    vel = np.stack([np.sin(2 * x) * np.cos(y), np.cos(3 * z) * x, y * z ** 2], axis=1)
    write_std(tmp_path / "def0.f00001", lx1=n, ly1=n, lz1=n, time=0.5, istep=1, element_ids=ids,
              coords=coords.astype(np.float32), velocity=vel.astype(np.float32))
    write_series(tmp_path / "def.nek5000", "def%01d.f%05d", 1, 1)
    return tmp_path / "def.nek5000"


def test_deformed_mesh_is_inverted_by_newton(tmp_path):
    out = tmp_path / "grid"
    res = run_convert(tmp_path, deformed_case(tmp_path), out, "--shape", "17", "17", "17",
                      "--bounds", "0.05", "0.95", "0.05", "0.95", "0.05", "0.95")
    assert res.exit_code == 0, res.output
    assert "0 affine" in flat(res.output)
    snap = read_snapshot(out / "grid_00000.h5")
    assert snap.solid.sum() == 0
    x, y, z = grid_points(snap)
    exact = np.stack([np.sin(2 * x) * np.cos(y), np.cos(3 * z) * x, y * z ** 2], axis=-1)
    assert np.abs(snap.velocity - exact).max() < 1e-3


@needs_samples
def test_hemi_converts_with_solid_hemisphere_and_continuous_flow(tmp_path):
    out = tmp_path / "grid"
    res = run_convert(tmp_path, HEMI / "hemi.nek5000", out, "--shape", "53", "25", "17",
                      "--bounds", "-2", "3.2", "-1.2", "1.2", "0", "1.6")
    assert res.exit_code == 0, res.output
    snap = read_snapshot(out / "grid_00010.h5")
    x, y, z = grid_points(snap)
    dist = np.sqrt(x ** 2 + y ** 2 + (z - 0.05) ** 2)
    solid = snap.solid.astype(bool)
    assert solid.sum() > 20
    assert np.all(solid == (dist < 0.5)) or (np.all(dist[solid] < 0.51) and np.all(~solid[dist < 0.49]))
    assert np.all(snap.velocity[solid] == 0)
    assert np.isfinite(snap.velocity).all()
    assert to_pyvista(out / "grid_00010.h5").n_points == 53 * 25 * 17
    # continuity across element faces: halving the grid spacing halves the largest neighbour
    # difference (a jump at a face would not shrink)
    jumps = []
    for shape, name in ((("27", "21", "11"), "coarse"), (("53", "41", "21"), "fine")):
        res = run_convert(tmp_path, HEMI / "hemi.nek5000", tmp_path / name, "--shape", *shape,
                          "--bounds", "-1.3", "1.3", "-1", "1", "0", "1")
        assert res.exit_code == 0, res.output
        s = read_snapshot(tmp_path / name / "grid_00010.h5")
        x, y, z = grid_points(s)
        # away from the no-slip walls, whose thin boundary layers are real steep gradients
        near_wall = (np.sqrt(x ** 2 + y ** 2 + (z - 0.05) ** 2) < 0.75) | (z < 0.25)
        d = max(np.abs(np.diff(s.velocity, axis=a))[~(np.delete(near_wall, 0, axis=a)
                                                      | np.delete(near_wall, -1, axis=a))].max() for a in range(3))
        jumps.append(d)
    assert jumps[1] < 0.7 * jumps[0], jumps


@needs_samples
def test_mpi_two_ranks_equal_serial_bit_for_bit(tmp_path):
    mpiexec = Path(sys.executable).parent / "mpiexec"
    urbannav = Path(sys.executable).parent / "urbannav"
    if not mpiexec.exists() or not urbannav.exists():
        pytest.skip("mpiexec or the urbannav console script is not installed in this environment")
    args = ["convert", "--config", str(SMOKE), "--case", str(HEMI / "hemi.nek5000"), "--shape", "30", "20", "12",
            "--bounds", "-2", "3", "-1", "1", "0", "1"]
    env = dict(os.environ)
    serial = subprocess.run([str(urbannav), *args, "--out", str(tmp_path / "serial")], env=env,
                            capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert serial.returncode == 0, serial.stderr
    par = subprocess.run([str(mpiexec), "-n", "2", str(urbannav), *args, "--out", str(tmp_path / "mpi")],
                         env=env, capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert par.returncode == 0, par.stderr
    assert "2 rank(s)" in flat(par.stderr)
    names = sorted(p.name for p in (tmp_path / "serial").iterdir())
    assert names == sorted(p.name for p in (tmp_path / "mpi").iterdir()) and len(names) == 11 + 3
    for name in names:
        assert (tmp_path / "serial" / name).read_bytes() == (tmp_path / "mpi" / name).read_bytes(), name


def test_plan_is_reused_when_mesh_and_grid_match(tmp_path):
    case = deformed_case(tmp_path, n=4)
    args = ["--shape", "9", "9", "9", "--bounds", "0", "1", "0", "1", "0", "1"]
    first = run_convert(tmp_path, case, tmp_path / "g", *args)
    assert first.exit_code == 0 and "plan built" in flat(first.output)
    again = run_convert(tmp_path, case, tmp_path / "g2", "--plan", str(tmp_path / "g" / "plan.npz"), *args)
    assert again.exit_code == 0 and "plan reused" in flat(again.output)
    assert (tmp_path / "g" / "grid_00000.h5").read_bytes() == (tmp_path / "g2" / "grid_00000.h5").read_bytes()
    other = run_convert(tmp_path, case, tmp_path / "g3", "--plan", str(tmp_path / "g" / "plan.npz"),
                        "--shape", "8", "9", "9", "--bounds", "0", "1", "0", "1", "0", "1")
    assert "plan built" in flat(other.output)


# ------------------------------------------------------------------------------------ bad input

def assert_failed_cleanly(res, out, pattern):
    assert res.exit_code != 0
    assert pattern in str(res.exception) or pattern in res.output
    assert not out.exists()
    assert not [p for p in out.parent.iterdir() if p.name.startswith(f".{out.name}.tmp")]


def test_grid_outside_mesh_fails_unless_allowed(tmp_path):
    case = deformed_case(tmp_path, n=4)
    out = tmp_path / "g"
    res = run_convert(tmp_path, case, out, "--shape", "9", "9", "9", "--bounds", "-0.5", "1", "0", "1", "0", "1")
    assert_failed_cleanly(res, out, "lie outside the mesh's bounding box")
    ok = run_convert(tmp_path, case, out, "--shape", "9", "9", "9", "--bounds", "-0.5", "1", "0", "1", "0", "1",
                     "--allow-outside")
    assert ok.exit_code == 0, ok.output
    assert "outside the mesh (solid)" in flat(ok.output)
    snap = read_snapshot(out / "grid_00000.h5")
    assert snap.solid[snap.x < 0].all() and not snap.solid[snap.x > 0.01].any()
    assert np.all(snap.velocity[snap.x < 0] == 0)


def test_snapshot_without_velocity_fails(tmp_path):
    case = deformed_case(tmp_path, n=4)
    coords = np.zeros((8, 3, 4, 4, 4), np.float32)
    from urbannav_cli.nek import read_std
    coords = read_std(tmp_path / "def0.f00001").coords
    write_std(tmp_path / "def0.f00002", lx1=4, ly1=4, lz1=4, time=1.0, istep=2, element_ids=np.arange(1, 9),
              pressure=coords[:, 0])
    write_series(case, "def%01d.f%05d", 1, 2)
    out = tmp_path / "g"
    res = run_convert(tmp_path, case, out, "--shape", "5", "5", "5", "--bounds", "0", "1", "0", "1", "0", "1")
    assert_failed_cleanly(res, out, "def0.f00002: rdcode 'P' has no velocity")


def test_nan_in_a_snapshot_fails_and_leaves_nothing(tmp_path):
    case = deformed_case(tmp_path, n=4)
    from urbannav_cli.nek import read_std
    f = read_std(tmp_path / "def0.f00001")
    vel = f.velocity.copy()
    vel[3, 1, 2, 2, 2] = np.inf
    write_std(tmp_path / "def0.f00002", lx1=4, ly1=4, lz1=4, time=1.0, istep=2, element_ids=f.element_ids,
              velocity=vel)
    write_series(case, "def%01d.f%05d", 1, 2)
    out = tmp_path / "g"
    res = run_convert(tmp_path, case, out, "--shape", "5", "5", "5", "--bounds", "0", "1", "0", "1", "0", "1")
    assert_failed_cleanly(res, out, "def0.f00002: NaN/Inf in field U at element id 4")


def test_bad_shape_and_bounds_and_missing_case(tmp_path):
    out = tmp_path / "g"
    res = run_convert(tmp_path, tmp_path / "nope.nek5000", out)
    assert_failed_cleanly(res, out, "nope.nek5000: Nek5000 case not found")
    case = deformed_case(tmp_path, n=4)
    res = run_convert(tmp_path, case, out, "--bounds", "1", "0", "0", "1", "0", "1")
    assert_failed_cleanly(res, out, "each upper bound must exceed")
