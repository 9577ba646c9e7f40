"""The plain-numpy kernels (gcdeform.plain) against the compiled ones, to an error bound, on the shared
random cages: two independent evaluations of the same closed form."""

import numpy as np
import pytest

import gcdeform
from gcdeform.arrays import bounding_diagonal, face_normals
from gcdeform.green3d import green_coordinates_3d

from bounds import unit_roundoff
from cages import inside_ball_points, star_cage, torus_cage, two_boxes

U = unit_roundoff(np.float64)


def cage(name):
    if name == "torus":
        return torus_cage()
    if name == "two boxes":
        return two_boxes()
    return star_cage(int(name.split()[-1]), subdivisions=2)


def points(rng, v, f):
    """Inside and outside, some 1e-6 of the diagonal from a face on either side, and on the cage: its
    vertices, edge midpoints and face centres."""
    diag, n = bounding_diagonal(v), face_normals(v, f)
    c = v[f].mean(axis=1)
    j = rng.choice(len(f), 20, replace=False)
    near = np.vstack([c[j] - 1e-6 * diag * n[j], c[j] + 1e-6 * diag * n[j]])
    lo, hi = v.min(axis=0), v.max(axis=0)
    box = rng.uniform(lo - 0.2 * (hi - lo), hi + 0.2 * (hi - lo), (400, 3))
    mid = (v[f[j, 0]] + v[f[j, 1]]) / 2
    return np.vstack([box, near, v, mid, c[j], inside_ball_points(rng, 50, 0.3)])


@pytest.mark.parametrize("name", ["star 3", "star 8", "torus", "two boxes"])
def test_plain_green_coordinates_equal_the_kernels(name):
    """phi and psi within 256 u of the size of the terms summed into them (S below), and the same points
    on the cage. Both evaluations are free of cancellation (the stable log and atan2 forms), so each term
    of a coordinate carries a relative error of a few dozen roundings (<= 2 ulp per atan2 or log, ~30
    products and sums), and a coordinate, a sum over its faces, is off by at most that times the sum of
    its terms' sizes; two such results differ by at most twice that (256 u S leaves a factor 2)."""
    v, f = cage(name)
    x = points(np.random.default_rng(len(f)), v, f)
    ref = green_coordinates_3d(x, v, f, on_cage="mask", outside="allow")
    got = green_coordinates_3d(x, v, f, on_cage="mask", outside="allow", plain=True, chunk_size=97)
    assert np.array_equal(got[2], ref[2]) and ref[2].sum() == len(v) + 40  # vertices, midpoints, centres
    # S: the terms' sizes, from the coordinates of the same points with every face's terms taken absolutely
    # (bounded by |phi| + |psi| + their largest face term, which the reproduction sums scale with: 1 + |x|)
    size_phi = np.abs(ref[0]).sum(axis=1, keepdims=True) + 1.0
    size_psi = np.abs(ref[1]).sum(axis=1, keepdims=True) + bounding_diagonal(v)
    assert np.all(np.abs(got[0] - ref[0]) <= 256 * U * size_phi)
    assert np.all(np.abs(got[1] - ref[1]) <= 256 * U * size_psi)
    # and the plain path's own properties: partition of unity inside, nothing outside, reproduction
    phi, psi, on = got
    inside = ~on & (np.rint(phi.sum(axis=1)) == 1)
    assert inside.sum() > 50
    assert np.abs(phi[inside].sum(axis=1) - 1).max() <= 64 * U * size_phi[inside].max()
    rep = phi[inside] @ v + psi[inside] @ face_normals(v, f)
    assert np.abs(rep - x[inside]).max() <= 256 * U * size_psi[inside].max()


def test_plain_green_coordinates_in_float32_and_at_any_scale():
    v, f = star_cage(5, subdivisions=1)
    x = inside_ball_points(np.random.default_rng(5), 200, 0.4)
    phi, psi = green_coordinates_3d(x, v, f, plain=True)
    for scale in (1e-120, 1e120):
        p2, s2 = green_coordinates_3d(x * scale, v * scale, f, plain=True)
        assert np.abs(p2 - phi).max() <= 1e-13 and np.abs(s2 / scale - psi).max() <= 1e-13
    p32, s32 = green_coordinates_3d(x, v, f, plain=True, dtype=np.float32)
    assert p32.dtype == np.float32 and np.array_equal(p32, phi.astype(np.float32))
    assert np.array_equal(s32, psi.astype(np.float32))


def test_plain_points_on_and_outside_the_cage_are_refused_as_by_the_kernel():
    v, f = gcdeform.unit_cube()
    with pytest.raises(gcdeform.errors.PointsOnCageError):
        green_coordinates_3d([[0.5, 0.5, 0.5], [1.0, 0.5, 0.5]], v, f, plain=True)
    with pytest.raises(gcdeform.errors.PointsOutsideCageError):
        green_coordinates_3d([[0.5, 0.5, 0.5], [2.0, 0.5, 0.5]], v, f, plain=True)


@pytest.mark.parametrize("name", ["star 3", "star 8", "torus", "two boxes"])
def test_plain_gradients_equal_the_kernels(name):
    """The gradient rows (V+T, 3, n) of gcdeform.plain.gradients3d against the kernel's, off the cage: within
    256 u of the size of the terms (S, each point's sum of |gradient| over every row, plus the unit frame's
    1), by the reasoning of the coordinates' test above (each term a few dozen roundings, free of
    cancellation, a gradient a sum over faces), for the other algebraic form of the same derivatives."""
    from gcdeform.green3d import CageGeometry
    from gcdeform.kernels.gradients3d import gradient_rows_3d
    from gcdeform.plain.gradients3d import gradient_rows

    v, f = cage(name)
    x = points(np.random.default_rng(len(f)), v, f)
    on = green_coordinates_3d(x, v, f, on_cage="mask", outside="allow")[2]
    g = CageGeometry(v, f)
    pts = g.to_unit(x[~on])
    got, ref = gradient_rows(pts, g), gradient_rows_3d(pts, g)
    size = np.abs(ref).sum(axis=(0, 1)) + 1.0
    assert np.all(np.abs(got - ref) <= 256 * U * size)


def test_plain_gradients_match_finite_differences_of_the_plain_coordinates():
    """Central differences of gcdeform.plain's coordinates with step h (unit frame): the error is at most
    h^2/6 |f'''| + u |f| / h. At 0.05 of the diagonal or more from the cage |f'''| <= ~10^3 here (third
    derivatives of 1/r-type integrals over faces, at distance 0.05), |f| <= 1 + |psi| < 2: with h = 1e-4,
    2e-6 + 4e-12; 1e-5 of the gradients' size bounds it with room."""
    from gcdeform.plain.gradients3d import gradient_rows
    from gcdeform.plain.green3d import green_rows

    from cages import central_difference

    v, f = star_cage(4, subdivisions=1)
    rng = np.random.default_rng(4)
    x = inside_ball_points(rng, 40, 0.4)
    g = gcdeform.green3d.CageGeometry(v, f)
    pts = g.to_unit(x)
    rows = gradient_rows(pts, g)  # (V+T, 3, n)

    def coords(y):  # phi and psi in the unit frame (psi_scale 1), as the rows
        n = len(y)
        phi, psi, on, w = np.empty((n, len(v))), np.empty((n, len(f))), np.zeros(n, bool), np.empty(n)
        green_rows(y, g, 0.0, 1.0, phi, psi, on, w)
        return np.hstack([phi, psi])

    fd = central_difference(coords, pts, 1e-4)  # (n, V+T, 3)
    assert np.abs(fd - rows.transpose(2, 0, 1)).max() <= 1e-5 * np.abs(rows).max()
    # grad of sum phi = 0 and grad of the reproduction = identity (unit frame: the rows' own units)
    size = np.abs(rows).sum(axis=0).max()
    assert np.abs(rows[:len(v)].sum(axis=0)).max() <= 64 * U * size
    rep = np.einsum("vcp,vr->prc", rows[:len(v)], g.unit_vertices) + np.einsum("tcp,tr->prc", rows[len(v):],
                                                                              g.normals)
    assert np.abs(rep - np.eye(3)).max() <= 256 * U * size


def _mvc_term_sizes(pts, g):
    """Per point and vertex (n,V): the sizes of the terms summed into its weight w_i, from the same formula
    with every sum taken absolutely (sigma = sum_j kappa_j s_j / h is a sum of terms of size
    |kappa_j s_j| / |h|, which cancel near a face's plane; the in-plane form's S is free of that)."""
    from gcdeform.plain.green3d import vertex_sums
    from gcdeform.plain.mvc import PLANE_TOL, edge_stage, plane_sum

    cv, f = g.unit_vertices, g.faces
    e = cv[None] - pts[:, None]  # (n,V,3)
    dist = np.linalg.norm(e, axis=2)
    kap = edge_stage(tuple(e[..., i] for i in range(3)), dist, g.edges, g.edge_vec)[:, g.face_edges]  # (n,T,3)
    ek = e[:, f]  # (n,T,k,3)
    h = np.einsum("ntc,tc->nt", ek[:, :, 0], g.normals)
    s = np.stack([np.einsum("ntc,tc->nt", ek[:, :, (k + 2) % 3], g.face_m[:, k]) for k in range(3)], axis=2)
    near = (np.abs(h) < PLANE_TOL * dist[:, f].min(axis=2)) & ~np.all(s > 0, axis=2)
    with np.errstate(divide="ignore", invalid="ignore"):
        sig = np.abs(kap * s).sum(axis=2) / np.abs(h)
    p, t = np.nonzero(near)
    sub = [tuple(ek[p, t, k, i] for i in range(3)) for k in range(3)]
    sig[p, t] = np.abs(h[p, t] * plane_sum(*sub, g.normals[t], g.face_d[t], g.face_m[t], g.face_len[t]))
    gk = np.abs(np.einsum("ntj,tjk->ntk", kap, g.face_g))
    with np.errstate(invalid="ignore"):
        size = (np.abs(s) * sig[..., None] + np.abs(h)[..., None] * gk) * (0.5 / g.area2)[None, :, None]
    return vertex_sums([size[..., k] for k in range(3)], f, len(cv))


@pytest.mark.parametrize("name", ["star 3", "star 8", "torus", "two boxes"])
def test_plain_mean_value_coordinates_equal_the_kernels(name):
    """phi = w / W: each term of w_i carries a relative error of a few dozen roundings in either path, so
    |dw_i| <= c u A_i (A_i the sum of its terms' sizes) and |dphi_i| <= c u (A_i + |phi_i| sum_j A_j) / |W|;
    two such results differ by at most twice that (256 u leaves room). Points at a vertex or on a face
    (NaN sizes: there the kernel's rules apply) get the same rows exactly."""
    from gcdeform.mvc import MVCGeometry, mean_value_coordinates
    from gcdeform.plain.green3d import vertex_sums
    from gcdeform.plain.mvc import corner_terms

    v, f = cage(name)
    x = points(np.random.default_rng(len(f)), v, f)
    g = MVCGeometry(v, f)
    ref = mean_value_coordinates(x, v, f, cage=g, plain=False)
    got = mean_value_coordinates(x, v, f, cage=g, plain=True, chunk_size=97)
    pts = g.to_unit(x)
    size = _mvc_term_sizes(pts, g)
    w = np.abs(vertex_sums(corner_terms(pts, g)[0], f, len(v)).sum(axis=1, keepdims=True))
    with np.errstate(invalid="ignore"):
        bound = 256 * U * (size + np.abs(ref) * size.sum(axis=1, keepdims=True)) / w
    rule = ~np.isfinite(bound).all(axis=1)  # at a vertex (l = 0) or on a face
    assert rule.sum() >= len(v) and np.array_equal(got[rule], ref[rule])
    assert np.all(np.abs(got - ref)[~rule] <= bound[~rule])
    # and its own property off the cage, inside and outside: partition of unity
    assert np.abs(got[~rule].sum(axis=1) - 1).max() <= 256 * U * (size[~rule].sum(axis=1) / w[~rule, 0]).max()


@pytest.mark.parametrize("name", ["star 3", "two boxes"])
def test_plain_mean_value_gradients_equal_the_kernels_to_the_differences_error(name):
    """gcdeform.plain.mvc's gradients are central differences with step r d (r = FD_RATIO, d the distance
    to the cage): truncation (r d)^2 / 6 |phi'''| and rounding u |phi| / (r d), where phi's derivatives near
    a point scale as its values over d, so the error is at most ~(r^2 + u / r) M with M = max(sum|grad phi|,
    sum|phi| / d). The kernel's are analytic (rounding level, u M). 256 (r^2 + u / r) M bounds the
    difference (measured: 18 at most); points on the cage are NaN on both."""
    from gcdeform.kernels.mvc import gradient_rows as kernel_rows
    from gcdeform.mvc import MVCGeometry, mean_value_coordinates
    from gcdeform.plain.distance import nearest_faces
    from gcdeform.plain.mvc import FD_RATIO
    from gcdeform.plain.mvc import gradient_rows as plain_rows

    v, f = cage(name)
    x = points(np.random.default_rng(len(f)), v, f)
    g = MVCGeometry(v, f)
    pts, tol = g.to_unit(x), 1e-12 * g.unit_diagonal
    got = plain_rows(pts, g, tol)
    ref = kernel_rows(pts, g, tol)
    assert np.array_equal(np.isnan(got), np.isnan(ref))
    ok = np.isfinite(ref).all(axis=(0, 1))
    d, _ = nearest_faces(pts, np.ascontiguousarray(g.unit_vertices[g.faces]))
    phi = np.abs(mean_value_coordinates(x, v, f, cage=g)).sum(axis=1)
    m = np.maximum(np.abs(ref).sum(axis=(0, 1)), phi / np.minimum(d, g.unit_diagonal))[ok]
    assert np.all(np.abs(got - ref)[:, :, ok].max(axis=(0, 1)) <= 256 * (FD_RATIO**2 + U / FD_RATIO) * m)


@pytest.mark.slow
def test_the_arms_jobs_import_no_numba(tmp_path):
    """bind, apply (to PLY and glTF), deform, report, check and compare of the arm (2,089 points, 112 faces),
    and a 2D bind and report, run in plain numpy: numba (0.24 s to import) is never loaded, so nothing can
    compile either."""
    import pathlib
    import subprocess
    import sys

    arm = pathlib.Path(__file__).resolve().parent.parent / "fixtures" / "arm"
    mesh, cage, pose = (str(arm / n) for n in ("arm.obj", "arm_cage.obj", "arm_cage_pose1.obj"))
    out = str(tmp_path)
    code = f"""
import sys
from gcdeform import pipeline as p
p.bind_file({mesh!r}, {cage!r}, {out!r} + "/a.npz")
p.apply_files({out!r} + "/a.npz", [{pose!r}], {out!r} + "/p.ply")
p.apply_files({out!r} + "/a.npz", [{cage!r}, {pose!r}], {out!r} + "/p.glb", frames=3)
p.deform_files({mesh!r}, {cage!r}, [{pose!r}], {out!r} + "/d.ply")
p.report_files({out!r} + "/a.npz", [{pose!r}])
p.check_files({cage!r}, mesh={mesh!r})
p.compare_files({mesh!r}, {cage!r}, [{pose!r}])
import numpy as np
open({out!r} + "/sq.txt", "w").write("0 0\\n1 0\\n1 1\\n0 1\\n")  # a 2D cage: bind and report
open({out!r} + "/sq2.txt", "w").write("0 0\\n1.2 0\\n1.2 1\\n0 1\\n")
np.save({out!r} + "/p2.npy", np.random.default_rng(0).uniform(0.1, 0.9, (500, 2)))
p.bind_file({out!r} + "/p2.npy", {out!r} + "/sq.txt", {out!r} + "/b2.npz")
p.report_files({out!r} + "/b2.npz", [{out!r} + "/sq2.txt"])
print(sorted(m for m in sys.modules if m.split(".")[0] in ("numba", "llvmlite")))
"""
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "[]", r.stdout


@pytest.mark.parametrize("seed", [0, 3])
def test_plain_2d_green_coordinates_and_gradients_equal_the_kernels(seed):
    """gcdeform.plain.green2d against the 2D kernel on a star polygon, inside, outside, near and on it: the
    same flags, and phi, psi and the gradients within 256 u of the sizes of their terms. Each term is a
    few roundings of cancellation-free factors (the atan2, the log1p form of Lambda), summed over two
    edges (phi) or one (psi); S below, the row's sum of |values| plus the unit frame's 1 (psi: plus the
    diagonal, which its log term scales with), bounds those sizes as in the 3D test."""
    from gcdeform.green2d import green_coordinates_2d

    from cages import star_polygon

    v = star_polygon(seed)
    rng = np.random.default_rng(seed)
    mid = (v + np.roll(v, -1, axis=0)) / 2
    x = np.vstack([rng.uniform(-1.5, 1.5, (400, 2)), v[:6], mid[:6], mid[:6] * (1 - 1e-7)])
    ref = green_coordinates_2d(x, v, on_cage="mask", outside="allow", gradients=True, plain=False)
    got = green_coordinates_2d(x, v, on_cage="mask", outside="allow", gradients=True, plain=True, chunk_size=97)
    assert np.array_equal(got[4], ref[4]) and ref[4].sum() == 12  # the vertices and edge midpoints
    diag = np.linalg.norm(v.max(axis=0) - v.min(axis=0))
    for k, extra in ((0, 1.0), (1, diag), (2, 1.0), (3, 1.0)):
        size = np.abs(ref[k]).reshape(len(x), -1).sum(axis=1) + extra
        diff = np.abs(got[k] - ref[k]).reshape(len(x), -1).max(axis=1)
        assert np.all(diff <= 256 * U * size), k
