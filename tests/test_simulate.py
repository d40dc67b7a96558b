"""urbannav simulate: LBM physics checks, the smoke case as a Nek5000 series, blow-up, resume, bad input."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from lbm_reference import PullLBMRun, link_table
from urbannav_cli.cli import app
from urbannav_cli.common.config import load_config
from urbannav_cli.common.errors import UrbannavError
from urbannav_cli.nek.reader import read_series
from urbannav_cli.simulate import lattice as lbm
from urbannav_cli.simulate.inflow import TurbulentInflow
from urbannav_cli.simulate.run import partial_dir, simulate_case
from urbannav_cli.simulate.inflow import make_inflow
from urbannav_cli.simulate.solver import BlowUpError, LatticeSpec, LBMRun, lattice_spec

SMOKE = Path(__file__).resolve().parents[1] / "config" / "smoke.yaml"


class _ShearWaveInlet:
    """Inlet for the half-channel decay test: u_z(y, t) = A sin(k y) e^{-ν k² t}, lattice units."""

    def __init__(self, y, nz, amplitude, k, nu):
        self.mean = np.zeros_like(y)
        self.profile, self.nz, self.amplitude, self.k, self.nu = np.sin(k * y), nz, amplitude, k, nu

    def velocity(self, t, out):
        out[:] = 0.0
        out[:, :, 2] = (self.amplitude * np.exp(-self.nu * self.k ** 2 * t) * self.profile)[:, None]
        return out


def test_half_channel_shear_wave_matches_analytic_decay():
    """Ground no-slip (bounce-back), free-slip top, periodic span: the channel's fundamental mode
    u_z = A sin(π y / 2H) decays as exp(-ν (π/2H)² t). Checks viscosity, walls and periodicity."""
    ny, nx, nz = 16, 8, 4
    tau = 0.8
    nu = (tau - 0.5) / 3.0
    spec = LatticeSpec(lower=np.zeros(3), cells_per_h=1, shape=(nx, ny, nz),
                       solid=np.zeros(nx * ny * nz, np.uint8), u_lattice=1.0, steps_per_snapshot=1,
                       re_h=1.0 / nu, smagorinsky=0.0, sgs_model="smagorinsky", wale_cw=0.5)
    assert spec.tau0 == pytest.approx(tau)
    y = np.arange(ny) + 0.5                          # walls at y = 0 (no slip) and y = ny (free slip)
    k = np.pi / (2 * ny)
    amplitude = 0.05
    run = LBMRun(spec, _ShearWaveInlet(y, nz, amplitude, k, nu))
    u0 = np.zeros((nz, nx, ny, 3), np.float32)
    u0[..., 2] = amplitude * np.sin(k * y)
    f0 = np.empty(lbm.Q * spec.ncell, np.float32)
    lbm.fill_equilibrium(f0, spec.ncell, np.ones(spec.ncell, np.float32), u0.reshape(-1, 3))
    run.set_populations(f0)
    steps = 700
    run.advance(steps)
    run.update_macroscopic()
    uz = run.u.reshape(nz, nx, ny, 3)[:, :, :, 2].mean(axis=(0, 1))
    exact = amplitude * np.exp(-nu * k ** 2 * steps) * np.sin(k * y)
    assert exact.max() < 0.6 * amplitude               # the mode really decayed
    l2 = np.linalg.norm(uz - exact) / np.linalg.norm(exact)
    assert l2 < 0.02, f"L2 error {l2:.4f}"


def test_inflow_turbulence_intensity_and_profile():
    y = (np.arange(48) + 0.5) / 16
    z = -1 + (np.arange(32) + 0.5) / 16
    inflow = TurbulentInflow(y, z, ti=0.08, exponent=1 / 7, delta=1.5, length_scale=0.5, span=2.0,
                             seed=0, dx=1 / 16)
    u = np.stack([inflow.velocity(t) for t in np.arange(0, 40, 0.05)])   # (T, ny, nz, 3)
    above = y > 0.5
    ti = u[:, above, :, 0].std(axis=0).mean()
    assert ti >= 0.05
    mean = u[:, :, :, 0].mean(axis=(0, 2))
    np.testing.assert_allclose(mean[above], np.clip(y[above] / 1.5, 0, 1) ** (1 / 7), atol=0.03)
    assert np.all(u[:, 0, :, 0].std(axis=0) < u[:, above, :, 0].std(axis=0).mean())  # damped at the wall


@pytest.fixture(scope="module")
def smoke_case(tmp_path_factory):
    cfg = load_config(SMOKE)
    out = tmp_path_factory.mktemp("sim") / "case"
    result = simulate_case(cfg, out, show_progress=False)
    return cfg, out, result


def test_smoke_case_is_a_readable_nek5000_series(smoke_case):
    cfg, out, result = smoke_case
    series = read_series(out / "urban.nek5000")
    count = cfg["snapshots"]["count"]
    assert len(series) == count and not partial_dir(out).exists()
    assert sorted(p.name for p in out.iterdir()) == ["urban.nek5000"] + [f"urban0.f{i:05d}" for i in range(1, count + 1)]
    np.testing.assert_allclose(np.diff(series.times), cfg["snapshots"]["dt"], rtol=1e-9)
    assert series.times[0] == pytest.approx(cfg["simulate"]["spinup"], abs=0.05)
    assert series.geometry_step() == 0
    assert all(not h.has("X") for step in series.steps[1:] for h in step)     # geometry only in file 1
    first = series.read(0, fields=("X", "U", "P"))
    last = series.read(count - 1, fields=("U", "P"))
    assert np.isfinite(last.velocity).all() and np.isfinite(last.pressure).all()
    # Element count: all 0.25 h elements of the domain minus those inside B1 (2x4x2) and B2 (2x2x2).
    assert series.nelgt == 28 * 12 * 8 - 16 - 8
    # Elements are axis-aligned cubes of 0.25 h, and no GLL point lies strictly inside a building.
    xyz = first.coords
    extent = xyz.reshape(series.nelgt, 3, -1)
    np.testing.assert_allclose(extent.max(axis=2) - extent.min(axis=2), 0.25, atol=1e-6)
    pts = xyz.transpose(0, 2, 3, 4, 1).reshape(-1, 3)
    for box in cfg["domain"]["buildings"]:
        inside = np.all([(pts[:, a] > box[a][0] + 1e-6) & (pts[:, a] < box[a][1] - 1e-6) for a in range(3)], axis=0)
        assert not inside.any()
    # Velocity in U∞: bulk streamwise flow of order 1 and the ground is slow.
    u = last.velocity[:, 0]
    assert 0.5 < np.median(u) < 1.3


def test_smoke_flow_recirculates_behind_b1(smoke_case):
    cfg, out, _ = smoke_case
    series = read_series(out / "urban.nek5000")
    xyz = series.read(0, fields=("X",)).coords.transpose(0, 2, 3, 4, 1).reshape(-1, 3)
    wake = (xyz[:, 0] > 0.3) & (xyz[:, 0] < 0.7) & (xyz[:, 1] > 0.2) & (xyz[:, 1] < 0.7) & (np.abs(xyz[:, 2]) < 0.2)
    free = (xyz[:, 1] > 2.0)
    u_mean = np.mean([series.read(i).velocity[:, 0].reshape(-1) for i in range(len(series))], axis=0)
    assert u_mean[wake].mean() < 0.0                       # reversed flow behind B1
    assert u_mean[free].mean() > 0.8


def test_density_stays_bounded_on_smoke():
    cfg = load_config(SMOKE)
    spec = lattice_spec(cfg)
    run = LBMRun(spec, make_inflow(cfg, spec))
    run.advance(150)
    run.update_macroscopic()
    run.check()
    fluid = spec.solid == 0
    assert np.abs(run.rho[fluid] - 1).max() < 0.05


def test_blow_up_names_step_and_location():
    cfg = load_config(SMOKE)
    spec = lattice_spec(cfg)
    run = LBMRun(spec, make_inflow(cfg, spec))
    run.advance(3)
    nx, ny, nz = spec.shape
    cell = 5 * nx * ny + 20 * ny + 7                      # node (i=20, j=7, k=5)
    run.f[run.slot(3, cell)] = np.nan
    run.update_macroscopic()
    with pytest.raises(BlowUpError, match=r"step 3 .*i=20, j=7, k=5"):
        run.check()


def test_blow_up_through_cli_leaves_no_case(tmp_path, monkeypatch):
    original = LBMRun.advance

    def poisoned(self, steps):
        original(self, steps)
        if self.step_count >= 20:
            self.f[self.slot(2, 100)] = np.inf

    monkeypatch.setattr(LBMRun, "advance", poisoned)
    out = tmp_path / "case"
    res = CliRunner().invoke(app, ["simulate", "--config", str(SMOKE), "--out", str(out)])
    assert res.exit_code == 1, res.output
    assert "blew up at step" in str(res.exception) and str(out) in str(res.exception)
    assert not out.exists() and not partial_dir(out).exists()


@pytest.mark.parametrize("stop", [140, 141])   # after an even and an odd AA step (two layouts)
def test_resume_reproduces_uninterrupted_run(smoke_case, tmp_path, stop):
    cfg, reference, _ = smoke_case
    out = tmp_path / "case"
    assert simulate_case(cfg, out, show_progress=False, stop_after_steps=stop) is None
    assert not out.exists() and (partial_dir(out) / "restart.npz").exists()
    written_before = len(list(partial_dir(out).glob("urban0.f*")))
    assert 0 < written_before < cfg["snapshots"]["count"]
    result = simulate_case(cfg, out, resume=True, show_progress=False)
    assert result.resumed_from_step == stop
    for ref in sorted(reference.iterdir()):
        assert (out / ref.name).read_bytes() == ref.read_bytes(), ref.name


def test_resume_with_other_config_is_refused(tmp_path):
    cfg = load_config(SMOKE)
    out = tmp_path / "case"
    simulate_case(cfg, out, show_progress=False, stop_after_steps=10)
    other = load_config(SMOKE, overrides={"simulate": {"re_h": 500.0}})
    with pytest.raises(UrbannavError, match="restart.npz: restart was written with a different"):
        simulate_case(other, out, resume=True, show_progress=False)


def test_resume_from_a_two_array_restart_is_refused(tmp_path):
    """A restart file of the earlier two-array solver (its population array, same config) is
    refused with a one-line error naming the file and the shapes, and nothing is written."""
    cfg = load_config(SMOKE)
    out = tmp_path / "case"
    simulate_case(cfg, out, show_progress=False, stop_after_steps=10)
    restart = partial_dir(out) / "restart.npz"
    with np.load(restart) as data:
        saved = dict(data)
    spec = lattice_spec(cfg)
    saved["f"] = PullLBMRun(spec, make_inflow(cfg, spec)).f
    np.savez(restart, **saved)
    with pytest.raises(UrbannavError, match=r"restart.npz: populations have shape \(\d+,\), expected"):
        simulate_case(cfg, out, resume=True, show_progress=False)
    assert not out.exists()


def simulate_with_override(tmp_path, override: dict):
    """Run ``urbannav simulate`` on the smoke profile with ``override`` ({section: {key: value}})
    merged in; returns (CliRunner result, the profile's path, the case folder asked for)."""
    import yaml

    profile = yaml.safe_load(SMOKE.read_text())
    for section, values in override.items():
        profile.setdefault(section, {}).update(values)
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump(profile))
    out = tmp_path / "case"
    return CliRunner().invoke(app, ["simulate", "--config", str(bad), "--out", str(out)]), bad, out


@pytest.mark.parametrize("override, message", [
    ({"simulate": {"cells_per_h": 6}}, "does not lie on an element face"),
    ({"simulate": {"cells_per_h": 8, "element_cells": 3}}, "not a multiple of element_cells"),
    ({"domain": {"x": [-2.0, 5.03]}}, "not a whole number of cells"),
])
def test_bad_geometry_config_fails_with_file_and_key(tmp_path, override, message):
    res, bad, out = simulate_with_override(tmp_path, override)
    assert res.exit_code == 1
    assert message in str(res.exception) and str(bad) in str(res.exception)
    assert not out.exists() and not partial_dir(out).exists()


def test_cli_writes_case_and_manifest_record(tmp_path):
    import json

    import yaml

    profile = yaml.safe_load(SMOKE.read_text())
    profile["snapshots"].update({"count": 4, "train": [0, 2], "test": [2, 4]})
    profile["simulate"]["spinup"] = 0.2
    profile.setdefault("paths", {})["manifest"] = str(tmp_path / "manifest")
    cfg_path = tmp_path / "tiny.yaml"
    cfg_path.write_text(yaml.safe_dump(profile))
    out = tmp_path / "case"
    res = CliRunner().invoke(app, ["simulate", "--config", str(cfg_path), "--out", str(out)])
    assert res.exit_code == 0, res.output
    record = json.loads((tmp_path / "manifest" / "smoke" / "simulate.json").read_text())
    assert record["stage"] == "simulate" and record["inputs"] == []
    assert sorted(Path(o["path"]).name for o in record["outputs"]) == sorted(p.name for p in out.iterdir())
    assert record["params"]["steps_per_snapshot"] == 9 and record["params"]["lattice_shape"] == [56, 24, 16]


def test_wall_shortcut_step_equals_full_link_table_step():
    """The pre-step slot rewrite (ground, top, building walls computed by the bulk pass) gives the
    same step as recomputing every boundary cell through the full link table (float32 tolerance)."""
    from urbannav_cli.simulate.solver import boundary_cell_ids, boundary_links

    cfg = load_config(SMOKE)
    spec = lattice_spec(cfg)
    run = PullLBMRun(spec, make_inflow(cfg, spec))
    run.advance(20)                                   # a developed, non-uniform state
    assert run.rewrite_dst.size > 0 and run.boundary.size < boundary_cell_ids(spec).size / 2
    nx, ny, nz = spec.shape
    state = run.f.copy()
    run.advance(1)
    shortcut = run.f[:lbm.Q * spec.ncell].copy()

    cells = boundary_cell_ids(spec)
    fluid = cells[spec.solid[cells] == 0]
    edges = np.arange(nz + 1) * nx * ny
    out = np.zeros_like(state)
    lbm.write_inlet_ghosts(state, spec.ncell, run.inlet_u.reshape(ny * nz, 3), np.float32(spec.u_lattice))
    lbm.stream_collide(state, lbm.output_views(out, spec.ncell), nx, ny, nz, run.tau0, run.smag2, run.nu_t,
                       run.nu_t_stride, fluid,
                       np.searchsorted(fluid, edges).astype(np.int64), link_table(boundary_links(spec, fluid)),
                       run.solid_cells, run.solid_start)
    full = out[:lbm.Q * spec.ncell]
    assert np.isfinite(full).all()
    np.testing.assert_allclose(shortcut, full, rtol=0, atol=2e-6)


# --- In-place AA streaming (LBMRun) against the two-array pull scheme (PullLBMRun) ---

# Walls through the inlet and outlet planes: a slab under the top spanning the box, as the cube
# validation's channel wall (scripts/validate_cube.py), and a block on the ground at the outlet.
WALLED = [[[-0.25, 0.25], [0.0, 1.0], [-0.25, 0.25]], [[-2.0, 5.0], [2.5, 3.0], [-1.0, 1.0]],
          [[4.5, 5.0], [0.0, 0.5], [-0.25, 0.25]]]


@pytest.mark.parametrize("sgs, buildings", [("smagorinsky", None), ("wale", None), ("smagorinsky", WALLED)])
def test_aa_run_equals_two_array_pull_run_bit_for_bit(sgs, buildings):
    """The in-place AA scheme and the two-array pull scheme do the same per-node arithmetic, so on
    the smoke lattice (inlet, outlet, ground, top, periodic span, two buildings) every population and
    ρ, u agree bit for bit after even and odd step counts (the AA array's two layouts). With solid
    cells on the inlet and outlet planes too (``WALLED``): the outlet's copy of a solid cell is a
    bounce-back, which before made the AA set-up refuse the lattice (a fix-up writing a slot another
    one reads)."""
    overrides = {"simulate": {"sgs_model": sgs}}
    if buildings is not None:
        overrides["domain"] = {"buildings": buildings}
    cfg = load_config(SMOKE, overrides=overrides)
    spec = lattice_spec(cfg)
    aa, pull = LBMRun(spec, make_inflow(cfg, spec)), PullLBMRun(spec, make_inflow(cfg, spec))
    for steps in (1, 2, 37):        # after steps 1, 3 (odd layout) and 40 (even)
        aa.advance(steps)
        pull.advance(steps)
        assert np.array_equal(aa.populations(), pull.populations()), f"populations differ at step {aa.step_count}"
        aa.update_macroscopic()
        pull.update_macroscopic()
        assert np.array_equal(aa.rho, pull.rho) and np.array_equal(aa.u, pull.u)
    assert np.abs(aa.u).max() > 0.5 * spec.u_lattice           # a real flow, not a trivial state
    assert aa.f.size < pull.f.size + pull.f_next.size * 0.6    # one array (plus a ghost layer)


def test_aa_runs_cover_every_fluid_cell_once_and_populations_round_trip():
    """fluid_runs lists each fluid cell exactly once and no solid cell; set_populations and
    populations invert each other in both layouts (fluid cells; solid cells read back as W)."""
    from urbannav_cli.simulate.solver import fluid_runs

    cfg = load_config(SMOKE)
    spec = lattice_spec(cfg)
    nx, ny, nz = spec.shape
    run_m, run_len, run_nu, run_start = fluid_runs(spec)
    covered = np.zeros(spec.ncell, int)
    for z in range(nz):
        for k in range(run_start[z], run_start[z + 1]):
            covered[z * nx * ny + run_nu[k]: z * nx * ny + run_nu[k] + run_len[k]] += 1
            assert run_m[k] == (run_nu[k] // ny + 1) * (ny + 2) + run_nu[k] % ny + 1
    np.testing.assert_array_equal(covered, 1 - spec.solid)
    run = LBMRun(spec, make_inflow(cfg, spec))
    f = np.random.default_rng(0).random(lbm.Q * spec.ncell, dtype=np.float32)
    solid = np.repeat((spec.solid == 1)[None], lbm.Q, 0).ravel()
    for step in (0, 1):
        run.step_count = step
        run.set_populations(f)
        back = run.populations()
        assert np.array_equal(back[~solid], f[~solid])
        assert np.array_equal(back[solid], np.repeat(lbm.W, spec.ncell)[solid])


# --- Determinism: same bits from a cold or warm numba cache, any thread count, any x86-64 target ---

def _tiny_profile(tmp_path: Path) -> Path:
    """The smoke lattice with WALE for 212 steps (1.8 h/U∞ spin-up + 3 snapshot intervals), manifest in tmp."""
    import yaml

    profile = yaml.safe_load(SMOKE.read_text())
    profile["snapshots"].update({"count": 4, "train": [0, 2], "test": [2, 4]})
    profile["simulate"].update({"spinup": 1.8, "sgs_model": "wale"})   # WALE runs every simulate kernel
    profile.setdefault("paths", {})["manifest"] = str(tmp_path / "manifest")
    path = tmp_path / "tiny.yaml"
    path.write_text(yaml.safe_dump(profile))
    return path


def _simulate_subprocess(config: Path, out: Path, cache: Path, **env) -> tuple[dict, str]:
    """``urbannav simulate`` in a fresh interpreter with numba's cache in ``cache`` (and cache
    debugging on); returns ({file name: bytes} of the case, the run's output)."""
    import os
    import subprocess
    import sys

    # the package keys numba's cache folder itself (common/numba_cache.py), under URBANNAV_NUMBA_CACHE
    full_env = {**os.environ, "URBANNAV_NUMBA_CACHE": str(cache), "NUMBA_DEBUG_CACHE": "1", **env}
    for key in ("NUMBA_CACHE_DIR", "NUMBA_CPU_NAME", "NUMBA_CPU_FEATURES", "NUMBA_NUM_THREADS"):
        if key not in env:
            full_env.pop(key, None)
    proc = subprocess.run([sys.executable, "-m", "urbannav_cli.cli", "simulate", "--config", str(config),
                           "--out", str(out)], env=full_env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    return {p.name: p.read_bytes() for p in sorted(out.iterdir())}, proc.stdout + proc.stderr


_SIM_KERNELS = ("_aa_odd_kernel", "_aa_even_kernel", "aa_moments", "wale_viscosity", "copy_slots", "write_inlet_ghosts",
                "fill_equilibrium", "first_bad_cell", "_sem_sum", "_sample")
# (the smoke profile's inflow is the default synthetic-eddy one, `_sem_sum`; the calm profile's
# Fourier-mode kernel `_modes_sum` is serial and, like every simulate kernel, built without fastmath)


def _cache_event(log: str, event: str, kernel: str) -> bool:
    """Whether numba's cache log (NUMBA_DEBUG_CACHE) has ``event`` for ``kernel``'s cache file."""
    return any(event in line and f".{kernel}-" in line for line in log.splitlines())


@pytest.fixture(scope="module")
def host_cold_case(tmp_path_factory):
    """A cold-cache run on the host CPU target (default thread count): files, log, its cache dir."""
    tmp = tmp_path_factory.mktemp("det")
    config = _tiny_profile(tmp)
    cache = tmp / "numba-cache"
    files, log = _simulate_subprocess(config, tmp / "cold", cache)
    return config, cache, files, log


@pytest.mark.slow
def test_simulate_cold_cache_equals_warm_cache_and_one_thread(host_cold_case, tmp_path):
    """Bit for bit: a cold-cache run, a warm-cache run of the same cache dir (2 threads) and a
    warm-cache run on 1 thread write the same case files. The logs prove which run compiled and
    which loaded every simulate kernel."""
    config, cache, cold, cold_log = host_cold_case
    warm, warm_log = _simulate_subprocess(config, tmp_path / "warm", cache, NUMBA_NUM_THREADS="2")
    one, _ = _simulate_subprocess(config, tmp_path / "one", cache, NUMBA_NUM_THREADS="1")
    for kernel in _SIM_KERNELS:
        assert _cache_event(cold_log, "data saved to", kernel), f"{kernel} not compiled in the cold run"
        assert _cache_event(warm_log, "data loaded from", kernel), f"{kernel} not loaded in the warm run"
    assert "data saved to" not in warm_log
    assert sorted(cold) == sorted(warm) == sorted(one) and len(cold) == 5
    for name in cold:
        assert cold[name] == warm[name], f"{name}: cold and warm numba cache differ"
        assert cold[name] == one[name], f"{name}: 1 and 2 threads differ"


@pytest.mark.slow
@pytest.mark.parametrize("cpu", ["haswell", "x86-64"])
def test_simulate_host_cpu_equals_other_cpu_targets(host_cold_case, tmp_path, cpu):
    """Bit for bit: the host-CPU build and a build for another x86-64 target (NUMBA_CPU_NAME, with
    that CPU's own feature set: NUMBA_CPU_FEATURES empty), each in a clean cache. ``haswell``: AVX2 +
    FMA; ``x86-64``: SSE2 only, no FMA. The step kernel's machine code must really differ."""
    import llvmlite.binding as llvm

    config, host_cache, host, _ = host_cold_case
    if llvm.get_host_cpu_name() == cpu:
        pytest.skip(f"the host is {cpu}")
    cache = tmp_path / "numba-cache"
    other, log = _simulate_subprocess(config, tmp_path / "case", cache, NUMBA_CPU_NAME=cpu, NUMBA_CPU_FEATURES="")
    assert _cache_event(log, "data saved to", "_aa_odd_kernel")
    code = [sorted(c.rglob("lattice._aa_odd_kernel-*.nbc")) for c in (host_cache, cache)]
    assert code[0] and code[1] and code[0][0].read_bytes() != code[1][0].read_bytes()
    assert sorted(host) == sorted(other)
    for name in host:
        assert host[name] == other[name], f"{name}: host CPU and {cpu} builds differ"


# --- The noalias jit option (numba internals, lattice.NOALIAS) ---

def _build_step_kernel(**options):
    """A fresh (uncached) build of the odd AA step kernel (the one with neighbour offsets) with its
    production options updated by ``options``, run once on a tiny all-fluid lattice; returns
    (LLVM IR, assembly)."""
    import numba

    opts = {k: v for k, v in lbm._aa_odd_kernel.targetoptions.items() if k != "nopython"}
    kernel = numba.njit(**{**opts, "cache": False, **options})(lbm._aa_odd_kernel.py_func)
    nx = ny = 8
    nz, nyp, pplane = 4, ny + 2, (nx + 2) * (ny + 2)
    a = np.ones(lbm.Q * pplane * nz, np.float32)
    x = np.tile(np.arange(nx), nz)
    runs = ((x + 1) * nyp + 1, np.full(x.size, ny), x * ny, np.arange(nz + 1) * nx)
    kernel(*lbm.aa_views(a, pplane * nz), nyp, pplane, nz, *(r.astype(np.int64) for r in runs), np.float32(0.6),
           np.float32(0.01), np.zeros(nx * ny, np.float32), np.uint64(0))
    sig = kernel.signatures[0]
    return kernel.inspect_llvm(sig), kernel.inspect_asm(sig)


def _packed_float_ops(asm: str) -> int:
    import re

    return len(re.findall(r"\bv(?:add|sub|mul|div|sqrt)ps\b", asm))


@pytest.mark.slow
def test_step_kernel_is_noalias_and_vectorised():
    """Fails if the step kernel's hot loop loses LLVM ``noalias`` on its population pointers or its
    packed (SIMD) float arithmetic, and if the ``noalias`` jit option itself stops taking effect:
    a serial build with it vectorises, one without it stays scalar (the control)."""
    import re

    assert lbm.NOALIAS == {"noalias": True}
    for kernel in (lbm._aa_odd_kernel, lbm._aa_even_kernel, lbm._step_kernel):
        assert kernel.targetoptions.get("noalias") is True
    ir, asm = _build_step_kernel()
    body = [line for line in ir.splitlines() if line.startswith("define") and "parfor_gufunc" in line
            and "@__gufunc__" not in line]
    assert len(body) == 1, "expected one parallel loop body"
    for name in [f"a{q}" for q in range(lbm.Q)]:   # field 4 of a numba array: its data
        assert re.search(rf"ptr noalias [^%,]*%arg\.{name}\.4\b", body[0]), f"{name}: data pointer not noalias"
    assert _packed_float_ops(asm) > 100
    _, serial = _build_step_kernel(parallel=False)
    _, plain = _build_step_kernel(parallel=False, noalias=False)
    assert _packed_float_ops(serial) > 100, "the noalias jit option no longer makes the loop vectorise"
    assert _packed_float_ops(plain) == 0, "control: without noalias the serial loop should stay scalar"


def test_wale_row_loop_is_vectorised():
    """Fails if the WALE gradient pass's row loop (``lattice._wale_row``) goes back to scalar code,
    which made the WALE pass 3.9× slower (4× the LBM step): its fresh build must use packed float
    arithmetic, and give the same bits as the per-cell formula on a random field."""
    import numba

    opts = {k: v for k, v in lbm._wale_row.targetoptions.items() if k != "nopython"}
    row = numba.njit(**{**opts, "cache": False})(lbm._wale_row.py_func)
    rng = np.random.default_rng(3)
    nx, ny, nz = 3, 40, 3
    u = [rng.normal(size=nx * ny * nz).astype(np.float32) for _ in range(3)]
    solid = (rng.random(nx * ny * nz) < 0.1).astype(np.uint8)
    cw2 = np.float32(0.25)
    got = np.zeros(nx * ny * nz, np.float32)
    plane = nx * ny
    row(*u, solid, np.uint64(plane + ny), ny, np.uint64(ny), np.uint64(ny), False, False, np.uint64(ny),
        np.uint64(2 * plane + ny), cw2, got)
    sig = row.signatures[0]
    assert _packed_float_ops(row.inspect_asm(sig)) > 50, "the WALE row loop is no longer vectorised"
    full = np.zeros_like(got)
    lbm.wale_viscosity(*u, solid, nx, ny, nz, cw2, full)
    sl = slice(plane + ny, plane + 2 * ny)    # the middle row (x = 1, z = 1) of the full pass
    assert np.array_equal(got[sl].view(np.uint32), full[sl].view(np.uint32))
    assert (got[sl][solid[sl] == 1] == 0).all() and (got[sl][solid[sl] == 0] > 0).all()


def test_noalias_fallback_warns_when_numba_internals_change():
    """With numba's option hook gone, importing lattice warns and builds without the option."""
    import subprocess
    import sys

    code = ("import warnings, numba.core.options as o; del o._mapping\n"
            "with warnings.catch_warnings(record=True) as w:\n"
            "    warnings.simplefilter('always')\n"
            "    from urbannav_cli.simulate import lattice\n"
            "print(lattice.NOALIAS, 'noalias' in lattice._aa_odd_kernel.targetoptions, [str(x.message) for x in w])")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.startswith("{} False") and "no usable noalias flag" in proc.stdout, proc.stdout


# --- WALE subgrid model (simulate.sgs_model: wale) ---

def _wale_reference(g: np.ndarray, cw: float) -> float:
    """WALE ν_t (float64) of one velocity gradient g[i, j] = ∂u_i/∂x_j (Nicoud & Ducros 1999)."""
    s = 0.5 * (g + g.T)
    g2 = g @ g
    sd = 0.5 * (g2 + g2.T) - np.trace(g2) / 3 * np.eye(3)
    sdsd, ss = (sd * sd).sum(), (s * s).sum()
    den = ss ** 2.5 + sdsd ** 1.25
    return 0.0 if den == 0 else cw ** 2 * sdsd ** 1.5 / den


def _wale_on(u_of_xyz, nx=10, ny=8, nz=6, solid=None, cw=0.5):
    """ν_t (nz, nx, ny) of lattice.wale_viscosity for u = u_of_xyz(x, y, z) at the cell centres."""
    z, x, y = np.meshgrid(np.arange(nz) + 0.5, np.arange(nx) + 0.5, np.arange(ny) + 0.5, indexing="ij")
    u = [np.ascontiguousarray(np.broadcast_to(c, x.shape), np.float32).ravel() for c in u_of_xyz(x, y, z)]
    solid = np.zeros(x.size, np.uint8) if solid is None else solid.ravel().astype(np.uint8)
    nu = np.full(x.size, np.nan, np.float32)
    lbm.wale_viscosity(*u, solid, nx, ny, nz, np.float32(cw ** 2), nu)
    return nu.reshape(nz, nx, ny)


def test_wale_vanishes_for_pure_shear_at_the_ground_and_a_building():
    """Pure shear u = (a y, 0, 0) over the no-slip ground (wall at y = 0), and pure shear towards a
    building wall, give ν_t = 0 at every node, wall neighbours included (WALE's near-wall property,
    where Smagorinsky's ν_t ∝ |S| is not zero)."""
    nu = _wale_on(lambda x, y, z: (0.01 * y, 0 * y, 0 * y))
    assert np.all(nu == 0.0)
    # u_z = a (x - x_wall) in front of a solid block whose face is at x = 6 (cells 6.. are solid).
    nx, ny, nz = 10, 8, 6
    solid = np.zeros((nz, nx, ny), bool)
    solid[:, 6:, :] = True
    nu = _wale_on(lambda x, y, z: (0 * x, 0 * x, np.where(x < 6, 0.01 * (6 - x), 0.0)), solid=solid)
    assert np.all(nu[~solid] == 0.0) and np.all(nu[solid] == 0.0)


def test_wale_equals_analytic_value_for_rotation_and_linear_fields():
    """Solid-body rotation about z, u = ω ẑ × r: ν_t = Cw² (2/3)^{1/4} ω at interior nodes (WALE
    does not vanish in pure rotation; Sd:Sd = 2ω⁴/3, S = 0). A random linear field u = G x: interior
    nodes equal the float64 formula for G (one-sided differences are exact on linear fields)."""
    w, cw = 0.02, 0.5
    nu = _wale_on(lambda x, y, z: (-w * (y - 4), w * (x - 5), 0 * z), cw=cw)
    interior = nu[:, 1:-1, 1:-1]
    np.testing.assert_allclose(interior, cw ** 2 * (2 / 3) ** 0.25 * w, rtol=1e-5)
    rng = np.random.default_rng(3)
    for _ in range(3):
        g = rng.normal(scale=0.01, size=(3, 3))
        nu = _wale_on(lambda x, y, z, g=g: tuple(g[i, 0] * x + g[i, 1] * y + g[i, 2] * z for i in range(3)), cw=cw)
        # z is periodic, so only planes whose z-neighbours do not wrap are linear there
        np.testing.assert_allclose(nu[1:-1, 1:-1, 1:-1], _wale_reference(g, cw), rtol=2e-4)


def test_wale_sees_grid_scale_modes_that_central_differences_miss():
    """An odd-even (k = π) mode u_x = U + a (−1)^x on a uniform stream: its central differences are 0
    (the blind spot that let WALE blow up at Re_h = 10⁴, h/32), but the one-sided gradients that
    lattice.wale_viscosity averages over are ±2a (−1)^x along x, so ν_t = WALE(diag(2a, 0, 0)) > 0
    at every node off the inlet/outlet faces and the ground row (where the wall's shear adds in);
    the smooth uniform stream alone still gives 0."""
    a, cw = 0.003, 0.5
    checker = lambda x, y, z: (0.08 + a * (-1.0) ** np.floor(x), 0 * y, 0 * z)   # noqa: E731
    x = np.arange(10) + 0.5
    u = 0.08 + a * (-1.0) ** np.floor(x)
    assert np.all(u[2:] - u[:-2] == 0.0)                  # central differences see nothing
    nu = _wale_on(checker, cw=cw)
    g = np.diag([2 * a, 0.0, 0.0])
    np.testing.assert_allclose(nu[:, 1:-1, 1:], _wale_reference(g, cw), rtol=1e-4)   # y = 0: the wall's shear too
    assert np.all(_wale_on(lambda x, y, z: (0.08 + 0 * x, 0 * y, 0 * z)) == 0.0)


def test_wale_run_is_stable_and_differs_from_smagorinsky():
    """The smoke case with sgs_model wale: 150 steps bounded, a different flow from Smagorinsky's,
    ν_t ≥ 0 everywhere, 0 in solids, positive somewhere."""
    cfg = load_config(SMOKE, overrides={"simulate": {"sgs_model": "wale"}})
    spec = lattice_spec(cfg)
    run = LBMRun(spec, make_inflow(cfg, spec))
    smag = LBMRun(lattice_spec(load_config(SMOKE)), make_inflow(cfg, spec))
    run.advance(150)
    smag.advance(150)
    run.update_macroscopic()
    run.check()
    assert np.abs(run.rho[spec.solid == 0] - 1).max() < 0.05
    assert not np.array_equal(run.f, smag.f)
    run.update_wale_viscosity()
    nu = run.nu_t
    assert np.all(nu >= 0) and np.all(nu[spec.solid == 1] == 0) and nu.max() > 0


@pytest.mark.parametrize("override, message", [
    ({"u_lattice": 0.2}, r"simulate\.u_lattice=0\.2: .*above the solver's 0\.35 \(Mach limit\); use u_lattice <= 0\.0875"),
    ({"re_h": 1.0e7}, r"simulate\.re_h=1e\+07: tau0 - 1/2 = 1\.9e-07 at cells_per_h=8.* below 3e-06, where float32"),
    ({"re_h": 3000.0, "smagorinsky": 0.0}, r"simulate\.re_h=3000: the cell Reynolds number re_h/cells_per_h = 375 is "
                                           r"above 125, .*\(simulate\.smagorinsky = 0\); "
                                           r"use a subgrid model or cells_per_h >= 24"),
    ({"re_h": 3000.0, "sgs_model": "wale", "wale_cw": 0.0}, r"cell Reynolds number .*\(simulate\.wale_cw = 0\)"),
])
def test_limits_fail_before_the_run_with_file_and_key(tmp_path, override, message):
    """A Mach number, τ0 or no-model cell Reynolds number the solver cannot hold: one-line error
    naming the file, the key and the limit; exit 1 before any step (no case, no partial folder)."""
    res, bad, out = simulate_with_override(tmp_path, {"simulate": override})
    assert res.exit_code == 1
    text = str(res.exception)
    assert "\n" not in text and str(bad) in text
    import re

    assert re.search(message, text), text
    assert not out.exists() and not partial_dir(out).exists()


def test_limits_pass_for_the_shipped_profiles():
    """The default, smoke and every config/*.yaml and config/regimes/*.yaml profile load and pass the
    limits (and the WALE variant of the default at Re_h = 1e4 on h/32)."""
    for path in [None, *sorted((SMOKE.parent).glob("*.yaml")), *sorted((SMOKE.parent / "regimes").glob("*.yaml"))]:
        lattice_spec(load_config(path))
    lattice_spec(load_config(None, overrides={"simulate": {"cells_per_h": 32, "element_cells": 8, "re_h": 1.0e4,
                                                           "sgs_model": "wale"}}))


# ---- synthetic-eddy inflow (issue 11) --------------------------------------------------------------

def _sem_inflow(seed, n=16):
    """The default profile's sem inflow on an h/``n`` inlet plane (3 h x 2 h)."""
    from urbannav_cli.simulate.inflow import make_inflow as make_inflow_for

    cfg = load_config(None, overrides={"simulate": {"cells_per_h": n, "element_cells": 4, "seed": seed}})
    assert cfg["simulate"]["inflow_model"] == "sem"
    return make_inflow_for(cfg, lattice_spec(cfg))


def _sem_series(inflow, times):
    return np.stack([inflow.velocity(t).copy() for t in times])             # (T, ny, nz, 3)


def test_sem_inflow_reproduces_target_mean_and_reynolds_stresses():
    """Over 150 h/U∞ the sem inlet has the log-law mean and the target (uu, vv, ww, uv) stresses
    at every height band (a Lund-scaled SEM has unit-variance, uncorrelated u*)."""
    inflow = _sem_inflow(0)
    y = (np.arange(inflow.shape[0]) + 0.5) / 16
    u = _sem_series(inflow, np.arange(0.0, 150.0, 0.05))
    mean = u.mean(axis=(0, 2))                                                 # (ny, 3)
    np.testing.assert_allclose(mean[:, 0], inflow.mean, atol=0.02)
    f = u - u.mean(axis=0)
    for lo, hi in ((0.1, 0.6), (0.6, 1.2), (1.2, 2.4)):
        band = (y > lo) & (y < hi)
        got = [np.mean(f[..., a][:, band] * f[..., b][:, band]) for a, b in ((0, 0), (1, 1), (2, 2), (0, 1))]
        want = inflow.target_stress[band].mean(axis=0)
        np.testing.assert_allclose(got[:3], want[:3], rtol=0.15, err_msg=f"normal stresses, y in ({lo}, {hi})")
        np.testing.assert_allclose(got[3], want[3], rtol=0.35, err_msg=f"shear stress, y in ({lo}, {hi})")
    # The level follows the literature value: sigma_u / U = inflow_ti at y = inflow_ti_height = h.
    j = int(np.argmin(np.abs(y - 1.0)))
    assert np.sqrt(inflow.target_stress[j, 0]) / inflow.mean[j] == pytest.approx(0.18, rel=0.03)


def test_sem_inflow_same_seed_same_bits_other_seed_independent_and_equivalent():
    times = np.arange(0.0, 240.0, 0.05)
    a, a2, b = _sem_inflow(0), _sem_inflow(0), _sem_inflow(1)
    # Same seed: the same bits at any time, whatever was evaluated before (velocity(t) has no state).
    for t in (0.0, 7.3, 239.95):
        assert np.array_equal(a.velocity(t), a2.velocity(t))
    b.velocity(50.0)
    ua, ub = _sem_series(a, times), _sem_series(b, times)
    assert np.array_equal(ua[::97], _sem_series(a2, times[::97]))
    # Another seed: a different field, uncorrelated with the first ...
    fa, fb = ua - ua.mean(0), ub - ub.mean(0)
    corr = np.mean(fa[..., 0] * fb[..., 0]) / np.sqrt(np.mean(fa[..., 0] ** 2) * np.mean(fb[..., 0] ** 2))
    assert not np.array_equal(ua, ub) and abs(corr) < 0.05
    # ... with the same statistics: mean u profiles within 0.025 U∞ (each estimate is ±0.015: the
    # eddies are large), rms profiles within 10 %.
    np.testing.assert_allclose(ua[..., 0].mean(axis=(0, 2)), ub[..., 0].mean(axis=(0, 2)), atol=0.025)
    y = (np.arange(a.shape[0]) + 0.5) / 16
    core = (y > 0.1) & (y < 2.4)
    for c in range(3):
        np.testing.assert_allclose(fa[..., c][:, core].std(axis=(0, 2)), fb[..., c][:, core].std(axis=(0, 2)), rtol=0.10)


def test_sem_inflow_restart_continues_bit_for_bit():
    """velocity(t) is a pure function of t, so a run resumed at a restart sees the same inlet."""
    inflow = _sem_inflow(3)
    late = inflow.velocity(40.0).copy()
    fresh = _sem_inflow(3)
    assert np.array_equal(fresh.velocity(40.0), late)


@pytest.mark.parametrize("override, message", [
    ({"inflow_z0": 4.0}, "simulate.inflow_z0"),
    ({"inflow_ti_height": 3.5}, "simulate.inflow_ti_height"),
    ({"inflow_stress_ratios": [0.5, 1.0, 1.0]}, "simulate.inflow_stress_ratios"),
])
def test_bad_sem_config_fails_with_file_and_key(tmp_path, override, message):
    res, bad, out = simulate_with_override(tmp_path, {"simulate": override})
    assert res.exit_code == 1
    assert message in str(res.exception)
    assert not out.exists() and not partial_dir(out).exists()


def test_calm_profile_is_the_pre_issue_11_flow():
    calm = load_config(Path(__file__).resolve().parents[1] / "config" / "calm.yaml")
    sim = calm["simulate"]
    assert calm["profile"] == "calm" and calm["paths"]["data"] == "data/calm"
    assert (sim["inflow_model"], sim["cells_per_h"], sim["re_h"], sim["sgs_model"]) == ("fourier", 16, 1000.0, "smagorinsky")
    assert lattice_spec(calm).shape == (112, 48, 32)
