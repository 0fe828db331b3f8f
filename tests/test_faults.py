"""Located numerical faults (issue 17): a fault injected at a chosen step stops the run with a
SimulationError naming the time, the joint/cell/sector and the quantity; what was computed is written
with "status": "failed" and the message; `plfsep run` exits 3 with one line."""

import json
import re
import sys

import numpy as np
import pytest
import xarray as xr

import plfsep_mb.physics.multibody.model as mbmodel
import plfsep_mb.run.simulate as simulate
from plfsep_mb.inputs.case import load_case
from plfsep_mb.outputs.results import validate_summary
from plfsep_mb.physics.structure.build import modal_model_from_case
from plfsep_mb.run.runner import run_case
from plfsep_mb.run.simulate import SimulationError

# a short push (2 ms of the ~9 ms) and 8 free-flight steps: the faults below land in both phases
SHORT = ["solver.push_t_max=2 ms", "solver.t_end=10 ms"]


@pytest.fixture(scope="module")
def modal():
    return modal_model_from_case(load_case("titan4-flight"))


def inject_in_push(monkeypatch, at_step: int, corrupt):
    """Corrupt the push state just before step `at_step` (the kernels must then catch it)."""
    real = simulate.push_step

    def push_step(cm, data, st, work=None):
        if st.steps + 1 == at_step:
            corrupt(st)
        return real(cm, data, st, work)

    monkeypatch.setattr(simulate, "push_step", push_step)


def assert_failed_outputs(out, message, t_fault):
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "failed" and summary["error"] == message
    assert validate_summary(summary) == []
    assert summary["t_reached_s"] <= t_fault
    ds = xr.load_dataset(out / "timeseries.nc", engine="h5netcdf")
    assert float(ds.time[-1]) == summary["t_reached_s"]
    assert json.loads(ds.attrs["summary_json"])["status"] == "failed"
    assert not [p.name for p in out.rglob("*.tmp")]
    return summary, ds


def test_nan_in_a_cell_energy_is_located(tmp_path, monkeypatch, modal):
    def corrupt(st):
        st.gas.U[1, 57, 0] = np.nan  # joint J2, cell 57, subcell A (inner tube)

    inject_in_push(monkeypatch, 300, corrupt)
    with pytest.raises(SimulationError) as err:
        run_case(load_case("titan4-flight", SHORT), tmp_path, modal=modal, clearance=False)
    msg = str(err.value)
    # step 300 starts at t = 299 dt = 0.598 ms
    assert "J2" in msg and "cell 57" in msg and "internal energy" in msg and "0.000598" in msg, msg
    summary, ds = assert_failed_outputs(tmp_path, msg, 600e-6)
    # the push state at the fault comes with the error: rivet failures up to then, none released yet
    failed_at = ds["rivet_failure_time"].values
    assert np.all(np.isnan(failed_at) | (failed_at <= 0.000598 + 1e-12))
    assert all(s["release_time_s"] is None for s in summary["sectors"]) and summary["released"] is False
    assert summary["t_reached_s"] > 0  # the samples before the fault are kept


def test_nan_in_a_bellows_is_located_at_its_joint(tmp_path, monkeypatch, modal):
    # the bellows subcell (C) is read by the joint-force kernel before the gas kernel checks it, so
    # the fault is named as the joint force at the joint and side (not the cell): located, less finely
    def corrupt(st):
        st.gas.U[1, 57, 2] = np.nan

    inject_in_push(monkeypatch, 300, corrupt)
    with pytest.raises(SimulationError) as err:
        run_case(load_case("titan4-flight", SHORT), tmp_path, modal=modal, clearance=False)
    msg = str(err.value)
    assert "non-finite joint force" in msg and "joint J2" in msg and "0.000598" in msg, msg
    assert_failed_outputs(tmp_path, msg, 600e-6)


def test_negative_mass_in_a_cell_is_located(tmp_path, monkeypatch, modal):
    def corrupt(st):
        st.gas.m[0, 10, 0] = -1e-6

    inject_in_push(monkeypatch, 120, corrupt)
    with pytest.raises(SimulationError) as err:
        run_case(load_case("titan4-flight", SHORT), tmp_path, modal=modal, clearance=False)
    msg = str(err.value)
    assert "J1" in msg and "cell 10" in msg and "negative mass" in msg and "t = 0.000238 s" in msg, msg
    assert_failed_outputs(tmp_path, msg, 240e-6)


def test_nan_in_the_free_flight_is_located(tmp_path, monkeypatch, modal):
    real = simulate.modal_step
    calls = []

    def modal_step(rec, Q, V, f0, f1=None):
        Q, V = real(rec, Q, V, f0, f1)
        calls.append(1)
        if len(calls) == 3:  # the third free-flight step
            Q = Q.copy()
            Q.reshape(3, -1)[1, 4] = np.nan
        return Q, V

    monkeypatch.setattr(simulate, "modal_step", modal_step)
    with pytest.raises(SimulationError) as err:
        run_case(load_case("titan4-flight", SHORT), tmp_path, modal=modal)
    msg = str(err.value)
    assert "non-finite modal coordinate component 4" in msg and "sector S2" in msg and "free flight" in msg, msg
    summary, ds = assert_failed_outputs(tmp_path, msg, 10e-3)
    assert "intermediate" not in summary
    # the push phase finished: its results (rivet failures) are written, the clearance is not a verdict
    assert "rivet_failure_time" in ds and summary["push_end_s"] == pytest.approx(2e-3)
    assert summary["clearance"]["verdict"] is None
    assert int((ds.phase == 1).sum()) == 2  # two free-flight samples before the fault


def test_cli_exits_3_with_one_line(tmp_path, monkeypatch, capsys):
    from plfsep_mb.cli import main

    def corrupt(st):
        st.gas.U[2, 5, 1] = np.inf

    inject_in_push(monkeypatch, 50, corrupt)
    out = tmp_path / "run"
    # an earlier complete run in the same directory: none of it may remain beside the failed one
    (out / "plots").mkdir(parents=True)
    for name in ("summary.json", "timeseries.nc", "replay.html", "plots/energy_budget.png"):
        (out / name).write_text('{"status": "complete"}')
    monkeypatch.setattr(sys, "argv", ["plfsep", "run", "titan4-flight", "--out", str(out), "--no-replay",
                                      *(a for s in SHORT for a in ("--set", s))])
    with pytest.raises(SystemExit) as ex:
        main()
    assert ex.value.code == 3
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and err.startswith("error: numerical fault: ") and "t = 9.8e-05 s" in err, err
    assert "J3" in err and "cell 5" in err and str(out) in err and "Traceback" not in err
    assert json.loads((out / "summary.json").read_text())["status"] == "failed"
    assert not list((out / "plots").glob("*.png")) and not (out / "replay.html").exists()


@pytest.mark.parametrize("module, words", [("plfsep_mb.outputs.replay", ["replay.html", "--no-replay"]),
                                           ("plfsep_mb.clearance.run_check", ["clearance"])])
def test_a_missing_part_is_an_error_naming_it(tmp_path, monkeypatch, capsys, module, words):
    # no silent degradation: a part that does not import stops `plfsep run` (exit 4) before it runs,
    # instead of a quiet "clearance": null or a missing replay
    from plfsep_mb.cli import main

    monkeypatch.setitem(sys.modules, module, None)  # `import module` now raises ImportError
    out = tmp_path / "run"
    monkeypatch.setattr(sys, "argv", ["plfsep", "run", "titan4-flight", "--out", str(out),
                                      *(a for s in SHORT for a in ("--set", s))])
    with pytest.raises(SystemExit) as ex:
        main()
    assert ex.value.code == 4
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and err.startswith("error: ") and module in err, err
    for w in words:
        assert w in err, err
    assert not (out / "summary.json").exists()


# -- the validity limit of the linear modal model (structure.max_elastic_displacement) ----------------

def exact_peak(mm, Q):
    """max over sectors and mesh vertices of |psi_v Q_k| (m), and (sector, vertex) where, by NumPy."""
    u = np.linalg.norm(np.einsum("vcm,km->kvc", np.asarray(mm.vertex_shapes), np.asarray(Q).reshape(3, -1)), axis=2)
    k, v = np.unravel_index(int(np.argmax(u)), u.shape)
    return float(u[k, v]), int(k), int(v)


def test_elastic_limit_kernel_is_exact(modal):
    # the kernel prunes by two bounds (triangle, then strain energy); it must still decide exactly
    # what the brute force decides, just above and just below the true peak
    from plfsep_mb.core import modal as core_modal

    check = core_modal.displacement_check_arrays(modal.vertex_shapes, modal.omega)
    rng = np.random.default_rng(7)
    m = modal.omega.size
    info = np.zeros(3)
    for trial in range(6):
        # modal amplitudes with the spectrum of a loaded structure (Q_k ~ 1/Omega_k), plus one strong mode
        Q = rng.standard_normal(3 * m) / np.tile(modal.omega, 3) * 0.05
        Q[rng.integers(3 * m)] += 0.3 / modal.omega[trial]
        peak, k, v = exact_peak(modal, Q)
        assert core_modal.elastic_displacement_check(0.1, Q, modal.omega, *check, peak * (1 + 1e-9), info) == 0
        status = core_modal.elastic_displacement_check(0.1, Q, modal.omega, *check, peak * (1 - 1e-9), info)
        assert status != 0
        n = modal.vertices.shape[0]
        # the first vertex found past a limit just below the peak is the peak's own
        assert divmod(int(info[1]), n) == (k, v) and info[2] == pytest.approx(peak, rel=1e-14)  # achieved 1.1e-15


def test_elastic_limit_stops_the_push(tmp_path, modal):
    # titan4-flight's largest elastic displacement (rigid nose cap) passes 1 mm at 2.76 ms and is 1.9 mm at 3 ms
    # (exact |u| over the mesh every 10 us); the first rivet fails at 2.43 ms: a 1 mm limit is passed late in
    # a 3 ms push, after rivets failed
    with pytest.raises(SimulationError) as err:
        run_case(load_case("titan4-flight", SHORT + ["solver.push_t_max=3 ms",
                                                     "structure.max_elastic_displacement=1 mm"]), tmp_path,
                 modal=modal, clearance=False)
    msg = str(err.value)
    st = err.value.push_state
    assert "elastic displacement past the linear modal model's validity limit" in msg and "(push)" in msg, msg
    assert "structure.max_elastic_displacement is 0.001 m" in msg and f"t = {st.t:.6f} s" in msg, msg
    # the value named is |u| at the node named, by NumPy from the state at the fault
    value, sector, node = re.search(r"= (\S+) at sector (S\d), node (\d+) ", msg).groups()
    Q = st.Q.reshape(3, -1)[["S1", "S2", "S3"].index(sector)]
    u = np.linalg.norm(np.asarray(modal.vertex_shapes)[int(node)] @ Q)
    # rel: the message prints repr(|u|), so the kernel's sum and NumPy's matmul differ by rounding only
    assert float(value) == pytest.approx(u, rel=1e-14) and u > 1e-3 and st.t < 3e-3, (u, st.t)  # achieved 0 to 1e-15
    summary, ds = assert_failed_outputs(tmp_path, msg, st.t)
    # the failed summary carries the push state at the fault: its step count and rivet failure times
    assert summary["solver"]["steps"] == st.steps == round(st.t / 2e-6)
    np.testing.assert_array_equal(ds["rivet_failure_time"].values, st.rivet_failure_time)
    assert np.isfinite(st.rivet_failure_time).any()  # rivets had failed by then: there is something to carry


def test_elastic_limit_stops_the_free_flight(tmp_path, modal):
    # below 0.2 mm in the 2 ms push (0.10 mm at its end, rigid nose cap), past it in the free flight
    with pytest.raises(SimulationError) as err:
        run_case(load_case("titan4-flight", SHORT + ["structure.max_elastic_displacement=0.2 mm"]), tmp_path,
                 modal=modal, clearance=False)
    msg = str(err.value)
    assert "validity limit" in msg and "(free flight)" in msg and "is 0.0002 m" in msg, msg
    summary, ds = assert_failed_outputs(tmp_path, msg, 10e-3)
    assert summary["push_end_s"] == pytest.approx(2e-3) and "rivet_failure_time" in ds


def test_cli_elastic_limit_by_set_exits_3(tmp_path, monkeypatch, capsys):
    from plfsep_mb.cli import main

    out = tmp_path / "run"
    # 1 um: passed within the first steps, so the CLI costs little more than its start
    monkeypatch.setattr(sys, "argv", ["plfsep", "run", "titan4-flight", "--out", str(out), "--no-replay",
                                      *(a for s in SHORT + ["structure.max_elastic_displacement=1 um"]
                                        for a in ("--set", s))])
    with pytest.raises(SystemExit) as ex:
        main()
    assert ex.value.code == 3
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and err.startswith("error: numerical fault: ") and "Traceback" not in err, err
    assert "structure.max_elastic_displacement is 1e-06 m" in err and "node " in err and "sector S" in err, err
    assert json.loads((out / "summary.json").read_text())["status"] == "failed"
