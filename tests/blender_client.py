"""Blender as the client that reads and writes point caches (PC2, MDD): the test side's harness.

Blender opens a point cache with its **Mesh Cache modifier** and writes one with its bundled add-ons
(``io_export_pc2``: ``export_shape.pc2``; ``io_shape_mdd``: ``export_shape.mdd``). The functions here run
Blender headless in a subprocess::

    blender -b --factory-startup --python-exit-code 1 --python tests/blender/SCRIPT.py -- ARGS

with the Blender-side scripts in tests/blender/ (Blender's Python has no numpy: arrays cross as .npy files
that those scripts read and write by hand). Tests skip where :func:`blender` is None ("Blender not
installed"). Written against Debian's Blender 3.4.1 (``apt-get install blender``).

OBJ files are imported with ``bpy.ops.wm.obj_import(forward_axis='Y', up_axis='Z')``: Blender's own axes, so
the object's world matrix is the identity and Blender's coordinates are the file's. (The importer's
defaults, forward -Z and up Y, keep the file's coordinates in the mesh too but give the object a rotation
of 90 degrees about X, world (x, y, z) = file (x, -z, y), to within 4.4e-8 of an exact matrix: what an
exporter in world space, like MDD's, would then write.) The importer keeps the file's vertex order;
:func:`cache_positions` checks it, and the coordinates, against the file's ``v`` lines.

How the Mesh Cache modifier maps scene frames to cache frames (Blender 3.4, MOD_meshcache sources)
--------------------------------------------------------------------------------------------------
Its defaults: ``play_mode='SCENE'``, ``time_mode='FRAME'``, ``frame_start=0.0``, ``frame_scale=1.0``,
``interpolation='LINEAR'``, ``deform_mode='OVERWRITE'``, ``factor=1.0``, ``forward_axis='POS_Y'``,
``up_axis='POS_Z'``, ``flip_axis=set()`` (and ``cache_format='MDD'``).

- ``play_mode='SCENE'``: t = frame_scale * T - frame_start, where T is the scene's time: in
  ``time_mode='FRAME'`` the scene frame (with subframe), in 'TIME' and 'FACTOR' that divided by the fps.
  (``play_mode='CUSTOM'`` takes t from ``eval_frame``, ``eval_time`` or ``eval_factor`` instead.)
- ``time_mode='FRAME'`` (the default): t *is* the 0-based index into the file's frames, for PC2 and MDD
  alike. The PC2 header's start frame and sample rate are ignored, and so are MDD's frame times. So with
  every default, scene frame f shows cache frame f: scene frame 1 (a scene's usual first frame) shows the
  file's *second* frame, frame 0 its first.
- ``time_mode='TIME'``: PC2: index = ((t / fps) - start) / sampling, t already in seconds (so the scene's
  time is divided by the fps twice: a Blender bug). MDD: the index found by searching the file's frame
  times for t (seconds), interpolated between the two times around it.
- ``time_mode='FACTOR'``: index = clamp(t, 0, 1) * frames.
- then the index is clamped to [0, frames - 1]; ``interpolation='NONE'`` rounds it to the nearest
  frame; 'LINEAR' blends frames floor(i) and floor(i) + 1 by the fraction, unless that fraction is at most
  a small epsilon (FRAME_SNAP_EPS, 1e-4), when frame floor(i) is read alone: at whole scene frames 'LINEAR'
  reads one frame exactly too.
- axes: (forward, up) = (+Y, +Z), Blender's own, is no conversion; other settings rotate the file's
  coordinates, then ``flip_axis`` negates.

All of this was checked on Blender 3.4.1 (test_blender_client.py holds the FRAME cases): a PC2 with start
5 and sampling 0.5 and an MDD with times 3, 7, 7.5, 100 s are read alike, scene frame f -> frame f;
scene frames past the ends give the first or last frame; in 'TIME' at 24 fps a PC2 (start 0, sampling 1)
reaches its frame 1 at scene frame 576 (= 24 * 24), while an MDD with times k / 24 reaches frame k at
scene frame k. To show a Blender-exported PC2 or MDD (first frame written at scene frame 1) at the scene
frames it was exported from, set the modifier's ``frame_start=1.0``: scene frame f then reads index f - 1.

:data:`EXACT` is the setting :func:`cache_positions` uses: every default but ``interpolation='NONE'``, so
scene frame k reads cache frame k (0-based) exactly, nothing blended.

Blender's exporters (Blender 3.4.1's add-ons)
---------------------------------------------
- PC2, ``bpy.ops.export_shape.pc2`` (add-on ``io_export_pc2``, "Export Pointcache Format(.pc2)" 1.1.2,
  shipped with Debian's Blender 3.4 but not enabled by default): options ``rot_x90`` (default **True**:
  "Convert to Y-up", each point (x, y, z) written as (x, z, -y)), ``world_space`` (default False),
  ``apply_modifiers`` (default True), ``range_start`` (1), ``range_end`` (250), ``sampling`` (an enum of
  strings '0.01' ... '10', default '1'). It writes the header start frame = range_start and sample rate
  = sampling, as floats, and int((end - start) / sampling) + 1 frames, sampled at start + i * sampling.
  We export with ``rot_x90=False`` so the file holds Blender's (= the OBJ file's) coordinates.
- MDD, ``bpy.ops.export_shape.mdd`` (add-on ``io_shape_mdd``, "NewTek MDD format" 1.0.1, shipped, not enabled
  by default either: the operator does not exist until it is): options ``fps`` (default 25.0 when run from a
  script; the File menu's dialog puts in the scene's fps), ``frame_start`` (1), ``frame_end`` (250),
  ``use_rest_frame`` (default False). No axis option: it writes the evaluated mesh in world space (object
  matrix applied). It writes frame_end - frame_start + 1 frames (one more with use_rest_frame: the mesh as
  evaluated at frame_start, written first), with times i / fps for i = 0, 1, ...: the times start at 0
  whatever frame_start is.
"""

import json
import os
import pathlib
import shutil
import struct
import subprocess
import tempfile

import numpy as np

HERE = pathlib.Path(__file__).resolve().parent
SCRIPTS = HERE / "blender"

#: The Mesh Cache modifier's settings with which scene frame k reads cache frame k (0-based) exactly:
#: Blender's defaults except ``interpolation='NONE'``.
EXACT = {
    "play_mode": "SCENE",
    "time_mode": "FRAME",
    "frame_start": 0.0,
    "frame_scale": 1.0,
    "interpolation": "NONE",
    "deform_mode": "OVERWRITE",
    "factor": 1.0,
    "forward_axis": "POS_Y",
    "up_axis": "POS_Z",
    "flip_axis": [],
}

#: Seconds one Blender run may take before it counts as hung.
TIMEOUT = 300


def blender():
    """The path of the Blender executable (``$BLENDER``, else ``blender`` on the PATH), or None where there
    is none."""
    env = os.environ.get("BLENDER")
    if env:
        return env if os.path.isfile(env) and os.access(env, os.X_OK) else None
    return shutil.which("blender")


def version():
    """Blender's version line, e.g. ``'Blender 3.4.1'``, or None without Blender."""
    exe = blender()
    if exe is None:
        return None
    out = subprocess.run([exe, "--version"], capture_output=True, text=True, timeout=TIMEOUT).stdout
    return out.splitlines()[0].strip() if out else None


def run(script, *args):
    """Run ``tests/blender/SCRIPT`` inside Blender (background, factory settings, a Python error is exit code
    1) with ``args`` after ``--``; returns the completed process. Raises RuntimeError, with Blender's output,
    if it fails; FileNotFoundError without Blender."""
    exe = blender()
    if exe is None:
        raise FileNotFoundError("Blender not installed")
    cmd = [exe, "-b", "--factory-startup", "--python-exit-code", "1", "--python", str(SCRIPTS / script), "--",
           *map(str, args)]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=TIMEOUT)
    if proc.returncode != 0 or "Traceback" in proc.stderr:
        raise RuntimeError(f"Blender failed ({proc.returncode}): {' '.join(cmd)}\n--- stdout\n{proc.stdout}\n"
                           f"--- stderr\n{proc.stderr}")
    return proc


def obj_vertices(path):
    """The ``v x y z`` lines of an OBJ file as a (N, 3) float64 array, in the file's order."""
    rows = []
    with open(path) as f:
        for line in f:
            parts = line.split()
            if parts and parts[0] == "v":
                rows.append([float(x) for x in parts[1:4]])
    return np.array(rows, dtype=np.float64).reshape(-1, 3)


def cache_format(path):
    """'PC2' or 'MDD', from the file's extension (the Mesh Cache modifier's ``cache_format``)."""
    ext = pathlib.Path(path).suffix.lower()
    if ext not in (".pc2", ".mdd"):
        raise ValueError(f"{path}: want a .pc2 or .mdd file")
    return ext[1:].upper()


def cache_positions(mesh_path, cache_path, frames, settings=None):
    """The vertex positions that Blender's Mesh Cache modifier gives the mesh ``mesh_path`` (an OBJ) reading
    ``cache_path`` (PC2 or MDD, by extension), at each scene frame of ``frames``: a (len(frames), N, 3)
    float32 array.

    The mesh is imported without axis conversion, and its imported coordinates are checked to equal the
    file's ``v`` lines, in order (to float32). With ``settings`` None the modifier has :data:`EXACT`, under
    which scene frame k reads the file's frame k (0-based) exactly; else ``settings`` is a dict of the
    modifier's properties set over Blender's defaults (e.g. ``{}`` for every default). A fractional frame
    sets the scene's subframe."""
    frames = [float(f) for f in frames]
    settings = EXACT if settings is None else settings
    with tempfile.TemporaryDirectory(prefix="gcdeform-blender-") as tmp:
        out, rest = os.path.join(tmp, "positions.npy"), os.path.join(tmp, "rest.npy")
        run("cache_positions.py", os.path.abspath(mesh_path), os.path.abspath(cache_path),
            cache_format(cache_path), out, rest, ",".join(repr(f) for f in frames), json.dumps(settings))
        positions, imported = np.load(out), np.load(rest)
    expected = obj_vertices(mesh_path).astype(np.float32)
    if imported.shape != expected.shape or not np.array_equal(imported, expected):
        raise AssertionError(f"Blender's import of {mesh_path} is not the file's vertices in order "
                             f"({imported.shape} vs {expected.shape})")
    return positions


def export_cage_animation(cage_obj_path, poses, out_path, frame_start=1, fps=24, options=None):
    """Have Blender export an animation of the cage ``cage_obj_path`` (an OBJ) through ``poses``, a (K, V, 3)
    array, to ``out_path`` (``.pc2`` or ``.mdd``) with its own exporter; returns None.

    Scene frame ``frame_start + k`` has vertex positions ``poses[k]`` (as float32), by shape keys keyed one
    per frame (tests/blender/export_cage_animation.py says how, exactly); the scene's range is those K frames
    and its fps ``fps``. PC2: ``export_shape.pc2(rot_x90=False, world_space=False, apply_modifiers=True,
    range_start=frame_start, range_end=frame_start + K - 1, sampling='1')``. MDD: ``export_shape.mdd(fps=fps,
    frame_start=frame_start, frame_end=frame_start + K - 1, use_rest_frame=False)``. Either file then holds
    the K poses, in order, with the file's own coordinates: a PC2 header (start frame_start, sampling 1.0,
    K frames), MDD times k / fps from 0. ``options``, a dict, replaces those exporter options (e.g.
    ``{"rot_x90": True}`` for the PC2 exporter's default axes, ``{"use_rest_frame": True}``)."""
    poses = np.ascontiguousarray(poses, dtype="<f4")
    if poses.ndim != 3 or poses.shape[2] != 3:
        raise ValueError(f"poses: want (K, V, 3), got {poses.shape}")
    cache_format(out_path)
    with tempfile.TemporaryDirectory(prefix="gcdeform-blender-") as tmp:
        src = os.path.join(tmp, "poses.npy")
        np.save(src, poses)
        run("export_cage_animation.py", os.path.abspath(cage_obj_path), src, os.path.abspath(out_path),
            int(frame_start), int(fps), json.dumps(options or {}))


# --- minimal, independent PC2 and MDD readers and writers: enough to check fixtures and the harness ----

PC2_MAGIC = b"POINTCACHE2\0"


def read_pc2(path):
    """A PC2 file as (header dict: version, points, start, sampling, frames; (frames, points, 3) float32).
    Little-endian: 12-byte magic, int32 version, int32 points, float32 start frame, float32 sample rate,
    int32 frames, then frames x points x 3 float32. Raises ValueError on a wrong magic or size."""
    data = pathlib.Path(path).read_bytes()
    if data[:12] != PC2_MAGIC:
        raise ValueError(f"{path}: not a PC2 file (magic {data[:12]!r})")
    version, points, start, sampling, frames = struct.unpack("<iiffi", data[12:32])
    body = np.frombuffer(data, dtype="<f4", offset=32)
    if body.size != frames * points * 3:
        raise ValueError(f"{path}: {body.size} floats after the header, want {frames} x {points} x 3")
    header = {"version": version, "points": points, "start": start, "sampling": sampling, "frames": frames}
    return header, body.reshape(frames, points, 3).astype(np.float32)


def write_pc2(path, positions, start=0.0, sampling=1.0):
    """Write (frames, points, 3) ``positions`` as a PC2 file (version 1) with the given start and sampling."""
    positions = np.ascontiguousarray(positions, dtype="<f4")
    frames, points, _ = positions.shape
    with open(path, "wb") as f:
        f.write(PC2_MAGIC + struct.pack("<iiffi", 1, points, start, sampling, frames))
        f.write(positions.tobytes())


def read_mdd(path):
    """An MDD file as ((frames,) float32 times in seconds, (frames, points, 3) float32). Big-endian: int32
    frames, int32 points, frames float32 times, then frames x points x 3 float32. Raises ValueError on a
    wrong size."""
    data = pathlib.Path(path).read_bytes()
    frames, points = struct.unpack(">ii", data[:8])
    times = np.frombuffer(data, dtype=">f4", count=frames, offset=8)
    body = np.frombuffer(data, dtype=">f4", offset=8 + 4 * frames)
    if body.size != frames * points * 3:
        raise ValueError(f"{path}: {body.size} floats after the times, want {frames} x {points} x 3")
    return times.astype(np.float32), body.reshape(frames, points, 3).astype(np.float32)


def write_mdd(path, positions, times=None, fps=24.0):
    """Write (frames, points, 3) ``positions`` as an MDD file with ``times`` (default k / fps)."""
    positions = np.ascontiguousarray(positions, dtype=">f4")
    frames, points, _ = positions.shape
    times = np.arange(frames) / fps if times is None else np.asarray(times)
    with open(path, "wb") as f:
        f.write(struct.pack(">ii", frames, points))
        f.write(np.asarray(times, dtype=">f4").tobytes())
        f.write(positions.tobytes())
