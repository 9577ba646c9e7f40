"""pose_matrix and apply_rows: the per-chunk product of ``gcdeform apply``, against the plain formula."""

import numpy as np
import pytest

import gcdeform
from gcdeform import deformation
from gcdeform.arrays import bounding_diagonal
from gcdeform.deformation import apply_rows, deform_basis, pose_matrix

from cages import inside_ball_points, star_cage, star_polygon

deform = gcdeform.deform


def plain(phi, psi, rest, poses, faces):
    """``phi @ V'_k + psi @ (s n')_k`` for each pose, laid out as apply_rows's out: (N, K*d)."""
    basis = deform_basis(rest, poses, faces)  # (K, V+T, d)
    nv = phi.shape[1]
    f = [phi @ b[:nv] + (psi @ b[nv:nv + psi.shape[1]]) for b in basis]
    return np.concatenate(f, axis=1)


def random_rows(rng, n, nv, nt):
    """Rows of phi summing to 1 (partition of unity), signed entries as Green coordinates have."""
    phi = rng.normal(size=(n, nv))
    phi /= phi.sum(axis=1, keepdims=True)
    return phi, rng.normal(size=(n, nt)) / nt


def cage(d):
    if d == 3:
        return star_cage(3)
    v = star_polygon(3)
    return v, np.column_stack([np.arange(len(v)), (np.arange(len(v)) + 1) % len(v)])


def poses_of(rng, v, k, offset=0.0):
    return v[None] + offset + 0.1 * rng.normal(size=(k, *v.shape))


@pytest.mark.parametrize("d", [2, 3])
@pytest.mark.parametrize("k", [1, 2, 7, 64])
def test_apply_rows_is_the_formula_float64(d, k):
    rng = np.random.default_rng(10 * k + d)
    v, f = cage(d)
    poses = poses_of(rng, v, k, offset=3.0)
    phi, psi = random_rows(rng, 301, len(v), len(f))
    b, shift = pose_matrix(v, poses, f)
    assert b.shape == (len(v) + len(f), k * d) and b.flags.c_contiguous and shift.shape == (k * d,)
    out = apply_rows(phi, psi, b, shift, np.empty((len(phi), k * d)))
    want = plain(phi, psi, v, poses, f)
    assert np.abs(out - want).max() < 1e-12 * bounding_diagonal(poses[0])


@pytest.mark.parametrize("k", [1, 7])
def test_apply_rows_real_coordinates(k):
    """Bound points of a star cage: green_coordinates rows, whose phi sum to 1."""
    rng = np.random.default_rng(k)
    v, f = star_cage(5)
    x = inside_ball_points(rng, 200, 0.5)
    phi, psi = gcdeform.green_coordinates(x, v, f)
    poses = poses_of(rng, v, k, offset=-20.0)
    b, shift = pose_matrix(v, poses, f)
    out = apply_rows(phi, psi, b, shift, np.empty((len(x), 3 * k)))
    assert np.abs(out - plain(phi, psi, v, poses, f)).max() < 1e-12 * bounding_diagonal(poses[0])
    # a similarity of the cage moves the points by it
    b, shift = pose_matrix(v, 2.0 * v + 5.0, f)
    assert np.abs(apply_rows(phi, psi, b, shift, np.empty((len(x), 3))) - (2.0 * x + 5.0)).max() < 1e-12


@pytest.mark.parametrize("k", [1, 64])
def test_psi_without_columns(k):
    """Mean value coordinates: phi only; B's face rows are not read."""
    rng = np.random.default_rng(7)
    v, f = star_cage(2)
    x = inside_ball_points(rng, 50, 0.5)
    phi = gcdeform.mean_value_coordinates(x, v, f)
    psi = np.empty((len(x), 0))
    poses = poses_of(rng, v, k, offset=1.0)
    b, shift = pose_matrix(v, poses, f)
    out = apply_rows(phi, psi, b, shift, np.empty((len(x), 3 * k)))
    want = np.concatenate([phi @ p for p in poses], axis=1)
    assert np.abs(out - want).max() < 1e-12 * bounding_diagonal(poses[0])


@pytest.mark.parametrize("d", [2, 3])
@pytest.mark.parametrize("k", [1, 7])
def test_float32_far_from_the_origin(d, k):
    """float32 coordinates in float32 arithmetic, a cage 1e6 from the origin: the centring keeps the
    result within 1e-6 of the cage diagonal (uncentred, float32 would be off by ~1e6 * 6e-8)."""
    rng = np.random.default_rng(d + k)
    v, f = cage(d)
    x = inside_ball_points(rng, 400, 0.5)[:, :d]
    phi, psi = gcdeform.green_coordinates(x, v, f)
    poses = poses_of(rng, v, k, offset=1e6)
    b, shift = pose_matrix(v, poses, f)
    want = apply_rows(phi, psi, b, shift, np.empty((len(x), k * d)))
    b32, shift32 = pose_matrix(v, poses, f, dtype=np.float32)
    assert b32.dtype == np.float32 and shift32.dtype == np.float64
    got = apply_rows(phi.astype(np.float32), psi.astype(np.float32), b32, shift32, np.empty((len(x), k * d)))
    assert np.abs(got - want).max() < 1e-6 * bounding_diagonal(poses[0])
    y64 = deform(phi, psi, v, f, poses)
    y32 = deform(phi.astype(np.float32), psi.astype(np.float32), v, f, poses)
    assert np.abs(y32 - y64).max() < 1e-6 * bounding_diagonal(poses[0])



@pytest.mark.parametrize("k", [1, 7])
@pytest.mark.parametrize("rows", [1, 2, 3, 9, 37, 1001])
def test_chunk_sizes(monkeypatch, k, rows):
    """Rows of one, counts that are no multiple of a block (four quarters per worker run) or of the worker
    count, BLAS steps of a few rows."""
    monkeypatch.setattr(deformation, "_BLAS_BYTES", 3000)  # steps of 3000 bytes / (8 (V + T)) = a few rows
    rng = np.random.default_rng(rows)
    v, f = cage(3)
    poses = poses_of(rng, v, k)
    phi, psi = random_rows(rng, rows, len(v), len(f))
    b, shift = pose_matrix(v, poses, f)
    out = np.full((rows, 3 * k), np.nan)
    apply_rows(phi, psi, b, shift, out)
    assert np.abs(out - plain(phi, psi, v, poses, f)).max() < 1e-12 * bounding_diagonal(poses[0])
    # a chunk is a view of a larger array: its rows only are written
    big = np.full((rows + 5, 3 * k), 7.0)
    apply_rows(phi, psi, b, shift, big[2:rows + 2])
    assert np.all(big[:2] == 7.0) and np.all(big[rows + 2:] == 7.0) and np.allclose(big[2:rows + 2], out)


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
@pytest.mark.parametrize("k", [1, 7])
def test_out_float32(dtype, k):
    rng = np.random.default_rng(5)
    v, f = cage(3)
    poses = poses_of(rng, v, k)
    phi, psi = random_rows(rng, 100, len(v), len(f))
    b, shift = pose_matrix(v, poses, f, dtype=dtype)
    out = apply_rows(phi.astype(dtype), psi.astype(dtype), b, shift, np.empty((100, 3 * k), np.float32))
    assert out.dtype == np.float32
    want = plain(phi, psi, v, poses, f)
    assert np.abs(out - want).max() < 1e-6 * np.abs(want).max() * np.abs(phi).sum(axis=1).max()


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_deform_rows_not_summing_to_one(dtype):
    """Outside points bound with outside="allow" (phi sums to 0): deform gives the plain formula, not + c."""
    v, f = gcdeform.unit_cube()
    x = np.array([[0.5, 0.5, 0.5], [2.0, 0.5, 0.5], [0.5, -3.0, 0.5]])
    phi, psi = gcdeform.green_coordinates(x, v, f, outside="allow")
    pose = 1.5 * v + 100.0
    y = deform(phi.astype(dtype), psi.astype(dtype), v, f, pose)
    want = plain(phi, psi, v, pose[None], f)
    assert np.abs(y - want).max() < (1e-12 if dtype == np.float64 else 1e-4)
    assert np.abs(y[0] - (1.5 * x[0] + 100)).max() < (1e-12 if dtype == np.float64 else 1e-4)


def test_mixed_dtypes_are_refused():
    v, f = gcdeform.unit_cube()
    b, shift = pose_matrix(v, v, f, dtype=np.float32)
    phi, psi = np.full((2, 8), 1 / 8), np.zeros((2, 12))
    with pytest.raises(ValueError, match="one dtype"):
        apply_rows(phi, psi, b, shift, np.empty((2, 3)))
    with pytest.raises(ValueError, match="do not match"):
        apply_rows(phi, psi, pose_matrix(v, v, f)[0], shift, np.empty((3, 3)))


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
@pytest.mark.parametrize("d, k", [(3, 1), (3, 4), (2, 6), (2, 1)])
@pytest.mark.parametrize("vertex_only", [False, True])
def test_row_applier_is_apply_rows(dtype, d, k, vertex_only):
    """row_applier (the row kernel in the calling thread, B prepared once) gives apply_rows's rows, for
    every pose count the row kernel takes, both dtypes, and psi without columns; and refuses what does not
    fit (more columns than the row kernel takes, a wrong width or dtype)."""
    rng = np.random.default_rng(k + d)
    v, f = cage(d)
    poses = poses_of(rng, v, k, offset=2.0)
    phi, psi = random_rows(rng, 37, len(v), len(f))
    if vertex_only:
        psi = psi[:, :0]
    phi, psi = np.ascontiguousarray(phi, dtype), np.ascontiguousarray(psi, dtype)
    b, shift = pose_matrix(v, poses, f, dtype=dtype)
    apply = deformation.row_applier(b, shift)
    want = apply_rows(phi, psi, b, shift, np.empty((37, k * d)))
    for s, e in ((0, 37), (5, 6), (3, 30)):
        assert np.array_equal(apply(phi[s:e], psi[s:e], np.empty((e - s, k * d))), want[s:e])
    with pytest.raises(ValueError):  # one column too many (vertex-only phi may take fewer, as in apply_rows)
        apply(np.zeros((37, b.shape[0] + 1), dtype) if vertex_only else phi[:, 1:], psi, np.empty((37, k * d)))
    with pytest.raises(ValueError):
        apply(phi.astype(np.float32 if dtype == np.float64 else np.float64), psi, np.empty((37, k * d)))
    with pytest.raises(ValueError, match="at most 12 columns"):
        deformation.row_applier(*pose_matrix(v, poses_of(rng, v, 13 // d + 1), f))
