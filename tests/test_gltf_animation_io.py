"""glTF animations: :class:`AnimationWriter` (the frames in blocks, the same file as write_animation wrote
with all of them, byte for byte, in the memory of a block) and :func:`read_gltf_animation` (a glTF
animation, morph targets and node TRS, as poses)."""

import os
import struct
import subprocess
import sys
import textwrap

import numpy as np
import pytest
import trimesh
from pygltflib import (
    GLTF2,
    Accessor,
    AccessorSparseIndices,
    AccessorSparseValues,
    Animation,
    AnimationChannel,
    AnimationChannelTarget,
    AnimationSampler,
    Asset,
    Attributes,
    Buffer,
    BufferView,
    Mesh,
    Node,
    Primitive,
    Scene,
    Sparse,
)

from gcdeform.errors import MeshIOError
from gcdeform.io import gltf as G
from gcdeform.io import read_mesh

EPS32 = 2.0 ** -24  # float32's unit roundoff: a float32 rounding moves x by at most |x| EPS32
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


# ----------------------------------------------------------------------------- the validator

@pytest.fixture
def validator(gltf_validator):
    """The Khronos glTF-Validator (tests/conftest.py), asserting no error."""
    def validate(path):
        issues = gltf_validator(path)
        assert issues["numErrors"] == 0, issues["messages"][:5]
        return issues
    return validate


# ----------------------------------------------------------------------------- write_animation as it was

def reference_write_animation(path, glb, frames, fps=24.0, normals=None):
    """write_animation before AnimationWriter (commit f35a65f), all frames in memory: the reference."""
    from pygltflib import Accessor, Animation, AnimationChannel, AnimationChannelTarget, AnimationSampler, BufferView

    gltf = G._parse(path, glb)
    original = gltf.binary_blob() or b""
    blob = bytearray(original)
    k = len(frames)
    parts = G.instances(path, gltf)

    def add(values, with_bounds):
        values = np.ascontiguousarray(values, dtype="<f4")
        blob.extend(b"\0" * (-len(blob) % 4))
        gltf.bufferViews.append(BufferView(buffer=0, byteOffset=len(blob), byteLength=values.nbytes))
        blob.extend(values.tobytes())
        width = 1 if values.ndim == 1 else values.shape[1]
        acc = Accessor(bufferView=len(gltf.bufferViews) - 1, componentType=5126, count=len(values),
                       type={1: "SCALAR", 3: "VEC3"}[width])
        if with_bounds:
            lo, hi = values.min(axis=0), values.max(axis=0)
            acc.min, acc.max = np.atleast_1d(lo).astype(float).tolist(), np.atleast_1d(hi).astype(float).tolist()
        gltf.accessors.append(acc)
        return len(gltf.accessors) - 1

    offset, nodes = 0, []
    for part in parts:
        prim = None
        n = gltf.accessors[part["POSITION"]].count
        rest = G._accessor(path, gltf, original, part["POSITION"], 3)
        inv = np.linalg.inv(part["world"])
        mesh = gltf.meshes[gltf.nodes[part["node"]].mesh]
        for p in mesh.primitives:
            if p.attributes.POSITION == part["POSITION"]:
                prim = p
        rest_n = None if part["NORMAL"] is None or normals is None else G._accessor(path, gltf, original,
                                                                                     part["NORMAL"], 3)
        prim.targets = []
        for f in range(k):
            local = frames[f, offset:offset + n] @ inv[:3, :3].T + inv[:3, 3]
            target = {"POSITION": add(local.astype(np.float32).astype(np.float64) - rest, True)}
            if rest_n is not None:
                local_n = G._unit(normals[f, offset:offset + n] @ part["world"][:3, :3])
                target["NORMAL"] = add(local_n.astype(np.float32).astype(np.float64) - rest_n, False)
            prim.targets.append(target)
        mesh.weights = [0.0] * k
        if part["node"] not in nodes:
            nodes.append(part["node"])
        offset += n
    times = add(np.arange(k, dtype=np.float64) / float(fps), True)
    weights = add(np.eye(k, dtype=np.float32).reshape(-1), False)
    anim = Animation(name="gcdeform frames", samplers=[AnimationSampler(input=times, output=weights,
                                                                        interpolation="STEP")], channels=[])
    for node in nodes:
        anim.channels.append(AnimationChannel(sampler=0, target=AnimationChannelTarget(node=node, path="weights")))
    gltf.animations = (gltf.animations or []) + [anim]
    gltf.buffers[0].byteLength = len(blob)
    gltf.set_binary_blob(bytes(blob))
    with open(path, "wb") as fh:
        fh.write(b"".join(gltf.save_to_bytes()))


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    """Two meshes with normals under transformed nodes, one a child of the other, one of them mirrored;
    K = 7 frames of world positions and normals."""
    d = tmp_path_factory.mktemp("anim")
    s = trimesh.Scene()
    t1 = trimesh.transformations.compose_matrix(translate=[0.2, -0.1, 0.05], angles=[0.3, 0.1, -0.2])
    t2 = trimesh.transformations.compose_matrix(translate=[-0.2, 0.1, 0.0], scale=[0.9, -1.2, 1.1], angles=[0, 0.4, 0])
    s.add_geometry(trimesh.creation.icosphere(2, radius=0.2), node_name="ball", geom_name="ball", transform=t1)
    s.add_geometry(trimesh.creation.box(extents=(0.3, 0.2, 0.25)), node_name="box", geom_name="box", transform=t2,
                   parent_node_name="ball")
    glb = s.export(file_type="glb", include_normals=True)
    (d / "scene.glb").write_bytes(glb)
    m = read_mesh(d / "scene.glb")
    rng = np.random.default_rng(1)
    k = 7
    frames = m.vertices[None] + 0.02 * rng.normal(size=(k, len(m.vertices), 3))
    normals = m.normals[None] + 0.1 * rng.normal(size=frames.shape)
    return dict(dir=d, glb=glb, mesh=m, frames=frames, normals=normals)


# ----------------------------------------------------------------------------- the streamed writer

@pytest.mark.parametrize("with_normals", [False, True])
def test_the_streamed_writer_writes_the_old_file_byte_for_byte(scene, tmp_path, with_normals):
    """Decided: byte for byte. The BIN chunk is laid out as pygltflib's save_to_bytes laid out the old
    one (each buffer view on its own, 4-byte padded, in view order: part by part, frame by frame), the
    JSON made by the same pygltflib call, so every block size gives the very same file."""
    glb, frames = scene["glb"], scene["frames"]
    normals = scene["normals"] if with_normals else None
    reference_write_animation(tmp_path / "old.glb", glb, frames, 10.0, normals=normals)
    want = (tmp_path / "old.glb").read_bytes()
    notes = G.write_animation(tmp_path / "wrapper.glb", glb, frames, 10.0, normals=normals)
    assert (tmp_path / "wrapper.glb").read_bytes() == want
    assert notes == ([] if with_normals else [f"{tmp_path / 'wrapper.glb'}: the frames' normals are not animated "
                                              "(none given)"])
    for g in (1, 2, 3, 7):
        out = tmp_path / f"g{g}.glb"
        with G.AnimationWriter(out, glb, frames=len(frames), fps=10.0, normals=with_normals) as w:
            for s in range(0, len(frames), g):
                w.write(frames[s:s + g], normals=None if normals is None else normals[s:s + g])
        assert out.read_bytes() == want, g
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(
        ["old.glb", "wrapper.glb"] + [f"g{g}.glb" for g in (1, 2, 3, 7)])  # no scratch file left


def test_the_streamed_file_reads_back_and_passes_the_validator(scene, tmp_path, validator):
    glb, frames, normals = scene["glb"], scene["frames"], scene["normals"]
    with G.AnimationWriter(tmp_path / "a.glb", glb, frames=len(frames), fps=24.0, normals=True) as w:
        for s in range(0, len(frames), 2):
            w.write(frames[s:s + 2], normals=normals[s:s + 2])
    validator(tmp_path / "a.glb")
    g = GLTF2().load(str(tmp_path / "a.glb"))
    assert [len(m.primitives[0].targets) for m in g.meshes] == [7, 7]
    for m in g.meshes:  # POSITION targets carry their bounds, the spec's requirement
        for t in m.primitives[0].targets:
            assert len(g.accessors[t["POSITION"]].min) == 3 and len(g.accessors[t["POSITION"]].max) == 3
    assert len(trimesh.load(tmp_path / "a.glb", force="scene").geometry) == 2


def test_the_writer_refuses_misuse_and_leaves_nothing(scene, tmp_path):
    glb, frames = scene["glb"], scene["frames"]
    w = G.AnimationWriter(tmp_path / "a.glb", glb, frames=3, fps=24.0)
    with pytest.raises(ValueError, match="frames of shape"):
        w.write(frames[:1, :5])
    with pytest.raises(ValueError, match="normals must be given"):
        w.write(frames[:1], normals=scene["normals"][:1])
    with pytest.raises(ValueError, match="4 frames given to an animation of 3"):
        w.write(frames[:4])
    w.write(frames[:2])
    with pytest.raises(ValueError, match="2 of the animation's 3 frames were given"):
        w.close()
    with pytest.raises(RuntimeError), G.AnimationWriter(tmp_path / "b.glb", glb, frames=2) as w:
        w.write(frames[:1])
        raise RuntimeError
    assert list(tmp_path.iterdir()) == []  # neither output, nor a scratch file
    with pytest.raises(MeshIOError, match="scratch file"):
        G.AnimationWriter(tmp_path / "missing" / "a.glb", glb, frames=2)


PEAK = textwrap.dedent("""
    import resource, sys
    import numpy as np
    from pygltflib import GLTF2, Accessor, Asset, Attributes, Buffer, BufferView, Mesh, Node, Primitive, Scene
    from gcdeform.io import gltf as G

    def rss():  # the peak resident set since the last reset (VmHWM), else since the start (ru_maxrss)
        try:
            with open("/proc/self/status") as fh:
                return next(int(x.split()[1]) * 1024 for x in fh if x.startswith("VmHWM:"))
        except (OSError, StopIteration):
            return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024

    def reset():  # the peak set back to the current resident set (Linux >= 4.0), so base is what is held now
        try:
            with open("/proc/self/clear_refs", "w") as fh:
                fh.write("5")
        except OSError:
            pass

    path, mode = sys.argv[1], sys.argv[2]
    n, k, g = 200_000, 30, 2
    rest = np.random.default_rng(0).random((n, 3)).astype(np.float32)
    gl = GLTF2(asset=Asset(version="2.0"), scene=0, scenes=[Scene(nodes=[0])], nodes=[Node(mesh=0)],
               meshes=[Mesh(primitives=[Primitive(attributes=Attributes(POSITION=0), mode=0)])],
               accessors=[Accessor(bufferView=0, componentType=5126, count=n, type="VEC3",
                                   min=rest.min(0).tolist(), max=rest.max(0).tolist())],
               bufferViews=[BufferView(buffer=0, byteOffset=0, byteLength=rest.nbytes)],
               buffers=[Buffer(byteLength=rest.nbytes)])
    gl.set_binary_blob(rest.tobytes())
    glb = b"".join(gl.save_to_bytes())
    del gl
    block = np.empty((g, n, 3))
    block.fill(0.0)  # resident before the base is taken, as the caller's block is

    def frames(s, t, out):  # frame f: the rest moved by f / 100 along x
        out[:t - s] = rest
        out[:t - s, :, 0] += (np.arange(s, t) / 100.0)[:, None]
        return out[:t - s]

    if mode == "all":  # write_animation before AnimationWriter: all frames at once
        sys.path.insert(0, sys.argv[3])
        from test_gltf_animation_io import reference_write_animation
        reset()
        base = rss()
        reference_write_animation(path, glb, frames(0, k, np.empty((k, n, 3))), 24.0)
    else:
        reset()
        base = rss()
        with G.AnimationWriter(path, glb, frames=k, fps=24.0) as w:
            for s in range(0, k, g):
                w.write(frames(s, min(k, s + g), block))
    print(base, rss(), len(glb))
""")


def peak(tmp_path, mode):
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(filter(None, [ROOT, os.environ.get("PYTHONPATH")])))
    r = subprocess.run([sys.executable, "-c", PEAK, str(tmp_path / f"{mode}.glb"), mode,
                        os.path.join(ROOT, "tests")], capture_output=True, text=True, env=env, timeout=300)
    assert r.returncode == 0, r.stderr
    base, top, scene_bytes = map(float, r.stdout.split())
    return top - base, scene_bytes


@pytest.mark.slow
def test_peak_memory_of_the_streamed_writer(tmp_path):
    """N = 200k vertices, K = 30 frames in blocks of 2: K x N x 3 float32 targets are 72 MB (the file),
    the frames as float64 144 MB; the writer holds none of it.

    Bound on the peak above the base (measured with the scene's GLB bytes S = 2.4 MB and the caller's
    block (2, N, 3) float64 already allocated):
      the parsed scene: pygltflib's copy of the binary chunk           S            2.4 MB
      the rest positions as float64                                  24 N          4.8 MB
      a frame of a part: local float64, its float32 round trip, the delta, the float32 delta
                                                                   <= 4 x 24 N    19.2 MB
      the copy buffer at close                                         4 MiB        4.2 MB
      allocator and I/O slack                                                      16 MB
    = 46.6 MB, whereas the K x N x 3 float32 targets alone are 72 MB. Measured: 21 MB (the script's
    mode "all", write_animation as it was with the frames given whole: 470 MB, 144 MB of it the frames).
    """
    grown, s = peak(tmp_path, "stream")
    n = 200_000
    bound = s + 24 * n + 4 * 24 * n + (1 << 22) + 16e6
    assert grown <= bound < 72e6, (grown, bound)
    assert os.path.getsize(tmp_path / "stream.glb") > 30 * n * 12


# ----------------------------------------------------------------------------- reading: the round trip

def test_what_write_animation_writes_reads_back_as_its_frames(scene, tmp_path):
    """Frame k = rest + target k (STEP weights e_k at k / fps), then the node's world matrix. Error: the
    local positions are float32-rounded (|x_local| EPS32), the delta is rounded again (|delta| EPS32),
    and the world transform multiplies by |M| (plus float64 noise): with |M| <= 2, |x| <= 1 here,
    2 * 2 * EPS32 * 1 + 1e-12 bounds it."""
    glb, frames = scene["glb"], scene["frames"]
    G.write_animation(tmp_path / "a.glb", glb, frames, 10.0)
    r = G.read_gltf_animation(tmp_path / "a.glb", frames.shape[1])
    bound = 2 * 2 * EPS32 * max(1.0, np.abs(frames).max()) + 1e-12
    assert r.positions.shape == frames.shape and np.abs(r.positions - frames).max() <= bound
    assert np.array_equal(r.times, (np.arange(7) / 10.0).astype(np.float32).astype(np.float64))
    assert r.labels[:2] == ["a@0s", "a@0.1s"] and r.notes == [] and r.animation == "gcdeform frames"
    assert np.array_equal(r.faces, scene["mesh"].faces)  # read_gltf's faces: the mirrored box's winding too
    # one primitive: the box (8 vertices) of the scene's 170, and a slice of the frames
    r = G.read_gltf_animation(tmp_path / "a.glb", 8, frame_range=slice(2, 6, 2))
    assert r.positions.shape == (2, 8, 3) and np.abs(r.positions - frames[2:6:2, -8:]).max() <= bound
    assert r.faces.min() == 0 and r.faces.max() == 7
    assert "poses from primitive 0 of node box (8 of the scene's 170 vertices)" in r.notes[0]


# ----------------------------------------------------------------------------- reading: a built file

def rodrigues(axis, angle):
    """The rotation matrix of ``angle`` about the unit ``axis``: I + sin K + (1 - cos) K^2."""
    x, y, z = axis
    k = np.array([[0, -z, y], [z, 0, -x], [-y, x, 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k


AXIS = np.array([1.0, 2.0, 2.0]) / 3.0
TET = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], np.float32)
TARGET0 = np.array([[0, 0, 0.5], [0.1, 0, 0], [0, 0.2, 0], [0.3, 0.3, 0]], np.float32)
TARGET1 = np.array([[0, 0, 0], [0, 0, -0.25], [0, 0, 0], [0.5, 0, 0]], np.float32)  # sparse: rows 1 and 3
ROT_KEYS, ROT_ANGLES = np.array([0.0, 1.0, 2.0]), np.array([0.0, 1.0, 2.5])
PAR_KEYS = np.array([0.0, 0.5, 2.0])
PAR_T = np.array([[0.5, 0, 0], [0.5, 1, 0], [0.5, 1, 2]], np.float32)
W_KEYS, W_VALUES = np.array([0.0, 1.5]), np.array([[0, 0], [1, 153 / 255]])  # 153 / 255 = 0.6, exact in a u8
CUBIC = np.array([[0.1, -0.2, 0.3], [0.4, 0.5, -0.6], [-0.3, 0.2, 0.1], [0.05, -0.1, 0.2]])  # p(t) = sum c_i t^i


def cubic(t):
    """p(t), (3,) for a time, (K, 3) for K times."""
    t = np.asarray(t, float)[..., None]
    return sum(c * t ** i for i, c in enumerate(CUBIC))


def cubic_slope(t):
    t = np.asarray(t, float)[..., None]
    return sum(i * c * t ** (i - 1) for i, c in enumerate(CUBIC) if i)


def build(path, rotation="LINEAR", parent="STEP", extra_animation=False, animate=True):
    """parent (translation animated, a static rotation) -> child (the tetrahedron: TRS with rotation
    animated about AXIS, two morph targets, one sparse, weights animated as normalized bytes); two
    static triangles of 3 vertices at the root. ``parent="CUBICSPLINE"``: the translation is the cubic
    ``cubic(t)`` given by its values and slopes (a Hermite spline reproduces a cubic exactly)."""
    blob, views, accessors = bytearray(), [], []

    def add(values, kind="<f4", typ="VEC3", bounds=False, normalized=False, view=True):
        values = np.ascontiguousarray(values, kind)
        start = len(blob)
        blob.extend(values.tobytes())
        blob.extend(b"\0" * (-len(blob) % 4))
        views.append(BufferView(buffer=0, byteOffset=start, byteLength=values.nbytes))
        ct = {"<f4": 5126, "<u1": 5121, "<u2": 5123}[kind]
        count = len(values) if values.ndim > 1 or typ == "SCALAR" else 1
        acc = Accessor(bufferView=len(views) - 1, componentType=ct, count=count, type=typ, normalized=normalized)
        if bounds:
            v = values.reshape(count, -1).astype(float)
            acc.min, acc.max = v.min(0).tolist(), v.max(0).tolist()
        accessors.append(acc)
        return len(accessors) - 1

    tet_pos = add(TET, bounds=True)
    tet_idx = add(np.array([0, 2, 1, 0, 1, 3, 0, 3, 2, 1, 2, 3], np.uint16), "<u2", "SCALAR")
    t0 = add(TARGET0, bounds=True)
    # a sparse target: no bufferView (zeros), rows 1 and 3 given
    add(np.array([1, 3], np.uint16), "<u2", "SCALAR")
    add(TARGET1[[1, 3]])
    accessors.pop(), accessors.pop()  # their views stay; the sparse accessor refers to them
    t1 = len(accessors)
    accessors.append(Accessor(byteOffset=None, componentType=5126, count=4, type="VEC3", min=TARGET1.min(0).tolist(),
                              max=TARGET1.max(0).tolist(),
                              sparse=Sparse(count=2, indices=AccessorSparseIndices(bufferView=len(views) - 2,
                                                                                   componentType=5123),
                                            values=AccessorSparseValues(bufferView=len(views) - 1))))
    tri = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], np.float32)
    tri_a, tri_b = add(tri + 5, bounds=True), add(tri - 5, bounds=True)
    nodes = [Node(name="parent", children=[1], translation=PAR_T[0].tolist(),
                  rotation=[float(np.sin(0.15)), 0.0, 0.0, float(np.cos(0.15))]),  # 0.3 about x
             Node(name="child", mesh=0, translation=[0.0, 1.0, 0.0], scale=[1.0, 2.0, 1.0],
                  rotation=[0.0, 0.0, 0.0, 1.0]),
             Node(name="tri a", mesh=1), Node(name="tri b", mesh=2, translation=[0.0, 0.0, 3.0])]
    meshes = [Mesh(primitives=[Primitive(attributes=Attributes(POSITION=tet_pos), indices=tet_idx,
                                         targets=[{"POSITION": t0}, {"POSITION": t1}])], weights=[0.0, 0.0]),
              Mesh(primitives=[Primitive(attributes=Attributes(POSITION=tri_a))]),
              Mesh(primitives=[Primitive(attributes=Attributes(POSITION=tri_b))])]
    samplers, channels = [], []

    def animate_(node, what, keys, values, interpolation, **kw):
        k = add(np.asarray(keys, np.float32), typ="SCALAR", bounds=True)
        v = add(values, typ={"rotation": "VEC4", "weights": "SCALAR"}.get(what, "VEC3"), **kw)
        samplers.append(AnimationSampler(input=k, output=v, interpolation=interpolation))
        channels.append(AnimationChannel(sampler=len(samplers) - 1, target=AnimationChannelTarget(node=node,
                                                                                                path=what)))

    if animate:
        quats = np.column_stack([np.outer(np.sin(ROT_ANGLES / 2), AXIS), np.cos(ROT_ANGLES / 2)])
        animate_(1, "rotation", ROT_KEYS, quats, rotation)
        if parent == "CUBICSPLINE":
            triples = np.stack([cubic_slope(PAR_KEYS), cubic(PAR_KEYS), cubic_slope(PAR_KEYS)], axis=1)
            animate_(0, "translation", PAR_KEYS, triples.reshape(-1, 3), parent)
        else:
            animate_(0, "translation", PAR_KEYS, PAR_T, parent)
        animate_(1, "weights", W_KEYS, np.round(W_VALUES.reshape(-1) * 255), "LINEAR", kind="<u1",
                 normalized=True)
    animations = [Animation(name="move", samplers=samplers, channels=channels)] if animate else []
    if extra_animation:  # a second animation, moving a triangle only
        k = add(np.array([0.0, 1.0], np.float32), typ="SCALAR", bounds=True)
        v = add(np.array([[0, 0, 0], [1, 1, 1]], np.float32))
        animations.append(Animation(name="other", samplers=[AnimationSampler(input=k, output=v)],
                                    channels=[AnimationChannel(sampler=0, target=AnimationChannelTarget(
                                        node=2, path="translation"))]))
    g = GLTF2(asset=Asset(version="2.0"), scene=0, scenes=[Scene(nodes=[0, 2, 3])], nodes=nodes, meshes=meshes,
              accessors=accessors, bufferViews=views, buffers=[Buffer(byteLength=len(blob))], animations=animations)
    g.set_binary_blob(bytes(blob))
    g.save_binary(str(path))
    return path


def expected_tet(times, rotation="LINEAR", parent="STEP"):
    """The tetrahedron's world positions (K, 4, 3) computed independently: axis-angle matrices
    (Rodrigues), the angle interpolated linearly (slerp about one axis is that) or held (STEP), the
    parent's translation held between its keys (STEP) or the cubic, the weights interpolated by
    np.interp, composed as parent (T R) @ child (T R S)."""
    out = []
    for t in times:
        if rotation == "LINEAR":
            angle = np.interp(t, ROT_KEYS, ROT_ANGLES)
        else:
            angle = ROT_ANGLES[np.searchsorted(ROT_KEYS, t, side="right") - 1]
        w = [np.interp(t, W_KEYS, W_VALUES[:, i]) for i in range(2)]
        local = TET + w[0] * TARGET0.astype(float) + w[1] * TARGET1.astype(float)
        child = rodrigues(AXIS, angle) @ np.diag([1.0, 2.0, 1.0])
        x = local @ child.T + [0.0, 1.0, 0.0]
        if parent == "STEP":
            move = PAR_T[np.searchsorted(PAR_KEYS, t, side="right") - 1]
        else:
            move = cubic(np.clip(t, PAR_KEYS[0], PAR_KEYS[-1]))
        out.append(x @ rodrigues([1.0, 0.0, 0.0], 0.3).T + move)
    return np.array(out)


# float32 inputs (keys, quaternions, translations, targets) rounded once each: positions of size <= 4
# move by a few |x| EPS32 per input; 64 EPS32 * 4 = 1.5e-5 covers the sum with room (float64 is exact next to it)
TOL = 64 * EPS32 * 4


def test_node_trs_and_morph_targets_against_an_independent_computation(tmp_path, validator):
    path = build(tmp_path / "built.glb")
    validator(path)
    r = G.read_gltf_animation(path, 4)
    # the union of the rotation's (0 1 2), the translation's (0 0.5 2) and the weights' (0 1.5) keys
    assert np.array_equal(r.times, [0.0, 0.5, 1.0, 1.5, 2.0]) and r.animation == "move"
    assert np.abs(r.positions - expected_tet(r.times)).max() <= TOL
    assert np.array_equal(np.sort(r.faces, axis=1), np.sort([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]], axis=1))
    # the whole scene (10 vertices): the tetrahedron, then the two static triangles (scene order)
    whole = G.read_gltf_animation(path, 10)
    assert np.abs(whole.positions[:, :4] - r.positions).max() == 0
    tri = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]])
    assert np.array_equal(whole.positions[:, 4:7], np.broadcast_to(tri + 5, (5, 3, 3)))
    assert np.array_equal(whole.positions[:, 7:], np.broadcast_to(tri - 5 + [0, 0, 3], (5, 3, 3)))
    assert np.array_equal(whole.faces[4:], [[4, 5, 6], [7, 8, 9]])
    # pygltflib and trimesh read the file too
    assert len(trimesh.load(path, force="scene").geometry) == 3


def test_step_and_linear_agree_at_their_own_keys_only(tmp_path):
    linear = G.read_gltf_animation(build(tmp_path / "l.glb", rotation="LINEAR"), 4)
    step = G.read_gltf_animation(build(tmp_path / "s.glb", rotation="STEP"), 4)
    own = np.isin(linear.times, ROT_KEYS)  # 0, 1, 2: the rotation's keys; 0.5 and 1.5 the others'
    assert np.abs(linear.positions[own] - step.positions[own]).max() <= TOL
    assert np.abs(linear.positions[~own] - step.positions[~own]).max() > 0.1
    assert np.abs(step.positions - expected_tet(step.times, rotation="STEP")).max() <= TOL


def test_a_cubic_spline_is_evaluated_between_its_keys(tmp_path, validator):
    """Keys 0, 0.5, 2 of the cubic p(t) with its slopes as tangents: the spline is p itself, at its
    keys (the value of each triple) and at the other channels' keys (1, 1.5) between them."""
    path = build(tmp_path / "c.glb", parent="CUBICSPLINE")
    validator(path)
    r = G.read_gltf_animation(path, 4)
    assert np.abs(r.positions - expected_tet(r.times, parent="CUBICSPLINE")).max() <= TOL
    r = G.read_gltf_animation(path, 4, frame_range=slice(-1, None))
    assert r.times.tolist() == [2.0] and r.positions.shape == (1, 4, 3)


def test_refusals_are_one_line(tmp_path):
    path = build(tmp_path / "b.glb")
    with pytest.raises(MeshIOError, match=r"no primitive has 5 vertices \(the scene has 10, its primitives "
                                          r"4, 3, 3\)$"):
        G.read_gltf_animation(path, 5)
    with pytest.raises(MeshIOError, match="several primitives have 3 vertices"):
        G.read_gltf_animation(path, 3)
    with pytest.raises(MeshIOError, match="still.glb: has no animation$"):
        G.read_gltf_animation(build(tmp_path / "still.glb", animate=False), 4)
    g = GLTF2().load(str(path))
    g.animations[0].channels = [c for c in g.animations[0].channels if c.target.node == 0]  # the parent only
    g.save_binary(str(tmp_path / "parent.glb"))
    r = G.read_gltf_animation(tmp_path / "parent.glb", 4)  # an ancestor moves it: its keys only
    assert np.array_equal(r.times, PAR_KEYS)
    g.animations[0].channels[0].target.node = 3
    g.save_binary(str(tmp_path / "other.glb"))
    with pytest.raises(MeshIOError, match=r"its animation \(move\) does not move the primitive's vertices"):
        G.read_gltf_animation(tmp_path / "other.glb", 4)
    for n in (3, 5):
        with pytest.raises(MeshIOError) as e:
            G.read_gltf_animation(path, n)
        assert "\n" not in str(e.value)


def test_several_animations_the_first_is_read_and_noted(tmp_path):
    r = G.read_gltf_animation(build(tmp_path / "two.glb", extra_animation=True), 4)
    assert r.animation == "move" and r.notes[-1] == f"{tmp_path / 'two.glb'}: 2 animations; the first (move) is read"
    assert np.abs(r.positions - expected_tet(r.times)).max() <= TOL


def test_decreasing_keys_and_an_animated_matrix_node_are_refused(tmp_path):
    path = build(tmp_path / "b.glb")
    g = GLTF2().load(str(path))
    blob = bytearray(g.binary_blob())
    acc = g.accessors[g.animations[0].samplers[0].input]
    start = g.bufferViews[acc.bufferView].byteOffset
    blob[start:start + 12] = np.array([0.0, 2.0, 1.0], np.float32).tobytes()
    g.set_binary_blob(bytes(blob))
    g.save_binary(str(tmp_path / "keys.glb"))
    with pytest.raises(MeshIOError, match="key times are not increasing"):
        G.read_gltf_animation(tmp_path / "keys.glb", 4)
    g = GLTF2().load(str(path))
    node = g.nodes[1]
    node.matrix = [1.0, 0, 0, 0, 0, 2.0, 0, 0, 0, 0, 1.0, 0, 0, 1.0, 0, 1.0]
    node.translation = node.rotation = node.scale = None
    g.save_binary(str(tmp_path / "matrix.glb"))
    with pytest.raises(MeshIOError, match="node 1 is animated but given by a matrix"):
        G.read_gltf_animation(tmp_path / "matrix.glb", 4)


def test_the_glb_struct_is_sound(scene, tmp_path):
    """The header's length is the file's; the chunks 4-byte aligned (the spec's GLB layout)."""
    G.write_animation(tmp_path / "a.glb", scene["glb"], scene["frames"][:3], 24.0)
    data = (tmp_path / "a.glb").read_bytes()
    magic, version, length, jlen, jtype = struct.unpack("<4sIII4s", data[:20])
    assert (magic, version, length, jtype) == (b"glTF", 2, len(data), b"JSON") and jlen % 4 == 0
    blen, btype = struct.unpack("<I4s", data[20 + jlen:28 + jlen])
    assert btype == b"BIN\0" and 28 + jlen + blen == len(data)
