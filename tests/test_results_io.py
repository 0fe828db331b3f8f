"""timeseries.nc written from a Series (h5netcdf directly, no xarray) is the file xarray writes."""

from __future__ import annotations

import h5py
import numpy as np
import pytest
import xarray as xr

from plfsep_mb.outputs import results


def _series() -> results.Series:
    rng = np.random.default_rng(3)
    t = np.linspace(0.0, 0.01, 101)
    return results.Series(
        {
            "phase": ("time", (t > 0.005).astype(np.int8)),
            "pressure": (("time", "joint"), rng.normal(size=(101, 3)), {"units": "Pa", "note": "a note"}),
            "small": ("joint", np.array([1.0, np.nan, 3.0]), {"units": "m"}),
            "faces": (("face", "corner"), rng.integers(0, 9, size=(5, 3)).astype(np.int32)),
            "flag": ("joint", np.array([True, False, True])),
            "pair_name": ("pair", ["S1-S2", "S1-booster"]),
        },
        coords={"time": ("time", t, {"units": "s"}), "joint": ["J1", "J2", "J3"], "pair": ["a", "b"]},
        attrs={"case": "synthetic", "strands": 3, "case_json": "{}"},
    )


def _layout(path):
    with h5py.File(path, "r") as f:
        return {k: (d.dtype.str if d.dtype.kind != "O" else "O", d.shape, d.chunks, d.compression,
                    d.compression_opts, sorted(a for a in d.attrs if a not in ("DIMENSION_LIST", "REFERENCE_LIST")))
                for k, d in f.items()}


def test_series_file_is_the_file_xarray_writes(tmp_path):
    series = _series()
    ours = results.write_timeseries(series, tmp_path / "ours")
    ds = series.to_xarray()
    encoding = {name: {"zlib": True, "complevel": 4} for name, var in ds.data_vars.items()
                if var.dtype.kind == "f" and var.size > 64}
    theirs = tmp_path / "theirs.nc"
    ds.to_netcdf(theirs, engine="h5netcdf", encoding=encoding)
    a = xr.load_dataset(ours, engine="h5netcdf")
    b = xr.load_dataset(theirs, engine="h5netcdf")
    assert a.identical(b)
    assert a.identical(ds)  # values, dims, coordinates and attributes round-trip
    assert _layout(ours) == _layout(theirs)  # dtypes, chunks, compression, attribute names


def test_dataset_round_trip_and_lazy_result(tmp_path):
    series = _series()
    res = results.Result({"case": "synthetic"}, series)
    assert res.series is series  # no xarray needed to save it
    ds = res.dataset
    assert isinstance(ds, xr.Dataset) and res.dataset is ds
    results.write_timeseries(ds, tmp_path)  # a Dataset (e.g. a loaded, edited run) is written the same way
    assert xr.load_dataset(tmp_path / results.TIMESERIES_FILE, engine="h5netcdf").identical(ds)


def test_merged_series_refuses_different_coordinates():
    a = _series()
    b = results.Series({"x": ("joint", np.zeros(3))}, coords={"joint": ["J1", "J2", "J9"]})
    with pytest.raises(ValueError, match="coordinate 'joint' differs"):
        a.merged(b)
    c = results.Series({"x": ("joint", np.zeros(3))}, coords={"joint": ["J1", "J2", "J3"]})
    assert set(a.merged(c).variables) == set(a.variables) | {"x"}


def test_dimension_size_mismatch_names_the_variable(tmp_path):
    bad = results.Series({"x": ("time", np.zeros(4))}, coords={"time": ("time", np.zeros(5))})
    with pytest.raises(ValueError, match="dimension 'time' of 'x' has 4 values, expected 5"):
        results.write_timeseries(bad, tmp_path)
