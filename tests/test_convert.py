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
from urbannav_cli.common.errors import UrbannavError
from urbannav_cli.common.runtime import host_runs_haswell_code
from urbannav_cli.grid.convert import SerialComm, convert_case
from urbannav_cli.grid.io import read_snapshot, to_pyvista
from urbannav_cli.grid.sem import _evaluate_points, build_plan, eval_schedule, evaluate, grid_axes, lagrange_tables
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


@pytest.mark.slow
@pytest.mark.mpi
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
    # each rank hashed its own files: the record of the 2-rank run lists every file with its true sha256
    assert _record_matches_files(tmp_path / "data_manifest" / "smoke" / "convert.json", tmp_path) > len(names)


@pytest.mark.slow
@needs_samples
@pytest.mark.skipif(not host_runs_haswell_code(), reason="the numba pin applies on x86-64 hosts that run haswell code")
def test_the_cli_converts_with_numba_pinned_to_haswell_whatever_the_host(tmp_path):
    """The SEM kernels are fastmath: LLVM may reorder their sums, and how depends on numba's target.
    Measured on an AVX-512 host (znver4): its own build gave other bits than a haswell build in 10 of
    the 11 hemisphere grid files here, and in all 300 of the default dataset's. The CLI pins numba to
    haswell (``configure_process``), so its files equal a build told ``NUMBA_CPU_NAME=haswell`` in a
    cache of its own, and the record says which target compiled them. On an AVX2 host the host build
    may already agree; the test then checks the pin without the contrast."""
    import json

    urbannav = Path(sys.executable).parent / "urbannav"
    if not urbannav.exists():
        pytest.skip("the urbannav console script is not installed in this environment")
    args = ["convert", "--config", str(SMOKE), "--case", str(HEMI / "hemi.nek5000"), "--shape", "30", "20", "12",
            "--bounds", "-2", "3", "-1", "1", "0", "1"]
    base = {k: v for k, v in os.environ.items() if not k.startswith("NUMBA_CPU")}
    runs = {"cli": {}, "explicit": {"NUMBA_CPU_NAME": "haswell", "NUMBA_CPU_FEATURES": ""}}
    for name, extra in runs.items():
        env = {**base, **extra, "URBANNAV_NUMBA_CACHE": str(tmp_path / f"numba_{name}")}
        done = subprocess.run([str(urbannav), *args, "--out", str(tmp_path / name)], env=env, capture_output=True,
                              text=True, timeout=600, cwd=tmp_path)
        assert done.returncode == 0, done.stderr
    names = sorted(p.name for p in (tmp_path / "cli").iterdir())
    assert len(names) == 11 + 3 and names == sorted(p.name for p in (tmp_path / "explicit").iterdir())
    for name in names:
        assert (tmp_path / "cli" / name).read_bytes() == (tmp_path / "explicit" / name).read_bytes(), name
    record = json.loads((tmp_path / "data_manifest" / "smoke" / "convert.json").read_text())  # the cli run's
    assert record["cpu"]["math_paths"]["NUMBA_CPU_NAME"] == "haswell"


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


# ------------------------------------------------------------- evaluation paths (sem.evaluate)

def box_elements(nel_xyz, n, lower=(0.0, 0.0, 0.0), upper=(1.0, 1.0, 1.0)):
    """Axis-aligned elements (nel, 3, n, n, n) of a box split nel_xyz times (GLL nodes in each)."""
    g = (gll_points(n) + 1) / 2
    edges = [np.linspace(a, b, k + 1) for a, b, k in zip(lower, upper, nel_xyz)]
    out = []
    for x0, x1 in zip(edges[0][:-1], edges[0][1:]):
        for y0, y1 in zip(edges[1][:-1], edges[1][1:]):
            for z0, z1 in zip(edges[2][:-1], edges[2][1:]):
                Z, Y, X = np.meshgrid(z0 + (z1 - z0) * g, y0 + (y1 - y0) * g, x0 + (x1 - x0) * g, indexing="ij")
                out.append(np.stack([X, Y, Z]))
    return np.array(out)


def polynomial(x, y, z):
    """Four components of degree <= 5 per axis: reproduced exactly by lx1 = 6 Lagrange interpolation."""
    return np.stack([x ** 5 - 2 * x * y ** 2 * z ** 3, y ** 4 * z - x ** 2, z ** 5 + x * y * z, x * y ** 3 + 1.0], axis=1)


def test_box_path_reproduces_polynomials_and_matches_per_point_path():
    n = 6
    coords = box_elements((3, 2, 2), n, upper=(1.5, 1.0, 0.8))
    field = polynomial(coords[:, 0], coords[:, 1], coords[:, 2]).astype(np.float32)
    axes = grid_axes([(0, 1.5), (0, 1), (0, 0.8)], (19, 13, 11))  # points on element faces included
    plan = build_plan(coords.astype(np.float32), axes)
    sched = eval_schedule(plan)
    assert sched.boxes.shape[0] == 12 and sched.n_box_points == plan.element.size and sched.points.size == 0
    got = evaluate(plan, field)
    x, y, z = np.meshgrid(*axes, indexing="ij")
    exact = np.moveaxis(polynomial(x[:, None], y[:, None], z[:, None])[:, :, 0], 1, -1)
    assert np.abs(got - exact).max() < 2e-5
    nodes, inv_denom, _ = lagrange_tables(n)
    per_point = np.empty_like(got)
    _evaluate_points(field.reshape(12, 4, n, n * n), plan.element, plan.ref,
                     np.arange(plan.element.size, dtype=np.int64), nodes, inv_denom, per_point.reshape(-1, 4))
    assert np.abs(per_point - got).max() < 1e-5
    # one component at a time gives the same values as all four in one pass
    assert np.abs(evaluate(plan, field[:, 3:]) - got[..., 3:]).max() < 1e-6


def test_partial_box_falls_back_to_per_point_path_and_zeroes_solid_points():
    n = 6
    coords = box_elements((2, 2, 2), n)
    field = polynomial(coords[:, 0], coords[:, 1], coords[:, 2]).astype(np.float32)
    plan = build_plan(coords.astype(np.float32), grid_axes([(0, 1)] * 3, (9, 9, 9)))
    full = evaluate(plan, field)
    holed = build_plan(coords.astype(np.float32), grid_axes([(0, 1)] * 3, (9, 9, 9)))
    hole = (2 * 9 + 3) * 9 + 1  # grid point (2, 3, 1) in element 0 becomes solid
    owner = holed.element[hole]
    holed.element[hole] = -1
    sched = eval_schedule(holed)
    assert owner not in sched.boxes[:, 0] and sched.boxes.shape[0] == 7
    assert sched.points[0] == hole and sched.points.size == (plan.element == owner).sum()
    got = evaluate(holed, field).reshape(-1, 4)
    assert np.all(got[hole] == 0)
    keep = np.arange(got.shape[0]) != hole
    assert np.abs(got[keep] - full.reshape(-1, 4)[keep]).max() < 1e-5


def test_evaluation_does_not_depend_on_thread_count():
    import numba

    n = 6
    coords = box_elements((2, 3, 2), n)
    field = polynomial(coords[:, 0], coords[:, 1], coords[:, 2]).astype(np.float32)
    plan = build_plan(coords.astype(np.float32), grid_axes([(0, 1)] * 3, (21, 17, 9)))
    threads = numba.get_num_threads()
    try:
        numba.set_num_threads(1)
        one = evaluate(plan, field)
    finally:
        numba.set_num_threads(threads)
    assert np.array_equal(one, evaluate(plan, field))


@needs_samples
def test_pressure_is_interpolated_in_the_same_pass(tmp_path):
    out = tmp_path / "grid"
    convert_case(io_series(tmp_path, "m22io_test", 1), out, [(0.1, 2), (0.1, 1), (0.1, 1)], (21, 11, 11),
                 comm=SerialComm(), pressure=True)
    snap = read_snapshot(out / "grid_00000.h5")
    x, y, z = grid_points(snap)
    u, p = io_test_fields(x, y, z)[:2]
    assert np.abs(snap.velocity - np.moveaxis(u, 1, -1)).max() < 1.5e-3
    assert np.abs(snap.pressure - x * y * z).max() < 1e-4


def test_convert_case_leaves_numba_threads_as_it_found_them(tmp_path):
    """A library call does not change the process's numba thread count (the CLI passes threads per rank)."""
    import numba

    before = numba.get_num_threads()
    (tmp_path / "c1").mkdir()
    (tmp_path / "c2").mkdir()
    try:
        numba.set_num_threads(1)
        a = convert_case(deformed_case(tmp_path / "c1", n=4), tmp_path / "a", [(0, 1)] * 3, (5, 5, 5),
                         comm=SerialComm())
        assert numba.get_num_threads() == 1
        numba.set_num_threads(before)
        b = convert_case(deformed_case(tmp_path / "c2", n=4), tmp_path / "b", [(0, 1)] * 3, (5, 5, 5),
                         comm=SerialComm(), threads=1)
        assert numba.get_num_threads() == before
    finally:
        numba.set_num_threads(before)
    assert np.array_equal(read_snapshot(a.files[0]).velocity, read_snapshot(b.files[0]).velocity)


def test_pressure_missing_fails_cleanly(tmp_path):
    out = tmp_path / "g"
    with pytest.raises(UrbannavError, match="def0.f00001: rdcode 'XU' has no pressure"):
        convert_case(deformed_case(tmp_path, n=4), out, [(0, 1)] * 3, (5, 5, 5), comm=SerialComm(), pressure=True)
    assert not out.exists() and not [p for p in tmp_path.iterdir() if p.name.startswith(".g.tmp")]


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


def test_cli_pressure_flag_writes_pressure(samples, tmp_path):
    out = tmp_path / "gp"
    result = run_convert(tmp_path, io_series(tmp_path, "m22io_test", 1), out, "--shape", "9", "7", "7",
                         "--bounds", "0.1", "2", "0.1", "1", "0.1", "1", "--pressure")
    assert result.exit_code == 0, result.output
    snap = read_snapshot(out / "grid_00000.h5")
    x, y, z = grid_points(snap)
    assert snap.pressure is not None
    assert np.abs(snap.pressure - x * y * z).max() < 1e-3


def _record_matches_files(record_path: Path, root: Path) -> int:
    """Every file a convert record lists (grid outputs and case inputs) has the recorded sha256 and
    size; returns how many were listed."""
    import json

    from urbannav_cli.common.manifest import resolve_record_path, sha256_file

    record = json.loads(record_path.read_text())
    entries = record["inputs"] + record["outputs"]
    for entry in entries:
        path = resolve_record_path(entry["path"], root)
        assert sha256_file(path) == entry["sha256"] and path.stat().st_size == entry["size"], entry["path"]
    return len(entries)


def test_record_hashes_written_by_the_ranks_are_the_files_hashes(tmp_path):
    """The ranks hash each grid file and its Nek5000 source on the writer thread (no serial hashing
    pass on rank 0): the record holds exactly what hashing the files afterwards gives."""
    case = deformed_case(tmp_path, n=4)
    result = run_convert(tmp_path, case, tmp_path / "g", "--shape", "9", "9", "9", "--bounds", "0", "1", "0", "1",
                         "0", "1")
    assert result.exit_code == 0, result.output
    n = _record_matches_files(tmp_path / "data_manifest" / "smoke" / "convert.json", tmp_path)
    assert n >= len(list((tmp_path / "g").iterdir())) + 1


def test_a_temporary_grid_removed_after_use_is_not_reported(tmp_path):
    """grid.temporary (the Snakemake temp() grid of paper-local): once the grid is deleted,
    `data verify` and `data status` do not report it, nor decompose's input, as missing; a grid that
    was not temporary is still reported."""
    import shutil

    from urbannav_cli.common.manifest import write_record
    from urbannav_cli.data import checks

    grid, blocks = tmp_path / "grid", tmp_path / "blocks"
    for d, name in ((grid, "grid_00000.h5"), (blocks, "blocks_00000.h5")):
        d.mkdir()
        (d / name).write_bytes(name.encode())
    for temporary in (True, False):
        cfg = {"profile": f"t{int(temporary)}", "paths": {"manifest": str(tmp_path / "data_manifest")}}
        write_record(cfg, "convert", {"temporary": temporary}, inputs=[], outputs=[grid])
        write_record(cfg, "decompose", {}, inputs=[grid], outputs=[blocks])
    shutil.rmtree(grid)
    kept = tmp_path / "data_manifest" / "t1"
    assert checks.verify(kept)[1] == []
    assert checks.status(kept) == {"convert": "ok", "decompose": "ok"}
    n, problems = checks.verify(tmp_path / "data_manifest" / "t0")
    assert [p.path for p in problems] == ["grid/grid_00000.h5"]
    assert checks.status(tmp_path / "data_manifest" / "t0")["decompose"].startswith("stale")
