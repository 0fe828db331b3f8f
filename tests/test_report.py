"""`plfsep show`: the summary of a saved run as tables."""

from __future__ import annotations

import io
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from rich.console import Console

from plfsep_mb.outputs.replay import RunDataError
from plfsep_mb.outputs.report import show_summary
from synthetic_run import make_synthetic_run

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    return make_synthetic_run(tmp_path_factory.mktemp("run"), t_end=0.2)


def _shown(run_dir) -> str:
    buf = io.StringIO()
    show_summary(run_dir, Console(file=buf, width=140))
    return buf.getvalue()


def test_show_prints_every_part_of_the_summary(run_dir):
    summary = json.loads((run_dir / "summary.json").read_text())
    text = _shown(run_dir)
    assert summary["case"] in text
    for sec in summary["sectors"]:
        assert sec["name"] in text
        assert f"{sec['cg_velocity_m_s']:.3f}" in text and f"{sec['pitch_rate_deg_s']:.2f}" in text
    assert f"{summary['mean']['cg_velocity_m_s']:.3f}" in text
    for key, val in summary["peak_pressure_bar"].items():
        assert key in text and f"{val:.2f}" in text
    assert f"{summary['energy_J']['kinetic'] / 1e3:.3f}" in text
    assert f"{summary['clearance']['min_m'] * 1e3:.1f} mm" in text
    assert ("RECONTACT" if summary["clearance"]["recontact"] else "no recontact") in text
    assert str(summary["solver"]["steps"]) in text


def test_show_follows_the_summary_file(run_dir, tmp_path):
    summary = json.loads((run_dir / "summary.json").read_text())
    summary["case"] = "another-case"
    summary["clearance"]["recontact"] = True
    summary["clearance"]["verdict"] = "recontact"
    summary["sectors"][0]["cg_velocity_m_s"] = 1.234
    (tmp_path / "summary.json").write_text(json.dumps(summary))  # show needs the summary only
    text = _shown(tmp_path)
    assert "another-case" in text and "RECONTACT" in text and "1.234" in text


def test_show_bad_directory_raises_one_clear_error(tmp_path):
    with pytest.raises(RunDataError, match="summary.json"):
        show_summary(tmp_path)
    (tmp_path / "summary.json").write_text("[1, 2")
    with pytest.raises(RunDataError, match="cannot read"):
        show_summary(tmp_path)


def _cli(*args, cwd):
    env = dict(os.environ, PYTHONPATH=str(REPO))
    return subprocess.run([sys.executable, "-m", "plfsep_mb.cli", *args], capture_output=True, text=True,
                          env=env, cwd=cwd, timeout=120)


def test_cli_show_prints_the_summary(run_dir, tmp_path):
    out = _cli("show", str(run_dir), cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["case"] in out.stdout and f"{summary['mean']['pitch_rate_deg_s']:.2f}" in out.stdout


def test_cli_show_bad_dir_exits_2_with_one_message(tmp_path):
    out = _cli("show", str(tmp_path / "nope"), cwd=tmp_path)
    assert out.returncode == 2
    assert "Traceback" not in out.stderr
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and "nope" in lines[0]
