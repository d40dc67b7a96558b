"""scripts/validate_cube.py: the published channel setup (inflow on the measured approach flow,
upper wall, Reynolds number) and the reattachment-length estimator."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np

from urbannav_cli.simulate.solver import lattice_spec

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "validate_cube.py"


def _script():
    spec = importlib.util.spec_from_file_location("validate_cube", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_cube_channel_has_an_upper_wall_and_the_experiments_reynolds_number():
    """The lattice has a solid slab above y = 2 H over the whole box (the channel's upper wall) and
    the cube; Re on U_max is the experiment's U_b H/ν = 4e4 over the measured U_b/U_max."""
    v = _script()
    exp = v.load_experiment()
    ratio = v.bulk_ratio(exp)
    assert 0.85 < ratio < 0.92
    spec = lattice_spec(v.case_config(8, v.RE_BULK / ratio))
    nx, ny, nz = spec.shape
    solid = spec.solid.reshape(nz, nx, ny).astype(bool)
    y = spec.node_coords(1)
    assert solid[:, :, y > v.WALL_TOP].all() and not solid[:, :, y < v.WALL_TOP].all()
    assert solid.sum() == (y > v.WALL_TOP).sum() * nx * nz + 8 * 8 * 8      # slab + the H³ cube (8 cells a side)
    np.testing.assert_allclose(spec.re_h * ratio, 4.0e4)


def test_channel_inflow_reproduces_the_measured_approach_flow():
    """Mean U and σ_u of the synthetic inflow over 40 H/U at the inlet nodes match the workshop's
    x/H = -3 profile (0 inside the upper wall), and u'v' changes sign at the centre line."""
    v = _script()
    exp = v.load_experiment()
    spec = lattice_spec(v.case_config(8, 4.5e4))
    inflow = v.channel_inflow(spec, exp)
    y = spec.node_coords(1)
    ye, ue, re_ = exp[-3.0]
    samples = np.stack([inflow.velocity(t).copy() for t in np.arange(0.0, 40.0, 0.1)])   # (nt, ny, nz, 3)
    mean = samples[..., 0].mean(axis=(0, 2))
    rms = samples[..., 0].std(axis=(0, 2))
    uv = ((samples[..., 0] - mean[None, :, None]) * samples[..., 1]).mean(axis=(0, 2))
    inside = (y > ye[0]) & (y < ye[-1])
    np.testing.assert_allclose(mean[inside], np.interp(y[inside], ye, ue), atol=0.01)
    np.testing.assert_allclose(rms[inside], np.interp(y[inside], ye, re_), atol=0.012)
    assert np.all(samples[:, y > v.WALL_TOP] == 0.0)
    assert uv[y < 0.5].max() < 0 < uv[(y > 1.5) & (y < v.WALL_TOP)].min()


def test_reattachment_length_is_the_end_of_the_main_reversed_run():
    """X_R from the first-row mean u: the zero crossing ending the longest reversed run that starts
    within 1 H of the rear face (x = 1), with short positive gaps merged; a lee-corner spot and a
    reversed patch far downstream do not count."""
    v = _script()
    x = np.linspace(-2.0, 8.0, 1001)
    u = np.where((x > 1.05) & (x < 3.2), -0.2, 0.3)
    u[(x > 2.0) & (x < 2.1)] = 0.05                  # noisy gap inside the bubble: merged
    u[(x > 5.0) & (x < 5.5)] = -0.1                  # far-downstream patch: not the main bubble
    xr = v.reattachment_length(x, u)
    assert abs(xr - 2.2) < 0.02
