"""USD point caches (gcdeform.io.usd): written block by block and atomically, read back in world space.

Bounds: positions and normals are stored as float32, so a coordinate x comes back as float32(x), within
2**-24 * |x| (round to nearest); the tests compare with numpy's own float32 rounding, exactly, and with the
bound. A world transform adds the float64 product's rounding, bounded by 4 * 2**-53 * (|M| |x| + |t|) per
coordinate for a 3x3 product and a translation.
"""

import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

pxr = pytest.importorskip("pxr")
from pxr import Gf, Sdf, Usd, UsdGeom, UsdValidation, Vt  # noqa: E402

from gcdeform.errors import MeshIOError  # noqa: E402
from gcdeform.io.atomic import output_batch  # noqa: E402
from gcdeform.io.usd import UsdCacheWriter, read_usd_animation, usda_bytes_estimate  # noqa: E402

F32 = 2.0 ** -24
QUADS = [[0, 1, 2, 3], [4, 7, 6, 5], [0, 4, 5, 1], [1, 5, 6, 2], [2, 6, 7, 3], [3, 7, 4, 0]]
CUBE = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 1, 1]], float)


def frames(k, seed=0, n=8):
    """k poses of n points with values that float32 rounds (random mantissas, magnitudes up to 1e3)."""
    rng = np.random.default_rng(seed)
    base = CUBE if n == 8 else rng.standard_normal((n, 3))
    return base[None] * 1e3 / 3 + rng.standard_normal((k, n, 3)) * 0.1


def validation_errors(path):
    stage = Usd.Stage.Open(str(path))
    ctx = UsdValidation.ValidationContext(UsdValidation.ValidationRegistry().GetOrLoadAllValidators())
    return [(str(e.GetType()), e.GetName(), e.GetMessage()) for e in ctx.Validate(stage)]


def leftovers(folder):
    return sorted(n for n in os.listdir(folder) if ".tmp-" in n)


@pytest.mark.parametrize("ext", ["usdc", "usda", "usd"])
def test_round_trip_positions_are_the_float32_rounding(tmp_path, ext):
    path = tmp_path / f"anim.{ext}"
    x = frames(5)
    with UsdCacheWriter(path, points=8, frames=5, fps=30.0, faces=QUADS, start=10) as w:
        w.write(x[:2])
        w.write(x[2:])
    assert leftovers(tmp_path) == []
    a = read_usd_animation(path, vertex_count=8)
    assert a.positions.dtype == np.float64 and a.positions.shape == (5, 8, 3)
    assert np.array_equal(a.positions, x.astype(np.float32).astype(np.float64))
    assert np.all(np.abs(a.positions - x) <= F32 * np.abs(x))  # the stated bound, and it is not trivially met
    assert not np.array_equal(a.positions, x)
    assert a.times.tolist() == [10.0, 11.0, 12.0, 13.0, 14.0] and a.fps == 30.0 and a.prim == "/Root/Mesh"
    assert [p.tolist() for p in a.polygons] == QUADS
    magic = path.read_bytes()[:8]
    assert magic == (b"#usda 1." if ext == "usda" else b"PXR-USDC")


@pytest.mark.parametrize("ext", ["usdc", "usda"])
def test_stage_metadata_and_zero_validation_errors(tmp_path, ext):
    path = tmp_path / f"anim.{ext}"
    n = frames(3)
    with UsdCacheWriter(path, points=8, frames=3, fps=25.0, faces=QUADS, uv=CUBE[:, :2], normals="vertex",
                        up_axis="Z", meters_per_unit=0.01, start=-1) as w:
        w.write(frames(3), normals=n)
    assert validation_errors(path) == []
    stage = Usd.Stage.Open(str(path))
    assert stage.GetTimeCodesPerSecond() == 25.0 and stage.GetFramesPerSecond() == 25.0
    assert (stage.GetStartTimeCode(), stage.GetEndTimeCode()) == (-1.0, 1.0)
    assert UsdGeom.GetStageUpAxis(stage) == "Z" and UsdGeom.GetStageMetersPerUnit(stage) == 0.01
    assert stage.GetDefaultPrim().GetPath() == Sdf.Path("/Root")
    assert "gcdeform" in stage.GetRootLayer().documentation
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath("/Root/Mesh"))
    assert mesh.GetSubdivisionSchemeAttr().Get() == "none"
    assert mesh.GetPointsAttr().GetTimeSamples() == [-1.0, 0.0, 1.0]


def test_a_bare_stage_is_what_the_validators_refuse(tmp_path):
    """The validators do report: a stage without the metadata gives errors (so zero above means something)."""
    path = tmp_path / "bare.usda"
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.Mesh.Define(stage, "/M")
    stage.Save()
    names = {e[1] for e in validation_errors(path)}
    assert {"MissingMetersPerUnitMetadata", "MissingUpAxisMetadata"} <= names


def test_normals_and_uv_vertex_and_face_varying(tmp_path):
    x, nv = frames(2), frames(2, seed=1)
    corners = sum(len(q) for q in QUADS)
    nf = np.random.default_rng(2).standard_normal((2, corners, 3))
    uv_values = np.random.default_rng(3).random((14, 2))
    uv_index = np.random.default_rng(4).integers(0, 14, corners)
    for kind, normals, uv in [("vertex", nv, CUBE[:, :2] * 0.3), ("faceVarying", nf, (uv_values, uv_index))]:
        path = tmp_path / f"{kind}.usdc"
        with UsdCacheWriter(path, points=8, frames=2, faces=QUADS, uv=uv, normals=kind) as w:
            w.write(x, normals=normals)
        assert validation_errors(path) == []
        stage = Usd.Stage.Open(str(path))
        mesh = UsdGeom.Mesh(stage.GetPrimAtPath("/Root/Mesh"))
        assert mesh.GetNormalsInterpolation() == kind
        for k in range(2):
            got = np.asarray(mesh.GetNormalsAttr().Get(k), np.float64)
            assert np.array_equal(got, normals[k].astype(np.float32))
            ext = np.asarray(mesh.GetExtentAttr().Get(k))
            x32 = x[k].astype(np.float32)
            assert np.array_equal(ext, np.stack([x32.min(0), x32.max(0)]))
        st = UsdGeom.PrimvarsAPI(mesh).GetPrimvar("st")
        assert st.GetTypeName() == Sdf.ValueTypeNames.TexCoord2fArray
        if kind == "vertex":
            assert st.GetInterpolation() == "vertex" and not st.IsIndexed()
            assert np.array_equal(np.asarray(st.Get()), uv.astype(np.float32))
        else:
            assert st.GetInterpolation() == "faceVarying" and st.IsIndexed()
            assert np.array_equal(np.asarray(st.Get()), uv_values.astype(np.float32))
            assert np.array_equal(np.asarray(st.GetIndices()), uv_index)
            flat = np.asarray(st.ComputeFlattened())
            assert np.array_equal(flat, uv_values.astype(np.float32)[uv_index])


def test_a_point_set_is_a_points_prim(tmp_path):
    path = tmp_path / "cloud.usdc"
    x = frames(3, n=50)
    with UsdCacheWriter(path, points=50, frames=3, normals="vertex") as w:
        w.write(x, normals=x)
    assert validation_errors(path) == []
    a = read_usd_animation(path, vertex_count=50)
    assert a.prim == "/Root/Points" and a.polygons == []
    assert np.array_equal(a.positions, x.astype(np.float32))


def test_an_exception_mid_write_leaves_nothing(tmp_path):
    path = tmp_path / "anim.usdc"
    with pytest.raises(ValueError, match=r"\(g, 8, 3\)"):
        with UsdCacheWriter(path, points=8, frames=4, faces=QUADS) as w:
            w.write(frames(2))
            assert len(leftovers(tmp_path)) == 1  # the temporary, while writing
            w.write(frames(2, n=9))
    assert os.listdir(tmp_path) == []


def test_an_exception_keeps_the_existing_file_and_fewer_frames_are_refused(tmp_path):
    path = tmp_path / "anim.usdc"
    path.write_bytes(b"old")
    with pytest.raises(RuntimeError):
        with UsdCacheWriter(path, points=8, frames=2, faces=QUADS) as w:
            w.write(frames(1))
            raise RuntimeError("stop")
    with pytest.raises(MeshIOError, match="1 of the 2 frames"):
        with UsdCacheWriter(path, points=8, frames=2, faces=QUADS) as w:
            w.write(frames(1))
    with pytest.raises(ValueError, match="NaN or inf"):
        with UsdCacheWriter(path, points=8, frames=2, faces=QUADS) as w:
            w.write(np.full((2, 8, 3), np.nan))
    assert path.read_bytes() == b"old" and sorted(os.listdir(tmp_path)) == ["anim.usdc"]


def test_inside_a_batch_the_file_appears_at_the_batch_end(tmp_path):
    path = tmp_path / "anim.usdc"
    with output_batch():
        with UsdCacheWriter(path, points=8, frames=1, faces=QUADS) as w:
            w.write(frames(1))
        assert not path.exists() and len(leftovers(tmp_path)) == 1
    assert path.exists() and leftovers(tmp_path) == []
    with pytest.raises(RuntimeError), output_batch():
        with UsdCacheWriter(tmp_path / "b.usdc", points=8, frames=1, faces=QUADS) as w:
            w.write(frames(1))
        raise RuntimeError("a later output failed")
    assert sorted(os.listdir(tmp_path)) == ["anim.usdc"]


def test_bad_arguments_are_refused_before_anything_is_written(tmp_path):
    with pytest.raises(MeshIOError, match="usdc, .usda or .usd"):
        UsdCacheWriter(tmp_path / "a.abc", points=8, frames=1)
    with pytest.raises(ValueError, match="outside 0..7"):
        UsdCacheWriter(tmp_path / "a.usdc", points=8, frames=1, faces=[[0, 1, 8]])
    with pytest.raises(ValueError, match="one per corner"):
        UsdCacheWriter(tmp_path / "a.usdc", points=8, frames=1, faces=QUADS, uv=(CUBE[:, :2], [0, 1]))
    with pytest.raises(ValueError, match="faceVarying normals need faces"):
        UsdCacheWriter(tmp_path / "a.usdc", points=8, frames=1, normals="faceVarying")
    with pytest.raises(MeshIOError, match="does not exist"):
        UsdCacheWriter(tmp_path / "no" / "a.usdc", points=8, frames=1)
    assert os.listdir(tmp_path) == []


def _stage_with_animated_xform(path):
    """/World (translate, time-sampled at 0 and 4) / Arm (rotateZ 90, scale 2) / Cage (points sampled at 0, 2)."""
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    world = UsdGeom.Xform.Define(stage, "/World")
    op = world.AddTranslateOp()
    op.Set(Gf.Vec3d(0, 0, 0), 0)
    op.Set(Gf.Vec3d(4, 0, 0), 4)
    arm = UsdGeom.Xform.Define(stage, "/World/Arm")
    arm.AddRotateZOp().Set(90.0)
    arm.AddScaleOp().Set(Gf.Vec3f(2, 2, 2))
    cage = UsdGeom.Mesh.Define(stage, "/World/Arm/Cage")
    cage.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(CUBE.astype(np.float32)), 0)
    cage.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy((CUBE + [0, 0, 1]).astype(np.float32)), 2)
    cage.GetFaceVertexCountsAttr().Set([4] * 6)
    cage.GetFaceVertexIndicesAttr().Set([i for q in QUADS for i in q])
    other = UsdGeom.Mesh.Define(stage, "/World/Other")
    other.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(np.zeros((5, 3), np.float32)))
    stage.Save()
    return stage


def test_the_world_transform_of_an_animated_ancestor_is_applied(tmp_path):
    path = tmp_path / "cage.usda"
    _stage_with_animated_xform(path)
    a = read_usd_animation(path, vertex_count=8)
    assert a.prim == "/World/Arm/Cage" and a.times.tolist() == [0.0, 2.0, 4.0]
    rot = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])  # rotateZ 90 for column vectors
    local = {0.0: CUBE, 2.0: CUBE + [0, 0, 1], 4.0: CUBE + [0, 0, 1]}  # points held after their last sample
    for k, t in enumerate(a.times):
        shift = np.array([t, 0.0, 0.0])  # the translate interpolated linearly: 0 at 0, 4 at 4
        want = 2.0 * local[t] @ rot.T + shift
        bound = 4 * 2.0 ** -53 * (2.0 * np.abs(local[t]).sum(axis=1, keepdims=True) + np.abs(shift)) + 1e-15
        assert np.all(np.abs(a.positions[k] - want) <= bound), (t, a.positions[k] - want)
    part = read_usd_animation(path, vertex_count=8, frame_range=slice(1, None))
    assert part.times.tolist() == [2.0, 4.0] and np.array_equal(part.positions, a.positions[1:])


def test_no_time_samples_give_one_pose_at_the_default_time(tmp_path):
    path = tmp_path / "still.usda"
    stage = Usd.Stage.CreateNew(str(path))
    m = UsdGeom.Mesh.Define(stage, "/Cage")
    m.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(CUBE.astype(np.float32)))
    m.GetFaceVertexCountsAttr().Set([4] * 6)
    m.GetFaceVertexIndicesAttr().Set([i for q in QUADS for i in q])
    stage.Save()
    a = read_usd_animation(path)
    assert a.positions.shape == (1, 8, 3) and np.isnan(a.times).all() and np.array_equal(a.positions[0], CUBE)


def test_refusals_name_the_prims_and_counts(tmp_path):
    path = tmp_path / "cage.usda"
    _stage_with_animated_xform(path)
    with pytest.raises(MeshIOError, match=r"no Mesh or Points prim has 9 points; the stage has "
                                          r"/World/Arm/Cage \(Mesh, 8 points\), /World/Other \(Mesh, 5 points\)"):
        read_usd_animation(path, vertex_count=9)
    with pytest.raises(MeshIOError, match="2 prims with points"):
        read_usd_animation(path)
    stage = Usd.Stage.Open(str(path))
    twin = UsdGeom.Mesh.Define(stage, "/World/Twin")
    twin.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(CUBE.astype(np.float32)))
    stage.Save()
    with pytest.raises(MeshIOError, match=r"2 prims have 8 points: /World/Arm/Cage .*/World/Twin .*keep one") as e:
        read_usd_animation(path, vertex_count=8)
    assert "\n" not in str(e.value)
    assert read_usd_animation(path, vertex_count=8, prim="/World/Twin").prim == "/World/Twin"


def test_changing_topology_and_unreadable_files_are_refused(tmp_path):
    path = tmp_path / "cage.usda"
    stage = _stage_with_animated_xform(path)
    attr = UsdGeom.Mesh(stage.GetPrimAtPath("/World/Arm/Cage")).GetFaceVertexIndicesAttr()
    flat = [i for q in QUADS for i in q]
    attr.Set(flat, 0)
    attr.Set(flat[::-1], 3)
    stage.Save()
    with pytest.raises(MeshIOError, match="faceVertexIndices changes over time"):
        read_usd_animation(path, vertex_count=8)
    bad = tmp_path / "bad.usda"
    bad.write_text("#usda 1.0\ndef Mesh \"M\" {\n  point3f[] points = [(0, 0\n")
    with pytest.raises(MeshIOError, match="cannot read as USD") as e:
        read_usd_animation(bad)
    assert "\n" not in str(e.value)
    with pytest.raises(MeshIOError, match="no such file"):
        read_usd_animation(tmp_path / "none.usdc")


def test_usda_estimate():
    mem, disk = usda_bytes_estimate(1000, 10)
    assert mem >= 1000 * 10 * 12 and disk > mem


_RSS = textwrap.dedent("""
    import resource, sys
    import numpy as np
    from gcdeform.io.usd import UsdCacheWriter
    n, k, g = 200_000, 40, 4
    block = np.random.default_rng(0).standard_normal((g, n, 3)).astype(np.float32)
    faces = np.arange(3 * (n - 2), dtype=np.int32).reshape(-1, 3) % n
    with UsdCacheWriter(sys.argv[1], points=n, frames=k, faces=faces, save_bytes=g * n * 12) as w:
        w.write(block)  # the first block: allocations made once, counted in the base
        base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
        for i in range(1, k // g):
            w.write(block + np.float32(i))
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    print(base, peak)
""")


def test_a_crate_cache_is_written_in_memory_bounded_by_the_block(tmp_path):
    """40 frames of 200k points are 96 MB of float32; a block of 4 is 9.6 MB, saved as it comes (save_bytes
    a block). After the first block, the peak may grow by the block's own copies (the ``block + i``
    temporary, USD's copy, the extents) and allocator slack, bounded here by 4 blocks (38 MB): well short
    of the 86 MB that holding the remaining frames would need."""
    out = subprocess.run([sys.executable, "-c", _RSS, str(tmp_path / "big.usdc")], capture_output=True, text=True,
                         check=True, env={**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)})
    base, peak = (int(v) * 1024 for v in out.stdout.split())
    block = 4 * 200_000 * 12
    assert peak - base <= 4 * block, (base / 1e6, peak / 1e6)
    assert os.path.getsize(tmp_path / "big.usdc") > 40 * 200_000 * 12


@pytest.mark.parametrize("n, k, g", [(3, 4000, 1), (500, 2000, 7)])
def test_many_small_blocks_do_not_grow_the_file_beyond_the_data(tmp_path, n, k, g):
    """Frames in small blocks, each different (the crate format stores a repeated array once): the file
    holds the float32 data and per frame its time-sample entries, points and extent (a time, a value
    reference and the 24-byte extent: 64 bytes is ample), not a copy of every table per save."""
    path = tmp_path / "many.usdc"
    rng = np.random.default_rng(0)
    with UsdCacheWriter(path, points=n, frames=k) as w:
        for s in range(0, k, g):
            w.write(rng.random((min(g, k - s), n, 3)))
    assert os.path.getsize(path) <= k * n * 12 + k * 64 + 64 * 1024  # the topology and the stage: 64 KB


def test_without_usd_core_one_error_names_the_extra(tmp_path, monkeypatch):
    from gcdeform.errors import MissingDependencyError

    out = subprocess.run([sys.executable, "-c", "import sys, gcdeform.io.usd; print('pxr' in sys.modules)"],
                         capture_output=True, text=True, check=True,
                         env={**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)})
    assert out.stdout.strip() == "False"  # the module imports without pxr
    monkeypatch.setitem(sys.modules, "pxr", None)
    for call in (lambda: UsdCacheWriter(tmp_path / "a.usdc", points=1, frames=1),
                 lambda: read_usd_animation(tmp_path / "a.usdc")):
        with pytest.raises(MissingDependencyError) as e:
            call()
        assert str(e.value).startswith("writing USD caches") or str(e.value).startswith("reading USD files")
        assert str(e.value).endswith("needs usd-core: pip install 'gcdeform[usd]'") and e.value.extra == "usd"


def test_the_temporary_stays_locked_while_written(tmp_path):
    """usd-core's first save replaces the temporary by a new file: the writer locks that one, so that another
    writer's clean-up (gcdeform.io.atomic.remove_stale) cannot take it for a dead writer's."""
    import fcntl

    with UsdCacheWriter(tmp_path / "a.usdc", points=8, frames=2, faces=QUADS) as w:
        w.write(frames(1))
        (name,) = leftovers(tmp_path)
        fd = os.open(tmp_path / name, os.O_RDONLY)
        try:
            with pytest.raises(BlockingIOError):
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        finally:
            os.close(fd)
        w.write(frames(1))
