"""Replay: a saved run directory → one self-contained meshcat scene, `replay.html`.

The page shows the three sectors (distinct colours), the vehicle (translucent payload envelope and the
booster), the minimum-clearance segment of every frame, and the push-phase elastic deformation
amplified, animated over the whole run: the push phase slowed down, the free flight at real time (or
faster when it is long). An overlay prints the run time, the phase, the playback rate, the clearance and
the amplification factor.

No meshcat server is ever started: `OfflineWindow` keeps the scene tree in-process exactly as meshcat's
zmq server would (servers/zmqserver.py: set_object replaces the object and its properties, the rest is
stored per path) and writes the HTML itself, with meshcat's viewer JavaScript inlined and every command
decoded synchronously in order (the server's static page uses asynchronous data-URL fetches, whose order
is not guaranteed). meshcat animates transforms and any Object3D property; deformation is therefore shown
with pre-deformed copies of each sector whose `visible` property is switched by the animation.
"""

from __future__ import annotations

import base64
import contextlib
import gc
import html
import json
import math
import signal
import threading
from pathlib import Path

import numpy as np

from plfsep_mb.outputs import results
from plfsep_mb.outputs.results import RunDataError

REPLAY_FILE = results.REPLAY_FILE
MAX_HTML_BYTES = 20 * 1024 * 1024
#: sector colours, shared with plots.py so a sector looks the same everywhere
SECTOR_COLORS = {"S1": 0xD62728, "S2": 0x1F77B4, "S3": 0x2CA02C}
PAYLOAD_COLOR = 0xE8C547
BOOSTER_COLOR = 0x9A9A9A


# ----------------------------------------------------------------------------------------------
# Offline meshcat window


class OfflineWindow:
    """A meshcat window with no server: it records commands in a scene tree and renders static HTML.

    Pass it as `meshcat.Visualizer(window=OfflineWindow())`; the Visualizer API (paths, set_object,
    set_transform, set_property, set_animation, delete) then works unchanged, and `static_html()`
    returns the page."""

    def __init__(self, title: str = "MeshCat", overlay_html: str = "", overlay_script: str = ""):
        from meshcat.servers.tree import SceneTree

        self.tree = SceneTree()
        self.title = title
        self.overlay_html = overlay_html
        self.overlay_script = overlay_script

    def send(self, command) -> None:
        """Store a lowered meshcat command the way ZMQWebSocketBridge.handle_zmq does."""
        import umsgpack
        from meshcat.servers.tree import SceneTree, find_node

        data = command.lower()
        packed = umsgpack.packb(data)
        path = [p for p in data["path"].split("/") if p]
        kind = data["type"]
        if kind == "delete":
            if path:
                parent = find_node(self.tree, path[:-1])
                parent.pop(path[-1], None)
            else:
                self.tree = SceneTree()
            return
        node = find_node(self.tree, path)
        if kind == "set_object":
            node.object = packed
            node.properties = []
        elif kind == "set_transform":
            node.transform = packed
        elif kind == "set_property":
            node.properties.append(packed)
        elif kind == "set_animation":
            node.animation = packed
        else:
            raise ValueError(f"OfflineWindow: unsupported meshcat command {kind!r}")

    def commands(self) -> list[bytes]:
        """Every stored command in replay order: objects, properties and transforms depth-first,
        animations last (they bind to objects, which must exist by then)."""
        from meshcat.servers.tree import walk

        out, animations = [], []
        for node in walk(self.tree):
            if node.object is not None:
                out.append(node.object)
            out.extend(node.properties)
            if node.transform is not None:
                out.append(node.transform)
            if node.animation is not None:
                animations.append(node.animation)
        return out + animations

    def get_scene(self) -> str:
        """The self-contained HTML page (meshcat's viewer JavaScript inlined)."""
        from meshcat.servers.zmqserver import VIEWER_ROOT

        js = Path(VIEWER_ROOT, "main.min.js").read_text(encoding="utf-8")
        cmds = ",\n".join('"' + base64.b64encode(c).decode("ascii") + '"' for c in self.commands())
        return _PAGE.format(title=html.escape(self.title), mainminjs=js, commands=cmds,
                            overlay_html=self.overlay_html, overlay_script=self.overlay_script)

    # The rest of the window interface needs a live browser, which an offline window has not.
    def open(self):
        raise RuntimeError("OfflineWindow has no server to open; write static_html() to a file instead")

    def wait(self):
        raise RuntimeError("OfflineWindow has no server to wait for")

    def get_image(self):
        raise RuntimeError("OfflineWindow cannot capture images; render the HTML in a browser")

    def close(self) -> None:
        """Nothing to close: no process, socket or thread was started."""


_PAGE = """<!DOCTYPE html>
<html>
<head><meta charset="utf-8"><title>{title}</title>
<style>
body {{ margin: 0; }}
#meshcat-pane {{ width: 100vw; height: 100vh; overflow: hidden; }}
#plfsep-overlay {{ position: absolute; left: 10px; top: 10px; padding: 8px 12px; max-width: 46em;
  background: rgba(0, 0, 0, 0.55); color: #fff; font: 13px/1.45 monospace; border-radius: 4px;
  pointer-events: none; }}
#plfsep-overlay .big {{ font-size: 17px; font-weight: bold; }}
#plfsep-overlay .sw {{ display: inline-block; width: 0.9em; height: 0.9em; margin: 0 0.3em 0 0.8em;
  vertical-align: -0.1em; }}
</style>
</head>
<body>
<div id="meshcat-pane"></div>
{overlay_html}
<script>
{mainminjs}
</script>
<script>
var viewer = new MeshCat.Viewer(document.getElementById("meshcat-pane"));
(function () {{
  var commands = [
{commands}
  ];
  for (var i = 0; i < commands.length; i++) {{
    var bin = atob(commands[i]);
    var bytes = new Uint8Array(bin.length);
    for (var j = 0; j < bin.length; j++) bytes[j] = bin.charCodeAt(j);
    viewer.handle_command_bytearray(bytes);
  }}
}})();
</script>
<script>
{overlay_script}
</script>
</body>
</html>
"""


# ----------------------------------------------------------------------------------------------
# Reading a run


def load_run(run_dir: Path) -> results.Result:
    """results.load with every failure turned into one RunDataError message naming the directory."""
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise RunDataError(f"{run_dir}: not a directory (expected a run directory with "
                           f"{results.SUMMARY_FILE} and {results.TIMESERIES_FILE})")
    try:
        with _sigint_deferred():
            res = results.load(run_dir)
            gc.collect()  # free h5py's leftovers now, while SIGINT is held, not at a random later point
            return res
    except FileNotFoundError as exc:
        raise RunDataError(str(exc)) from None
    except (OSError, ValueError) as exc:  # unreadable NetCDF (h5py: OSError) or JSON (ValueError)
        raise RunDataError(f"{run_dir}: cannot read the run ({type(exc).__name__}: {exc})") from None


@contextlib.contextmanager
def _sigint_deferred():
    """Hold SIGINT (Ctrl-C) back while h5py reads: a KeyboardInterrupt raised inside h5py's weakref
    callbacks can leave its global lock taken, and the process then hangs instead of stopping. The
    signal stays pending and is delivered, as a KeyboardInterrupt, right after the read."""
    if threading.current_thread() is not threading.main_thread() or not hasattr(signal, "pthread_sigmask"):
        yield
        return
    old = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


def require(ds, names: tuple[str, ...], what: str, run_dir: Path) -> None:
    """Raise RunDataError if any of `names` is missing from the dataset."""
    missing = [n for n in names if n not in ds.variables]
    if missing:
        raise RunDataError(f"{run_dir}/{results.TIMESERIES_FILE}: {what} needs {', '.join(missing)} "
                           f"(see the layout in plfsep_mb/results.py)")


def push_end_time(ds) -> float:
    """End of the push phase (s): the first sample in free flight, else the last sample."""
    t = ds["time"].values
    if "phase" in ds.variables:
        free = np.flatnonzero(ds["phase"].values >= 1)
        if free.size:
            return float(t[free[0]])
    return float(t[-1])


# ----------------------------------------------------------------------------------------------
# Geometry helpers


def decimate(vertices: np.ndarray, faces: np.ndarray, max_faces: int) -> tuple[np.ndarray, np.ndarray]:
    """Vertex-clustering decimation: (labels (V,) → new vertex index, new faces) with at most max_faces
    faces. New vertices are the means of their clusters (`cluster_mean`); identity when small enough."""
    vertices = np.asarray(vertices, dtype=float)
    faces = np.asarray(faces, dtype=np.int64)
    if len(faces) <= max_faces:
        return np.arange(len(vertices)), faces
    tri = vertices[faces]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1).sum()
    h = math.sqrt(2.0 * area / max_faces)  # a regular triangulation has ≈ 2 area / h² faces
    lo = vertices.min(axis=0)
    while True:
        cells = np.floor((vertices - lo) / h).astype(np.int64)
        _, labels = np.unique(cells, axis=0, return_inverse=True)
        labels = labels.ravel()
        f = labels[faces]
        keep = (f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 0] != f[:, 2])
        f = f[keep]
        f = f[np.unique(np.sort(f, axis=1), axis=0, return_index=True)[1]]
        if len(f) <= max_faces:
            return labels, f
        h *= 1.15


def cluster_mean(values: np.ndarray, labels: np.ndarray) -> np.ndarray:
    """Mean of (V, 3) values over each cluster label."""
    n = int(labels.max()) + 1
    counts = np.bincount(labels, minlength=n).astype(float)
    return np.stack([np.bincount(labels, weights=values[:, k], minlength=n) for k in range(3)], axis=1) / counts[:, None]


def convex_hull_mesh(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Vertices and outward faces of the convex hull of points."""
    import trimesh

    hull = trimesh.convex.convex_hull(np.asarray(points, dtype=float))
    return np.asarray(hull.vertices), np.asarray(hull.faces)


def _quat_y_to(d: np.ndarray) -> list[float]:
    """Quaternion (x, y, z, w) rotating +y onto the unit vector d."""
    y = np.array([0.0, 1.0, 0.0])
    c = float(np.dot(y, d))
    if c < -1.0 + 1e-12:
        return [1.0, 0.0, 0.0, 0.0]
    axis = np.cross(y, d)
    q = np.array([axis[0], axis[1], axis[2], 1.0 + c])
    return list(q / np.linalg.norm(q))


def _nice(x: float) -> float:
    """Largest 1, 2 or 5 × 10^n not above x (x > 0)."""
    e = math.floor(math.log10(x))
    for m in (5.0, 2.0, 1.0):
        if m * 10.0**e <= x * (1 + 1e-12):
            return m * 10.0**e
    return 10.0**e


def _nice_up(x: float) -> float:
    """Smallest 1, 2 or 5 × 10^n not below x (x > 0)."""
    e = math.floor(math.log10(x))
    for m in (1.0, 2.0, 5.0, 10.0):
        if m * 10.0**e >= x * (1 - 1e-12):
            return m * 10.0**e
    return 10.0 ** (e + 1)


# ----------------------------------------------------------------------------------------------
# Timeline: animation time ↔ run time


def timeline(time: np.ndarray, t_push: float, fps: float, push_seconds: float, free_seconds: float):
    """Animation frames: (frame run times, sample indices, push slow-down divisor, free-flight speed-up).

    The push phase [t0, t_push] plays slowed down by a round divisor so that it lasts about
    push_seconds; the free flight plays at real time, or sped up by a round factor when it would last
    longer than free_seconds."""
    t0, t1 = float(time[0]), float(time[-1])
    push = max(t_push - t0, 0.0)
    free = max(t1 - max(t_push, t0), 0.0)
    divisor = _nice(push_seconds / push) if push > 0 else 1.0
    speed = 1.0 if free <= free_seconds else _nice_up(free / free_seconds)
    a_push = push * divisor
    a_total = a_push + free / speed
    n = max(int(math.ceil(a_total * fps)), 1)
    tau = np.arange(n + 1) / fps
    run_t = np.where(tau <= a_push, t0 + tau / divisor, t_push + (tau - a_push) * speed)
    run_t = np.clip(run_t, t0, t1)
    run_t[-1] = t1
    idx = np.clip(np.searchsorted(time, run_t), 0, len(time) - 1)
    # nearest sample, not the next one
    prev = np.clip(idx - 1, 0, len(time) - 1)
    idx = np.where(np.abs(time[prev] - run_t) <= np.abs(time[idx] - run_t), prev, idx)
    return run_t, idx, divisor, speed


# ----------------------------------------------------------------------------------------------
# The scene


def build_replay(run_dir, out: Path | None = None, *, fps: float = 30.0, push_seconds: float = 5.0,
                 free_seconds: float = 10.0, max_faces: int = 12000, max_copies: int = 8,
                 amplification: float | None = None) -> Path:
    """Write run_dir/replay.html (or `out`) from a saved run; return its path.

    Meshes above max_faces faces are decimated; at most max_copies deformed copies per sector are
    made (snapshots evenly chosen); the elastic displacement is amplified so that its largest value
    reads about 5 % of the fairing height (a round factor, printed on the page) unless `amplification`
    is given. The file is kept under 20 MB by halving max_faces if needed. Ctrl-C during the build
    stops it when the build is done (results.deferred_interrupt: h5py must not see the interrupt)."""
    with results.deferred_interrupt():
        return _build_replay(Path(run_dir), out, fps, push_seconds, free_seconds, max_faces, max_copies,
                             amplification)


def _build_replay(run_dir: Path, out, fps, push_seconds, free_seconds, max_faces, max_copies, amplification) -> Path:
    res = load_run(run_dir)
    out = Path(out) if out is not None else run_dir / REPLAY_FILE
    while True:
        page = _scene_html(res, run_dir, fps, push_seconds, free_seconds, max_faces, max_copies, amplification)
        if len(page.encode("utf-8")) <= MAX_HTML_BYTES or max_faces < 500:
            break
        max_faces //= 2
    return results.write_text_atomic(out, page)


def _elastic_copies(ds, max_copies: int, amplification, height: float, notes: list):
    """(chosen snapshot indices, amplification, snapshot displacements): up to max_copies evenly spread
    deformation snapshots, amplified so the largest reads about 5 % of the fairing height unless
    `amplification` is given."""
    snap_t = ds["snapshot_time"].values if "snapshot_time" in ds.variables else np.zeros(0)
    snap_d = ds["snapshot_displacement"].values if "snapshot_displacement" in ds.variables else None
    chosen = np.unique(np.round(np.linspace(0, len(snap_t) - 1, min(max_copies, len(snap_t))))).astype(int) \
        if len(snap_t) else np.zeros(0, dtype=int)
    max_disp = float(np.max(np.linalg.norm(snap_d[chosen], axis=-1))) if snap_d is not None and len(chosen) else 0.0
    if max_disp > 0:
        return chosen, (float(amplification) if amplification else _nice(0.05 * height / max_disp)), snap_d
    notes.append("no elastic deformation snapshots in this run")
    return np.zeros(0, dtype=int), 1.0, snap_d


def _add_sectors(vis, root, anim, ds, sectors, labels, faces, chosen, amp, snap_d, pos, quat, shown) -> None:
    """One rigid mesh per sector in its body frame, its amplified deformed copies, and their
    position / orientation / visibility tracks."""
    import meshcat.geometry as g

    shared_v = ds["mesh_vertices"].values
    rotations = (ds["sector_mesh_rotation"].values if "sector_mesh_rotation" in ds.variables
                 else np.broadcast_to(np.eye(3), (len(sectors), 3, 3)))
    for i, sec in enumerate(sectors):
        material = g.MeshLambertMaterial(color=SECTOR_COLORS.get(sec, 0xBBBBBB), side=2)
        body_v = shared_v @ rotations[i].T
        node = root["sectors"][sec]
        node["rigid"].set_object(g.TriangularMeshGeometry(cluster_mean(body_v, labels), faces), material)
        for c, k in enumerate(chosen):
            dv = cluster_mean(body_v + amp * snap_d[k, i], labels)
            node[f"elastic_{c}"].set_object(g.TriangularMeshGeometry(dv, faces), material)
            node[f"elastic_{c}"].set_property("visible", False)
        for f in range(len(pos)):
            with anim.at_frame(vis, f) as frame:
                frame[f"plfsep/sectors/{sec}"].set_property("position", "vector3", pos[f, i].tolist())
                frame[f"plfsep/sectors/{sec}"].set_property("quaternion", "quaternion", quat[f, i].tolist())
        _visibility_track(anim, vis, f"plfsep/sectors/{sec}/rigid", shown == -1)
        for c in range(len(chosen)):
            _visibility_track(anim, vis, f"plfsep/sectors/{sec}/elastic_{c}", shown == c)


def _add_vehicle(vis, root, anim, ds, summary, vehicle, notes: list) -> None:
    """Payload envelope (translucent) and booster, moving with vehicle_position."""
    import meshcat.geometry as g

    envelope = _envelope_points(ds, summary)
    if envelope is None:
        notes.append("no payload envelope / booster geometry in this run")
    else:
        payload_pts, booster_pts = envelope
        root["vehicle"]["payload"].set_object(
            g.TriangularMeshGeometry(*convex_hull_mesh(payload_pts)),
            g.MeshLambertMaterial(color=PAYLOAD_COLOR, opacity=0.35, transparent=True, depthWrite=False))
        root["vehicle"]["booster"].set_object(g.TriangularMeshGeometry(*convex_hull_mesh(booster_pts)),
                                              g.MeshLambertMaterial(color=BOOSTER_COLOR))
    for f in range(len(vehicle)):
        with anim.at_frame(vis, f) as frame:
            frame["plfsep/vehicle"].set_property("position", "vector3", vehicle[f].tolist())


def _set_view(vis, anim, vehicle, z_mid: float, height: float) -> None:
    """Camera following the vehicle; lights without fall-off at this scale; a wider grid."""
    d = 1.25 * height
    for f in range(len(vehicle)):
        with anim.at_frame(vis, f) as frame:
            frame["/Cameras/default"].set_property("position", "vector3", (vehicle[f] + [0, 0, z_mid]).tolist())
    cam = vis["/Cameras/default/rotated/<object>"]
    cam.set_property("position", [0.75 * d, 0.15 * d, 0.95 * d])  # y-up camera frame: (x, z, -y) of the world
    cam.set_property("far", 50.0 * d)
    for light in ("PointLightPositiveX", "PointLightNegativeX"):
        vis[f"/Lights/{light}/<object>"].set_property("distance", 0.0)
    vis["/Lights/PointLightPositiveX"].set_transform(_translation([0.8 * d, 0.8 * d, d]))
    vis["/Lights/PointLightNegativeX"].set_transform(_translation([-0.8 * d, -0.8 * d, d]))
    vis["/Grid"].set_transform(np.diag([5.0, 5.0, 5.0, 1.0]))


def _scene_html(res: results.Result, run_dir: Path, fps, push_seconds, free_seconds, max_faces, max_copies,
                amplification) -> str:
    import meshcat
    from meshcat.animation import Animation

    ds, summary = res.dataset, res.summary
    require(ds, ("sector_position", "sector_quaternion", "mesh_vertices", "mesh_faces"), "the replay", run_dir)
    time = ds["time"].values
    sectors = [str(s) for s in ds["sector"].values]
    t_push = push_end_time(ds)
    run_t, idx, divisor, speed = timeline(time, t_push, fps, push_seconds, free_seconds)
    nf = len(idx)
    pos = ds["sector_position"].values[idx]
    quat = ds["sector_quaternion"].values[idx].copy()
    for k in range(1, nf):  # keep consecutive keyframes in one hemisphere so slerp takes the short way
        flip = np.sum(quat[k] * quat[k - 1], axis=-1) < 0
        quat[k, flip] *= -1.0
    vehicle = ds["vehicle_position"].values[idx] if "vehicle_position" in ds.variables else np.zeros((nf, 3))
    notes = []

    window = OfflineWindow(title=f"plfsep replay: {summary.get('case', run_dir.name)}")
    vis = meshcat.Visualizer(window=window)
    root = vis["plfsep"]

    shared_v, faces_full = ds["mesh_vertices"].values, ds["mesh_faces"].values
    labels, faces = decimate(shared_v, faces_full, max_faces)
    if len(faces) < len(faces_full):
        notes.append(f"sector mesh decimated {len(faces_full)} → {len(faces)} faces")
    height = float(np.ptp(shared_v[:, 2])) or 1.0
    chosen, amp, snap_d = _elastic_copies(ds, max_copies, amplification, height, notes)
    snap_t = ds["snapshot_time"].values[chosen] if len(chosen) else []
    shown = _shown_copy(run_t, snap_t) if len(chosen) else np.full(nf, -1)

    anim = Animation(default_framerate=fps)
    _add_sectors(vis, root, anim, ds, sectors, labels, faces, chosen, amp, snap_d, pos, quat, shown)
    _add_vehicle(vis, root, anim, ds, summary, vehicle, notes)
    required = float(summary.get("clearance", {}).get("required_m", 0.0) or 0.0)
    clear_info = None
    if all(n in ds.variables for n in ("clearance", "witness_sector", "witness_body")):
        clear_info = _clearance_track(anim, vis, root, ds, idx, required, height)
    else:
        notes.append("no clearance history in this run")
    _set_view(vis, anim, vehicle, float(ds["sector_position"].values[0, :, 2].mean()), height)
    vis.set_animation(anim, play=True, repetitions=1000)

    window.overlay_html, window.overlay_script = _overlay(summary, sectors, run_t, fps, t_push, divisor, speed, amp,
                                                          snap_t, shown, clear_info, required, notes, ds)
    return vis.static_html()


def _translation(p) -> np.ndarray:
    m = np.eye(4)
    m[:3, 3] = p
    return m


def _shown_copy(run_t: np.ndarray, snap_t: np.ndarray) -> np.ndarray:
    """Per frame, which deformed copy is shown (-1: the undeformed mesh): copy k over the half-way
    points to its neighbours, the end copies half a spacing beyond their snapshot."""
    snap_t = np.asarray(snap_t, dtype=float)
    if snap_t.size == 1:
        half = np.array([0.5 * max(abs(snap_t[0]), 1e-3)])
        edges = np.array([snap_t[0] - half[0], snap_t[0] + half[0]])
    else:
        mids = 0.5 * (snap_t[1:] + snap_t[:-1])
        edges = np.concatenate([[snap_t[0] - (mids[0] - snap_t[0])], mids, [snap_t[-1] + (snap_t[-1] - mids[-1])]])
    k = np.searchsorted(edges, run_t, side="right") - 1
    return np.where((k >= 0) & (k < snap_t.size), k, -1)


def _visibility_track(anim, vis, path: str, visible: np.ndarray) -> None:
    """Keys only where the visibility changes (boolean tracks hold their value between keys)."""
    n = len(visible)
    for f in range(n):
        if f == 0 or f == n - 1 or visible[f] != visible[f - 1]:
            with anim.at_frame(vis, f) as frame:
                frame[path].set_property("visible", "boolean", bool(visible[f]))


def _envelope_points(ds, summary):
    """(payload hull points, booster hull points) in the vehicle frame, from the dataset or case_json."""
    if "payload_envelope_points" in ds.variables and "booster_points" in ds.variables:
        return ds["payload_envelope_points"].values, ds["booster_points"].values
    try:
        v = json.loads(ds.attrs["case_json"])["vehicle"]
    except (KeyError, TypeError, ValueError):
        return None
    from plfsep_mb.physics.geometry import Envelope

    env = Envelope(v["payload_envelope_diameter"] / 2, v["payload_envelope_cylinder_length"],
                   v["payload_envelope_cone_length"], v["payload_envelope_tip_diameter"] / 2,
                   v["booster_diameter"] / 2, v["booster_length"])
    return env.payload_points(), env.booster_points()


def _clearance_track(anim, vis, root, ds, idx, required: float, height: float) -> dict:
    """Animate the minimum-clearance segment (a unit cylinder scaled to the witness points): green,
    red once its pair is in recontact (the certified verdict, not the raw value: a pair in contact at
    t = 0 is 'attached' until it opens past the required clearance, then 'separating' until its min
    statistics start); return the per-frame values, pairs and states for the overlay."""
    import meshcat.geometry as g

    radius = 0.004 * height
    root["clearance"]["ok"].set_object(g.Cylinder(1.0, radius), g.MeshLambertMaterial(color=0x00E060))
    root["clearance"]["low"].set_object(g.Cylinder(1.0, radius), g.MeshLambertMaterial(color=0xFF2020))
    root["clearance"]["witness"].set_object(g.Sphere(2.5 * radius), g.MeshLambertMaterial(color=0xFFFF40))
    clear = ds["clearance"].values[idx]
    ws, wb = ds["witness_sector"].values[idx], ds["witness_body"].values[idx]
    pair_names = [str(p) for p in ds["pair"].values] if "pair" in ds.coords else [str(i) for i in range(clear.shape[1])]
    npair = clear.shape[1]
    t_frames = ds["time"].values[idx]

    def pair_times(name):
        return ds[name].values if name in ds.variables else np.full(npair, np.nan)

    opened, watch = pair_times("pair_opened_time_s"), pair_times("pair_watch_time_s")
    rc_t = pair_times("pair_recontact_time_s")
    if "pair_opened_time_s" not in ds.variables:
        opened = np.zeros(npair)         # older runs: every pair taken as open from t = 0
    value, pair, ok, status = [], [], [], []
    for f in range(len(idx)):
        t = t_frames[f]
        attached = ~(t >= opened)
        row = np.where(np.isfinite(clear[f]), clear[f], np.inf)
        if (~attached & np.isfinite(row)).any():
            row = np.where(attached, np.inf, row)      # attached pairs are not the min clearance
        p = int(np.argmin(row))
        state = ("RECONTACT" if t >= rc_t[p] else "attached" if attached[p]
                 else "separating" if not t >= watch[p] else "")
        n_att = int(attached.sum())
        status.append(state + (f"; {n_att} pair(s) attached" if n_att and not attached[p] else ""))
        a, b = ws[f, p], wb[f, p]
        good = bool(np.isfinite(row[p]) and np.all(np.isfinite(a)) and np.all(np.isfinite(b)))
        length = float(np.linalg.norm(b - a)) if good else 0.0
        direction = (b - a) / length if length > 1e-9 else np.array([0.0, 0.0, 1.0])
        mid = 0.5 * (a + b) if good else np.zeros(3)
        value.append(float(row[p]) if good else None)
        pair.append(pair_names[p] if good else "")
        ok.append(good and state != "RECONTACT")
        with anim.at_frame(vis, f) as frame:
            for name in ("ok", "low"):
                node = frame[f"plfsep/clearance/{name}"]
                node.set_property("position", "vector3", mid.tolist())
                node.set_property("quaternion", "quaternion", _quat_y_to(direction))
                node.set_property("scale", "vector3", [1.0, max(length, 1e-4), 1.0])
            frame["plfsep/clearance/witness"].set_property("position", "vector3", (a if good else mid).tolist())
    ok = np.array(ok)
    valid = np.array([v is not None for v in value])
    _visibility_track(anim, vis, "plfsep/clearance/ok", ok & valid)
    _visibility_track(anim, vis, "plfsep/clearance/low", ~ok & valid)
    _visibility_track(anim, vis, "plfsep/clearance/witness", valid)
    return {"value": value, "pair": pair, "status": status}


def _overlay(summary, sectors, run_t, fps, t_push, divisor, speed, amp, snap_t, shown, clear_info, required,
             notes, ds) -> tuple[str, str]:
    """Overlay HTML and the script that updates it from the animation clock."""
    swatches = "".join(f'<span class="sw" style="background:#{SECTOR_COLORS.get(s, 0xBBBBBB):06x}"></span>{s}'
                       for s in sectors)
    swatches += (f'<span class="sw" style="background:#{PAYLOAD_COLOR:06x};opacity:0.6"></span>payload envelope'
                 f'<span class="sw" style="background:#{BOOSTER_COLOR:06x}"></span>booster')
    clr = summary.get("clearance", {})
    verdict = ""
    if clr and clr.get("min_m") is None:  # not computed (e.g. a run that stopped): no verdict, never "clear"
        verdict = "no clearance verdict"
    elif clr:
        v = clr.get("verdict") or ("recontact" if clr.get("recontact") else "clear")
        word = {"recontact": "RECONTACT", "clear": "clear (no recontact)",
                "undetermined": f"UNDETERMINED ({clr.get('verdict_reason') or 'certificate incomplete'})"}[v]
        verdict = (f"min clearance {clr.get('min_m', float('nan')) * 1e3:.1f} mm ({clr.get('sector', '?')} / "
                   f"{clr.get('body', '?')}, t = {clr.get('time_s', float('nan')):.3f} s), required "
                   f"{required * 1e3:.1f} mm: {word}")
    head = html.escape(f"plfsep replay — {summary.get('case', '')} ({summary.get('strands', '?')} strands)"
                       + (f" — {results.status_line(summary)}" if results.status_line(summary) else ""))
    overlay_html = (
        '<div id="plfsep-overlay">'
        f'<div>{head}</div>'
        '<div class="big" id="plfsep-time">t = 0</div>'
        '<div id="plfsep-phase"></div>'
        '<div id="plfsep-clear"></div>'
        '<div id="plfsep-deform"></div>'
        f'<div>{swatches}</div>'
        f'<div>{html.escape(verdict)}</div>'
        f'<div>{html.escape("; ".join(notes))}</div>'
        '</div>')
    data = {
        "fps": fps, "run_t": [float(x) for x in run_t], "t_push": t_push, "divisor": divisor, "speed": speed,
        "amp": amp, "snap_t": [float(x) for x in snap_t], "shown": [int(x) for x in shown],
        "clear": clear_info["value"] if clear_info else None, "pair": clear_info["pair"] if clear_info else None,
        "status": clear_info["status"] if clear_info else None,
        "required": required,
    }
    script = "var PLFSEP = " + json.dumps(data, allow_nan=False) + ";\n" + _OVERLAY_JS
    return overlay_html, script


_OVERLAY_JS = r"""
(function () {
  function fmt(t) {
    if (Math.abs(t) < 1.0) return (t * 1e3).toFixed(2) + " ms";
    return t.toFixed(3) + " s";
  }
  var n = PLFSEP.run_t.length;
  var el_t = document.getElementById("plfsep-time"), el_p = document.getElementById("plfsep-phase");
  var el_c = document.getElementById("plfsep-clear"), el_d = document.getElementById("plfsep-deform");
  function update() {
    var f = Math.round((viewer.animator.time || 0) * PLFSEP.fps);
    f = Math.max(0, Math.min(n - 1, f));
    var t = PLFSEP.run_t[f];
    el_t.textContent = "t = " + fmt(t);
    if (t < PLFSEP.t_push) {
      el_p.textContent = "push phase, played 1/" + PLFSEP.divisor + " of real time";
    } else {
      el_p.textContent = "free flight, played " + (PLFSEP.speed == 1 ? "at real time" : PLFSEP.speed + "x real time");
    }
    if (PLFSEP.clear && PLFSEP.clear[f] !== null) {
      var c = PLFSEP.clear[f];
      var s = PLFSEP.status[f];
      el_c.textContent = "min clearance " + (c * 1e3).toFixed(1) + " mm (" + PLFSEP.pair[f] + ")" +
        (s ? "  " + s : "");
    } else {
      el_c.textContent = "";
    }
    var k = PLFSEP.shown[f];
    el_d.textContent = k >= 0 ? ("elastic deformation x" + PLFSEP.amp + " (snapshot t = " + fmt(PLFSEP.snap_t[k]) + ")")
      : (PLFSEP.snap_t.length ? "elastic deformation shown x" + PLFSEP.amp + " during its snapshots" : "");
    requestAnimationFrame(update);
  }
  update();
})();
"""
