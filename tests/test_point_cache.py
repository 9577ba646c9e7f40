"""Point caches (PC2, MDD): the files' layout read back by an independent parser, atomic writes, refusals,
and caches as the outputs of apply/deform and as the poses of apply/report/deform/compare."""

import json
import os
import pathlib
import struct
import subprocess
import sys
import textwrap

import blender_client as bc
import numpy as np
import pytest

import gcdeform
from gcdeform.errors import MeshIOError, OptionError, PoseError
from gcdeform.io import read_cage
from gcdeform.io.cache import PointCacheWriter, read_point_cache

from facilities import require_module
from test_cli import ARM, ARM_CAGE, ARM_POSE, gcdeform_cmd

#: float32 storage: |fl32(x) - x| <= 2^-24 |x| (round to nearest; no subnormals at these sizes)
F32 = 2.0**-24


def parse_pc2(path):
    """PC2 by its published layout, with struct alone: (start, rate, (K,N,3) float64)."""
    data = open(path, "rb").read()
    magic, version, n, start, rate, k = struct.unpack("<12siiffi", data[:32])
    assert magic == b"POINTCACHE2\0" and version == 1
    assert len(data) == 32 + 12 * n * k
    return start, rate, np.array(struct.unpack(f"<{3 * n * k}f", data[32:])).reshape(k, n, 3)


def parse_mdd(path):
    """MDD by its published layout, big-endian: ((K,) times, (K,N,3) float64)."""
    data = open(path, "rb").read()
    k, n = struct.unpack(">ii", data[:8])
    times = np.array(struct.unpack(f">{k}f", data[8:8 + 4 * k]))
    assert len(data) == 8 + 4 * k + 12 * n * k
    return times, np.array(struct.unpack(f">{3 * n * k}f", data[8 + 4 * k:])).reshape(k, n, 3)


def frames_of(k=5, n=7, seed=0):
    return np.random.default_rng(seed).normal(size=(k, n, 3)) * 10.0 ** np.arange(-3, 4, 1.5)[:3]


def leftovers(folder):
    return sorted(p for p in os.listdir(folder) if ".tmp-" in p)


# ----------------------------------------------------------------------------- the files


@pytest.mark.parametrize("blocks", [[5], [1, 1, 1, 1, 1], [2, 3]])
def test_pc2_is_the_published_layout(tmp_path, blocks):
    frames = frames_of()
    path = tmp_path / "a.pc2"
    with PointCacheWriter(path, points=7, frames=5, start=3) as w:
        for a, b in zip(np.cumsum([0, *blocks[:-1]]), np.cumsum(blocks), strict=True):
            w.write(frames[a:b])
    start, rate, got = parse_pc2(path)
    assert (start, rate) == (3.0, 1.0)
    assert np.all(np.abs(got - frames) <= F32 * np.abs(frames))  # float32 rounding, nothing else
    c = read_point_cache(path)
    assert c.unit == "frame" and c.frames.tolist() == [3, 4, 5, 6, 7]
    assert np.array_equal(c.positions, got)


def test_mdd_is_the_published_layout(tmp_path):
    frames = frames_of(k=4)
    path = tmp_path / "a.mdd"
    with PointCacheWriter(path, points=7, frames=4, fps=30) as w:
        w.write(frames[:1])
        w.write(frames[1:])
    times, got = parse_mdd(path)
    expected = np.arange(4) / 30
    assert np.all(np.abs(times - expected) <= F32 * expected)
    assert np.all(np.abs(got - frames) <= F32 * np.abs(frames))
    c = read_point_cache(path)
    assert c.unit == "s" and np.array_equal(c.frames, times) and np.array_equal(c.positions, got)


def test_frame_range_of_a_cache(tmp_path):
    path = tmp_path / "a.pc2"
    with PointCacheWriter(path, points=7, frames=5) as w:
        w.write(frames_of())
    whole = read_point_cache(path)
    part = read_point_cache(path, slice(1, None, 2))
    assert part.frames.tolist() == [1, 3] and np.array_equal(part.positions, whole.positions[1::2])


@pytest.mark.parametrize("how", ["raise", "short", "shape", "more"])
def test_a_failed_write_leaves_nothing(tmp_path, how):
    path = tmp_path / "a.mdd"
    with pytest.raises((RuntimeError, ValueError)):
        with PointCacheWriter(path, points=7, frames=5) as w:
            w.write(frames_of(k=2))
            if how == "raise":
                raise RuntimeError("interrupted")
            if how == "shape":
                w.write(np.zeros((1, 6, 3)))
            if how == "more":
                w.write(frames_of(k=4))
    assert not path.exists() and leftovers(tmp_path) == []


def test_bad_files_are_refused_in_one_line(tmp_path):
    good = tmp_path / "good.pc2"
    with PointCacheWriter(good, points=7, frames=5) as w:
        w.write(frames_of())
    data = good.read_bytes()
    cases = {
        "short.pc2": data[:-4],
        "magic.pc2": b"POINTCACHE3\0" + data[12:],
        "empty.pc2": data[:28] + struct.pack("<i", 0),
        "rate.pc2": data[:24] + struct.pack("<f", 0.0) + data[28:],
        "tiny.mdd": b"\0\0\0",
        "long.mdd": struct.pack(">ii", 2, 1) + bytes(4 * 2 + 12 * 2 + 1),
    }
    for name, content in cases.items():
        (tmp_path / name).write_bytes(content)
        with pytest.raises(MeshIOError) as e:
            read_point_cache(tmp_path / name)
        assert name in str(e.value) and "\n" not in str(e.value)


# ----------------------------------------------------------------------------- the pipeline


@pytest.fixture(scope="module")
def arm(tmp_path_factory):
    d = tmp_path_factory.mktemp("arm")
    b = gcdeform.bind_file(ARM, ARM_CAGE, d / "arm.npz")
    rest, pose = read_cage(ARM_CAGE)[0], read_cage(ARM_POSE)[0]
    poses = np.stack([rest + t * (pose - rest) for t in np.linspace(0, 1, 6)])
    np.save(d / "poses.npy", poses)
    with PointCacheWriter(d / "cage.pc2", points=len(rest), frames=len(poses)) as w:
        w.write(poses)
    poses32 = poses.astype(np.float32).astype(np.float64)  # what the cache holds
    np.save(d / "poses32.npy", poses32)
    return dict(dir=d, bind=b.output, poses=poses, poses32=poses32, rest=rest,
                diag=float(np.linalg.norm(np.ptp(rest, axis=0))))


def test_apply_writes_the_positions_as_frames(arm, tmp_path, monkeypatch):
    import gcdeform.pipeline.apply as apply

    poses = arm["dir"] / "poses.npy"
    r = gcdeform.apply_files(arm["bind"], [poses], tmp_path / "f{index}.npy")
    expected = np.stack([np.load(p) for p in r.outputs])
    groups = [(0, 1), (1, 4), (4, 6)]  # as a small budget splits the poses: the frames appended group by group
    with monkeypatch.context() as m:
        m.setattr(apply, "pose_groups", lambda *a, **k: groups)
        pc2 = gcdeform.apply_files(arm["bind"], [poses], tmp_path / "arm.pc2")
    mdd = gcdeform.apply_files(arm["bind"], [poses], tmp_path / "arm.mdd", fps=25)
    assert pc2.outputs == [str(tmp_path / "arm.pc2")] and mdd.outputs == [str(tmp_path / "arm.mdd")]
    # the same float64 positions (same products, to rounding: 1e-12 of the size), then float32 rounding
    bound = F32 * np.abs(expected) + 1e-12 * arm["diag"]
    start, rate, got = parse_pc2(tmp_path / "arm.pc2")
    assert (start, rate) == (0.0, 1.0) and np.all(np.abs(got - expected) <= bound)
    times, got = parse_mdd(tmp_path / "arm.mdd")
    assert np.all(np.abs(got - expected) <= bound)
    assert np.all(np.abs(times - np.arange(6) / 25) <= F32 * np.arange(6) / 25)


def test_a_cage_animation_gives_a_pose_per_frame(arm, tmp_path):
    """apply, report and deform of a PC2 cage animation: the same as its frames given as a stack."""
    cache, stack = arm["dir"] / "cage.pc2", arm["dir"] / "poses32.npy"
    a = gcdeform.apply_files(arm["bind"], [cache], tmp_path / "a{index}.npy", frame_range="1::2")
    b = gcdeform.apply_files(arm["bind"], [stack], tmp_path / "b{index}.npy")
    assert a.poses == [f"{cache}[{k}] (frame {k})" for k in (1, 3, 5)]
    for k, out in zip((1, 3, 5), a.outputs, strict=True):
        assert np.abs(np.load(out) - np.load(b.outputs[k])).max() <= 1e-12 * arm["diag"]
    ra = gcdeform.report_files(arm["bind"], [cache], frame_range=slice(4, None))
    rb = gcdeform.report_files(arm["bind"], [stack])
    assert [c["cage"] for c in ra.doc["cages"]] == [f"{cache}[4] (frame 4)", f"{cache}[5] (frame 5)"]
    for ca, cb in zip(ra.doc["cages"], rb.doc["cages"][4:], strict=True):
        assert ca["metrics"]["conformal"]["max"] == pytest.approx(cb["metrics"]["conformal"]["max"], rel=1e-9)
    d = gcdeform.deform_files(ARM, ARM_CAGE, [cache], tmp_path / "d.pc2")
    _, _, got = parse_pc2(d.outputs[0])
    expected = np.stack([np.load(p) for p in b.outputs])
    assert np.all(np.abs(got - expected) <= F32 * np.abs(expected) + 1e-12 * arm["diag"])


def test_one_cache_per_input_with_stem(arm, tmp_path):
    other = tmp_path / "walk.mdd"
    with PointCacheWriter(other, points=len(arm["rest"]), frames=2) as w:
        w.write(arm["poses"][:2])
    r = gcdeform.apply_files(arm["bind"], [arm["dir"] / "cage.pc2", other], tmp_path / "out_{stem}.pc2")
    assert r.outputs == [str(tmp_path / "out_cage.pc2"), str(tmp_path / "out_walk.pc2")]
    assert [parse_pc2(p)[2].shape[0] for p in r.outputs] == [6, 2]


def test_refusals(arm, tmp_path):
    b, cache = arm["bind"], arm["dir"] / "cage.pc2"
    with pytest.raises(OptionError, match="without {index}"):
        gcdeform.apply_files(b, [cache], tmp_path / "x{index}.pc2")
    with pytest.raises(OptionError, match="frame range"):
        gcdeform.apply_files(b, [ARM_POSE], tmp_path / "x.ply", frame_range="1:")
    with pytest.raises(PoseError, match="selects none"):
        gcdeform.apply_files(b, [cache], tmp_path / "x.pc2", frame_range="10:")
    with pytest.raises(OptionError, match="up axis"):
        gcdeform.apply_files(b, [cache], tmp_path / "x.pc2", up_axis="X")
    wrong = tmp_path / "wrong.pc2"
    with PointCacheWriter(wrong, points=5, frames=1) as w:
        w.write(np.zeros((5, 3)))
    with pytest.raises(PoseError, match="5 vertices, the rest cage 58"):
        gcdeform.report_files(b, [wrong])
    assert sorted(os.listdir(tmp_path)) == ["wrong.pc2"]


def test_the_command_line(arm, tmp_path):
    cache = arm["dir"] / "cage.pc2"
    r = gcdeform_cmd("apply", arm["bind"], cache, "-o", tmp_path / "o.mdd", "--frame-range", "::2", "--fps", "30")
    assert r.returncode == 0 and "wrote 3 frames as one animation" in r.stderr, r.stderr
    r = gcdeform_cmd("report", arm["bind"], cache, "--frame-range", "1:3", "--json")
    assert [c["cage"] for c in json.loads(r.stdout)["cages"]] == [f"{cache}[1] (frame 1)", f"{cache}[2] (frame 2)"]
    for args, code in ((["--frame-range", "5"], 2), (["--frame-range", "1:2:0"], 2), (["--up-axis", "X"], 2)):
        r = gcdeform_cmd("apply", arm["bind"], cache, "-o", tmp_path / "bad.pc2", *args)
        assert r.returncode == code and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert not (tmp_path / "bad.pc2").exists()


# ----------------------------------------------------------------------------- memory

_JOB = textwrap.dedent("""
    import json, resource, sys
    import numpy as np
    import gcdeform
    from gcdeform.io import write_mesh
    n, k, d = int(sys.argv[1]), int(sys.argv[2]), sys.argv[3]
    v, f = gcdeform.unit_cube()
    np.save(f"{d}/pts.npy", 0.05 + 0.9 * np.random.default_rng(0).random((n, 3)))
    write_mesh(f"{d}/cage.obj", v, faces=f)
    t = np.linspace(0, 1, k)[:, None, None]
    np.save(f"{d}/poses.npy", v * (1 + 0.2 * t) + 0.05 * np.sin(3 * v) * t)
    gcdeform.bind_file(f"{d}/pts.npy", f"{d}/cage.obj", f"{d}/b.npz", memory="16MB")
    gcdeform.apply_files(f"{d}/b.npz", [f"{d}/poses.npy"], f"{d}/o.{sys.argv[4]}", memory="16MB")
    print(json.dumps(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024))
""")


@pytest.mark.slow
@pytest.mark.parametrize("fmt", ["pc2", "mdd"])
def test_a_long_cache_is_written_in_the_budget(tmp_path, fmt):
    """100 frames of 200k points (480 MB of float64 positions, 240 MB as float32) cost no more memory than
    2 frames: the frames are appended a pose group at a time (a group's positions are within the 16 MB)."""
    n = 200_000

    def peak(k):
        d = tmp_path / f"{fmt}{k}"
        d.mkdir()
        r = subprocess.run([sys.executable, "-c", _JOB, str(n), str(k), str(d), fmt], capture_output=True,
                           text=True, timeout=300, env={**os.environ, "NUMBA_NUM_THREADS": "2"})
        assert r.returncode == 0, r.stderr
        assert os.path.getsize(d / f"o.{fmt}") == (32 if fmt == "pc2" else 8 + 4 * k) + 12 * n * k
        return json.loads(r.stdout.strip().splitlines()[-1])

    small, large = peak(2), peak(100)
    # the budget's 16 MB for the groups, and the mesh-sized arrays both runs hold alike; not K x N x 3
    assert large - small < 16 * 10**6 + n * 3 * 8 * 2, (small / 1e6, large / 1e6)


# ----------------------------------------------------------------------------- Blender, the client

FIXTURES = pathlib.Path(__file__).resolve().parent / "fixtures" / "blender"
needs_blender = pytest.mark.needs_blender  # skips without Blender, fails under CI=true (tests/facilities.py)


@pytest.mark.parametrize("ext", ["pc2", "mdd"])
def test_a_cage_animation_exported_by_blender_applies(arm, tmp_path, ext):
    """Blender's own PC2 and MDD exports of a cage animation (tests/fixtures/blender) are poses, frame for
    frame: the same deformation as the poses Blender was given."""
    cache = FIXTURES / f"arm_cage_anim.{ext}"
    a = gcdeform.apply_files(arm["bind"], [cache], tmp_path / "a{index}.npy")
    b = gcdeform.apply_files(arm["bind"], [FIXTURES / "arm_cage_anim_poses.npy"], tmp_path / "b{index}.npy")
    tags = ["frame 1", "frame 2", "frame 3"] if ext == "pc2" else ["t=0s", "t=0.0416667s", "t=0.0833333s"]
    assert a.poses == [f"{cache}[{k}] ({t})" for k, t in enumerate(tags)]  # the place in the file, its own number
    for x, y in zip(a.outputs, b.outputs, strict=True):
        assert np.abs(np.load(x) - np.load(y)).max() <= 1e-12 * arm["diag"]


@needs_blender
@pytest.mark.parametrize("ext", ["pc2", "mdd"])
def test_blender_reads_what_apply_writes(arm, tmp_path, ext):
    """The Mesh Cache modifier on the bound mesh (imported from its OBJ) shows at scene frame k the positions
    apply computed for pose k, to float32."""
    r = gcdeform.apply_files(arm["bind"], [arm["dir"] / "poses.npy"], tmp_path / "f{index}.npy")
    expected = np.stack([np.load(p) for p in r.outputs])
    gcdeform.apply_files(arm["bind"], [arm["dir"] / "poses.npy"], tmp_path / f"arm.{ext}")
    frames = [0, 2, 5]
    got = bc.cache_positions(ARM, tmp_path / f"arm.{ext}", frames).astype(np.float64)
    assert np.all(np.abs(got - expected[frames]) <= F32 * np.abs(expected[frames]) + 1e-12 * arm["diag"])


@needs_blender
def test_a_cage_animated_in_blender_round_trips(arm, tmp_path):
    """Poses keyed in Blender, exported by its PC2 exporter, applied to PC2, read by its Mesh Cache modifier:
    the deformation of the poses, from end to end."""
    poses = arm["poses32"][[0, 3, 5]].astype(np.float32)
    bc.export_cage_animation(ARM_CAGE, poses, tmp_path / "cage.pc2", frame_start=1, fps=24)
    gcdeform.apply_files(arm["bind"], [tmp_path / "cage.pc2"], tmp_path / "arm.pc2")
    r = gcdeform.apply_files(arm["bind"], [arm["dir"] / "poses32.npy"], tmp_path / "f{index}.npy")
    expected = np.stack([np.load(r.outputs[k]) for k in (0, 3, 5)])
    got = bc.cache_positions(ARM, tmp_path / "arm.pc2", [0, 1, 2]).astype(np.float64)
    assert np.all(np.abs(got - expected) <= F32 * np.abs(expected) + 1e-12 * arm["diag"])


# ----------------------------------------------------------------------------- glTF animations


def test_a_glb_animation_is_written_group_by_group(arm, tmp_path, monkeypatch):
    """apply -o anim.glb with the poses in three groups: each frame's morph target, read back, is the
    positions apply computed (float32 deltas from the rest: 4 roundings of 2^-24 of the magnitude)."""
    import gcdeform.pipeline.apply as apply
    from gcdeform.io.gltf import read_gltf_animation

    poses = arm["dir"] / "poses.npy"
    r = gcdeform.apply_files(arm["bind"], [poses], tmp_path / "f{index}.npy")
    expected = np.stack([np.load(p) for p in r.outputs])
    with monkeypatch.context() as m:
        m.setattr(apply, "pose_groups", lambda *a, **k: [(0, 2), (2, 3), (3, 6)])
        gcdeform.apply_files(arm["bind"], [poses], tmp_path / "anim.glb", fps=12)
    g = read_gltf_animation(tmp_path / "anim.glb", len(expected[0]))
    assert np.allclose(g.times, np.arange(6) / 12, rtol=F32, atol=0)
    scale = np.abs(expected).max()
    assert np.abs(g.positions - expected).max() <= 4 * F32 * scale + 1e-12 * arm["diag"]


def test_a_glb_cage_animation_gives_a_pose_per_frame(arm, tmp_path):
    """A cage animated in glTF (a morph target per pose, by the animation writer) applies frame for frame,
    with --frame-range; a glTF cage without an animation is one pose."""
    from gcdeform.io import write_mesh
    from gcdeform.io.gltf import write_animation

    v, f, _ = read_cage(ARM_CAGE)
    write_mesh(tmp_path / "pose_cage.glb", read_cage(ARM_POSE)[0], faces=f)
    write_mesh(tmp_path / "rest.glb", v, faces=f)
    write_animation(tmp_path / "cage.glb", (tmp_path / "rest.glb").read_bytes(), arm["poses"])
    from gcdeform.io.gltf import read_gltf_animation

    held = read_gltf_animation(tmp_path / "cage.glb", 58).positions  # float32 deltas: 4 roundings at most
    assert np.abs(held - arm["poses"]).max() <= 4 * F32 * np.abs(arm["poses"]).max()
    np.save(tmp_path / "held.npy", held)
    a = gcdeform.apply_files(arm["bind"], [tmp_path / "cage.glb"], tmp_path / "a{index}.npy", frame_range="::2")
    b = gcdeform.apply_files(arm["bind"], [tmp_path / "held.npy"], tmp_path / "b{index}.npy")
    assert a.poses == [f"{tmp_path / 'cage.glb'}[{k}] (t={k / 24:g}s)" for k in (0, 2, 4)]
    for out, k in zip(a.outputs, (0, 2, 4), strict=True):
        assert np.abs(np.load(out) - np.load(b.outputs[k])).max() <= 1e-12 * arm["diag"]
    one = gcdeform.apply_files(arm["bind"], [tmp_path / "pose_cage.glb"], tmp_path / "one.npy")
    assert one.poses == [str(tmp_path / "pose_cage.glb")]


# ----------------------------------------------------------------------------- USD


def usd_errors(path):
    """Every error OpenUSD's validators (all registered ones) find on the stage."""
    from pxr import Usd, UsdValidation

    ctx = UsdValidation.ValidationContext(UsdValidation.ValidationRegistry().GetOrLoadAllValidators())
    return [e.GetMessage() for e in ctx.Validate(Usd.Stage.Open(str(path)))]


def test_apply_writes_a_usd_stage(arm, tmp_path, monkeypatch):
    """Topology once, points (float32), normals of each frame (area-weighted, recomputed from the float64
    positions) and extents as time samples; the stage's space and time as asked; no validator error."""
    require_module("pxr")
    from pxr import Usd, UsdGeom

    import gcdeform.pipeline.apply as apply
    from gcdeform.io._common import vertex_normals
    from gcdeform.io.usd import read_usd_animation

    poses = arm["dir"] / "poses.npy"
    r = gcdeform.apply_files(arm["bind"], [poses], tmp_path / "f{index}.npy")
    expected = np.stack([np.load(p) for p in r.outputs])
    with monkeypatch.context() as m:
        m.setattr(apply, "pose_groups", lambda *a, **k: [(0, 4), (4, 6)])
        gcdeform.apply_files(arm["bind"], [poses], tmp_path / "arm.usdc", fps=30, up_axis="Z", meters_per_unit=0.01)
    assert usd_errors(tmp_path / "arm.usdc") == []
    u = read_usd_animation(tmp_path / "arm.usdc", len(expected[0]))
    assert u.times.tolist() == list(range(6)) and u.fps == 30
    assert np.all(np.abs(u.positions - expected) <= F32 * np.abs(expected) + 1e-12 * arm["diag"])
    faces = gcdeform.io.read_mesh(ARM).faces
    assert np.array_equal(np.stack(u.polygons), faces)
    stage = Usd.Stage.Open(str(tmp_path / "arm.usdc"))
    assert UsdGeom.GetStageUpAxis(stage) == "Z" and UsdGeom.GetStageMetersPerUnit(stage) == 0.01
    assert (stage.GetStartTimeCode(), stage.GetEndTimeCode(), stage.GetFramesPerSecond()) == (0, 5, 30)
    mesh = UsdGeom.Mesh(stage.GetDefaultPrim().GetChildren()[0])
    for k in (0, 5):
        n = np.asarray(mesh.GetNormalsAttr().Get(k), np.float64)
        assert np.abs(n - vertex_normals(expected[k], faces)).max() <= 2 * F32  # unit vectors, float32, plus
        # the positions' 1e-12 (the normals of float64 positions a rounding apart differ by far less)


def test_usd_uvs_with_seams_are_face_varying(tmp_path):
    """An OBJ's UV seams (a vt per face corner) become an indexed faceVarying st primvar: the vt values and
    each corner's index, as the file has them."""
    require_module("pxr")
    from pxr import Usd, UsdGeom

    corners = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    v = [(x, y, z) for x in (-0.5, 0.5) for y in (-0.5, 0.5) for z in (-0.5, 0.5)]
    vt = [(0.1 * i + 0.05 * a, 0.5 * c) for i in range(6) for a, c in ((0, 0), (1, 0), (1, 1), (0, 1))]
    lines = [f"v {x} {y} {z}" for x, y, z in v] + [f"vt {a} {c}" for a, c in vt]
    lines += ["f " + " ".join(f"{q[j] + 1}/{4 * i + j + 1}" for j in range(4)) for i, q in enumerate(corners)]
    (tmp_path / "box.obj").write_text("\n".join(lines) + "\n")
    cage_v, cage_f = gcdeform.unit_cube()
    gcdeform.io.write_mesh(tmp_path / "cage.obj", 2 * cage_v - 1, faces=cage_f)
    gcdeform.deform_files(tmp_path / "box.obj", tmp_path / "cage.obj", [tmp_path / "cage.obj"] * 2,
                          tmp_path / "box.usda")
    assert usd_errors(tmp_path / "box.usda") == []
    stage = Usd.Stage.Open(str(tmp_path / "box.usda"))
    mesh = UsdGeom.Mesh(stage.GetDefaultPrim().GetChildren()[0])
    st = UsdGeom.PrimvarsAPI(mesh).GetPrimvar("st")
    assert st.GetInterpolation() == "faceVarying" and st.IsIndexed()
    assert np.array_equal(np.asarray(st.Get()), np.float32(vt)) and np.array_equal(st.GetIndices(), range(24))
    assert np.array_equal(np.asarray(mesh.GetFaceVertexIndicesAttr().Get()), np.ravel(corners))


def _usd_cage(path, poses, faces):
    from gcdeform.io.usd import UsdCacheWriter

    with UsdCacheWriter(path, points=poses.shape[1], frames=len(poses), faces=faces) as w:
        w.write(poses)


def test_a_usd_cage_animation_gives_a_pose_per_frame(arm, tmp_path):
    """A USD cage animation is poses, frame for frame (--frame-range, time codes in the labels); one whose
    faces are not the rest cage's (a reflected face) is refused, naming it."""
    require_module("pxr")
    faces = read_cage(ARM_CAGE)[1]
    _usd_cage(tmp_path / "cage.usdc", arm["poses"], faces)
    a = gcdeform.apply_files(arm["bind"], [tmp_path / "cage.usdc"], tmp_path / "a{index}.npy", frame_range="-2:")
    b = gcdeform.apply_files(arm["bind"], [arm["dir"] / "poses32.npy"], tmp_path / "b{index}.npy")
    assert a.poses == [f"{tmp_path / 'cage.usdc'}[{k}] (time {k})" for k in (4, 5)]
    for out, k in zip(a.outputs, (4, 5), strict=True):
        assert np.abs(np.load(out) - np.load(b.outputs[k])).max() <= 1e-12 * arm["diag"]
    reflected = faces.copy()
    reflected[7] = reflected[7][::-1]
    _usd_cage(tmp_path / "bad.usdc", arm["poses"], reflected)
    with pytest.raises(PoseError, match="topology differs"):
        gcdeform.report_files(arm["bind"], [tmp_path / "bad.usdc"])


def test_a_text_usd_beyond_the_budget_is_refused_before_any_work(arm, tmp_path):
    """.usda holds every frame until written: 600 frames of the arm (about 60 MB) in a 16 MB budget are
    refused before anything is computed, with the way out; .usdc, streamed, is written."""
    require_module("pxr")
    args = (arm["bind"], [ARM_CAGE, ARM_POSE])
    with pytest.raises(OptionError, match="write .usdc"):
        gcdeform.apply_files(*args, tmp_path / "a.usda", frames=600, memory="16MB")
    assert os.listdir(tmp_path) == []
    gcdeform.apply_files(*args, tmp_path / "a.usdc", frames=600, memory="16MB")


# ----------------------------------------------------------------------------- what the inputs say


def test_a_frame_with_nan_is_refused_naming_it(arm, tmp_path):
    poses = arm["poses"].copy()
    poses[4, 7, 1] = np.nan
    with PointCacheWriter(tmp_path / "nan.pc2", points=58, frames=6) as w:
        w.write(poses)
    with pytest.raises(PoseError, match=r"nan.pc2\[4\] \(frame 4\): coordinates contain NaN or inf \(first at "
                                        r"vertex 7\)"):
        gcdeform.report_files(arm["bind"], [tmp_path / "nan.pc2"])


def test_a_cage_turned_by_an_axis_conversion_is_warned_of(arm, tmp_path):
    """Blender's PC2 'Convert to Y-up' writes (x, z, -y): a first frame that is the rest cage turned 270
    degrees about x is named in a warning; the rest cage itself is not."""
    rest = arm["rest"]
    turned = np.stack([rest[:, 0], rest[:, 2], -rest[:, 1]], axis=1)
    for name, first in (("turned.pc2", turned), ("plain.pc2", rest)):
        with PointCacheWriter(tmp_path / name, points=58, frames=1) as w:
            w.write(first)
    said = []

    class Told(gcdeform.Events):
        def warning(self, message):
            said.append(message)

    gcdeform.apply_files(arm["bind"], [tmp_path / "turned.pc2", tmp_path / "plain.pc2"], tmp_path / "o.pc2",
                         events=Told())
    assert len(said) == 1 and "turned.pc2[0] (frame 0): is the rest cage turned 270 degrees about x" in said[0]


def test_the_rate_and_space_of_the_input_animation_carry_over(arm, tmp_path):
    """An MDD at 25 fps gives an MDD at 25 fps (12.5 with every other frame); a USD cage at 30 time codes a
    second, Z up, in centimetres, gives a USD stage stating the same; --fps and the options win."""
    require_module("pxr")
    from pxr import Usd, UsdGeom

    with PointCacheWriter(tmp_path / "cage.mdd", points=58, frames=6, fps=25) as w:
        w.write(arm["poses"])
    for rng, fps, expected in ((None, None, 25), ("::2", None, 12.5), (None, 50, 50)):
        gcdeform.apply_files(arm["bind"], [tmp_path / "cage.mdd"], tmp_path / "o.mdd", frame_range=rng, fps=fps)
        times, _ = parse_mdd(tmp_path / "o.mdd")
        assert np.allclose(times, np.arange(len(times)) / expected, rtol=F32, atol=0), (rng, fps)
    faces = read_cage(ARM_CAGE)[1]
    from gcdeform.io.usd import UsdCacheWriter

    with UsdCacheWriter(tmp_path / "cage.usdc", points=58, frames=6, fps=30, faces=faces, up_axis="Z",
                        meters_per_unit=0.01) as w:
        w.write(arm["poses"])
    for k, (kwargs, space) in enumerate((({}, ("Z", 0.01, 30)),
                                         (dict(up_axis="Y", meters_per_unit=1, fps=24), ("Y", 1, 24)))):
        gcdeform.apply_files(arm["bind"], [tmp_path / "cage.usdc"], tmp_path / f"o{k}.usdc", **kwargs)
        stage = Usd.Stage.Open(str(tmp_path / f"o{k}.usdc"))
        assert (UsdGeom.GetStageUpAxis(stage), UsdGeom.GetStageMetersPerUnit(stage),
                stage.GetTimeCodesPerSecond()) == space


def test_cache_files_misnamed_or_padded_are_told_apart(tmp_path):
    path = tmp_path / "a.pc2"
    with PointCacheWriter(path, points=7, frames=2) as w:
        w.write(frames_of(k=2))
    (tmp_path / "a.mdd").write_bytes(path.read_bytes())
    with pytest.raises(MeshIOError, match="is a PC2 file"):
        read_point_cache(tmp_path / "a.mdd")
    (tmp_path / "b.pc2").write_bytes(path.read_bytes() + b"\0")
    with pytest.raises(MeshIOError, match="bytes after its last frame"):
        read_point_cache(tmp_path / "b.pc2")


# ----------------------------------------------------------------------------- 2D, limits, fit's targets


def test_2d_cages_and_point_sets_in_and_out(tmp_path):
    """A 2D point set's animation is written with z = 0; a 2D cage's animation is read from a cache whose
    frames lie in a plane z = constant, and one whose z varies is refused, naming the frame."""
    square = np.array([[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]])
    (tmp_path / "cage.txt").write_text("\n".join(f"{x} {y}" for x, y in square.tolist()) + "\n")
    np.save(tmp_path / "pts.npy", np.random.default_rng(0).uniform(-0.8, 0.8, (50, 2)))
    b = gcdeform.bind_file(tmp_path / "pts.npy", tmp_path / "cage.txt", tmp_path / "b.npz")
    poses = np.stack([square * (1 + 0.1 * k) + [0.05 * k, 0.0] for k in range(3)])
    np.save(tmp_path / "poses.npy", poses)
    r = gcdeform.apply_files(b.output, [tmp_path / "poses.npy"], tmp_path / "f{index}.npy")
    expected = np.stack([np.load(p) for p in r.outputs])
    gcdeform.apply_files(b.output, [tmp_path / "poses.npy"], tmp_path / "pts.pc2")
    _, _, got = parse_pc2(tmp_path / "pts.pc2")
    assert np.all(got[..., 2] == 0) and np.all(np.abs(got[..., :2] - expected) <= F32 * np.abs(expected) + 1e-15)
    with PointCacheWriter(tmp_path / "cage.pc2", points=4, frames=3) as w:
        w.write(np.concatenate([poses, np.full((3, 4, 1), 0.5)], axis=2))
    np.save(tmp_path / "poses32.npy", poses.astype(np.float32).astype(np.float64))  # what the cache holds
    r32 = gcdeform.apply_files(b.output, [tmp_path / "poses32.npy"], tmp_path / "g{index}.npy")
    a = gcdeform.apply_files(b.output, [tmp_path / "cage.pc2"], tmp_path / "a{index}.npy")
    assert all(np.abs(np.load(x) - np.load(y)).max() <= 1e-14 for x, y in zip(a.outputs, r32.outputs, strict=True))
    bent = np.concatenate([poses, np.zeros((3, 4, 1))], axis=2)
    bent[2, 1, 2] = 0.3
    with PointCacheWriter(tmp_path / "bent.pc2", points=4, frames=3) as w:
        w.write(bent)
    with pytest.raises(PoseError, match=r"bent.pc2\[2\] \(frame 2\): a 2D cage's frames lie in a plane"):
        gcdeform.report_files(b.output, [tmp_path / "bent.pc2"])


def test_a_glb_beyond_4_gib_is_refused_before_any_work(arm, tmp_path):
    """40,000 frames: the weights alone (K x K float32) are 6.4 GB, beyond a GLB's uint32 lengths."""
    with pytest.raises(OptionError, match="beyond a GLB's 4 GiB"):
        gcdeform.apply_files(arm["bind"], [ARM_CAGE, ARM_POSE], tmp_path / "a.glb", frames=40_000)
    assert os.listdir(tmp_path) == []


def test_fit_checks_the_faces_of_an_animated_target(arm, tmp_path):
    """A USD animation of the mesh is fitted frame by frame; one whose faces are not the mesh's is refused."""
    require_module("pxr")
    from gcdeform.io.usd import UsdCacheWriter

    r = gcdeform.apply_files(arm["bind"], [arm["dir"] / "poses.npy"], tmp_path / "f{index}.npy")
    frames = np.stack([np.load(p) for p in r.outputs])
    faces = gcdeform.io.read_mesh(ARM).faces
    for name, f in (("good.usdc", faces), ("bad.usdc", faces[:, [0, 2, 1]])):
        with UsdCacheWriter(tmp_path / name, points=len(frames[0]), frames=6, faces=f, fps=30) as w:
            w.write(frames)
    fit = gcdeform.fit_files(arm["bind"], [tmp_path / "good.usdc"], tmp_path / "cage.mdd", frame_range="::3")
    assert [f.target for f in fit.frames] == [f"{tmp_path / 'good.usdc'}[{k}] (time {k})" for k in (0, 3)]
    times, got = parse_mdd(tmp_path / "cage.mdd")
    assert np.allclose(times, [0, 0.1], rtol=F32, atol=0)  # the target's 30 time codes a second, every third
    assert np.abs(got - arm["poses"][[0, 3]]).max() <= 1e-5 * arm["diag"]  # float32 targets: fit to ~1e-7
    with pytest.raises(PoseError, match="faces differ from the bound mesh's"):
        gcdeform.fit_files(arm["bind"], [tmp_path / "bad.usdc"], tmp_path / "x.pc2")


def test_a_left_handed_usd_cage_is_read_with_its_winding(arm, tmp_path):
    """orientation = leftHanded: the faces wind the other way, so a cage stored with every face reversed and
    that orientation is the rest cage's topology; the same faces without it are refused as reflected."""
    require_module("pxr")
    from pxr import Usd, UsdGeom

    faces = read_cage(ARM_CAGE)[1][:, ::-1]
    _usd_cage(tmp_path / "rh.usda", arm["poses"], faces)
    _usd_cage(tmp_path / "lh.usda", arm["poses"], faces)
    stage = Usd.Stage.Open(str(tmp_path / "lh.usda"))
    UsdGeom.Mesh(stage.GetDefaultPrim().GetChildren()[0]).GetOrientationAttr().Set(UsdGeom.Tokens.leftHanded)
    stage.Save()
    assert len(gcdeform.report_files(arm["bind"], [tmp_path / "lh.usda"]).doc["cages"]) == 6
    with pytest.raises(PoseError, match="reflected"):
        gcdeform.report_files(arm["bind"], [tmp_path / "rh.usda"])
