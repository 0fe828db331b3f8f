"""Case files: units to SI, validation, extends, overrides, and the bad-input contract (exit 2)."""

import json
import math
import os
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from plfsep_mb.inputs.case import CaseError, case_to_dict, cases_dir, load_case


def run_cli(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "plfsep_mb.cli", *args], capture_output=True, text=True,
                          cwd=cwd, timeout=120)


def test_builtin_case_converts_units_to_si():
    c = load_case("titan4-flight")
    assert c.fairing.diameter == pytest.approx(200 * 0.0254)
    assert c.fairing.length == pytest.approx(56 * 0.3048)
    written = tomllib.loads((cases_dir() / "titan4-flight.toml").read_text())["joint"]["charge"]["core_load"]  # e.g. "10 gr/ft"
    number, unit = written.split()
    assert unit == "gr/ft"
    assert c.joint.charge.core_load == pytest.approx(float(number) * 64.79891e-6 / 0.3048)  # grain = 64.79891 mg
    assert c.fairing.cone1_half_angle == pytest.approx(math.radians(15))
    assert c.solver.dt == pytest.approx(2e-6)
    assert c.structure.cutoff == pytest.approx(250.0)
    assert c.outputs.stations == pytest.approx([0.0, 52 * 0.0254, 437 * 0.0254, 653 * 0.0254])
    assert len(c.detonators) == 6 and all(d.enabled and d.delay == 0 for d in c.detonators)


def test_force_margin_extends_flight_and_changes_only_strands():
    a = case_to_dict(load_case("titan4-flight"))
    b = case_to_dict(load_case("titan4-force-margin"))
    assert b["joint"]["charge"]["strands"] == 2 and a["joint"]["charge"]["strands"] == 3
    for d in (a, b):
        d["joint"]["charge"].pop("strands")
        d.pop("name")
        d.pop("description")
    assert a == b


def test_set_override_is_validated_like_the_file():
    c = load_case("titan4-flight", ["joint.charge.strands=2", "fairing.diameter=5 m", "detonators.1.enabled=false"])
    assert c.joint.charge.strands == 2 and c.fairing.diameter == 5.0 and not c.detonators[1].enabled
    with pytest.raises(CaseError, match="fairing.diameter"):
        load_case("titan4-flight", ["fairing.diameter=5 kg"])


def write_case(tmp_path, body, name="bad.toml"):
    path = tmp_path / name
    path.write_text('extends = "titan4-flight"\n' + body)
    return path


BAD_INPUTS = {
    "unknown key": ("[fairing]\ncolour = \"red\"\n", ["fairing.colour", "unknown key", "red"]),
    "mass for a length": ("[fairing]\ndiameter = \"5 kg\"\n", ["fairing.diameter", "length", "5 kg"]),
    "negative diameter": ("[fairing]\ndiameter = \"-5 m\"\n", ["fairing.diameter", "> 0", "-5 m"]),
    "bare number": ("[joint.bellows]\nstroke = 30\n", ["joint.bellows.stroke", "with units", "30"]),
    "bellows walls too short": ("[joint.bellows]\ndeveloped_height = \"30 mm\"\n",
                                ["joint.bellows", "developed_height", "stroke + vent_ramp = {reach_mm} mm"]),
    "negative wall thickness": ("[joint.bellows]\nwall_thickness = \"-0.1 mm\"\n",
                                ["joint.bellows.wall_thickness", ">= 0", "-0.1 mm"]),
    "malformed toml": ("[fairing\ndiameter = \"5 m\"\n", ["malformed TOML", "expected valid TOML"]),
}


@pytest.mark.parametrize("label", list(BAD_INPUTS))
def test_bad_case_file_exits_2_with_one_clear_message(tmp_path, label):
    body, needles = BAD_INPUTS[label]
    path = write_case(tmp_path, body)
    res = run_cli("check", str(path))
    assert res.returncode == 2, res.stderr
    assert "Traceback" not in res.stderr + res.stdout
    msg = res.stderr.strip()
    assert len(msg.splitlines()) == 1
    assert str(path) in msg
    b = load_case("titan4-flight").joint.bellows  # the limit the message names follows the case
    for needle in needles:
        assert needle.format(reach_mm=f"{1e3 * (b.initial_height + b.stroke + b.vent_ramp):.2f}") in msg


def test_missing_case_file_exits_2(tmp_path):
    res = run_cli("check", str(tmp_path / "nope.toml"))
    assert res.returncode == 2 and "Traceback" not in res.stderr
    assert "nope.toml" in res.stderr and "no such file" in res.stderr and "expected" in res.stderr


def test_set_on_unknown_key_exits_2():
    res = run_cli("check", "titan4-flight", "--set", "joint.bellows.colour=red")
    assert res.returncode == 2 and "Traceback" not in res.stderr
    assert "joint.bellows.colour" in res.stderr and "unknown key" in res.stderr and "stroke" in res.stderr


def test_check_json_is_the_resolved_case():
    res = run_cli("check", "titan4-force-margin", "--json")
    assert res.returncode == 0, res.stderr
    data = json.loads(res.stdout)
    assert data["joint"]["charge"]["strands"] == 2
    assert data["fairing"]["diameter"] == pytest.approx(5.08)


def test_check_prints_derived_quantities():
    res = run_cli("check", "titan4-flight")
    assert res.returncode == 0, res.stderr
    out = res.stdout
    for needle in ("sector S1 mass", "c.g.", "joint length", "charge mass per joint", "chemical energy per joint"):
        assert needle in out


def test_cases_lists_builtins():
    res = run_cli("cases")
    assert res.returncode == 0
    names = [line.split()[0] for line in res.stdout.splitlines() if line.strip()]
    assert "titan4-flight" in names and "titan4-force-margin" in names


def test_geometry_command_writes_meshes_and_json(tmp_path):
    res = run_cli("geometry", "titan4-flight", "--out", str(tmp_path / "g"))
    assert res.returncode == 0, res.stderr
    for sector in ("S1", "S2", "S3"):
        assert (tmp_path / "g" / f"{sector}.glb").stat().st_size > 1000
        assert (tmp_path / "g" / f"{sector}.stl").stat().st_size > 1000
    data = json.loads((tmp_path / "g" / "geometry.json").read_text())
    assert set(data["joints"]) == {"J1", "J2", "J3"}
    assert set(data["joints"]["J2"]["stations"]) == {"J2@0", "J2@52", "J2@437", "J2@653"}
    assert len(data["gas_cell_centers_s_m"]) == 200


def test_unit_registry_from_pint_disk_cache_converts_alike(tmp_path, monkeypatch):
    """The registry rebuilt from pint's on-disk cache (units.registry) converts every example exactly
    as a registry parsed afresh, and a corrupt cache file falls back to parsing."""
    import pickle

    from plfsep_mb.inputs import units

    examples = [(dim, example) for dim, (_, example) in units.DIMENSIONS.items()]

    def converted():
        return [units.to_si(example, dim) for dim, example in examples]

    monkeypatch.setattr(units, "conversions", lambda: units.Conversions(None))  # every string by pint
    cached_registry = units.registry
    fresh = units.pint.UnitRegistry(autoconvert_offset_to_baseunit=True)
    monkeypatch.setattr(units, "registry", lambda: fresh)
    expected = converted()
    monkeypatch.setattr(units, "registry", cached_registry)
    monkeypatch.setenv("PLFSEP_CACHE", str(tmp_path))
    try:
        for step in ("parsed, cache written", "loaded from the cache", "corrupt cache: parsed again"):
            if step.startswith("corrupt"):
                for f in (tmp_path / "pint").glob("*.pickle"):
                    f.write_bytes(b"not a pickle")
            units.registry.cache_clear()
            assert converted() == expected, step
            assert units.registry().cache_folder == tmp_path / "pint", step
            cache = list((tmp_path / "pint").glob("*.pickle"))
            assert cache and all(pickle.loads(f.read_bytes()) for f in cache), step  # written whole
    finally:
        units.registry.cache_clear()


def test_conversions_kept_on_disk_give_pint_s_floats(tmp_path, monkeypatch):
    """to_si's conversions of an earlier process (units.Conversions) are pint's floats to the bit; an
    error is never kept (pint says it again); an unreadable file counts as empty and is written anew."""
    from plfsep_mb.inputs import units

    examples = [(example, dim) for dim, (_, example) in units.DIMENSIONS.items()] + [("56 ft", "length")]
    path = tmp_path / "to_si.json"
    first = units.Conversions(path)
    monkeypatch.setattr(units, "conversions", lambda: first)
    by_pint = [units.to_si(v, d) for v, d in examples]
    with pytest.raises(units.UnitError):
        units.to_si("5 kg", "length")
    first.save()
    monkeypatch.setattr(units, "_pint_to_si", lambda *a: pytest.fail("converted by pint again"))
    second = units.Conversions(path)
    monkeypatch.setattr(units, "conversions", lambda: second)
    assert [units.to_si(v, d) for v, d in examples] == by_pint  # == on floats: the same bits
    assert not any("5 kg" in k for k in json.loads(path.read_text()))
    path.write_text('{"length:1 m": ')  # cut short
    assert units.Conversions(path).known == {}


def test_a_case_read_before_is_read_without_pint(tmp_path):
    code = ("import sys, json; from plfsep_mb.inputs.case import load_case, case_to_dict; "
            "print(json.dumps([case_to_dict(load_case('titan4-flight-env')), 'pint' in sys.modules]))")
    env = {**os.environ, "PLFSEP_CACHE": str(tmp_path)}
    runs = [json.loads(subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                                      env=env).stdout) for _ in range(2)]
    assert runs[0][1] and not runs[1][1] and runs[0][0] == runs[1][0]


def test_plfsep_run_imports_no_optional_heavy_package():
    """`plfsep run` (the CLI, the runner, the clearance check, the summary tables) imports neither
    xarray/pandas, dask (also not through pint), the study stack (scipy.special), the views
    (matplotlib, trimesh, meshcat), h5netcdf (imported when timeseries.nc is written) nor what only
    builds a modal model (pyfe3d, scipy.sparse, scipy.io): each costs import time on every run
    (benchmarks/bench_run.py)."""
    # pint as a case not read before imports it (units.Conversions)
    code = ("import sys; import plfsep_mb.cli, plfsep_mb.run.runner, plfsep_mb.clearance.run_check, "
            "plfsep_mb.outputs.report, plfsep_mb.inputs.units as u; u._import_pint(); "
            "print(' '.join(sorted(sys.modules)))")
    loaded = set(subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                                cwd=os.path.dirname(__file__)).stdout.split())
    heavy = {"xarray", "pandas", "dask", "distributed", "scipy.special", "matplotlib", "trimesh", "meshcat",
             "plfsep_mb.studies.montecarlo", "h5netcdf", "pyfe3d", "scipy.sparse", "scipy.io"}
    assert not heavy & loaded
    assert "pint" in loaded and "numba" in loaded  # the check sees the real import set
