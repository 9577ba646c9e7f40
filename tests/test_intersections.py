"""The self-intersection test of a triangle cage (gcdeform.kernels.intersect).

Its answers are compared with an independent exact reference (the intersection
of two triangles clipped in rational arithmetic), with pymeshlab's per-face
selection on generic cages, and checked on the cases its meaning names.
"""

import subprocess
import sys
from fractions import Fraction

import numpy as np
import pytest

import gcdeform
from gcdeform.analysis.check import check_cage, count_self_intersections
from gcdeform.intersect import self_intersecting_faces
from gcdeform.kernels.intersect import orient2d, orient3d

from cages import star_cage
from facilities import require_module


@pytest.fixture(autouse=True, params=["kernel", "plain"])
def path(request, monkeypatch):
    """Every test on both paths: the compiled BVH kernel, and gcdeform.plain.intersect (the same exact
    tests in Python, which a cage of up to PLAIN_MAX_BOX_PAIRS pairs of meeting boxes takes), by moving
    the threshold (the 40,000-face fanned cylinder, whose sweep exceeds PLAIN_MAX_SWEEP, stays the kernel's)."""
    from gcdeform import intersect

    monkeypatch.setattr(intersect, "PLAIN_MAX_BOX_PAIRS", 10**7 if request.param == "plain" else -1)
    return request.param

# --------------------------------------------------------------------------- an exact reference


def _sub(a, b):
    return (a[0] - b[0], a[1] - b[1], a[2] - b[2])


def _dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _cross(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _clip(poly, h):
    """The convex polygon (points, possibly a segment or a point) where h >= 0 (Sutherland-Hodgman)."""
    out = []
    for i, p in enumerate(poly):
        q = poly[(i + 1) % len(poly)]
        hp, hq = h(p), h(q)
        if hp >= 0:
            out.append(p)
        if hp * hq < 0:
            t = Fraction(hp) / (hp - hq)
            out.append(tuple(p[k] + t * (q[k] - p[k]) for k in range(3)))
    return out


def _intersection(f, g):
    """The points spanning the intersection of the closed triangles f and g, exactly."""
    n = _cross(_sub(g[1], g[0]), _sub(g[2], g[0]))
    poly = _clip(list(f), lambda x: _dot(n, _sub(x, g[0])))
    poly = _clip(poly, lambda x: -_dot(n, _sub(x, g[0])))
    for i in range(3):
        a, m = g[i], _cross(n, _sub(g[(i + 1) % 3], g[i]))
        poly = _clip(poly, lambda x, a=a, m=m: _dot(m, _sub(x, a)))
    return poly


def _on_segment(x, p, q):
    d, e = _sub(q, p), _sub(x, p)
    return _cross(d, e) == (0, 0, 0) and 0 <= _dot(e, d) <= _dot(d, d)


def reference_mask(vertices, faces):
    """Faces that meet another face in more than their shared vertices/edge, by brute force."""
    v = [tuple(int(c) if float(c).is_integer() else Fraction(c) for c in row)
         for row in np.asarray(vertices).tolist()]  # ints where possible: much faster
    fs = [tuple(r) for r in np.asarray(faces).tolist()]
    mask = np.zeros(len(fs), bool)
    for i, f in enumerate(fs):
        for j in range(i + 1, len(fs)):
            g = fs[j]
            shared = set(f) & set(g)
            if len(shared) == 3:
                clash = True
            else:
                pts = _intersection([v[k] for k in f], [v[k] for k in g])
                if not shared:
                    clash = bool(pts)
                elif len(shared) == 1:
                    clash = any(x != v[next(iter(shared))] for x in pts)
                else:
                    a, b = (v[k] for k in shared)
                    clash = any(not _on_segment(x, a, b) for x in pts)
            if clash:
                mask[i] = mask[j] = True
    return mask


def integer_soup(seed, lattice):
    """Triangles on a small integer lattice, each of a vertex and two of its near neighbours:
    shared vertices and edges, and coplanar, collinear and touching configurations galore."""
    rng = np.random.default_rng(seed)
    v = rng.integers(0, lattice, (int(rng.integers(8, 40)), 3)).astype(np.float64)
    near = np.argsort(np.linalg.norm(v[:, None] - v[None], axis=2), axis=1)[:, 1:6]
    faces = []
    for _ in range(500):
        i = int(rng.integers(len(v)))
        j, k = rng.choice(near[i], 2, replace=False)
        if np.any(np.cross(v[j] - v[i], v[k] - v[i])) and len(faces) < int(rng.integers(6, 40)):
            faces.append((i, j, k))
    return v, np.array(faces, dtype=np.int64).reshape(-1, 3)


def cube(offset=(0.0, 0.0, 0.0), size=1.0):
    v, f = gcdeform.unit_cube()
    return v * size + offset, f


def union(*cages):
    vs, fs, n = [], [], 0
    for v, f in cages:
        vs.append(v)
        fs.append(f + n)
        n += len(v)
    return np.vstack(vs), np.vstack(fs)


def noisy_sphere(seed, subdivisions=2):
    """An icosphere with random radii and jitter: generic, and self-intersecting or not by seed."""
    rng = np.random.default_rng(seed)
    v, f = star_cage(seed, subdivisions, spread=float(rng.uniform(0.0, 0.9)))
    return v + rng.normal(size=v.shape) * rng.uniform(0.0, 0.08), f


def fanned_cylinder(n):
    """Two rings of n vertices at z=0 and z=1, side quads split in two, each cap a fan
    from its first vertex (slivers across the whole cap), outward oriented."""
    t = 2 * np.pi * np.arange(n) / n
    ring = np.column_stack([np.cos(t), np.sin(t)])
    v = np.vstack([np.column_stack([ring, np.zeros(n)]), np.column_stack([ring, np.ones(n)])])
    i = np.arange(n)
    j = (i + 1) % n
    k = np.arange(1, n - 1)
    faces = np.vstack([np.column_stack([i, j, n + j]), np.column_stack([i, n + j, n + i]),
                       np.column_stack([np.zeros(n - 2, np.int64), k + 1, k]),
                       np.column_stack([np.full(n - 2, n), n + k, n + k + 1])])
    return v, faces.astype(np.int64)


def meshlab_mask(v, f):
    pymeshlab = require_module("pymeshlab")
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(np.asarray(v, np.float64), np.asarray(f, np.int32)))
    ms.compute_selection_by_self_intersections_per_face()
    return ms.current_mesh().face_selection_array()


# --------------------------------------------------------------------------- agreement


@pytest.mark.parametrize("lattice", [3] + [pytest.param(n, marks=pytest.mark.slow) for n in (6, 1000)])
def test_agrees_with_exact_brute_force_on_random_soups(lattice):
    clashing = total = 0
    for seed in range(25):
        v, f = integer_soup(seed, lattice)
        ref = reference_mask(v, f)
        np.testing.assert_array_equal(self_intersecting_faces(v, f), ref, err_msg=f"seed {seed}")
        clashing += ref.sum()
        total += len(ref)
    assert 0.3 < clashing / total < 0.99  # both answers were tested plenty


def test_agrees_with_meshlab_on_generic_cages():
    counts = []
    for seed in range(30):
        v, f = noisy_sphere(seed)
        np.testing.assert_array_equal(self_intersecting_faces(v, f), meshlab_mask(v, f), err_msg=f"seed {seed}")
        counts.append(count_self_intersections(v, f))
    assert min(counts) == 0 and max(counts) > 20


def test_agrees_with_meshlab_on_a_perturbed_fanned_cylinder():
    rng = np.random.default_rng(3)
    v, f = fanned_cylinder(200)
    v = v + rng.normal(size=v.shape) * 0.02
    got = self_intersecting_faces(v, f)
    np.testing.assert_array_equal(got, meshlab_mask(v, f))
    assert got.sum() > 0


# --------------------------------------------------------------------------- the cases of the meaning

TRI = [[0, 0, 0], [2, 0, 0], [0, 2, 0]]
CASES = {
    # name: (extra vertices after TRI (indices 3, ...), second face, expected clash)
    "apart": ([[0, 0, 1], [2, 0, 1], [0, 2, 1]], [3, 4, 5], False),
    "crossing": ([[0.5, 0.5, -1], [0.5, 0.5, 1], [1.5, 0.5, 1]], [3, 4, 5], True),
    "vertex on the face": ([[0.5, 0.5, 0], [0.5, 0.5, 1], [1.5, 0.5, 1]], [3, 4, 5], True),
    "vertex on an edge": ([[1, 0, 0], [1, -1, 1], [1, -1, -1]], [3, 4, 5], True),
    "coplanar overlap": ([[0.5, 0.5, 0], [2.5, 0.5, 0], [0.5, 2.5, 0]], [3, 4, 5], True),
    "coplanar apart": ([[1.5, 1.5, 0], [3, 1.5, 0], [1.5, 3, 0]], [3, 4, 5], False),
    "coplanar, touching at a vertex": ([[1, 1, 0], [3, 1, 0], [1, 3, 0]], [3, 4, 5], True),
    "coincident vertex, not shared": ([[0, 0, 0], [-1, 0, 1], [0, -1, 1]], [3, 4, 5], True),
    "shared vertex only": ([[-1, 0, 1], [0, -1, 1]], [0, 3, 4], False),
    "shared vertex, coplanar, apart": ([[-1, 0, 0], [0, -1, 0]], [0, 3, 4], False),
    "shared vertex, crossing": ([[1, 1, 1], [1, 1.2, -1]], [0, 3, 4], True),
    "shared vertex, coplanar overlap": ([[2, 1, 0], [1, 2, 0]], [0, 3, 4], True),
    "shared vertex, along an edge": ([[1, 0, 0.0], [1, 0, 1]], [0, 3, 4], True),
    "shared vertex, wedges back to back": ([[-1, 0, 0], [0, 0, 1]], [0, 3, 4], False),
    "shared edge, hinge": ([[1, 0, 1]], [1, 0, 3], False),
    "shared edge, coplanar, other side": ([[1, -1.5, 0]], [1, 0, 3], False),
    "shared edge, folded flat": ([[1, 1.5, 0]], [0, 1, 3], True),
    "duplicate face": ([], [0, 2, 1], True),
}


@pytest.mark.parametrize("name", list(CASES))
def test_cases(name):
    extra, face, expected = CASES[name]
    v = np.array(TRI + extra, dtype=np.float64).reshape(-1, 3)
    f = np.array([[0, 1, 2], face])
    assert list(self_intersecting_faces(v, f)) == [expected, expected]
    assert list(self_intersecting_faces(v, f[::-1])) == [expected, expected]  # the other way round
    assert list(reference_mask(v, f)) == [expected, expected]  # the meaning, independently


def test_interpenetrating_cubes_counted():
    v, f = union(cube(), cube((0.31, 0.42, 0.53)))
    got = self_intersecting_faces(v, f)
    np.testing.assert_array_equal(got, reference_mask(v, f))
    np.testing.assert_array_equal(got, meshlab_mask(v, f))
    assert 0 < got.sum() < len(f)
    findings = {x.code: x for x in check_cage(v, f)}
    assert findings["self-intersecting"].count == got.sum()


def test_separate_and_nested_cubes_not_counted():
    v, f = union(cube(), cube((2.0, 0.0, 0.0)), cube((0.25, 0.25, 0.25), 0.5))
    assert count_self_intersections(v, f) == 0
    assert "self-intersecting" not in {x.code for x in check_cage(v, f)}


def test_coplanar_overlap_of_cubes_counted():
    """Cubes shifted in x and y only: their top and bottom faces overlap in one plane,
    which a transversal test (and MeshLab) does not see."""
    v, f = union(cube(), cube((0.5, 0.25, 0.0)))
    got = self_intersecting_faces(v, f)
    np.testing.assert_array_equal(got, reference_mask(v, f))
    flat = np.abs(np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])[:, 2]) > 0  # top and bottom
    assert got[flat].sum() > 0
    assert (got & ~meshlab_mask(v, f)).sum() > 0


# --------------------------------------------------------------------------- units and position


@pytest.mark.parametrize("exponent", [-332, -100, 0, 100, 332])  # 2^332 ~ 1e100
@pytest.mark.parametrize("seed", range(4))
def test_exact_scaling_and_translation_change_nothing(seed, exponent):
    """Powers of two and integer shifts keep the coordinates exact, and so the answer,
    degenerate contacts included."""
    v, f = integer_soup(seed, 4)
    want = self_intersecting_faces(v, f)
    assert want.any() and not want.all()
    scaled = np.ldexp(v + [1e6, -3e5, 7.0], exponent)
    np.testing.assert_array_equal(self_intersecting_faces(scaled, f), want)


@pytest.mark.parametrize("scale", [1e-100, 1e-30, 1e-3, 1e30, 1e100])
def test_generic_cage_any_units_and_place(scale):
    v, f = union(noisy_sphere(5), cube((0.2, 0.1, -0.3)))
    want = self_intersecting_faces(v, f)
    assert 0 < want.sum() < len(f)
    np.testing.assert_array_equal(self_intersecting_faces(v * scale, f), want)
    np.testing.assert_array_equal(self_intersecting_faces((v + [1e3, -2e3, 5e2]) * scale, f), want)


def test_predicates_exact_where_floating_point_is_not():
    """Points nearly on a plane (a line): the filtered predicates must give the exact sign."""
    rng = np.random.default_rng(0)
    checked = 0
    for _ in range(300):
        p = rng.uniform(-1, 1, (4, 3))
        p[3] = p[0] + rng.uniform(-3, 3) * (p[1] - p[0]) + rng.uniform(-3, 3) * (p[2] - p[0])  # ~coplanar
        p[3] += rng.choice([0.0, 1e-17, 1e-15]) * rng.normal(size=3)
        q = [[Fraction(c) for c in row] for row in p.tolist()]
        d = [[q[i][k] - q[0][k] for k in range(3)] for i in (1, 2, 3)]
        exact = _dot(d[0], _cross(d[1], d[2]))
        assert orient3d(p, 0, 1, 2, 3) == (exact > 0) - (exact < 0)
        e2 = d[0][1] * d[1][2] - d[0][2] * d[1][1]  # orient2d in (y, z): axis 0
        assert orient2d(p, 0, 1, 2, 0) == (e2 > 0) - (e2 < 0)
        r = p.copy()
        r[2] = r[0] + rng.uniform(-3, 3) * (r[1] - r[0])  # ~collinear
        s = [[Fraction(c) for c in row] for row in r.tolist()]
        e2 = (s[1][1] - s[0][1]) * (s[2][2] - s[0][2]) - (s[1][2] - s[0][2]) * (s[2][1] - s[0][1])
        assert orient2d(r, 0, 1, 2, 0) == (e2 > 0) - (e2 < 0)
        checked += exact != 0
    assert checked > 100


# --------------------------------------------------------------------------- the cage, progress, import


def test_fanned_cylinder_is_clean_and_a_dent_is_found():
    v, f = fanned_cylinder(10_000)
    assert len(f) == 39_996
    assert count_self_intersections(v, f) == 0
    v = v.copy()
    v[15_000, 2] = -0.5  # a vertex of the top ring pushed through the bottom cap
    assert 0 < count_self_intersections(v, f) < 50


def test_progress_is_reported_in_chunks(path):
    v, f = noisy_sphere(1, subdivisions=3)
    calls = []
    self_intersecting_faces(v, f, progress=lambda done, total: calls.append((done, total)), chunk_size=100)
    done = [d for d, _ in calls]
    assert len(calls) == (-(-len(v) // 100) + -(-len(f) // 100) if path == "kernel" else 1)
    assert done == sorted(done) and calls[-1] == (len(v) + len(f), len(v) + len(f))
    calls.clear()
    check_cage(*star_cage(0), progress=lambda done, total: calls.append((done, total)))
    assert calls and calls[-1][0] == calls[-1][1]


def test_check_no_longer_imports_pymeshlab():
    code = ("import sys, gcdeform; from gcdeform.analysis.check import check_cage; "
            "v, f = gcdeform.unit_cube(); check_cage(v, f); print('pymeshlab' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"
