"""timeseries.nc written from a Series (h5py directly, no xarray nor h5netcdf) is the file xarray writes."""

from __future__ import annotations

import hashlib

import h5netcdf
import h5py
import numpy as np
import pytest
import xarray as xr

from plfsep_mb.outputs import netcdf, results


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


#: attributes whose presence or place differs across h5netcdf releases and that readers ignore:
#: 1.8 also gives a variable that is not a dimension the _Netcdf4Dimid of its first dimension, 1.9 not
VERSION_DEPENDENT = ("_Netcdf4Dimid",)


def _compared(d, name: str) -> bool:
    """Whether attribute `name` of dataset d is compared across files (not a version-dependent one on a
    dataset that is not a dimension scale)."""
    return name != "_NCProperties" and not (name in VERSION_DEPENDENT and "CLASS" not in d.attrs)


def _layout(path):
    with h5py.File(path, "r") as f:
        return {k: (d.dtype.str if d.dtype.kind != "O" else "O", d.shape, d.chunks, d.compression,
                    d.compression_opts, sorted(a for a in d.attrs if a not in ("DIMENSION_LIST", "REFERENCE_LIST")
                                               and _compared(d, a)))
                for k, d in f.items()}


def _value(f, v):
    """An attribute value comparable across files (object references as the names they point to)."""
    if isinstance(v, h5py.Reference):
        return f[v].name
    if isinstance(v, np.ndarray) and (v.dtype.kind == "O" or v.dtype.names):
        return [_value(f, x) for x in (v.tolist() if v.dtype.names else v.flat)]
    if isinstance(v, (tuple, list)):
        return [_value(f, x) for x in v]
    return (v.dtype.str, v.shape, v.tobytes()) if isinstance(v, np.ndarray) else repr(v)


def _attributes(f, obj):
    """The compared attributes, by name (the order they are stored in differs across h5netcdf releases)."""
    ids = {name: obj.attrs.get_id(name) for name in obj.attrs if _compared(obj, name)}
    return sorted((name, a.get_type().get_class(), a.shape, str(a.dtype), _value(f, obj.attrs[name]))
                  for name, a in ids.items())


def _structure(path):
    """Every HDF5 object in link order: type, shape, chunks, filters, fill value, storage, data digest and
    the attributes by name (the dimension scales' references resolved to names; `_compared`)."""
    with h5py.File(path, "r") as f:
        rows = [("/", _attributes(f, f))]
        for name, d in f.items():
            p = d.id.get_create_plist()
            data = d[()]
            raw = repr(data.tolist()).encode() if data.dtype.kind == "O" else data.tobytes()
            rows.append((name, d.shape, d.maxshape, str(d.dtype), d.id.get_type().get_size(), d.chunks, p.get_layout(),
                         [p.get_filter(i)[:3] for i in range(p.get_nfilters())], p.get_attr_creation_order(),
                         repr(d.fillvalue), d.id.get_storage_size(), hashlib.sha1(raw).hexdigest(), _attributes(f, d)))
    return rows


def _h5netcdf_file(series: results.Series, path, compress: bool):
    """The file h5netcdf's own API makes of the same encoded variables, coordinates first (the writer
    of session 7)."""
    entries = [(name, *netcdf.encoded(path, name, *e, compress=False)) for name, e in series.coords.items()]
    entries += [(name, *netcdf.encoded(path, name, *e, compress=compress)) for name, e in series.variables.items()]
    sizes = {}
    for _, dims, values, *_ in entries:
        sizes.update((d, n) for d, n in zip(dims, values.shape) if d not in sizes)
    with h5netcdf.File(path, "w") as f:
        f.dimensions = sizes
        for name, dims, values, dtype, fill, options, attrs in entries:
            f.create_variable(name, dims, dtype, data=values, fillvalue=fill, **options).attrs.update(attrs)
        f.attrs.update(series.attrs)
    return path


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


@pytest.mark.parametrize("compress", [True, False])
def test_file_is_h5netcdfs_object_for_object(tmp_path, monkeypatch, compress):
    """netcdf.write makes the file of h5netcdf's own API object for object (floats of more than 64 values
    compressed, strings, booleans, int8 and int32; and a size-0 dimension, which h5netcdf makes
    unlimited and chunks): the same datasets, data, chunks, filters, fill values, storage and attributes
    (`_compared`). With h5netcdf 1.8, whose calls it makes, and its provenance string, byte for byte."""
    monkeypatch.setattr(netcdf, "_provenance", lambda: f"version=2,h5netcdf={h5netcdf.__version__},"
                        f"hdf5={h5py.version.hdf5_version},h5py={h5py.__version__}")
    rng = np.random.default_rng(5)
    series = _series().merged(results.Series(  # many chunks each (the order they reach the file matters)
        {"track": (("sample", "joint", "xyz"), rng.normal(size=(4000, 3, 3)).cumsum(axis=0), {"units": "m"}),
         "track_rate": (("sample", "joint"), np.cumsum(rng.normal(size=(4000, 3)), axis=0))},
        coords={"joint": ["J1", "J2", "J3"], "xyz": ["x", "y", "z"]}))
    empty = results.Series({"events": (("event", "joint"), np.zeros((0, 3)), {"units": "s"}),
                            "event_count": ("event", np.zeros(0, dtype=np.int32))},
                           coords={"event": ("event", np.zeros(0), {"units": "s"}), "joint": ["J1", "J2", "J3"]})
    for k, s in enumerate((series, series.merged(empty))):
        ours = results.write_timeseries(s, tmp_path / f"ours{k}", compress=compress)
        theirs = _h5netcdf_file(s, tmp_path / f"theirs{k}.nc", compress)
        assert _structure(ours) == _structure(theirs)
        if h5netcdf.__version__.startswith("1.8."):
            assert ours.read_bytes() == theirs.read_bytes()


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


def test_chunks_deflated_ahead_make_the_same_file(tmp_path):
    """netcdf.Deflation (chunks deflated on a second thread before the write, as a run does while it
    certifies its clearance) gives the file of the write that compresses through HDF5's filter, byte
    for byte: zlib's stream is HDF5's, the edge chunks padded with NaN as HDF5 pads them; a variable
    whose array is not the one deflated is compressed by the write itself."""
    rng = np.random.default_rng(8)
    series = _series().merged(results.Series(
        {"track": (("sample", "joint", "xyz"), rng.normal(size=(3001, 3, 3)).cumsum(axis=0), {"units": "m"}),
         "track_rate": (("sample", "joint"), rng.normal(size=(3001, 3)))},   # (3001: partial edge chunks)
        coords={"joint": ["J1", "J2", "J3"], "xyz": ["x", "y", "z"]}))
    plain = results.write_timeseries(series, tmp_path / "plain")
    deflation = netcdf.Deflation(series.variables)
    assert {"track", "track_rate", "pressure"} <= set(deflation._jobs)
    ahead = results.write_timeseries(series, tmp_path / "ahead", deflation=deflation)
    assert ahead.read_bytes() == plain.read_bytes()
    assert deflation.chunks("track", np.array(series.variables["track"][1])) is None   # a copy: not used
    with h5py.File(ahead, "r") as f:
        assert f["track"].compression == "gzip" and f["track"].chunks != f["track"].shape
        assert np.array_equal(f["track"][()], series.variables["track"][1])


def test_a_failed_deflation_falls_back_to_hdf5s_filter(tmp_path, monkeypatch):
    """A Deflation job that raised (e.g. h5py's private chunk guess gone) costs the write its
    shortcut, not the file: the file is the plain write's, byte for byte."""
    series = _series()
    plain = results.write_timeseries(series, tmp_path / "plain")

    def broken(values, fill):
        raise MemoryError("deflation")
    monkeypatch.setattr(netcdf, "deflated_chunks", broken)
    deflation = netcdf.Deflation(series.variables)
    assert deflation._jobs   # jobs were made, and each raised
    ahead = results.write_timeseries(series, tmp_path / "ahead", deflation=deflation)
    assert ahead.read_bytes() == plain.read_bytes()
