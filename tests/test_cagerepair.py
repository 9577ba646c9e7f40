"""gcdeform cage --repair: the faults of public cages fixed, with every change named; the rest refused."""

import json

import numpy as np
import pytest
import trimesh
from click.testing import CliRunner

import gcdeform
from gcdeform.arrays import signed_volume
from gcdeform.cagerepair import repair_cage
from gcdeform.cli import main
from gcdeform.errors import CageError
from gcdeform.io import read_mesh, triangulate


def sphere(radius=1.0):
    m = trimesh.creation.icosphere(2, radius=radius)
    return np.asarray(m.vertices), np.asarray(m.faces)


def key(p):
    p = [int(x) for x in p]
    k = p.index(min(p))
    return tuple(p[k:] + p[:k])


def usable(v, polys):
    from gcdeform.analysis.check import check_cage
    from gcdeform.polygons import split_cage

    s = split_cage(polys, len(v))
    sv = v if s.centres is None else s.centres.points(v)
    return not [x for x in check_cage(sv, s.faces) if x.level == "error"]


def test_a_missing_triangle_and_a_missing_pair_are_closed_with_the_loops_own_vertices():
    v, f = sphere()
    broken = np.delete(f, [3, 50, 51], axis=0)
    assert not usable(v, list(broken))
    r = repair_cage(v, list(broken))
    assert [c.kind for c in r.changes] == ["holes"] and r.changes[0].faces == list(range(len(broken), len(f)))
    assert usable(r.vertices, r.polygons) and np.array_equal(r.vertices, v) and len(r.polygons) == len(f)
    assert [key(p) for p in r.polygons[:len(broken)]] == [key(p) for p in broken]  # the others, in order
    loops = {int(x) for x in f[[3, 50, 51]].ravel()}
    assert {int(x) for p in r.polygons[len(broken):] for x in p} <= loops
    assert signed_volume(v, triangulate(r.polygons)) == pytest.approx(signed_volume(v, f), rel=0.02)
    # a lone missing triangle comes back as itself
    r = repair_cage(v, list(np.delete(f, [3], axis=0)))
    assert key(r.polygons[-1]) == key(f[3])


def test_duplicates_degenerate_faces_and_orientation():
    v, f = sphere()
    faces = list(f) + [f[1], f[7][::-1], np.roll(f[9], 1), np.array([4, 4, 5])]
    flipped = [p[::-1] if j % 4 == 0 else p for j, p in enumerate(faces)]
    r = repair_cage(v, flipped)
    kinds = {c.kind: c for c in r.changes}
    assert kinds["degenerate_faces"].faces == [len(f) + 3]
    assert kinds["duplicate_faces"].faces == [len(f), len(f) + 1, len(f) + 2]
    assert sorted(kinds["orientation"].faces) == list(range(0, len(f), 4))
    assert [key(p) for p in r.polygons] == [key(p) for p in f]  # the original cage, face for face


def test_unreferenced_vertices_go_and_the_others_keep_their_order():
    v, f = sphere()
    extra = np.vstack([v[:5], [[9.0, 9, 9]], v[5:], [[7.0, 7, 7]]])  # new vertices at 5 and at the end
    f2 = np.where(f >= 5, f + 1, f)
    r = repair_cage(extra, list(f2))
    assert r.changes[-1].kind == "unreferenced_vertices" and "5 " in r.changes[-1].message
    assert np.array_equal(r.kept, np.delete(np.arange(len(extra)), [5, len(extra) - 1]))
    assert np.array_equal(r.vertices, v) and [key(p) for p in r.polygons] == [key(p) for p in f]


def test_quads_stay_quads_and_a_void_stays_inward():
    v, quads = gcdeform.unit_cube(quads=True)
    r = repair_cage(v, [quads[0][::-1]] + list(quads[1:]) + [quads[2]])
    assert [len(p) for p in r.polygons] == [4] * 6 and [key(p) for p in r.polygons] == [key(p) for p in quads]
    outer, fo = sphere(2.0)
    inner, fi = sphere(1.0)
    v = np.vstack([outer, inner])
    faces = list(fo) + list(fi + len(outer))  # both outward: the void is oriented like its shell
    r = repair_cage(v, faces)
    tri = triangulate(r.polygons)
    assert signed_volume(v, tri[len(fo):]) < 0 < signed_volume(v, tri[:len(fo)])
    phi, psi = gcdeform.green_coordinates([[1.5, 0, 0]], v, tri)  # in the shell: the winding number is 1
    assert abs(phi.sum() - 1) < 1e-12


@pytest.mark.parametrize("fault, reason", [("hole", "large_hole"), ("edge", "non_manifold")])
def test_what_cannot_be_fixed_is_refused(fault, reason):
    v, f = sphere()
    if fault == "hole":
        faces = list(np.delete(f, np.arange(40), axis=0))
    else:  # a fin: a third face on an edge
        a, b = f[0][:2]
        v = np.vstack([v, [[3.0, 0, 0]]])
        faces = list(f) + [np.array([a, b, len(v) - 1])]
    with pytest.raises(CageError) as e:
        repair_cage(v, faces)
    assert e.value.reason == reason


def run(*args, ok=True):
    r = CliRunner().invoke(main, [str(a) for a in args])
    assert (r.exit_code == 0) == ok, r.output
    return r


def write_obj(path, v, faces, extra=""):
    lines = ["v %r %r %r" % tuple(float(x) for x in p) for p in v]
    lines += ["f " + " ".join(str(int(i) + 1) for i in q) for q in faces]
    path.write_text("\n".join(lines) + "\n" + extra)


def test_cli_repairs_and_reports_each_change(tmp_path):
    v, f = sphere()
    broken = list(np.delete(f, [3], axis=0)) + [f[10], f[11]]
    write_obj(tmp_path / "c.obj", v, broken, "l 1 2\n")
    r = run("check", tmp_path / "c.obj", ok=False)
    r = run("cage", "--repair", tmp_path / "c.obj", "-o", tmp_path / "fixed.obj", "--json")
    doc = json.loads(r.stdout)
    assert doc["schema"] == "gcdeform.repair/1" and doc["faces"] == len(f) and doc["vertices"] == len(v)
    assert [c["kind"] for c in doc["changes"]] == ["lines", "duplicate_faces", "holes"]
    assert doc["changes"][1]["faces"] == [len(f) - 1, len(f)]
    run("check", tmp_path / "fixed.obj")
    assert "l " not in (tmp_path / "fixed.obj").read_text()
    fixed = read_mesh(str(tmp_path / "fixed.obj"))
    assert np.array_equal(fixed.vertices, v) and doc["kept"] == list(range(len(v)))  # poses still fit
    text = run("cage", "--repair", tmp_path / "c.obj", "-o", tmp_path / "f2.obj").stdout
    assert "duplicate_faces" in text and "faces " in text


def test_cli_refuses_with_one_line_and_writes_nothing(tmp_path):
    v, f = sphere()
    write_obj(tmp_path / "c.obj", v, np.delete(f, np.arange(40), axis=0))
    r = run("cage", "--repair", tmp_path / "c.obj", "-o", tmp_path / "fixed.obj", ok=False)
    assert r.exit_code == 1 and "larger than" in r.output and len(r.output.strip().splitlines()) == 1
    assert not (tmp_path / "fixed.obj").exists()
    r = run("cage", "--repair", tmp_path / "c.obj", "-o", tmp_path / "fixed.obj", "--faces", "100", ok=False)
    assert "--faces" in r.output and not (tmp_path / "fixed.obj").exists()


def test_holes_next_to_flipped_faces_and_at_a_pinch_vertex_are_closed():
    v, f = sphere()
    t = 3
    nb = next(j for j in range(len(f)) if j != t and len(set(f[j]) & set(f[t])) == 2)  # shares an edge with t
    faces = [p[::-1] if j == nb else p for j, p in enumerate(f) if j != t]
    r = repair_cage(v, faces)
    assert usable(r.vertices, r.polygons) and {key(p) for p in r.polygons} == {key(p) for p in f}
    a = f[t][0]  # a bow tie: two triangles that share only the vertex a
    other = next(j for j in range(len(f)) if a in f[j] and len(set(f[j]) & set(f[t])) == 1)
    r = repair_cage(v, [p for j, p in enumerate(f) if j not in (t, other)])
    assert usable(r.vertices, r.polygons) and len(r.polygons) == len(f)


def test_an_unwelded_seam_is_refused_not_bridged():
    v, f = sphere()
    v2 = np.vstack([v, v[f[0][0]]])  # the same position twice: the faces on one side use the copy
    g = f.copy()
    side = [j for j in range(len(f)) if f[0][0] in f[j]][:2]
    for j in side:
        g[j][g[j] == f[0][0]] = len(v)
    with pytest.raises(CageError) as e:
        repair_cage(v2, list(g))
    assert e.value.reason == "seam" and "coincide" in str(e.value)


def test_nested_shells_alternate_outward_and_inward():
    shells = [sphere(r) for r in (1.0, 2.0, 3.0)]
    v = np.vstack([s[0] for s in shells])
    faces, off = [], 0
    for sv, sf in shells:
        faces += list(sf + off)  # all outward: wrong for the void (radius 2)
        off += len(sv)
    r = repair_cage(v, faces)
    tri = triangulate(r.polygons)
    n = len(shells[0][1])
    vols = [signed_volume(v, tri[k * n:(k + 1) * n]) for k in range(3)]
    assert vols[0] > 0 > vols[1] and vols[2] > 0  # solid, void around it, solid around that
    phi, _ = gcdeform.green_coordinates([[0.5, 0, 0], [2.5, 0, 0]], v, tri)
    np.testing.assert_allclose(phi.sum(axis=1), 1.0, atol=1e-12)


def test_repair_refuses_outputs_that_would_renumber_or_triangulate(tmp_path):
    v, quads = gcdeform.unit_cube(quads=True)
    write_obj(tmp_path / "c.obj", v, list(quads) + [quads[0]])
    for name, what in (("x.stl", "STL"), ("x.glb", "glTF")):
        r = run("cage", "--repair", tmp_path / "c.obj", "-o", tmp_path / name, ok=False)
        assert what in r.output and not (tmp_path / name).exists()
