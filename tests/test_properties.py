"""Properties of the coordinates on random cages at any scale (Hypothesis; issue 15, item 11).

Random star-shaped and convex cages (3D triangles and bilinear quads, 2D
polygons), moved to a random place and scaled by 1e-150 to 1e150, with random
points inside (or outside, through exit faces). The properties are those of the
spec (../shared/spec/green-coordinates.md): reproduction and the partition of
unity; identity, translation, rotation, uniform scale and similarity poses
exact; 2D conformality; and the same results whatever the units, the chunking
and the path (npz, Zarr, fused). Tolerances are relative to the cage's size.

The profiles are in conftest.py: "ci" (fixed seed) by default, "long" with
HYPOTHESIS_PROFILE=long. Counts below are per 100 examples of the profile.
"""

import os
import tempfile

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

import gcdeform
from gcdeform.binders import Binder
from gcdeform.coordinates import bind_points
from gcdeform.deformation import deform
from gcdeform.green2d import green_coordinates_2d, jacobian_2d, polygon_edges
from gcdeform.green3d import green_coordinates_3d
from gcdeform.io import read_mesh, write_mesh
from gcdeform.kernels.bilinear import folded_quads
from gcdeform.mvc import mean_value_coordinates
from gcdeform.polygons import split_cage

from cages import inside_ball_points, random_rotation, random_rotation_2d, star_cage, star_polygon, star_quad_cage
from facilities import require_module

EPS = np.finfo(np.float64).eps


def examples(n):
    """``n`` examples per 100 of the loaded profile (ci: n; long: 20 n)."""
    return max(2, round(n * settings().max_examples / 100))


# ---------------------------------------------------------------- strategies


@st.composite
def frames(draw):
    """(scale, offset): a cage of size ~1 goes to ``offset + scale * x``, scale in [1e-150, 1e151],
    the offset up to 3 cage sizes from the origin in each axis (in units of ``scale``)."""
    k = draw(st.integers(-150, 150))
    scale = float(10.0**k * draw(st.floats(1.0, 10.0)))
    offset = np.array(draw(st.lists(st.floats(-3.0, 3.0), min_size=3, max_size=3)))
    return scale, offset


@st.composite
def cages3d(draw):
    """(V, F, inner radius, seed): a star-shaped icosphere of random radii, or a convex one
    (an icosphere stretched along random axes); points within the inner radius of the origin are inside."""
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    if draw(st.booleans()):
        spread = draw(st.floats(0.0, 0.45))
        v, f = star_cage(seed, 1, spread)
        return v, f, 0.6 * (1.0 - spread), seed
    v, f = star_cage(seed, 1, 0.0)
    axes = rng.uniform(0.4, 1.5, 3)
    return v @ (random_rotation(rng) * axes), f, 0.6 * axes.min(), seed


@st.composite
def polygons(draw):
    """(V (n,2), E, inner radius, seed): a star-shaped polygon, or a convex one (a regular n-gon stretched)."""
    seed = draw(st.integers(0, 2**32 - 1))
    n = draw(st.integers(5, 24))
    rng = np.random.default_rng(seed)
    if draw(st.booleans()):
        spread = draw(st.floats(0.0, 0.6))
        v = star_polygon(seed, n=n, spread=spread)
        inner = 0.5 * (1.0 - spread) * np.cos(np.pi * 1.6 / n)  # jittered angles: gaps up to 1.6 x 2pi/n
        return v, polygon_edges(v)[1], inner, seed
    t = 2 * np.pi * np.arange(n) / n
    axes = rng.uniform(0.4, 1.5, 2)
    v = (np.stack([np.cos(t), np.sin(t)], axis=1) * axes) @ random_rotation_2d(rng).T
    return v, polygon_edges(v)[1], 0.6 * axes.min() * np.cos(np.pi / n), seed


POSES = ("identity", "translation", "rotation", "scale", "similarity")


def pose_map(kind, rng, d, scale):
    """``(M, t)``: a pose ``x -> x @ M.T + t`` of the given kind, t of the size of the cage (``scale``)."""
    rot = random_rotation(rng) if d == 3 else random_rotation_2d(rng)
    c = rng.uniform(0.3, 3.0)
    t = rng.uniform(-2.0, 2.0, d) * scale
    return {"identity": (np.eye(d), np.zeros(d)), "translation": (np.eye(d), t), "rotation": (rot, np.zeros(d)),
            "scale": (c * np.eye(d), np.zeros(d)), "similarity": (c * rot, t)}[kind]


def place(x, scale, offset):
    return offset[: x.shape[1]] * scale + x * scale


def assert_close(got, want, size, tol, what):
    err = np.abs(np.asarray(got) - np.asarray(want)).max() / size
    assert err <= tol, f"{what}: error {err:.3g} x size > {tol:g}"


# ---------------------------------------------------------------- 3D


@settings(max_examples=examples(80))
@given(cages3d(), frames(), st.sampled_from(POSES))
def test_3d_reproduction_partition_poses_and_units(cage, frame, kind):
    v, f, inner, seed = cage
    scale, offset = frame
    rng = np.random.default_rng(seed)
    x = inside_ball_points(rng, 16, inner)
    V, X = place(v, scale, offset), place(x, scale, offset)
    phi, psi = green_coordinates_3d(X, V, f)
    assert np.abs(phi.sum(axis=1) - 1.0).max() <= 1e-12  # partition of unity
    assert_close(deform(phi, psi, V, f, V), X, scale, 1e-12, "reproduction")
    M, t = pose_map(kind, rng, 3, scale)
    size = scale * max(1.0, np.abs(M).max())
    assert_close(deform(phi, psi, V, f, V @ M.T + t), X @ M.T + t, size, 1e-12, f"{kind} pose")
    # units: phi is the same in any frame, psi scales with the cage
    phi1, psi1 = green_coordinates_3d(x, v, f)
    assert np.abs(phi - phi1).max() <= 1e-12
    assert np.abs(psi / scale - psi1).max() <= 1e-12


@settings(max_examples=examples(30))
@given(cages3d(), frames())
def test_mean_value_coordinates_reproduce_affine_maps(cage, frame):
    v, f, inner, seed = cage
    scale, offset = frame
    rng = np.random.default_rng(seed)
    V, X = place(v, scale, offset), place(inside_ball_points(rng, 16, inner), scale, offset)
    phi = mean_value_coordinates(X, V, f)
    assert np.abs(phi.sum(axis=1) - 1.0).max() <= 1e-12
    A, t = rng.normal(size=(3, 3)), rng.uniform(-2, 2, 3) * scale  # MVC: any affine map
    size = scale * max(1.0, np.abs(A).max())
    assert_close(phi @ (V @ A.T + t), X @ A.T + t, size, 1e-11, "affine pose")


@settings(max_examples=examples(30))
@given(cages3d(), frames(), st.sampled_from(("rotation", "similarity")))
def test_exterior_points_through_exit_faces(cage, frame, kind):
    v, f, inner, seed = cage
    scale, offset = frame
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(12, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    x = d * (np.linalg.norm(v, axis=1).max() * rng.uniform(1.05, 1.6, (12, 1)))  # beyond every vertex: outside
    V, X = place(v, scale, offset), place(x, scale, offset)
    phi, psi, info = bind_points(X, V, f, exit_faces="auto")
    assert info["exterior"].all() and (info["exit_face"] >= 0).all()
    assert np.abs(phi.sum(axis=1) - 1.0).max() <= 1e-12
    assert_close(deform(phi, psi, V, f, V), X, scale, 1e-11, "reproduction outside")
    M, t = pose_map(kind, rng, 3, scale)
    size = scale * max(1.0, np.abs(M).max())
    assert_close(deform(phi, psi, V, f, V @ M.T + t), X @ M.T + t, size, 1e-11, f"{kind} pose outside")


@settings(max_examples=examples(20))
@given(cages3d(), frames(), st.integers(1, 9))
def test_chunked_results_equal_unchunked_ones(cage, frame, rows):
    v, f, inner, seed = cage
    scale, offset = frame
    V = place(v, scale, offset)
    X = place(inside_ball_points(np.random.default_rng(seed), 23, inner), scale, offset)
    for plain in (False, True):  # the kernel and gcdeform.plain: each the same bits in any chunks
        phi, psi = green_coordinates_3d(X, V, f, plain=plain)
        phi_c, psi_c = green_coordinates_3d(X, V, f, chunk_size=rows, plain=plain)
        assert np.array_equal(phi, phi_c) and np.array_equal(psi, psi_c)
        binder = Binder("green", V, f, rows=rows, plain=plain)  # the streaming path: buffers of `rows` rows
        parts = [tuple(a.copy() for a in binder(X[k:k + rows])[:2]) for k in range(0, len(X), rows)]
        assert np.array_equal(np.vstack([p[0] for p in parts]), phi)
        assert np.array_equal(np.vstack([p[1] for p in parts]), psi)


@settings(max_examples=examples(15))
@given(st.integers(0, 2**32 - 1), st.floats(0.0, 0.3), frames(), st.sampled_from(POSES))
def test_bilinear_quad_cages(seed, spread, frame, kind):
    v, q = star_quad_cage(seed, n=2, spread=spread)
    scale, offset = frame
    rng = np.random.default_rng(seed)
    V, X = place(v, scale, offset), place(inside_ball_points(rng, 8, 0.5 * (1 - spread)), scale, offset)
    split = split_cage(q, len(v), "bilinear")
    phi, psi, _ = bind_points(X, V, split.faces, split=split)
    assert np.abs(phi.sum(axis=1) - 1.0).max() <= 1e-12
    M, t = pose_map(kind, rng, 3, scale)
    size = scale * max(1.0, np.abs(M).max())
    got = deform(phi, psi, V, split.faces, V @ M.T + t, split=split)
    assert len(folded_quads(V, q)) == 0 and len(folded_quads(V @ M.T + t, q)) == 0  # the check on bind and apply
    assert_close(got, X @ M.T + t, size, 1e-12, f"{kind} pose of a bilinear cage")


# ---------------------------------------------------------------- 2D


def log_tol(scale):
    """2D psi holds a term log(scale) |e_j| / 2pi that cancels in the deformation: its rounding
    costs ~eps |log scale| of the cage's size (4e-14 at 1e150), inherent to the defined values."""
    return 1e-12 + 64 * EPS * abs(np.log(scale))


@settings(max_examples=examples(60))
@given(polygons(), frames(), st.sampled_from(POSES))
def test_2d_reproduction_poses_and_conformality(cage, frame, kind):
    v, e, inner, seed = cage
    scale, offset = frame
    rng = np.random.default_rng(seed)
    r, a = inner * np.sqrt(rng.random(16)), rng.uniform(0, 2 * np.pi, 16)
    x = np.stack([r * np.cos(a), r * np.sin(a)], axis=1)
    V, X = place(v, scale, offset), place(x, scale, offset)
    phi, psi, dphi, dpsi = green_coordinates_2d(X, V, e, gradients=True)
    assert np.abs(phi.sum(axis=1) - 1.0).max() <= 1e-12
    assert_close(deform(phi, psi, V, e, V), X, scale, log_tol(scale), "2D reproduction")
    M, t = pose_map(kind, rng, 2, scale)
    size = scale * max(1.0, np.abs(M).max())
    assert_close(deform(phi, psi, V, e, V @ M.T + t), X @ M.T + t, size, log_tol(scale), f"2D {kind} pose")
    # any pose: the 2D map is conformal (Cauchy-Riemann: J = [[a, -b], [b, a]])
    moved = V + rng.uniform(-0.15, 0.15, V.shape) * scale
    J = jacobian_2d(dphi, dpsi, V, e, moved)
    norm = np.abs(J).max(axis=(1, 2))
    assert np.all(np.abs(J[:, 0, 0] - J[:, 1, 1]) <= 1e-10 * norm)
    assert np.all(np.abs(J[:, 0, 1] + J[:, 1, 0]) <= 1e-10 * norm)
    phi1 = green_coordinates_2d(x, v, e)[0]
    assert np.abs(phi - phi1).max() <= 1e-12  # units: phi is the same in any frame


# ---------------------------------------------------------------- the files: npz, Zarr, fused


@settings(max_examples=examples(6))
@given(cages3d(), frames())
def test_npz_zarr_and_fused_paths_agree(cage, frame):
    require_module("zarr")
    v, f, inner, seed = cage
    scale, offset = frame
    rng = np.random.default_rng(seed)
    V, X = place(v, scale, offset), place(inside_ball_points(rng, 30, inner), scale, offset)
    M, t = pose_map("similarity", rng, 3, scale)
    pose = V @ M.T + t
    none = np.zeros((0, 3), np.int64)
    with tempfile.TemporaryDirectory() as d:
        path = lambda name: os.path.join(d, name)  # noqa: E731
        write_mesh(path("cage.ply"), V, f)
        write_mesh(path("pose.ply"), pose, f)
        write_mesh(path("points.ply"), X, none)
        out = {}
        for store in ("npz", "zarr"):
            gcdeform.bind_file(path("points.ply"), path("cage.ply"), path(f"b.{store}"))
            gcdeform.apply_files(path(f"b.{store}"), [path("pose.ply")], path(f"{store}.ply"))
            out[store] = read_mesh(path(f"{store}.ply")).vertices
        gcdeform.deform_files(path("points.ply"), path("cage.ply"), [path("pose.ply")], path("fused.ply"))
        out["fused"] = read_mesh(path("fused.ply")).vertices
    size = scale * max(1.0, np.abs(M).max())
    # the same products, summed in another order where an .npz's ROT64s are checked in the kernel's pass
    assert_close(out["zarr"], out["npz"], size, 1e-15, "zarr against npz")
    assert_close(out["fused"], out["npz"], size, 1e-15, "fused against npz")
    assert_close(out["npz"], X @ M.T + t, size, 1e-12, "similarity pose through the files")


# ---------------------------------------------------------------- the report's area weights


def _arm_report(tmp, scale):
    """The report of the arm fixture's pose, everything scaled by ``scale`` and moved."""
    fix = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "fixtures", "arm")
    o = np.array([1.0, 2.0, -3.0]) * scale
    for name, src in (("m.ply", "arm.obj"), ("c.obj", "arm_cage.obj"), ("p.obj", "arm_cage_pose1.obj")):
        m = read_mesh(os.path.join(fix, src))
        write_mesh(os.path.join(tmp, name), m.vertices * scale + o, m.faces)
    gcdeform.bind_file(os.path.join(tmp, "m.ply"), os.path.join(tmp, "c.obj"), os.path.join(tmp, "b.npz"))
    return gcdeform.report_files(os.path.join(tmp, "b.npz"), [os.path.join(tmp, "p.obj")]).doc["cages"][0]["metrics"]


def test_report_metrics_do_not_depend_on_units(tmp_path):
    # vertex-area weights: raw cross products overflowed at 1e150 (NaN means) and underflowed at 1e-150 (no stats)
    ref = _arm_report(tmp_path, 1.0)
    for scale in (1e-150, 1e150):
        (tmp_path / f"{scale:g}").mkdir()
        got = _arm_report(tmp_path / f"{scale:g}", scale)
        for m in ref:
            for stat in ("mean", "median", "max"):
                assert got[m][stat] is not None and abs(got[m][stat] - ref[m][stat]) <= 1e-12 * abs(ref[m][stat]), \
                    (scale, m, stat, got[m][stat], ref[m][stat])
