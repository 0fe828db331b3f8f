"""Monte Carlo under faults (issue 17): a worker process killed mid-study, a row file truncated by a
crash, a run that raises a SimulationError. Every run ends up recorded exactly once."""

from __future__ import annotations

import multiprocessing
import os
import signal
from pathlib import Path

import pyarrow.parquet as pq

from plfsep_mb.run.simulate import SimulationError
from plfsep_mb.studies.montecarlo import comparable, run_file, run_study, surrogate_summary

CASE = "titan4-flight"


def killing_summary(case, modal, mass_scale, cg_offset):
    """The surrogate, but the first call of the study kills its own worker process (SIGKILL: no
    clean-up, as the out-of-memory killer would)."""
    marker = Path(modal["marker"])
    if not marker.exists():
        marker.write_text(str(os.getpid()))
        os.kill(os.getpid(), signal.SIGKILL)
    return surrogate_summary(case, modal, mass_scale, cg_offset)


def diverging_summary(case, modal, mass_scale, cg_offset):
    """The surrogate, raising the runner's located fault for the runs with a light sector S1."""
    if mass_scale[0] < 1.0:
        raise SimulationError("t = 0.001234 s: negative mass (kg) = -1e-06 at joint J1, cell 10")
    return surrogate_summary(case, modal, mass_scale, cg_offset)


def study(out, n=8, **kw):
    kw.setdefault("run_fn", surrogate_summary)
    kw.setdefault("modal", {"shared": "modal"})
    return run_study(CASE, n, out, seed=7, workers=2, progress=False, **kw)


def indices(out):
    return sorted(pq.read_table(out / "results.parquet")["index"].to_pylist())


def test_killed_worker_every_run_recorded_once(tmp_path):
    marker = tmp_path / "killed"
    res = study(tmp_path / "s", run_fn=killing_summary, modal={"marker": str(marker)}, processes=True)
    assert marker.exists()  # a worker really died
    assert indices(tmp_path / "s") == list(range(8))
    assert len(list((tmp_path / "s" / "runs").glob("run-*.parquet"))) == 8
    # dask reschedules the task of the dead worker: it is redone, not lost and not doubled
    assert res.table["status"].to_pylist() == ["ok"] * 8
    ref = study(tmp_path / "ref", processes=False)
    assert comparable(res.table).equals(comparable(ref.table))
    assert multiprocessing.active_children() == []


def test_truncated_row_file_is_detected_and_redone(tmp_path, capsys):
    out = tmp_path / "s"
    full = study(out, processes=False)
    f = run_file(out, 5)
    f.write_bytes(f.read_bytes()[:100])  # what a crash of the machine mid-write of a non-atomic file leaves
    again = study(out, processes=False)
    assert again.ran == 1 and again.skipped == 7
    assert "run-000005.parquet: unreadable row file" in capsys.readouterr().err
    assert (out / "runs" / "run-000005.parquet.corrupt").exists()
    assert comparable(again.table).equals(comparable(full.table)) and indices(out) == list(range(8))


def test_run_raising_a_simulation_error_is_recorded_and_the_study_goes_on(tmp_path):
    res = study(tmp_path / "s", n=10, run_fn=diverging_summary, processes=False)
    status, errors = res.table["status"].to_pylist(), res.table["error"].to_pylist()
    assert res.table.num_rows == 10 and 0 < status.count("failed") < 10
    for s, e in zip(status, errors):
        assert (e is None) == (s == "ok")
        if s == "failed":
            assert e.startswith("SimulationError: t = 0.001234 s: negative mass (kg)") and "cell 10" in e
    assert res.stats["n_failed"] == status.count("failed")
