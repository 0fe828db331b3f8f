"""Replay: a self-contained, offline meshcat HTML built with no server, showing the run's own motion."""

from __future__ import annotations

import base64
import os
import re
import shutil
import signal
import subprocess
import sys
import textwrap
import time
import uuid
from pathlib import Path

import numpy as np
import pytest
import umsgpack

from plfsep_mb.outputs import results
from plfsep_mb.outputs.replay import (MAX_HTML_BYTES, REPLAY_FILE, OfflineWindow, RunDataError, build_replay,
                              push_end_time, timeline)
from synthetic_run import make_synthetic_run

REPO = Path(__file__).resolve().parents[1]
TESTS = Path(__file__).resolve().parent


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    return make_synthetic_run(tmp_path_factory.mktemp("run"))


@pytest.fixture(scope="module")
def replay(run_dir):
    return build_replay(run_dir)


def scene_commands(page: str) -> list[dict]:
    """The meshcat commands embedded in a replay page, decoded."""
    block = page.split("var commands = [", 1)[1].split("];", 1)[0]
    return [umsgpack.unpackb(base64.b64decode(s)) for s in re.findall(r'"([A-Za-z0-9+/=]+)"', block)]


def floats(ext) -> np.ndarray:
    return np.frombuffer(ext.data, dtype=np.float32)


def env_with_repo(**extra) -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(REPO), str(TESTS)] + ([env["PYTHONPATH"]] if env.get("PYTHONPATH") else []))
    env.update(extra)
    return env


# ----------------------------------------------------------------------------------------------
# The page


def test_html_is_self_contained(replay):
    page = replay.read_text(encoding="utf-8")
    assert page.startswith("<!DOCTYPE html>") and page.rstrip().endswith("</html>")
    assert not re.search(r"<script[^>]*\bsrc\s*=", page, re.I), "a script is loaded from a file or URL"
    assert not re.search(r"<link\b", page, re.I)
    assert not re.search(r"""(src|href)\s*=\s*["']?\s*(https?:)?//""", page, re.I)
    # the only absolute URLs are XML namespace names inside three.js, never fetched
    assert set(re.findall(r"https?://[^\s\"'<>)`]+", page)) <= {"http://www.w3.org/1999/xhtml"}
    assert "MeshCat.Viewer" in page and "handle_command_bytearray" in page


def test_default_size_run_is_under_20_mb(replay, run_dir):
    ds = results.load(run_dir).dataset
    assert ds.sizes["time"] > 3000 and ds.sizes["face"] > 10000  # the default case's sampling and mesh
    assert replay.stat().st_size <= MAX_HTML_BYTES


def test_scene_holds_sectors_vehicle_clearance_and_deformed_copies(replay, run_dir):
    cmds = scene_commands(replay.read_text(encoding="utf-8"))
    objects = {c["path"] for c in cmds if c["type"] == "set_object"}
    for sec in ("S1", "S2", "S3"):
        assert f"/meshcat/plfsep/sectors/{sec}/rigid" in objects
        assert sum(p.startswith(f"/meshcat/plfsep/sectors/{sec}/elastic_") for p in objects) == 8
    for part in ("vehicle/payload", "vehicle/booster", "clearance/ok", "clearance/low", "clearance/witness"):
        assert f"/meshcat/plfsep/{part}" in objects
    payload = next(c for c in cmds if c["type"] == "set_object" and c["path"].endswith("vehicle/payload"))
    material = payload["object"]["materials"][0]
    assert material["transparent"] and material["opacity"] < 1
    colours = {next(c for c in cmds if c["type"] == "set_object" and c["path"].endswith(f"{s}/rigid"))
               ["object"]["materials"][0]["color"] for s in ("S1", "S2", "S3")}
    assert len(colours) == 3
    assert cmds[-1]["type"] == "set_animation"  # bound after every object exists


def test_animation_follows_the_run_with_push_phase_slowed_down(replay, run_dir):
    page = replay.read_text(encoding="utf-8")
    cmds = scene_commands(page)
    ds = results.load(run_dir).dataset
    anim = cmds[-1]
    clips = {a["path"]: a["clip"] for a in anim["animations"]}
    clip = clips["/meshcat/plfsep/sectors/S2"]
    fps = clip["fps"]
    track = {t["name"]: t for t in clip["tracks"]}
    keys = track[".position"]["keys"]
    t = ds["time"].values
    t_push = push_end_time(ds)
    run_t, idx, divisor, speed = timeline(t, t_push, fps, 5.0, 10.0)
    assert len(keys) == len(idx)
    got = np.array([k["value"] for k in keys])
    np.testing.assert_allclose(got, ds["sector_position"].values[idx, 1], rtol=0, atol=1e-9)
    quat = np.array([k["value"] for k in track[".quaternion"]["keys"]])
    ref = ds["sector_quaternion"].values[idx, 1]
    np.testing.assert_allclose(np.abs(np.sum(quat * ref, axis=1)), 1.0, atol=1e-9)  # same rotation (±q)
    # push phase slowed down (lasts seconds on screen), free flight at real time, whole run covered
    k_push = int(np.argmax(run_t >= t_push))
    assert keys[k_push]["time"] / fps > 2.0 and divisor >= 100
    assert speed == 1.0
    assert (keys[-1]["time"] - keys[k_push]["time"]) / fps == pytest.approx(t[-1] - t_push, abs=2 / fps)
    assert run_t[0] == t[0] and run_t[-1] == t[-1]
    # the camera follows the vehicle; the clearance segment and the witness marker are animated
    assert "/Cameras/default" in clips
    seg = {t["name"] for t in clips["/meshcat/plfsep/clearance/ok"]["tracks"]}
    assert {".position", ".quaternion", ".scale", ".visible"} <= seg
    # the time and the amplification factor are on the page
    assert 'id="plfsep-time"' in page and "elastic deformation x" in page


def test_clearance_segment_joins_the_witness_points_of_the_closest_pair(replay, run_dir):
    cmds = scene_commands(replay.read_text(encoding="utf-8"))
    ds = results.load(run_dir).dataset
    clip = {a["path"]: a["clip"] for a in cmds[-1]["animations"]}["/meshcat/plfsep/clearance/ok"]
    tr = {t["name"]: t["keys"] for t in clip["tracks"]}
    run_t, idx, _, _ = timeline(ds["time"].values, push_end_time(ds), clip["fps"], 5.0, 10.0)
    f = len(idx) // 2
    p = int(np.argmin(ds["clearance"].values[idx[f]]))
    a, b = ds["witness_sector"].values[idx[f], p], ds["witness_body"].values[idx[f], p]
    np.testing.assert_allclose(tr[".position"][f]["value"], 0.5 * (a + b), atol=1e-9)
    assert tr[".scale"][f]["value"][1] == pytest.approx(np.linalg.norm(b - a), abs=1e-9)


def test_deformed_copies_are_the_amplified_snapshots(replay, run_dir):
    page = replay.read_text(encoding="utf-8")
    cmds = scene_commands(page)
    ds = results.load(run_dir).dataset
    amp = float(re.search(r'"amp": ([0-9.eE+-]+)', page).group(1))
    assert amp > 1

    def verts(path):
        obj = next(c for c in cmds if c["type"] == "set_object" and c["path"] == path)["object"]
        return floats(obj["geometries"][0]["data"]["attributes"]["position"]["array"]).reshape(-1, 3)

    rot = ds["sector_mesh_rotation"].values[2]
    rigid = verts("/meshcat/plfsep/sectors/S3/rigid")
    elastic = verts("/meshcat/plfsep/sectors/S3/elastic_3")
    body = ds["mesh_vertices"].values @ rot.T
    np.testing.assert_allclose(rigid, body, atol=1e-5)  # no decimation at the default density
    np.testing.assert_allclose(elastic, body + amp * ds["snapshot_displacement"].values[3, 2], atol=1e-4)
    # the page states the factor, and the amplified deformation is visible but not absurd
    height = np.ptp(body[:, 2])
    shown = amp * np.abs(ds["snapshot_displacement"].values).max()
    assert 0.01 * height < shown < 0.2 * height


def test_offline_window_keeps_the_tree_like_the_meshcat_server():
    import meshcat
    import meshcat.geometry as g

    win = OfflineWindow()
    vis = meshcat.Visualizer(window=win)
    vis["a/b"].set_object(g.Box([1, 1, 1]))
    vis["a/b"].set_property("visible", False)
    vis["a/b"].set_object(g.Sphere(1.0))       # replaces the object and drops its properties
    vis["a/c"].set_transform(np.eye(4))
    vis["a/c"].delete()
    cmds = [umsgpack.unpackb(c) for c in win.commands()]
    assert [(c["type"], c["path"]) for c in cmds] == [("set_object", "/meshcat/a/b")]
    assert cmds[0]["object"]["geometries"][0]["type"] == "SphereGeometry"
    with pytest.raises(RuntimeError):
        win.open()


def test_build_starts_no_process(run_dir, tmp_path, monkeypatch):
    import meshcat.servers.zmqserver as zmqserver

    def forbidden(*a, **k):
        raise AssertionError("the replay tried to start a process")

    monkeypatch.setattr(zmqserver, "start_zmq_server_as_subprocess", forbidden)
    monkeypatch.setattr(subprocess, "Popen", forbidden)
    monkeypatch.setattr(os, "fork", forbidden)
    out = build_replay(run_dir, out=tmp_path / "r.html")
    assert out.stat().st_size > 1e6


def test_partial_or_missing_run_gives_one_clear_error(tmp_path, run_dir):
    with pytest.raises(RunDataError, match="summary.json"):
        build_replay(tmp_path)
    ds = results.load(run_dir)
    partial = tmp_path / "partial"
    results.save(results.Result(ds.summary, ds.dataset.drop_vars(["mesh_vertices"])), partial)
    with pytest.raises(RunDataError, match="mesh_vertices"):
        build_replay(partial)


def test_large_meshes_are_decimated_to_stay_under_the_limit(tmp_path):
    run = make_synthetic_run(tmp_path / "fine", t_end=0.2, n_theta=144, n_s=360, n_snapshots=12)
    out = build_replay(run)
    page = out.read_text(encoding="utf-8")
    assert out.stat().st_size <= MAX_HTML_BYTES
    assert "decimated" in page
    cmds = scene_commands(page)
    n_faces = [len(floats(c["object"]["geometries"][0]["data"]["index"]["array"])) // 3
               for c in cmds if c["type"] == "set_object" and c["path"].endswith("/rigid")]
    assert max(n_faces) <= 12000
    assert sum(c["type"] == "set_object" and "/elastic_" in c["path"] for c in cmds) == 3 * 8


# ----------------------------------------------------------------------------------------------
# No meshcat server left behind, even when interrupted


def _zmqservers_with(token: str) -> list[int]:
    """PIDs of meshcat zmq servers whose environment carries our token (servers inherit it)."""
    found = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            cmd = (d / "cmdline").read_bytes()
            if b"meshcat.servers.zmqserver" in cmd and token.encode() in (d / "environ").read_bytes():
                found.append(int(d.name))
        except OSError:
            continue
    return found


BUILD_LOOP = """
import faulthandler, signal, sys
faulthandler.register(signal.SIGUSR1, all_threads=True)  # lets a hung child show where it is
from pathlib import Path
from plfsep_mb.outputs.replay import build_replay
run = Path(sys.argv[1])
print("building", flush=True)
while True:
    build_replay(run)
"""

LEAKY = """
import meshcat, time
vis = meshcat.Visualizer()   # the default window starts a zmq server, killed only at normal exit
print("building", flush=True)
time.sleep(60)
"""


def _interrupt(script: str, args: list[str], sig: int, token: str, delay: float) -> subprocess.Popen:
    proc = subprocess.Popen([sys.executable, "-c", textwrap.dedent(script), *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, env=env_with_repo(PLFSEP_TEST_TOKEN=token), cwd=REPO)
    for _ in range(20):  # meshcat may print its URL first
        line = proc.stdout.readline()
        if b"building" in line or not line:
            break
    if b"building" not in line:
        proc.kill()
        raise AssertionError(proc.communicate()[1].decode()[-2000:])
    time.sleep(delay)
    proc.send_signal(sig)
    try:
        proc.wait(timeout=60)
    except subprocess.TimeoutExpired:
        proc.send_signal(signal.SIGUSR1)
        time.sleep(1.0)
        proc.kill()
        raise AssertionError("the interrupted process did not stop:\n" + proc.communicate()[1].decode()[-6000:])
    return proc


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_no_meshcat_server_left_when_the_build_is_interrupted(run_dir, tmp_path, sig):
    run = tmp_path / "run"
    shutil.copytree(run_dir, run)
    token = uuid.uuid4().hex
    proc = _interrupt(BUILD_LOOP, [str(run)], sig, token, delay=2.5)
    assert proc.returncode != 0  # it was interrupted, not finished
    time.sleep(0.3)
    assert _zmqservers_with(token) == []
    page = run / REPLAY_FILE
    if page.exists():  # written atomically: a replay from an interrupted build is whole or absent
        assert page.read_text(encoding="utf-8").rstrip().endswith("</html>")


def test_the_leak_check_sees_a_leaked_server():
    # control: meshcat's default Visualizer leaves its server behind on SIGTERM; the check must see it
    token = uuid.uuid4().hex
    _interrupt(LEAKY, [], signal.SIGTERM, token, delay=0.2)
    leaked = []
    try:
        for _ in range(20):
            leaked = _zmqservers_with(token)
            if leaked:
                break
            time.sleep(0.1)
        assert leaked, "the check did not find the server that meshcat's default window leaves behind"
    finally:
        for pid in leaked:  # the server this test started, by its id
            os.kill(pid, signal.SIGKILL)


# ----------------------------------------------------------------------------------------------
# The command line


def test_cli_replay_rebuilds_a_copied_run_directory(run_dir, tmp_path):
    copy = tmp_path / "copied"
    shutil.copytree(run_dir, copy)
    (copy / REPLAY_FILE).unlink(missing_ok=True)
    shutil.rmtree(copy / "plots", ignore_errors=True)
    out = subprocess.run([sys.executable, "-m", "plfsep_mb.cli", "replay", str(copy)], capture_output=True,
                         text=True, env=env_with_repo(), cwd=tmp_path, timeout=300)
    assert out.returncode == 0, out.stderr
    assert (copy / REPLAY_FILE).stat().st_size > 1e6
    assert len(list((copy / "plots").glob("*.png"))) >= 6
    assert "replay.html" in out.stdout


@pytest.mark.parametrize("make", ["missing", "empty", "corrupt"])
def test_cli_replay_bad_dir_exits_2_with_one_message(tmp_path, make):
    d = tmp_path / "bad"
    if make != "missing":
        d.mkdir()
    if make == "corrupt":
        (d / "summary.json").write_text("{}")
        (d / "timeseries.nc").write_bytes(b"not netcdf")
    out = subprocess.run([sys.executable, "-m", "plfsep_mb.cli", "replay", str(d)], capture_output=True, text=True,
                         env=env_with_repo(), cwd=tmp_path, timeout=120)
    assert out.returncode == 2
    assert "Traceback" not in out.stderr
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and str(d) in lines[0]


# ----------------------------------------------------------------------------------------------
# The browser


@pytest.mark.slow
def test_replay_renders_in_headless_chromium(replay, run_dir, tmp_path):
    from chromium_cdp import Browser, unavailable_reason

    reason = unavailable_reason()
    if reason:
        pytest.skip(f"headless Chromium cannot run here: {reason}")
    ds = results.load(run_dir).dataset
    n_snap = 8
    with Browser() as b:
        b.open(replay)
        b.pump(2.0)
        state = b.evaluate("""(() => {
            let meshes = 0, visible = 0;
            viewer.scene.traverse(o => { if (o.isMesh) meshes++; });
            viewer.scene.traverseVisible(o => { if (o.isMesh) visible++; });
            return {meshes, visible, actions: viewer.animator.actions.length,
                    duration: viewer.animator.duration,
                    time_label: document.getElementById("plfsep-time").textContent};
        })()""")
        assert state["meshes"] == 3 * (1 + n_snap) + 2 + 3
        # three sectors (one copy each), payload, booster, clearance segment and witness marker
        assert state["visible"] == 7
        assert state["actions"] > 0 and state["duration"] > 5.0
        assert re.match(r"t = [0-9.]+ (ms|s)", state["time_label"])

        def at(seconds):
            return b.evaluate(f"""(() => {{
                viewer.animator.pause(); viewer.animator.seek({seconds}); viewer.animator.display_progress({seconds});
                const node = p => viewer.scene_tree.find(["meshcat", "plfsep"].concat(p)).object;
                const pos = node(["sectors", "S1"]).position;
                return {{S1: [pos.x, pos.y, pos.z], rigid: node(["sectors", "S1", "rigid"]).visible,
                         elastic0: node(["sectors", "S1", "elastic_0"]).visible}};
            }})()""")

        fps = 30.0
        run_t, idx, divisor, _ = timeline(ds["time"].values, push_end_time(ds), fps, 5.0, 10.0)
        t_snap = float(ds["snapshot_time"].values[0])
        f_snap = int(np.argmin(np.abs(run_t - t_snap)))
        s = at(f_snap / fps)
        assert s["elastic0"] and not s["rigid"]  # the first deformed copy replaces the rigid one
        f_free = int(np.argmax(run_t >= push_end_time(ds) + 0.4))
        s = at(f_free / fps)
        assert s["rigid"] and not s["elastic0"]
        np.testing.assert_allclose(s["S1"], ds["sector_position"].values[idx[f_free], 0], atol=1e-3)
        b.pump(1.0)
        shot = b.screenshot(tmp_path / "replay.png")
        errors, requests = b.errors(), b.requests()
    assert errors == [], errors
    assert all(u.startswith(("file:", "data:")) for u in requests), requests
    _assert_fairing_in_picture(shot)


def _assert_fairing_in_picture(png: Path) -> None:
    """The sectors' colours (red S1, green S3, facing the camera) cover a visible part of the picture;
    the sky-to-navy background and the grey grid have neither."""
    from PIL import Image

    rgb = np.asarray(Image.open(png).convert("RGB")).astype(int)
    r, g, b = rgb[..., 0], rgb[..., 1], rgb[..., 2]
    red = (r > g + 60) & (r > b + 60)
    green = (g > r + 40) & (g > b + 40)
    n = r.size
    assert red.sum() > 0.002 * n and green.sum() > 0.002 * n, (red.sum() / n, green.sum() / n, png)
