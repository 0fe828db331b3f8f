"""timeseries.nc written from a Series (h5py directly, no xarray) is the file xarray writes."""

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


def _attr(value, f):
    """An attribute comparable across files: references as the names they point to."""
    if isinstance(value, np.ndarray) and value.dtype.names:  # REFERENCE_LIST: (dataset, dimension index)
        return sorted((f[ref].name, int(i)) for ref, i in value.tolist())
    if isinstance(value, np.ndarray) and value.dtype == object:  # DIMENSION_LIST: the scales of each axis
        return [[f[ref].name for ref in axis] for axis in value]
    if isinstance(value, (np.ndarray, np.generic)):
        return value.dtype.str, np.shape(value), repr(np.asarray(value).tolist())
    return type(value).__name__, value


def _layout(path):
    """Every object of a netCDF-4 file: dtype, shape, chunks, filters, fill value, creation-order
    flags, attributes (dimension ids as the names of their dimensions) and values; and the root's
    attributes (_NCProperties only present: it names the writer)."""
    with h5py.File(path, "r") as f:
        dim_name = {int(d.attrs["_Netcdf4Dimid"]): k for k, d in f.items() if "CLASS" in d.attrs}
        objects = {"/": ({k: _attr(v, f) for k, v in f.attrs.items() if k != "_NCProperties"},
                         "_NCProperties" in f.attrs)}
        for k, d in f.items():
            attrs = {a: _attr(v, f) for a, v in d.attrs.items()}
            for a in ("_Netcdf4Dimid", "_Netcdf4Coordinates"):
                if a in d.attrs:
                    attrs[a] = [dim_name[int(i)] for i in np.atleast_1d(d.attrs[a])]
            fill = "nan" if isinstance(d.fillvalue, float) and np.isnan(d.fillvalue) else repr(d.fillvalue)
            objects[k] = (d.dtype.str if d.dtype.kind != "O" else str(h5py.check_string_dtype(d.dtype)), d.shape,
                          d.maxshape, d.chunks, d.compression, d.compression_opts, d.shuffle, fill,
                          d.id.get_create_plist().get_attr_creation_order(), attrs, repr(d[()].tolist()))
        return objects


@pytest.mark.parametrize("compress", [True, False])
def test_series_file_is_the_file_xarray_writes(tmp_path, compress):
    # the file h5py writes directly (results._write_netcdf) against xarray's own (through h5netcdf):
    # every object, property and attribute the same, up to the order of the dimension ids
    series = _series()
    ours = results.write_timeseries(series, tmp_path / "ours", compress=compress)
    ds = series.to_xarray()
    encoding = {name: {"zlib": True, "complevel": 4} for name, var in ds.data_vars.items()
                if compress and var.dtype.kind == "f" and var.size > 64}
    theirs = tmp_path / "theirs.nc"
    ds.to_netcdf(theirs, engine="h5netcdf", encoding=encoding)
    a = xr.load_dataset(ours, engine="h5netcdf")
    b = xr.load_dataset(theirs, engine="h5netcdf")
    assert a.identical(b)
    assert a.identical(ds)  # values, dims, coordinates and attributes round-trip
    assert _layout(ours) == _layout(theirs)


def test_variable_named_as_a_dimension_is_refused(tmp_path):
    bad = results.Series({"time": ("joint", np.zeros(3))}, coords={"joint": ["J1", "J2", "J3"]},
                         attrs={}).merged(results.Series({"x": ("time", np.zeros(2))}))
    with pytest.raises(ValueError, match="'time' is named as a dimension"):
        results.write_timeseries(bad, tmp_path)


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
