"""`plfsep report`: one self-contained HTML page of a run (and its comparison), checked in headless Chromium."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from plfsep_mb.outputs.compare import compare
from plfsep_mb.outputs.plots import make_plots
from plfsep_mb.outputs.replay import RunDataError
from plfsep_mb.outputs.run_report import build_report
from plfsep_mb.studies.synthetic_test import make_synthetic_test
from synthetic_run import make_synthetic_run

REPO = Path(__file__).resolve().parents[1]
#: every table of a report with a comparison (data-table names)
TABLES = {"provenance", "sectors", "peak_pressure", "energy", "clearance", "solver", "compare_traces",
          "compare_values", "case"}


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    run = make_synthetic_run(tmp_path_factory.mktemp("run"), t_end=0.2)
    make_plots(run)
    return run


@pytest.fixture(scope="module")
def compare_dir(run_dir, tmp_path_factory):
    toml = make_synthetic_test(run_dir, tmp_path_factory.mktemp("test"))
    out = tmp_path_factory.mktemp("cmp")
    compare(run_dir, toml, out, cutoff_hz=5000.0)
    return out


@pytest.fixture(scope="module")
def report(run_dir, compare_dir, tmp_path_factory):
    return build_report(run_dir, tmp_path_factory.mktemp("rep") / "report.html", compare_dir)


def test_page_is_self_contained_with_every_part(report, run_dir):
    page = report.read_text(encoding="utf-8")
    assert page.startswith("<!DOCTYPE html>") and page.rstrip().endswith("</html>")
    assert not re.search(r"<script\b", page, re.I) and not re.search(r"<link\b", page, re.I)
    assert not re.search(r"""(src|href)\s*=\s*["']?\s*(https?:)?//""", page, re.I)
    assert set(re.findall(r'data-table="([^"]+)"', page)) == TABLES
    n_plots = len(list((run_dir / "plots").glob("*.png")))
    assert n_plots >= 6
    assert page.count('src="data:image/png;base64,') == n_plots + 1  # every plot and the overlay
    summary = json.loads((run_dir / "summary.json").read_text())
    assert f"{summary['mean']['cg_velocity_m_s']:.3f}" in page and f"{summary['mean']['pitch_rate_deg_s']:.2f}" in page
    assert "SYNTHETIC test data" in page and 'id="verdict"' in page
    assert "closure error" in page.lower()


def test_report_without_comparison_or_replay_and_bad_input(run_dir, tmp_path):
    page = build_report(run_dir, tmp_path / "r.html").read_text()
    assert set(re.findall(r'data-table="([^"]+)"', page)) == TABLES - {"compare_traces", "compare_values"}
    assert "No replay.html" in page
    with pytest.raises(RunDataError, match="not a compare directory"):
        build_report(run_dir, tmp_path / "r.html", compare_dir=tmp_path)
    with pytest.raises(RunDataError, match="no such directory"):
        build_report(tmp_path / "nothing", tmp_path / "r.html")


def test_cli_report_and_bad_dir_exit_2(run_dir, compare_dir, tmp_path):
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(REPO)] + [p for p in [os.environ.get("PYTHONPATH")] if p]))

    def cli(*args):
        return subprocess.run([sys.executable, "-c", "from plfsep_mb.cli import main; main()", "report", *args],
                              capture_output=True, text=True, env=env, timeout=300)

    ok = cli(str(run_dir), "--compare", str(compare_dir), "--out", str(tmp_path / "r.html"))
    assert ok.returncode == 0, ok.stderr
    assert re.search(r"wrote .*r\.html \([0-9.]+ MB", ok.stdout)
    bad = cli(str(tmp_path / "nothing"), "--out", str(tmp_path / "x.html"))
    assert bad.returncode == 2 and len(bad.stderr.strip().splitlines()) == 1 and "Traceback" not in bad.stderr


def test_report_renders_in_headless_chromium(report):
    from chromium_cdp import Browser, unavailable_reason

    reason = unavailable_reason()
    if reason:
        pytest.skip(f"headless Chromium cannot run here: {reason}")
    with Browser(width=1200, height=1600) as b:
        b.open(report)
        b.pump(1.0)
        state = b.evaluate("""(() => ({
            images: [...document.images].map(i => ({complete: i.complete, w: i.naturalWidth, h: i.naturalHeight})),
            tables: [...document.querySelectorAll("table.plfsep-table")].map(t => [t.dataset.table, t.rows.length]),
            verdict: document.getElementById("verdict").textContent}))()""")
        errors, requests = b.errors(), b.requests()
    assert errors == [], errors
    assert all(u.startswith(("file:", "data:")) for u in requests), requests
    assert len(state["images"]) >= 7
    assert all(i["complete"] and i["w"] > 0 and i["h"] > 0 for i in state["images"]), state["images"]
    tables = dict(state["tables"])
    assert set(tables) == TABLES
    assert all(rows >= 2 for rows in tables.values()), tables  # a header and at least one row each
    assert tables["compare_traces"] == 13 and tables["sectors"] == 5
    assert state["verdict"] in ("CLEAR", "RECONTACT", "UNDETERMINED")
