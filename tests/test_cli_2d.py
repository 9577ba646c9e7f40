"""The command line with 2D cages: polygon files, planar meshes, conformal reports."""

import json

import numpy as np
from click.testing import CliRunner

import gcdeform
from gcdeform import bindfile as schema
from gcdeform.cli import main
from gcdeform.io import read_mesh, write_mesh


def run(*args, ok=True):
    r = CliRunner().invoke(main, [str(a) for a in args], catch_exceptions=False)
    if ok:
        assert r.exit_code == 0, r.output
    return r


def write_polygon(path, loops):
    blocks = ["\n".join(f"{float(x)!r} {float(y)!r}" for x, y in np.asarray(lp, float)) for lp in loops]
    path.write_text("\n\n".join(blocks) + "\n")


def planar_grid(n=12, z=0.25):
    """A triangulated square grid in [-0.5, 0.5]^2 at height z."""
    t = np.linspace(-0.5, 0.5, n)
    x, y = np.meshgrid(t, t, indexing="ij")
    v = np.column_stack([x.ravel(), y.ravel(), np.full(n * n, z)])
    i = np.arange(n * n).reshape(n, n)
    a, b, c, d = i[:-1, :-1].ravel(), i[1:, :-1].ravel(), i[1:, 1:].ravel(), i[:-1, 1:].ravel()
    return v, np.vstack([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])


def test_2d_bind_apply_report(tmp_path):
    rng = np.random.default_rng(0)
    ang = np.linspace(0, 2 * np.pi, 16, endpoint=False)
    loop = np.column_stack([np.cos(ang), np.sin(ang)]) * rng.uniform(0.85, 1.1, (16, 1))
    write_polygon(tmp_path / "cage.txt", [loop])
    pose = loop + 0.08 * rng.normal(size=loop.shape)
    write_polygon(tmp_path / "pose.txt", [pose])
    v, f = planar_grid()
    write_mesh(tmp_path / "sheet.obj", v, f)
    run("bind", tmp_path / "sheet.obj", tmp_path / "cage.txt", "-o", tmp_path / "b.npz", "-q")
    b = schema.load(tmp_path / "b.npz")
    assert b.dim == 2 and b.phi.shape == (144, 16) and b.psi.shape == (144, 16)
    run("apply", tmp_path / "b.npz", tmp_path / "pose.txt", "-o", tmp_path / "out.ply", "-q")
    out = read_mesh(tmp_path / "out.ply")
    cv, ce = gcdeform.polygon_edges(loop)
    phi, psi = gcdeform.green_coordinates(v[:, :2], loop)
    np.testing.assert_allclose(out.vertices[:, :2], gcdeform.deform(phi, psi, cv, ce, pose), rtol=0, atol=1e-13)
    assert np.all(out.vertices[:, 2] == 0.25) and np.array_equal(out.faces, f)
    d = json.loads(run("report", tmp_path / "b.npz", tmp_path / "pose.txt", "--json").stdout)
    k = d["cages"][0]["metrics"]["conformal"]
    assert abs(k["max"] - 1.0) <= 1e-9 and abs(k["min"] - 1.0) <= 1e-9  # 2D Green Coordinates are conformal


def test_2d_polygon_with_hole_and_exit_edges(tmp_path):
    outer = [[-1, -1], [1, -1], [1, 1], [-1, 1]]
    hole = [[-0.2, -0.2], [-0.2, 0.2], [0.2, 0.2], [0.2, -0.2]]  # clockwise
    write_polygon(tmp_path / "cage.txt", [outer, hole])
    pts = np.array([[0.5, 0.5], [-0.6, 0.1], [1.3, 0.2], [0.0, 0.0]])  # the last two outside
    np.save(tmp_path / "p.npy", pts)
    r = run("bind", tmp_path / "p.npy", tmp_path / "cage.txt", "-o", tmp_path / "b.npz", ok=False)
    assert r.exit_code == 1 and "2 point(s) lie outside" in r.output
    run("bind", tmp_path / "p.npy", tmp_path / "cage.txt", "-o", tmp_path / "b.npz", "--exit-edges", "auto", "-q")
    write_polygon(tmp_path / "moved.txt", [np.array(outer) * 2 + 1, np.array(hole) * 2 + 1])
    run("apply", tmp_path / "b.npz", tmp_path / "moved.txt", "-o", tmp_path / "y.npy", "-q")
    np.testing.assert_allclose(np.load(tmp_path / "y.npy"), 2 * pts + 1, rtol=0, atol=1e-12)
    assert json.loads(run("info", tmp_path / "b.npz", "--json").stdout)["exterior"] == 2


def test_2d_check_and_orientation(tmp_path):
    square = [[0, 0], [1, 0], [1, 1], [0, 1]]
    write_polygon(tmp_path / "cw.txt", [square[::-1]])
    r = run("check", tmp_path / "cw.txt", ok=False)
    assert r.exit_code == 1 and "inverted" in r.output
    write_polygon(tmp_path / "bow.txt", [[[0, 0], [1, 1], [1, 0], [0, 1]]])
    assert "self-intersecting" in run("check", tmp_path / "bow.txt", ok=False).output
    np.save(tmp_path / "p.npy", np.array([[0.3, 0.6]]))
    r = run("bind", tmp_path / "p.npy", tmp_path / "cw.txt", "-o", tmp_path / "b.npz", "--fix-orientation")
    assert "flipped" in r.output
    run("apply", tmp_path / "b.npz", tmp_path / "cw.txt", "-o", tmp_path / "y.npy", "-q")
    np.testing.assert_allclose(np.load(tmp_path / "y.npy"), [[0.3, 0.6]], atol=1e-14)
    v3 = np.column_stack([np.array(square, float), [0, 0, 0, 0.5]])  # not planar
    write_mesh(tmp_path / "bent.ply", v3, np.array([[0, 1, 2], [0, 2, 3]]))
    write_polygon(tmp_path / "big.txt", [[[-1, -1], [2, -1], [2, 2], [-1, 2]]])
    r = run("bind", tmp_path / "bent.ply", tmp_path / "big.txt", "-o", tmp_path / "c.npz", ok=False)
    assert r.exit_code == 1 and "planar" in r.output
