"""3D Gaussian splat PLYs through bind and apply: centres moved, covariances mapped (J S Jᵀ), SH colour
rotated with the map's polar rotation, every other property (opacity, DC colour, extras) kept as it was."""

import numpy as np
import pytest
from plyfile import PlyData, PlyElement

import gcdeform
from gcdeform import splats
from gcdeform.io import read_mesh, write_mesh

REST = [f"f_rest_{i}" for i in range(45)]  # degree 3: 15 coefficients per channel, channel-major


def rotation(rng):
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q *= np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0 else -q


def splat_ply(path, n, rng, real="f8"):
    """A 3DGS PLY: the reference layout (x y z nx ny nz f_dc_* f_rest_* opacity scale_* rot_*) plus an extra."""
    names = ["x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2", *REST, "opacity",
             "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3"]
    rows = np.zeros(n, dtype=[(k, real) for k in names] + [("segment", "u2")])
    x = rng.normal(size=(n, 3))
    x *= (0.7 * rng.random(n) ** (1 / 3) / np.linalg.norm(x, axis=1))[:, None]
    for j, k in enumerate("xyz"):
        rows[k] = x[:, j]
    for k in names[6:]:
        rows[k] = rng.normal(size=n)
    for k in ("scale_0", "scale_1", "scale_2"):
        rows[k] = rng.uniform(-6, -2, n)
    rows["segment"] = rng.integers(0, 9, n)
    PlyData([PlyElement.describe(rows, "vertex")]).write(str(path))
    return rows


def fields(rows, names):
    return np.column_stack([rows[k].astype(np.float64) for k in names])


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    d = tmp_path_factory.mktemp("splats")
    rng = np.random.default_rng(0)
    rows = splat_ply(d / "s.ply", 300, rng)
    import trimesh

    box = trimesh.creation.icosphere(2)
    cv, cf = np.asarray(box.vertices), np.asarray(box.faces)
    write_mesh(d / "cage.obj", cv, faces=cf)
    r = rotation(rng)
    write_mesh(d / "similar.obj", 1.8 * cv @ r.T + [0.5, 2.0, -1.0], faces=cf)
    bent = cv + 0.12 * np.sin(2.5 * cv[:, [1, 2, 0]])
    write_mesh(d / "bent.obj", bent, faces=cf)
    gcdeform.bind_file(d / "s.ply", d / "cage.obj", d / "b.npz")
    return dict(dir=d, rows=rows, cv=cv, cf=cf, r=r, bent=bent)


def test_a_similarity_moves_every_splat_exactly(scene, tmp_path):
    d, rows, r = scene["dir"], scene["rows"], scene["r"]
    gcdeform.apply_files(d / "b.npz", [d / "similar.obj"], tmp_path / "o.ply")
    out = PlyData.read(str(tmp_path / "o.ply"))["vertex"].data
    assert out.dtype == rows.dtype  # every property, in order, with its type
    x, y = fields(rows, "xyz"), fields(out, "xyz")
    assert np.abs(y - (1.8 * x @ r.T + [0.5, 2.0, -1.0])).max() < 1e-12
    assert np.abs(fields(out, splats_scales()) - fields(rows, splats_scales()) - np.log(1.8)).max() < 1e-9
    rot_in = splats.quats_to_matrices(fields(rows, splats_rot()))
    rot_out = splats.quats_to_matrices(fields(out, splats_rot()))
    assert np.abs(rot_out - r @ rot_in).max() < 1e-9
    dirs = np.random.default_rng(1).normal(size=(20, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    for i in range(0, len(rows), 37):
        before = np.concatenate((fields(rows[i:i + 1], ["f_dc_0", "f_dc_1", "f_dc_2"])[..., None],
                                 splats.f_rest_to_coeffs(fields(rows[i:i + 1], REST))), axis=2)
        after = np.concatenate((fields(out[i:i + 1], ["f_dc_0", "f_dc_1", "f_dc_2"])[..., None],
                                splats.f_rest_to_coeffs(fields(out[i:i + 1], REST))), axis=2)
        for dd in dirs:  # the colour seen from R d after = the colour seen from d before
            assert np.abs(splats.eval_sh(after, (r @ dd)[None]) - splats.eval_sh(before, dd[None])).max() < 1e-9
    for k in ("opacity", "f_dc_0", "f_dc_1", "f_dc_2", "segment", "nx", "ny", "nz"):
        assert np.array_equal(out[k], rows[k])


def splats_scales():
    return ["scale_0", "scale_1", "scale_2"]


def splats_rot():
    return ["rot_0", "rot_1", "rot_2", "rot_3"]


def test_a_general_pose_maps_covariances_by_finite_differences_of_the_map(scene, tmp_path):
    d, rows = scene["dir"], scene["rows"]
    gcdeform.apply_files(d / "b.npz", [d / "bent.obj"], tmp_path / "o.ply")
    out = PlyData.read(str(tmp_path / "o.ply"))["vertex"].data
    sigma_in = splats.covariances(fields(rows, splats_scales()), fields(rows, splats_rot()))
    sigma_out = splats.covariances(fields(out, splats_scales()), fields(out, splats_rot()))
    h = 1e-5
    for i in range(0, len(rows), 23):
        x = fields(rows[i:i + 1], "xyz")[0]
        pts = np.vstack([x + h * e for e in np.eye(3)] + [x - h * e for e in np.eye(3)])
        y = gcdeform.deform(*gcdeform.green_coordinates(pts, scene["cv"], scene["cf"]), scene["cv"], scene["cf"],
                            scene["bent"])
        jac = ((y[:3] - y[3:]) / (2 * h)).T  # column c: dF/dx_c
        want = jac @ sigma_in[i] @ jac.T
        assert np.abs(sigma_out[i] - want).max() < 1e-6 * np.abs(want).max()


def test_float32_splats_stay_float32_and_other_formats_say_what_they_drop(scene, tmp_path):
    d = scene["dir"]
    rows = splat_ply(tmp_path / "s32.ply", 50, np.random.default_rng(2), real="f4")
    gcdeform.bind_file(tmp_path / "s32.ply", d / "cage.obj", tmp_path / "b.npz")
    gcdeform.apply_files(tmp_path / "b.npz", [d / "similar.obj"], tmp_path / "o.ply")
    out = PlyData.read(str(tmp_path / "o.ply"))["vertex"].data
    assert out.dtype == rows.dtype and np.array_equal(out["segment"], rows["segment"])
    r = gcdeform.apply_files(tmp_path / "b.npz", [d / "similar.obj"], tmp_path / "o.npy")
    assert any("only a PLY holds" in w for w in r.warnings)


def test_report_on_a_splat_bind_is_that_of_its_centres(scene, tmp_path):
    d = scene["dir"]
    np.save(tmp_path / "centres.npy", fields(scene["rows"], "xyz"))
    gcdeform.bind_file(tmp_path / "centres.npy", d / "cage.obj", tmp_path / "c.npz")
    a = gcdeform.report_files(d / "b.npz", [d / "bent.obj"]).doc["cages"][0]["metrics"]
    b = gcdeform.report_files(tmp_path / "c.npz", [d / "bent.obj"]).doc["cages"][0]["metrics"]
    assert a == b


def test_a_plain_ply_with_extra_properties_keeps_them(tmp_path):
    v, f = gcdeform.unit_cube()
    rows = np.zeros(len(v), dtype=[("x", "f4"), ("confidence", "f4"), ("y", "f4"), ("z", "f4"), ("label", "i1")])
    rows["x"], rows["y"], rows["z"] = (0.2 + 0.6 * v).T
    rows["confidence"], rows["label"] = np.linspace(0, 1, len(v)), np.arange(len(v)) - 4
    faces = np.empty(len(f), dtype=[("vertex_indices", "i4", (3,))])
    faces["vertex_indices"] = f
    PlyData([PlyElement.describe(rows, "vertex"), PlyElement.describe(faces, "face")]).write(str(tmp_path / "m.ply"))
    write_mesh(tmp_path / "cage.obj", 2 * v - 0.5, faces=f)
    write_mesh(tmp_path / "pose.obj", 3 * v, faces=f)
    gcdeform.bind_file(tmp_path / "m.ply", tmp_path / "cage.obj", tmp_path / "b.zarr")
    gcdeform.apply_files(tmp_path / "b.zarr", [tmp_path / "pose.obj"], tmp_path / "o.ply")
    out = PlyData.read(str(tmp_path / "o.ply"))["vertex"].data
    assert out.dtype == rows.dtype
    assert np.array_equal(out["confidence"], rows["confidence"]) and np.array_equal(out["label"], rows["label"])
    assert np.abs(fields(out, "xyz") - (1.5 * (0.2 + 0.6 * v) + 0.75)).max() < 1e-6  # float32, as in the file
    assert np.array_equal(read_mesh(tmp_path / "o.ply").faces, f)


@pytest.mark.parametrize("mixed", [False, True])
def test_ply_face_properties_travel(tmp_path, mixed):
    """Per-face colours and flags, before and after the index list, in their order and types; triangles
    only (numpy's fast writer) or a mix of quads and triangles (plyfile's)."""
    v, f = gcdeform.unit_cube()
    rows = np.zeros(len(v), dtype=[("x", "f8"), ("y", "f8"), ("z", "f8")])
    rows["x"], rows["y"], rows["z"] = (0.2 + 0.6 * v).T
    polys = [list(t) for t in f]
    if mixed:
        polys = [[0, 1, 2, 3]] + polys[2:]
    face = np.empty(len(polys), dtype=[("flags", "i4"), ("vertex_indices", object), ("red", "u1"), ("q", "f4")])
    face["vertex_indices"] = [np.array(p, dtype="i4") for p in polys]
    face["flags"], face["red"], face["q"] = np.arange(len(polys)) - 3, np.arange(len(polys)) * 20, 0.5
    PlyData([PlyElement.describe(rows, "vertex"), PlyElement.describe(face, "face")]).write(str(tmp_path / "m.ply"))
    write_mesh(tmp_path / "cage.obj", 2 * v - 0.5, faces=f)
    write_mesh(tmp_path / "pose.obj", 3 * v, faces=f)
    gcdeform.bind_file(tmp_path / "m.ply", tmp_path / "cage.obj", tmp_path / "b.npz")
    gcdeform.apply_files(tmp_path / "b.npz", [tmp_path / "pose.obj"], tmp_path / "o.ply")
    out = PlyData.read(str(tmp_path / "o.ply"))["face"]
    assert [p.name for p in out.properties] == ["flags", "vertex_indices", "red", "q"]
    for k in ("flags", "red", "q"):
        assert np.array_equal(out.data[k], face[k]) and out.data[k].dtype.kind == face[k].dtype.kind
    assert [list(x) for x in out.data["vertex_indices"]] == polys
    r = gcdeform.apply_files(tmp_path / "b.npz", [tmp_path / "pose.obj"], tmp_path / "o.obj")
    assert any("face properties" in w for w in r.warnings)
