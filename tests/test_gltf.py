"""glTF scenes: every primitive bound in world space (node transforms applied) and written back into a copy
of the file, only POSITION, NORMAL and TANGENT changed; unsafe URIs refused."""

import json
import struct

import numpy as np
import pytest
import trimesh
from PIL import Image
from pygltflib import GLTF2

import gcdeform
from gcdeform.errors import MeshIOError
from gcdeform.io import read_mesh, write_mesh


def rotation(rng):
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q *= np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0 else -q


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    """Two textured meshes under transformed nodes (one a child of the other), in a sphere cage."""
    d = tmp_path_factory.mktemp("gltf")
    rng = np.random.default_rng(0)
    image = Image.fromarray((rng.random((8, 8, 3)) * 255).astype(np.uint8))
    parts = []
    for _k, m in enumerate((trimesh.creation.icosphere(2, radius=0.2), trimesh.creation.box(extents=(0.3, 0.2, 0.25)))):
        uv = rng.random((len(m.vertices), 2))
        m.visual = trimesh.visual.TextureVisuals(uv=uv, image=image)
        parts.append(m)
    s = trimesh.Scene()
    t1 = trimesh.transformations.compose_matrix(translate=[0.2, -0.1, 0.05], angles=[0.3, 0.1, -0.2])
    t2 = trimesh.transformations.compose_matrix(translate=[-0.2, 0.1, 0.0], scale=[0.9, 1.2, 1.1], angles=[0, 0.4, 0])
    s.add_geometry(parts[0], node_name="ball", geom_name="ball", transform=t1)
    s.add_geometry(parts[1], node_name="box", geom_name="box", transform=t2, parent_node_name="ball")
    (d / "scene.glb").write_bytes(s.export(file_type="glb", include_normals=True))
    cage = trimesh.creation.icosphere(2, radius=1.0)
    cv, cf = np.asarray(cage.vertices), np.asarray(cage.faces)
    write_mesh(d / "cage.obj", cv, faces=cf)
    r = rotation(rng)
    write_mesh(d / "similar.obj", 1.5 * cv @ r.T + [1.0, 0.0, -2.0], faces=cf)
    write_mesh(d / "bent.obj", cv + 0.1 * np.sin(3 * cv[:, [1, 2, 0]]), faces=cf)
    gcdeform.bind_file(d / "scene.glb", d / "cage.obj", d / "b.npz")
    return dict(dir=d, r=r, world=trimesh.load(d / "scene.glb", force="scene").to_mesh().vertices)


def world_positions(path):
    return read_mesh(path).vertices


def test_world_positions_are_bound(scene):
    got = world_positions(scene["dir"] / "scene.glb")
    assert len(got) == len(scene["world"])
    assert np.abs(np.sort(got, axis=0) - np.sort(scene["world"], axis=0)).max() < 1e-6


def test_a_similarity_moves_the_scene_and_leaves_everything_else(scene, tmp_path):
    d = scene["dir"]
    gcdeform.apply_files(d / "b.npz", [d / "similar.obj"], tmp_path / "o.glb")
    x, y = world_positions(d / "scene.glb"), world_positions(tmp_path / "o.glb")
    assert np.abs(y - (1.5 * x @ scene["r"].T + [1.0, 0.0, -2.0])).max() < 1e-5  # float32 storage
    a, b = GLTF2().load(str(d / "scene.glb")), GLTF2().load(str(tmp_path / "o.glb"))
    for key in ("nodes", "materials", "textures", "images", "samplers", "bufferViews"):
        assert json.loads(a.to_json()).get(key) == json.loads(b.to_json()).get(key)
    blob_a, blob_b = a.binary_blob(), b.binary_blob()
    changed = set()
    for m in a.meshes:
        for p in m.primitives:
            changed |= {i for i in (p.attributes.POSITION, p.attributes.NORMAL, p.attributes.TANGENT) if i is not None}
    for i, acc in enumerate(a.accessors):  # every accessor not moved keeps its bytes (UVs, indices, ...)
        if i in changed:
            continue
        bv = a.bufferViews[acc.bufferView]
        lo = (bv.byteOffset or 0) + (acc.byteOffset or 0)
        assert blob_a[lo:lo + bv.byteLength] == blob_b[lo:lo + bv.byteLength]
    for img in a.images:  # the texture's bytes
        bv = a.bufferViews[img.bufferView]
        lo, hi = bv.byteOffset or 0, (bv.byteOffset or 0) + bv.byteLength
        assert blob_a[lo:hi] == blob_b[lo:hi]
    t = trimesh.load(tmp_path / "o.glb", force="scene")
    assert len(t.geometry) == 2


def test_normals_follow_the_map_in_world_space(scene, tmp_path):
    d = scene["dir"]
    gcdeform.apply_files(d / "b.npz", [d / "similar.obj"], tmp_path / "o.glb")
    n0, n1 = read_mesh(d / "scene.glb").normals, read_mesh(tmp_path / "o.glb").normals
    assert n0 is not None and np.abs(n1 - n0 @ scene["r"].T).max() < 1e-5
    gcdeform.deform_files(d / "scene.glb", d / "cage.obj", [d / "similar.obj"], tmp_path / "d.glb")  # no bind
    assert np.abs(read_mesh(tmp_path / "d.glb").normals - n1).max() < 1e-6


def test_unsafe_uris_are_refused(scene, tmp_path):
    g = GLTF2().load(str(scene["dir"] / "scene.glb"))
    doc = json.loads(g.to_json())
    doc.pop("buffers", None)
    for uri in ("../secret.bin", "/etc/passwd", "https://example.com/x.bin", "file:///etc/passwd"):
        doc["buffers"] = [{"uri": uri, "byteLength": 10}]
        (tmp_path / "x.gltf").write_text(json.dumps(doc))
        with pytest.raises(MeshIOError, match="URI"):
            read_mesh(tmp_path / "x.gltf")


def test_skins_and_instancing_are_refused_with_the_reason(scene, tmp_path):
    g = GLTF2().load(str(scene["dir"] / "scene.glb"))
    g.nodes[1].mesh = g.nodes[0].mesh  # two nodes, one mesh
    g.save(str(tmp_path / "inst.glb"))
    with pytest.raises(MeshIOError, match="drawn by nodes"):
        read_mesh(tmp_path / "inst.glb")


def test_a_gltf_with_files_beside_it_binds_like_its_glb(scene, tmp_path):
    d = scene["dir"]
    files = trimesh.load(d / "scene.glb", force="scene").export(file_type="gltf")  # model.gltf + .bin + image
    for name, data in files.items():
        (tmp_path / name).write_bytes(data)
    doc = json.loads(files["model.gltf"])
    assert any(not b["uri"].startswith("data:") for b in doc["buffers"])  # really external
    gcdeform.bind_file(tmp_path / "model.gltf", d / "cage.obj", tmp_path / "b.npz")
    gcdeform.apply_files(tmp_path / "b.npz", [d / "similar.obj"], tmp_path / "o.glb")
    x, y = world_positions(tmp_path / "model.gltf"), world_positions(tmp_path / "o.glb")
    assert np.abs(y - (1.5 * x @ scene["r"].T + [1.0, 0.0, -2.0])).max() < 1e-5
    assert len(GLTF2().load(str(tmp_path / "o.glb")).images) == len(doc.get("images", []))


@pytest.mark.needs_node
def test_outputs_pass_the_khronos_validator(scene, tmp_path, gltf_validator):
    d = scene["dir"]
    gcdeform.apply_files(d / "b.npz", [d / "bent.obj"], tmp_path / "o.glb")
    issues = gltf_validator(tmp_path / "o.glb")
    assert issues["numErrors"] == 0, issues["messages"][:5]
    before = gltf_validator(d / "scene.glb")
    assert issues["numWarnings"] <= before["numWarnings"]


def morph_frames(path):
    """(frames (K, N, 3) local positions rest + target k, times) of every primitive of an animated .glb."""
    g = GLTF2().load(str(path))
    blob = g.binary_blob()

    def acc(i, width):
        a = g.accessors[i]
        bv = g.bufferViews[a.bufferView]
        start = (bv.byteOffset or 0) + (a.byteOffset or 0)
        stride = bv.byteStride or 4 * width
        return np.ndarray((a.count, width), "<f4", blob, start, (stride, 4)).astype(np.float64)
    out = []
    for m in g.meshes:
        for p in m.primitives:
            rest = acc(p.attributes.POSITION, 3)
            out.append([rest + acc(t["POSITION"], 3) for t in p.targets])
    a = g.animations[-1]
    times = acc(a.samplers[0].input, 1).reshape(-1)
    weights = acc(a.samplers[0].output, 1).reshape(len(times), -1)
    assert a.samplers[0].interpolation == "STEP" and len(a.channels) == len(g.meshes)
    return out, times, weights


@pytest.mark.needs_node
def test_an_animation_in_one_glb(scene, tmp_path, gltf_validator):
    """A bound scene, 3 cages -> --frames 5 in one .glb: five targets, frame k = rest + target k."""
    d = scene["dir"]
    poses = [d / "cage.obj", d / "bent.obj", d / "similar.obj"]
    gcdeform.apply_files(d / "b.npz", poses, tmp_path / "anim.glb", frames=5, fps=10)
    gcdeform.apply_files(d / "b.npz", poses, str(tmp_path / "f{index}.glb"), frames=5)
    parts, times, weights = morph_frames(tmp_path / "anim.glb")
    assert np.allclose(times, np.arange(5) / 10) and np.array_equal(weights, np.eye(5))
    for k in range(5):
        want = read_mesh(tmp_path / f"f{k}.glb").vertices  # the same frame as a scene of its own (world)
        got = np.vstack([p[k] for p in parts])  # local: the scene's nodes put it in place
        g = GLTF2().load(str(tmp_path / f"f{k}.glb"))
        flat = np.vstack([morph_frames_local(g, p) for p in range(2)])
        assert len(parts[0]) == 5 and np.abs(got - flat).max() < 1e-6 * np.abs(want).max()
    assert gltf_validator(tmp_path / "anim.glb")["numErrors"] == 0
    # normals: rest + NORMAL target k = frame k's normals as apply writes them in a scene of its own
    g = GLTF2().load(str(tmp_path / "anim.glb"))
    for k in (1, 3):
        single = GLTF2().load(str(tmp_path / f"f{k}.glb"))
        for m, m1 in zip(g.meshes, single.meshes, strict=True):
            p, p1 = m.primitives[0], m1.primitives[0]
            rest = accessor_values(g, p.attributes.NORMAL, 3)
            want = accessor_values(single, p1.attributes.NORMAL, 3)
            assert np.abs(rest + accessor_values(g, p.targets[k]["NORMAL"], 3) - want).max() < 1e-5


def accessor_values(g, index, width):
    a = g.accessors[index]
    bv = g.bufferViews[a.bufferView]
    start = (bv.byteOffset or 0) + (a.byteOffset or 0)
    return np.ndarray((a.count, width), "<f4", g.binary_blob(), start, ((bv.byteStride or 4 * width), 4)
                      ).astype(np.float64)


def morph_frames_local(g, part):
    m = g.meshes[part].primitives[0]
    a = g.accessors[m.attributes.POSITION]
    bv = g.bufferViews[a.bufferView]
    start = (bv.byteOffset or 0) + (a.byteOffset or 0)
    return np.ndarray((a.count, 3), "<f4", g.binary_blob(), start, ((bv.byteStride or 12), 4)).astype(np.float64)


@pytest.mark.needs_node
def test_an_animation_of_a_plain_mesh(tmp_path, gltf_validator):
    v, f = gcdeform.unit_cube()
    write_mesh(tmp_path / "m.obj", 0.3 + 0.4 * v, faces=f)
    write_mesh(tmp_path / "cage.obj", v, faces=f)
    write_mesh(tmp_path / "a.obj", 2 * v, faces=f)
    write_mesh(tmp_path / "b.obj", v + [1.0, 0.0, 0.0], faces=f)
    r = gcdeform.deform_files(tmp_path / "m.obj", tmp_path / "cage.obj", [tmp_path / "a.obj", tmp_path / "b.obj"],
                              tmp_path / "anim.glb")
    assert r.outputs == [str(tmp_path / "anim.glb")] and sorted(p.name for p in tmp_path.iterdir()) == \
        ["a.obj", "anim.glb", "b.obj", "cage.obj", "m.obj"]  # no temporary left
    parts, times, _ = morph_frames(tmp_path / "anim.glb")
    assert len(parts) == 1 and len(parts[0]) == 2 and np.allclose(times, [0, 1 / 24])
    x = 0.3 + 0.4 * v
    assert np.abs(np.sort(parts[0][0], axis=0) - np.sort(2 * x, axis=0)).max() < 1e-6
    assert np.abs(np.sort(parts[0][1], axis=0) - np.sort(x + [1.0, 0.0, 0.0], axis=0)).max() < 1e-6
    assert gltf_validator(tmp_path / "anim.glb")["numErrors"] == 0


def edited_glb(data, mutate):
    """The GLB ``data`` with ``mutate(doc)`` applied to its JSON chunk, re-framed. The JSON is edited as it
    is, not decoded by pygltflib: its ``Image.uri: str = None`` makes dataclasses_json warn about every
    image without a URI (a GLB's are in buffer views)."""
    n = struct.unpack("<I", data[12:16])[0]
    doc = json.loads(data[20:20 + n])
    mutate(doc)
    text = json.dumps(doc).encode()
    text += b" " * (-len(text) % 4)
    body = struct.pack("<I", len(text)) + b"JSON" + text + data[20 + n:]
    return b"glTF" + struct.pack("<II", 2, 12 + len(body)) + body


@pytest.mark.parametrize("mutate, message", [
    (lambda d: d["nodes"][0].update(mesh=9), "refers to mesh 9"),
    (lambda d: d["nodes"][0].update(children=[0]), "reached twice"),
    (lambda d: d["meshes"][0]["primitives"][0]["attributes"].update(POSITION=99), "refers to accessor 99"),
    (lambda d: d["accessors"][0].update(count=10**6), "runs past its buffer"),
])
@pytest.mark.filterwarnings("error::RuntimeWarning")  # the pygltflib round trip warned here (see edited_glb)
def test_bad_scenes_are_one_line_errors(scene, tmp_path, mutate, message):
    (tmp_path / "bad.glb").write_bytes(edited_glb((scene["dir"] / "scene.glb").read_bytes(), mutate))
    with pytest.raises(MeshIOError, match=message) as e:
        read_mesh(tmp_path / "bad.glb")
    assert "\n" not in str(e.value)
    (tmp_path / "t.glb").write_bytes((scene["dir"] / "scene.glb").read_bytes()[:3000])  # truncated
    with pytest.raises(MeshIOError):
        read_mesh(tmp_path / "t.glb")


def test_review_cases(scene, tmp_path):
    """Mirrored nodes give outward recomputed normals; a scene's normals are never left stale; a bind whose
    scene does not match its points, or with non-UTF-8 text, is refused; fps must be a positive number."""
    from gcdeform import bindfile
    from gcdeform.errors import BindFileError, OptionError

    d = scene["dir"]
    ball = trimesh.creation.icosphere(2, radius=0.3)
    s = trimesh.Scene()
    s.add_geometry(ball, node_name="m", geom_name="m", transform=np.diag([-1.0, 1.0, 1.0, 1.0]))
    (tmp_path / "mirror.glb").write_bytes(s.export(file_type="glb"))  # no NORMAL: recomputed
    gcdeform.deform_files(tmp_path / "mirror.glb", d / "cage.obj", [d / "bent.obj"], tmp_path / "m.obj")
    m = read_mesh(tmp_path / "m.obj")
    n = m.corners.vn[m.corners.corner_vn].reshape(-1, 3, 3).mean(axis=1)
    centres = m.vertices[m.faces].mean(axis=1) - m.vertices.mean(axis=0)
    assert np.all(np.einsum("ij,ij->i", n, centres) > 0)  # outward
    gcdeform.apply_files(d / "b.npz", [d / "bent.obj"], tmp_path / "o.glb", normals="drop")
    assert np.abs(read_mesh(tmp_path / "o.glb").normals - read_mesh(d / "scene.glb").normals).max() > 1e-3
    arrays = dict(np.load(d / "b.npz"))
    np.savez(tmp_path / "x.npz", **dict(arrays, mesh_gltf=np.frombuffer((tmp_path / "mirror.glb").read_bytes(),
                                                                         np.uint8)))
    with pytest.raises(BindFileError, match="vertices for"):
        bindfile.load(tmp_path / "x.npz")
    with pytest.raises(OptionError, match="fps"):
        gcdeform.apply_files(d / "b.npz", [d / "bent.obj", d / "similar.obj"], tmp_path / "a.glb", fps=float("nan"))


@pytest.mark.needs_node
def test_a_mesh_written_as_glb_passes_the_validator(tmp_path, gltf_validator):
    """Not a bound scene: a plain mesh (UVs, colours, normals) to .glb, through trimesh's writer."""
    v, f = gcdeform.unit_cube()
    rng = np.random.default_rng(3)
    write_mesh(tmp_path / "m.glb", v, faces=f, uv=rng.random((8, 2)), colors=rng.random((8, 3)), normals=True)
    assert gltf_validator(tmp_path / "m.glb")["numErrors"] == 0


@pytest.mark.slow
def test_the_float32_note_comes_once_a_command_and_never_under_quiet(tmp_path):
    from test_cli import ARM, ARM_CAGE, ARM_POSE, gcdeform_cmd

    args = ("deform", ARM, ARM_CAGE, ARM_CAGE, ARM_POSE, "-o", tmp_path / "o_{index}.glb")
    r = gcdeform_cmd(*args)
    assert r.returncode == 0 and r.stderr.count("glTF stores float32 positions") == 1, r.stderr
    r = gcdeform_cmd(*args, "-q")
    assert r.returncode == 0 and r.stderr == "", r.stderr
