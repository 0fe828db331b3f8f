"""netCDF-4 files written with h5py alone: the file xarray's `to_netcdf(engine="h5netcdf")` writes.

h5netcdf spends ~2 ms of Python bookkeeping per variable (it re-opens the HDF5 group and datasets
on every attribute it reads or writes); timeseries.nc has ~65. `write` makes the same HDF5 calls in
the same order as h5netcdf 1.8 does, so the file is byte for byte h5netcdf 1.8's, but for the
_NCProperties provenance attribute, which names this writer. Later h5netcdf releases store a few
attributes in another order and give no _Netcdf4Dimid to a variable that is not a dimension (1.9),
which readers ignore: tests/test_results_io.py compares the files of the installed h5netcdf object
by object (datasets, data, chunks, filters, storage, attributes by name; and byte by byte under 1.8),
so a release that changes more fails it. The netCDF-4 conventions it follows:

* every dimension is an HDF5 dimension scale with `_Netcdf4Dimid` (its number, in order of first
  use); a dimension without a coordinate variable is an empty ">f4" dataset whose scale NAME is
  "This is a netCDF dimension but not a netCDF variable." + the size in 10 characters; a size-0
  dimension is unlimited;
* a variable has its dimension scales attached, `_Netcdf4Coordinates` (the dimension numbers) and
  `_Netcdf4Dimid` (its first dimension's); non-string scalar attributes are 1-element arrays;
* floats carry _FillValue NaN (the HDF5 fill value too); the data variables of more than 64 values
  are zlib level 4 (chunks as h5py guesses them); strings are variable-length UTF-8; booleans are
  int8 with the attribute dtype = "bool" (xarray's encoding).

`Deflation` compresses the chunks of such variables ahead of the write on a second thread of low
priority (plfsep_mb.background; zlib releases the GIL), e.g. while a run certifies its clearance:
each chunk, padded at the edges with the fill value as HDF5 pads it, is deflated by Python's zlib,
whose stream is the one HDF5's deflate filter makes (both zlib's compress2 at the level), and
`write` stores it with H5Dwrite_chunk: the same bytes in the same file (tests/test_results_io.py).
"""

from __future__ import annotations

import itertools
import zlib
from pathlib import Path

import numpy as np

from plfsep_mb.background import low_priority_pool

#: the zlib level of the compressed variables (xarray's and h5netcdf's default)
ZLIB_LEVEL = 4

#: the scale name of a dimension without a coordinate variable (netCDF-C's, followed by the size)
NOT_A_VARIABLE = b"This is a netCDF dimension but not a netCDF variable."


def encoded(path: Path, name: str, dims, values, attrs=None, *, compress: bool):
    """(dims, values, dtype, fill value or None, create_dataset options, attrs) of one variable,
    encoded as xarray does (module docstring); `compress`: zlib level 4 if a float of > 64 values."""
    import h5py

    dims = (dims,) if isinstance(dims, str) else tuple(dims)
    values, attrs, options, fill = np.asarray(values), dict(attrs or {}), {}, None
    kind = values.dtype.kind
    if kind == "U":
        values = values.astype(object)
    if kind == "b":
        values, attrs["dtype"] = values.astype(np.int8), "bool"
    elif kind == "f":
        fill = _fill(values)
        if compress and _compressed(values):
            options.update(compression="gzip", compression_opts=ZLIB_LEVEL)
    elif kind not in "iuUO":
        raise TypeError(f"{path}: variable {name!r} has dtype {values.dtype}, which timeseries.nc does not hold")
    dtype = h5py.string_dtype() if values.dtype == object else values.dtype
    if len(dims) != values.ndim:
        raise ValueError(f"{path}: variable {name!r} has {values.ndim} axes, expected {len(dims)} ({dims})")
    return dims, values, dtype, fill, options, attrs


def _compressed(values: np.ndarray) -> bool:
    """Whether a data variable is zlib-compressed (when the file is): a float of more than 64 values."""
    return values.dtype.kind == "f" and values.size > 64


def _fill(values: np.ndarray) -> np.ndarray:
    return np.array(np.nan).astype(values.dtype)


class Deflation:
    """The chunks of the compressed data variables of `variables` ({name: (dims, values[, attrs])}),
    deflated on a background thread from now on (module docstring); `write(..., deflation=)` uses
    them for the same array objects and deflates any other variable itself."""

    def __init__(self, variables: dict):
        pool = low_priority_pool("netcdf-deflate")
        self._jobs = {}
        for name, entry in variables.items():
            values = np.asarray(entry[1])
            if _compressed(values):
                self._jobs[name] = (values, pool.submit(deflated_chunks, values, _fill(values)))
        pool.shutdown(wait=False)   # its thread ends with the last job

    def chunks(self, name: str, values: np.ndarray):
        """deflated_chunks of variable `name` if deflated from this very array, else None (also when
        the deflation failed: the write then compresses it through HDF5's filter, the same file)."""
        job = self._jobs.get(name)
        if job is None or job[0] is not values:
            return None
        try:
            return job[1].result()
        except Exception:   # a finished run is not failed by a shortcut of its write
            return None


def deflated_chunks(values: np.ndarray, fill) -> tuple[tuple, list] | None:
    """(chunk shape, [(chunk offset, zlib stream)]) of a compressed variable as HDF5 stores it (h5py's
    chunk guess; edge chunks padded with the fill value; C order of the chunks), or None if a chunk
    does not shrink (HDF5's filter then decides)."""
    from h5py._hl.filters import guess_chunk

    shape = guess_chunk(values.shape, None, values.dtype.itemsize)
    out = []
    for offset in itertools.product(*(range(0, n, c) for n, c in zip(values.shape, shape))):
        block = values[tuple(slice(o, o + c) for o, c in zip(offset, shape))]
        if block.shape != shape:
            full = np.full(shape, fill, dtype=values.dtype)
            full[tuple(slice(0, n) for n in block.shape)] = block
            block = full
        raw = np.ascontiguousarray(block).tobytes()
        z = zlib.compress(raw, ZLIB_LEVEL)
        if len(z) >= len(raw):
            return None
        out.append((offset, z))
    return shape, out


def write(path: Path, coords: dict, variables: dict, attrs: dict, compress: bool = True,
          deflation: Deflation | None = None) -> None:
    """Write `coords` and `variables` ({name: (dims, values[, attrs])}, coordinates first) and the
    global `attrs` to the netCDF-4 file `path` (module docstring); `compress` False: no zlib;
    `deflation`: chunks deflated before (Deflation)."""
    import h5py

    entries = [(name, *encoded(path, name, *e, compress=False)) for name, e in coords.items()]
    entries += [(name, *encoded(path, name, *e, compress=compress)) for name, e in variables.items()]
    sizes = _dimension_sizes(path, entries)
    for name, dims, *_ in entries:
        if name in sizes and dims != (name,):
            raise ValueError(f"{path}: variable {name!r} is named like a dimension but has dimensions {dims}")
    with h5py.File(path, "w", track_order=True) as f:
        dimids = _dimension_scales(f, sizes)
        for entry in entries:
            chunks = deflation.chunks(entry[0], entry[2]) if deflation is not None and entry[5] else None
            _variable(f, dimids, sizes, *entry, chunks=chunks)
        for key, value in attrs.items():
            _set_attr(f.attrs, key, value)
        provenance = _provenance()
        f.attrs["_NCProperties"] = np.array(provenance, dtype=h5py.string_dtype("ascii", len(provenance)))


def _provenance() -> str:
    """The _NCProperties attribute (netCDF-C reads "version=2" and key=value pairs after it)."""
    import h5py

    return f"version=2,plfsep_mb.outputs.netcdf=1,hdf5={h5py.version.hdf5_version},h5py={h5py.__version__}"


def _dimension_sizes(path, entries) -> dict[str, int]:
    sizes: dict[str, int] = {}
    for name, dims, values, *_ in entries:
        for dim, n in zip(dims, values.shape, strict=True):
            if sizes.setdefault(dim, n) != n:
                raise ValueError(f"{path}: dimension {dim!r} of {name!r} has {n} values, expected {sizes[dim]}")
    return sizes


def _dimension_scales(f, sizes: dict[str, int]) -> dict[str, int]:
    """One placeholder dimension scale per dimension (replaced by its coordinate variable, if any)."""
    from h5py import h5ds

    dimids = {}
    for dimid, (dim, n) in enumerate(sizes.items()):
        ds = f.create_dataset(dim, shape=(n,), dtype=">f4", track_order=True, **({} if n else {"maxshape": (None,)}))
        ds.attrs["_Netcdf4Dimid"] = np.array(dimid, dtype=np.int32)
        h5ds.set_scale(ds.id, NOT_A_VARIABLE + f"{n:10}".encode())
        dimids[dim] = dimid
    return dimids


def _variable(f, dimids, sizes, name, dims, values, dtype, fill, options, attrs, chunks=None) -> None:
    """One variable, with h5netcdf's calls in h5netcdf's order (module docstring); `chunks`: its
    deflated_chunks, stored as they are."""
    from h5py import h5ds

    coordinate = name in dimids
    if coordinate:
        del f[name]  # the placeholder scale; nothing is attached to it yet (coordinates come first)
    maxshape = tuple(None if sizes[d] == 0 else sizes[d] for d in dims)
    if None in maxshape:  # an unlimited (size-0) dimension: chunked, as h5netcdf chunks it
        from h5netcdf.core import _get_default_chunksizes

        options = {**options, "maxshape": maxshape, "chunks": _get_default_chunksizes(values.shape, dtype)}
    ds = f.create_dataset(name, values.shape, dtype=dtype, data=None if chunks else values, fillvalue=fill,
                          track_order=True, **{"chunks": None, **options})
    if chunks and ds.chunks != chunks[0]:
        ds[...] = values   # (deflated for other chunks than h5py chose here: HDF5's filter compresses)
    elif chunks:
        for offset, z in chunks[1]:
            ds.id.write_direct_chunk(offset, z, 0)
    if options:
        ds.id.flush()  # the chunks go to the file now, as h5netcdf's dataset handle is closed here
    a = ds.attrs
    if coordinate:
        a["_Netcdf4Dimid"] = np.array(dimids[name], dtype=np.int32)
        h5ds.set_scale(ds.id, name.encode())
    else:
        for axis, dim in enumerate(dims):
            h5ds.attach_scale(ds.id, f[dim].id, axis)
    if dims:
        a["_Netcdf4Coordinates"] = np.array([dimids[d] for d in dims], dtype=np.int32)
        # netCDF-C sets _Netcdf4Dimid (the first dimension's) on the first write; h5netcdf re-sets
        # a zero one, and none on a variable whose first dimension is unlimited
        if maxshape[0] is not None and not a.get("_Netcdf4Dimid", False):
            a["_Netcdf4Dimid"] = f[dims[0]].attrs["_Netcdf4Dimid"]
    if fill is not None:
        _set_attr(a, "_FillValue", fill.dtype.type(fill))
    for key, value in attrs.items():
        _set_attr(a, key, value)


def _set_attr(attrs, key: str, value) -> None:
    """An attribute as h5netcdf writes it: a non-string scalar as a 1-element array."""
    kind = value.dtype.kind if hasattr(value, "dtype") else np.asarray(value).dtype.kind
    attrs[key] = np.atleast_1d(value) if np.isscalar(value) and kind not in "SU" else value
