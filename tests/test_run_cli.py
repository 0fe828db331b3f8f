"""`plfsep run` end to end: the DESIGN 4 contract of summary.json, the time series, the energy
partition, and no meshcat server left behind."""

import json
import subprocess
import sys

import numpy as np
import pytest
import xarray as xr

from plfsep_mb.outputs.results import validate_summary


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("run") / "flight"
    res = subprocess.run([sys.executable, "-m", "plfsep_mb.cli", "run", "titan4-flight", "--out", str(out),
                          "--set", "solver.t_end=0.5 s"], capture_output=True, text=True, timeout=900)
    assert res.returncode == 0, res.stderr[-3000:]
    return out, res


@pytest.mark.slow
def test_run_writes_the_contract(run_dir):
    out, res = run_dir
    summary = json.loads((out / "summary.json").read_text())
    assert validate_summary(summary) == []
    assert len(summary["sectors"]) == 3 and len(summary["peak_pressure_bar"]) == 12
    clr = summary["clearance"]
    assert clr["min_m"] is not None
    # the run is cut at 0.5 s while sectors are still within reach: the certificate is incomplete
    assert clr["verdict"] == "undetermined" and clr["recontact"] is None and "within reach" in clr["verdict_reason"]
    for name in ("replay.html", "timeseries.nc"):
        assert (out / name).stat().st_size > 10_000
    assert len(list((out / "plots").glob("*.png"))) >= 6
    assert "mean" in res.stdout and "clearance" in res.stdout


@pytest.mark.slow
def test_energy_series_partition_the_charge(run_dir):
    # First law over the whole run: charge = Σ energy sinks + closure error at every sample, and the
    # closure stays small against the energy deposited in the gas (achieved to 0.5 s: 1.5e-5 of it, -11 J
    # of 741 kJ, on the default 24x60 mesh with the rigid nose cap; 2.5e-4 on 24x90 with the free edge:
    # the time-discretisation error of the explicit gas/structure coupling in the stiffer attachment
    # modes; the partition itself holds to 1e-8 J).
    out, _ = run_dir
    ds = xr.load_dataset(out / "timeseries.nc", engine="h5netcdf")
    sinks = [n for n in ds.data_vars if n.startswith("energy_") and n not in ("energy_charge", "energy_closure_error")]
    total = sum(ds[n].values for n in sinks) + ds["energy_closure_error"].values
    assert np.allclose(total, ds["energy_charge"].values, rtol=0, atol=1e-8)
    assert np.nanmax(np.abs(ds["energy_closure_error"].values)) < 1.5e-4 * ds["transfer_gas_initial"].values[-1]


@pytest.mark.slow
def test_no_meshcat_server_left(run_dir):
    res = subprocess.run(["pgrep", "-f", "meshcat.servers.zmqserver"], capture_output=True, text=True)
    assert res.stdout.strip() == ""


@pytest.mark.parametrize("raised, code, said", [(None, 0, ""), (SystemExit(None), 0, ""), (SystemExit(3), 3, ""),
                                                (SystemExit("error: bad"), 1, "error: bad\n")])
def test_the_process_ends_with_the_exit_code_of_main(monkeypatch, capsys, raised, code, said):
    """main_and_exit (the `plfsep` process) ends with sys.exit's code for whatever main() raised, after
    flushing the streams, without the interpreter's teardown (os._exit)."""
    from plfsep_mb import cli

    def main():
        print("table")
        if raised is not None:
            raise raised

    ended = []
    monkeypatch.setattr(cli, "main", main)
    monkeypatch.setattr(cli.os, "_exit", ended.append)
    cli.main_and_exit()
    out = capsys.readouterr()
    assert ended == [code] and out.out == "table\n" and out.err == said
