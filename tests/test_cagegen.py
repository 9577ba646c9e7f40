"""gcdeform cage: generated cages are valid, enclose every mesh vertex with the clearance, and fit.

Each cage is generated once per module (they take seconds); every property is
checked independently of the generator's own validation: the code base's
check_cage and check_enclosure, and trimesh's winding-number containment.
"""

import os
import subprocess
import sys

import numpy as np
import pytest
import trimesh
from click.testing import CliRunner

from gcdeform import cagegen
from gcdeform.analysis.check import check_cage, check_enclosure, count_self_intersections
from gcdeform.cli import main
from gcdeform.errors import CageError, OptionError
from gcdeform.io import read_mesh

import cage_shapes

ROOT = os.path.join(os.path.dirname(__file__), "..")
FIXTURES = {"arm": os.path.join(ROOT, "fixtures", "arm", "arm.obj"),
            "spot": os.path.join(ROOT, "fixtures", "spot", "spot.obj")}
N = 300
SHAPES = ["sphere", "torus", "holes", "two_components", "soup", "points", "spikes", "arm", "spot"]


def _distances(points, vertices, faces, chunk=64):
    """Brute force: each point's distance to the nearest triangle (numpy, every pair)."""
    from gcdeform.arrays import closest_points_on_triangles

    tri = vertices[faces]
    out = []
    for s in range(0, len(points), chunk):
        p = points[s:s + chunk, None]
        q = closest_points_on_triangles(p, tri[None, :, 0], tri[None, :, 1], tri[None, :, 2])
        out.append(np.linalg.norm(q - p, axis=-1).min(axis=1))
    return np.concatenate(out)


def _mesh(name):
    if name in FIXTURES:
        m = read_mesh(FIXTURES[name], merge=True)
        return m.vertices, m.faces
    return cage_shapes.SYNTHETIC[name]()


@pytest.fixture(scope="module")  # ~40 s: its tests are marked slow
def cages():
    out = {}
    for name in SHAPES:
        v, f = _mesh(name)
        out[name] = (v, f, cagegen.generate_cage(v, f, max_faces=N))
    return out


@pytest.mark.slow
@pytest.mark.parametrize("name", SHAPES)
def test_cage_is_valid(cages, name):
    v, f, c = cages[name]
    findings = check_cage(c.vertices, c.faces)
    assert not [x for x in findings if x.level == "error"], findings
    assert count_self_intersections(c.vertices, c.faces) == 0
    assert len(c.faces) <= N and c.stats["faces"] == len(c.faces)
    assert c.vertices.dtype == np.float64 and c.faces.dtype == np.int64 and c.faces.shape[1] == 3


@pytest.mark.slow
@pytest.mark.parametrize("name", SHAPES)
def test_every_vertex_inside_with_clearance(cages, name):
    v, f, c = cages[name]
    doc, findings = check_enclosure(c.vertices, c.faces, v)
    assert doc["outside"] == 0 and doc["on_surface"] == 0
    assert doc["min_clearance"] >= c.stats["offset"] / 2 * (1 - 1e-9)
    assert abs(doc["min_clearance"] - c.stats["min_clearance"]) <= 1e-9 * c.stats["offset"]
    # independently: trimesh's topology and volume, and brute-force distances of a subsample
    cage = trimesh.Trimesh(c.vertices, c.faces, process=False)
    assert cage.is_watertight and cage.is_winding_consistent and cage.volume > 0
    assert _distances(v[:: max(1, len(v) // 500)], c.vertices, c.faces).min() >= c.stats["offset"] / 2 * 0.999


@pytest.mark.slow
def test_genus_follows_the_shape(cages):
    assert cages["torus"][2].stats["genus"] == 1
    assert cages["soup"][2].stats["genus"] == 1  # the mug's handle, from faces that share no vertex
    assert cages["sphere"][2].stats["genus"] == 0
    assert cagegen.genus(cages["torus"][2].faces) == 1


@pytest.mark.slow
def test_two_components_stay_two(cages):
    c = cages["two_components"][2]
    assert c.stats["components"] == 2
    assert trimesh.Trimesh(c.vertices, c.faces, process=False).split(only_watertight=False).__len__() == 2


@pytest.mark.slow
@pytest.mark.parametrize("name", ["arm", "spot", "spikes"])
def test_fit_floor(cages, name):
    v, f, c = cages[name]
    assert c.stats["fit_p95"] <= 0.035 and c.stats["fit_max"] <= 0.08, c.stats
    # the fit, measured again here: trimesh's cage-surface samples to the mesh's surface, brute force
    q, _ = trimesh.sample.sample_surface(trimesh.Trimesh(c.vertices, c.faces, process=False), 1500, seed=1)
    d = _distances(np.asarray(q), v, f) / np.linalg.norm(np.ptp(v, axis=0))
    assert np.quantile(d, 0.95) <= 0.035 + 0.002 and d.max() <= c.stats["fit_max"] + 1e-3


@pytest.mark.slow
def test_stats_are_consistent(cages):
    v, f, c = cages["sphere"]
    s = c.stats
    assert s["offset"] == pytest.approx(s["offset_fraction"] * np.linalg.norm(np.ptp(v, axis=0)))
    assert s["min_clearance"] <= s["mean_clearance"]
    assert 0 < s["fit_p95"] <= s["fit_max"]
    hull = trimesh.convex.convex_hull(v).volume
    assert s["volume_ratio"] == pytest.approx(trimesh.Trimesh(c.vertices, c.faces).volume / hull, rel=1e-6)
    assert s["vertices"] == len(c.vertices) and s["seconds"] > 0


@pytest.mark.slow
def test_units_do_not_matter(cages):
    v, f, c = cages["two_components"]
    c2 = cagegen.generate_cage(v * 1e3 + 7.0, f, max_faces=N)
    np.testing.assert_allclose(c2.vertices, c.vertices * 1e3 + 7.0, rtol=0, atol=1e-6 * 1e3)


def test_bad_parameters():
    v, f = cage_shapes.sphere()
    with pytest.raises(OptionError):
        cagegen.generate_cage(v, f, max_faces=5)
    with pytest.raises(OptionError):
        cagegen.generate_cage(v, f, offset=0.0)
    with pytest.raises(CageError):
        cagegen.generate_cage(np.zeros((10, 3)))
    with pytest.raises(CageError):
        cagegen.generate_cage(v, np.array([[0, 1, len(v)]]))


def test_winding_numbers_kernel():
    from gcdeform import green_coordinates
    from gcdeform.kernels.winding import winding_numbers

    t = trimesh.creation.torus(1.0, 0.3)
    rng = np.random.default_rng(0)
    p = rng.uniform(-1.4, 1.4, size=(2000, 3))
    phi, _ = green_coordinates(p, t.vertices, t.faces, outside="allow")
    w = winding_numbers(p, t.vertices, t.faces)
    np.testing.assert_allclose(w, phi.sum(axis=1), atol=1e-9)
    assert 0 < (w > 0.5).sum() < len(p)


# ----------------------------------------------------------------------------- CLI


@pytest.mark.slow
def test_cli_writes_a_cage_that_check_accepts(tmp_path):
    v, f = cage_shapes.two_components()
    mesh, cage = str(tmp_path / "m.ply"), str(tmp_path / "cage.obj")
    trimesh.Trimesh(v, f, process=False).export(mesh)
    r = CliRunner().invoke(main, ["cage", mesh, "-o", cage, "--faces", "200", "--json"])
    assert r.exit_code == 0, r.output
    import json

    doc = json.loads(r.stdout)
    assert doc["schema"] == "gcdeform.cage/1" and doc["faces"] <= 200 and doc["output"] == cage
    for key in ("vertices", "genus", "min_clearance", "mean_clearance", "fit_p95", "fit_max", "volume_ratio",
                "seconds"):
        assert key in doc
    env = dict(os.environ, PYTHONPATH=os.path.abspath(ROOT))
    p = subprocess.run([sys.executable, "-m", "gcdeform", "check", cage, mesh], capture_output=True, text=True,
                       env=env)
    assert p.returncode == 0, p.stdout + p.stderr
    assert "inside" in p.stdout


@pytest.mark.parametrize("args", [["missing.obj"], ["MESH", "--faces", "10"], ["MESH", "--offset", "0"],
                                  ["MESH", "--offset", "-0.1"]])
def test_cli_bad_input_one_line_no_output(tmp_path, args):
    v, f = cage_shapes.sphere()
    mesh = str(tmp_path / "m.ply")
    trimesh.Trimesh(v, f, process=False).export(mesh)
    out = tmp_path / "cage.obj"
    args = [mesh if a == "MESH" else str(tmp_path / a) if a.endswith(".obj") else a for a in args]
    r = CliRunner().invoke(main, ["cage", *args, "-o", str(out)])
    assert r.exit_code != 0
    lines = [x for x in r.stderr.splitlines() if x.strip()]
    assert len(lines) == 1 and lines[0].startswith("gcdeform: error:") and "Traceback" not in r.output
    assert not out.exists() and not [p for p in os.listdir(tmp_path) if p.startswith(".cage")]


@pytest.mark.slow
def test_no_valid_cage_is_one_clear_error():
    # a torus in 20 faces at a 1% offset: every try folds; one line says so, and what to change
    v, f = cage_shapes.torus()
    with pytest.raises(CageError, match="no valid cage in 2 tries at offsets 0.01") as e:
        cagegen.generate_cage(v, f, max_faces=20, offset=0.01)
    assert "\n" not in str(e.value) and e.value.reason == "no_cage"


def test_cage_file_refuses_before_any_work(tmp_path):
    import gcdeform
    from gcdeform.errors import MeshIOError

    v, f = cage_shapes.two_components()
    mesh, out = str(tmp_path / "m.ply"), tmp_path / "cage.obj"
    trimesh.Trimesh(v, f, process=False).export(mesh)
    out.write_text("keep me")
    with pytest.raises(MeshIOError, match="exists"):
        gcdeform.cage_file(mesh, out, force=False)
    assert out.read_text() == "keep me"
    with pytest.raises(MeshIOError, match="overwrite the input"):
        gcdeform.cage_file(mesh, mesh)
    with pytest.raises(OptionError, match="at least 20"):
        gcdeform.cage_file(mesh, out, faces=10)
    assert out.read_text() == "keep me"


# ----------------------------------------------------------------------------- quad-dominant cages

QUAD_SHAPES = ["arm", "spot", "torus", "two_components"]


@pytest.fixture(scope="module")  # ~20 s: its tests are marked slow
def quad_cages():
    out = {}
    for name in QUAD_SHAPES:
        v, f = _mesh(name)
        out[name] = (v, f, cagegen.generate_cage(v, f, max_faces=N, quad_dominant=True))
    return out


@pytest.mark.slow
@pytest.mark.parametrize("name", QUAD_SHAPES)
def test_quad_cage_is_valid_as_bind_splits_it(quad_cages, name):
    from gcdeform.polygons import split_cage

    v, f, c = quad_cages[name]
    sizes = [len(p) for p in c.polygons]
    assert set(sizes) <= {3, 4} and len(sizes) == c.stats["faces"] <= N
    assert c.stats["quads"] == sizes.count(4) >= 0.6 * len(sizes)  # quad-dominant
    s = split_cage(c.polygons, len(c.vertices))
    sv = s.centres.points(c.vertices)
    assert not [x for x in check_cage(sv, s.faces) if x.level == "error"]
    assert count_self_intersections(sv, s.faces) == 0
    doc, _ = check_enclosure(sv, s.faces, v)
    assert doc["outside"] == 0 and doc["on_surface"] == 0
    assert doc["min_clearance"] >= c.stats["offset"] / 2 * (1 - 1e-9)
    assert cagegen.genus(s.faces) == (1 if name == "torus" else 0)
    # each quad is two of the cage's triangles, folded by at most the largest angle allowed
    tri = {tuple(np.roll(t, -int(np.argmin(t)))) for t in c.faces.tolist()}
    for q in (p for p in c.polygons if len(p) == 4):
        a, b, cc, d = q
        halves = [(a, b, cc), (a, cc, d)] if all(tuple(np.roll(t, -int(np.argmin(t)))) in tri for t in
                                                 [(a, b, cc), (a, cc, d)]) else [(b, cc, d), (b, d, a)]
        assert all(tuple(np.roll(t, -int(np.argmin(t)))) in tri for t in halves)
        n1, n2 = (np.cross(c.vertices[t[1]] - c.vertices[t[0]], c.vertices[t[2]] - c.vertices[t[0]]) for t in halves)
        assert n1 @ n2 >= np.cos(np.radians(cagegen.QUAD_ANGLE)) * np.linalg.norm(n1) * np.linalg.norm(n2) - 1e-12
    # and each quad's bilinear patch is far from folding: bind --quads bilinear takes the cage
    from gcdeform.kernels.bilinear import corner_normals

    quads = np.array([p for p in c.polygons if len(p) == 4])
    n = corner_normals(c.vertices, quads)
    mean = n.mean(axis=1, keepdims=True)
    cos = np.sum(n * mean, axis=2) / (np.linalg.norm(n, axis=2) * np.linalg.norm(mean, axis=2))
    assert cos.min() >= np.cos(np.radians(cagegen.QUAD_CORNER_ANGLE)) - 1e-12


@pytest.mark.slow
@pytest.mark.parametrize("name", ["arm", "spot"])
def test_quad_cage_fit_floor(quad_cages, name):
    c = quad_cages[name][2]
    assert c.stats["fit_p95"] <= 0.035 and c.stats["fit_max"] <= 0.08, c.stats


@pytest.mark.slow
def test_cli_quad_cage_binds_and_deforms(tmp_path):
    import json

    v, f = cage_shapes.sphere()
    mesh, cage = str(tmp_path / "m.ply"), str(tmp_path / "cage.obj")
    trimesh.Trimesh(v, f, process=False).export(mesh)
    r = CliRunner().invoke(main, ["cage", mesh, "-o", cage, "--faces", "120", "--quads", "--json"])
    assert r.exit_code == 0, r.output
    doc = json.loads(r.stdout)
    assert doc["faces"] <= 120 and doc["quads"] >= 0.6 * doc["faces"]
    assert max(len(p) for p in read_mesh(cage).polygons) == 4  # written as quads
    r = CliRunner().invoke(main, ["check", cage, mesh])
    assert r.exit_code == 0, r.output
    b = str(tmp_path / "b.npz")
    assert CliRunner().invoke(main, ["bind", mesh, cage, "-o", b, "-q"]).exit_code == 0
    cv = read_mesh(cage).vertices
    np.save(tmp_path / "pose.npy", 2.0 * cv + 1.0)
    r = CliRunner().invoke(main, ["apply", b, str(tmp_path / "pose.npy"), "-o", str(tmp_path / "o.npy"), "-q"])
    assert r.exit_code == 0, r.output
    x = read_mesh(mesh).vertices  # as the PLY stores them
    np.testing.assert_allclose(np.load(tmp_path / "o.npy"), 2.0 * x + 1.0, rtol=0, atol=1e-12 * 4)
    r = CliRunner().invoke(main, ["cage", mesh, "-o", str(tmp_path / "c.stl"), "--quads"])
    assert r.exit_code != 0 and "triangles only" in r.output and not (tmp_path / "c.stl").exists()


@pytest.mark.slow
def test_a_small_quad_cage_is_written_as_it_was_validated():
    """At few faces the cage may be pushed out to keep its quads: the vertices returned are that cage's."""
    from gcdeform.polygons import split_cage

    v, f = _mesh("spot")
    for n in (60, 100):
        c = cagegen.generate_cage(v, f, max_faces=n, quad_dominant=True)
        s = split_cage(c.polygons, len(c.vertices))
        sv = c.vertices if s.centres is None else s.centres.points(c.vertices)
        doc, _ = check_enclosure(sv, s.faces, v)
        assert doc["outside"] == 0 and doc["min_clearance"] >= c.stats["offset"] / 2 * (1 - 1e-9)
        assert doc["min_clearance"] == pytest.approx(c.stats["min_clearance"], rel=1e-9)
