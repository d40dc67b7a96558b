"""The #std writer: exact round trips, Nek5000's byte layout, GLL points, series files."""

import numpy as np
import pytest

from urbannav_cli.common.errors import UrbannavError
from urbannav_cli.nek import gll_points, read_series, read_std, write_series, write_std

from nek_samples import IO_TEST, needs_samples


def random_fields(rng, nel, n, ndim):
    lz = n if ndim == 3 else 1
    vec = (nel, ndim, lz, n, n)
    sca = (nel, lz, n, n)
    return dict(coords=rng.standard_normal(vec), velocity=rng.standard_normal(vec),
                pressure=rng.standard_normal(sca), temperature=rng.standard_normal(sca),
                scalars=[rng.standard_normal(sca) for _ in range(3)]), lz


@pytest.mark.parametrize("wdsz", [4, 8])
@pytest.mark.parametrize("big_endian", [False, True])
@pytest.mark.parametrize("ndim", [2, 3])
def test_round_trip_is_exact(tmp_path, wdsz, big_endian, ndim):
    rng = np.random.default_rng(wdsz + 10 * big_endian + ndim)
    nel, n = 7, 4
    fields, lz = random_fields(rng, nel, n, ndim)
    dtype = np.float32 if wdsz == 4 else np.float64
    fields = {k: ([s.astype(dtype) for s in v] if k == "scalars" else v.astype(dtype)) for k, v in fields.items()}
    ids = rng.permutation(nel) + 1
    path = tmp_path / "case0.f00001"
    write_std(path, lx1=n, ly1=n, lz1=lz, time=1.25, istep=42, element_ids=ids, wdsz=wdsz,
              big_endian=big_endian, **fields)
    got = read_std(path)
    assert got.header.rdcode == "XUPTS03"
    assert (got.header.wdsz, got.header.big_endian, got.header.istep, got.header.ndim) == (wdsz, big_endian, 42, ndim)
    assert got.time == 1.25
    np.testing.assert_array_equal(got.element_ids, ids)
    for key in ("coords", "velocity", "pressure", "temperature"):
        assert getattr(got, key).dtype == dtype
        np.testing.assert_array_equal(getattr(got, key), fields[key])
    np.testing.assert_array_equal(got.scalars, np.stack(fields["scalars"], axis=1))


def test_optional_fields_set_rdcode(tmp_path):
    vel = np.ones((2, 3, 3, 3, 3), np.float32)
    write_std(tmp_path / "u.f00001", lx1=3, ly1=3, lz1=3, time=0.0, istep=0, element_ids=[1, 2], velocity=vel)
    got = read_std(tmp_path / "u.f00001")
    assert got.header.rdcode == "U" and got.coords is None and got.pressure is None
    with pytest.raises(UrbannavError, match="shape"):
        write_std(tmp_path / "bad.f00001", lx1=4, ly1=3, lz1=3, time=0.0, istep=0, element_ids=[1, 2], velocity=vel)
    assert not (tmp_path / "bad.f00001").exists()


@needs_samples
def test_rewriting_a_nek5000_file_reproduces_its_bytes(tmp_path):
    """Everything after the header (tag, map, data, min/max metadata) is byte-identical to Nek5000's."""
    src = IO_TEST / "m12io_test0.f00001"
    f = read_std(src)
    out = tmp_path / "copy0.f00001"
    write_std(out, lx1=6, ly1=6, lz1=6, time=f.time, istep=f.header.istep, element_ids=f.element_ids,
              coords=f.coords, velocity=f.velocity, pressure=f.pressure, temperature=f.temperature,
              scalars=list(np.moveaxis(f.scalars, 1, 0)))
    a, b = src.read_bytes(), out.read_bytes()
    assert len(a) == len(b)
    assert a[132:] == b[132:]
    assert a[:132].split()[:12] == b[:132].split()[:12]


@pytest.mark.parametrize("n", [2, 3, 5, 8, 10])
def test_gll_points_integrate_exactly(n):
    """GLL quadrature with the Lobatto weights is exact for polynomials of degree 2n-3."""
    x = gll_points(n)
    assert x[0] == -1.0 and x[-1] == 1.0 and np.all(np.diff(x) > 0)
    np.testing.assert_array_equal(x, -x[::-1])
    N = n - 1
    p_N = np.polynomial.legendre.legval(x, [0] * N + [1])
    w = 2.0 / (N * (N + 1) * p_N ** 2)
    for deg in range(2 * n - 2):
        exact = (1 - (-1) ** (deg + 1)) / (deg + 1)
        assert abs(np.sum(w * x ** deg) - exact) < 1e-13


def test_series_file_round_trip(tmp_path):
    vel = np.zeros((1, 3, 2, 2, 2))
    for step in (1, 2, 3):
        write_std(tmp_path / f"box0.f{step:05d}", lx1=2, ly1=2, lz1=2, time=0.5 * step, istep=step,
                  element_ids=[1], coords=vel, velocity=vel + step)
    write_series(tmp_path / "box.nek5000", "box%01d.f%05d", 1, 3)
    series = read_series(tmp_path / "box.nek5000")
    np.testing.assert_array_equal(series.times, [0.5, 1.0, 1.5])
    assert series.read(2).velocity[0, 0, 0, 0, 0] == 3.0
