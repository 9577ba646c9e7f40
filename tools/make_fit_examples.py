"""Build the fit examples beside the arm: arm_sleeve.obj (a garment) and arm_new.obj (a new body shape).

Both are derived from arm.obj alone, deterministically (no random numbers), in a frame of the arm's own:
its principal axis (the SVD of its vertices), oriented from the shoulder to the hand (the hand's many
vertices pull the centroid towards it), and ``s``, the position along that axis, 0 at the shoulder's end
and 1 at the fingertips. The elbow is at s = 0.40, the wrist at s = 0.70.

- ``arm_sleeve.obj``: the faces of the forearm (all three corners in 0.47 <= s <= 0.70), their vertices
  moved outward along the area-weighted vertex normals by 1% of the arm's bounding-box diagonal: an open
  tube that lies inside arm_cage.obj.
- ``arm_new.obj``: arm.obj's vertices in its order and its faces, the forearm thickened radially (up to 8%
  at mid-forearm, a sin^2 window from elbow to wrist) and then bent 45 degrees at the elbow by linear
  blend skinning of two bones (weights a logistic of s, width 0.04): a shape no cage pose gives exactly.

Run: python tools/make_fit_examples.py
"""

import pathlib

import numpy as np

from gcdeform.arrays import bounding_diagonal
from gcdeform.io import read_mesh

HERE = pathlib.Path(__file__).resolve().parents[1] / "gcdeform" / "data" / "arm"
ELBOW, WRIST = 0.40, 0.70
SLEEVE = (0.47, 0.70)  # the band of s the sleeve covers (from 0.46 down, 1% out leaves the cage)
OFFSET = 0.01  # the sleeve's distance from the skin, a fraction of the diagonal
THICKEN = 0.08  # the forearm's largest radial growth
BEND_DEGREES, BEND_WIDTH = 45.0, 0.04


def frame(v):
    """(centroid, axes (3, 3): principal axis first, s (N,) in [0, 1] along it)."""
    c = v.mean(axis=0)
    _, _, vt = np.linalg.svd(v - c, full_matrices=False)
    t = (v - c) @ vt[0]
    if t.mean() < 0.5 * (t.min() + t.max()):  # the hand's end positive, whatever sign the SVD chose
        vt[0], t = -vt[0], -t
    vt[2] = np.cross(vt[0], vt[1])  # a right-handed frame
    return c, vt, (t - t.min()) / np.ptp(t)


def vertex_normals(v, f):
    """Area-weighted unit vertex normals."""
    cross = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    n = np.zeros_like(v)
    for k in range(3):
        np.add.at(n, f[:, k], cross)
    return n / np.linalg.norm(n, axis=1)[:, None]


def rotation(axis, degrees):
    """The rotation matrix by ``degrees`` about the unit ``axis`` (Rodrigues)."""
    kx = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    th = np.radians(degrees)
    return np.eye(3) + np.sin(th) * kx + (1 - np.cos(th)) * kx @ kx


def sleeve(v, f, s, diagonal):
    """(vertices, faces) of the forearm's shell, its vertices renumbered in arm.obj's order."""
    inside = (s >= SLEEVE[0]) & (s <= SLEEVE[1])
    faces = f[inside[f].all(axis=1)]
    n = vertex_normals(v, f)
    out = v + OFFSET * diagonal * n
    used = np.unique(faces)
    renumber = np.full(len(v), -1)
    renumber[used] = np.arange(len(used))
    return out[used], renumber[faces]


def new_shape(v, axes, s):
    """The arm thickened along the forearm, then bent at the elbow."""
    axis = axes[0]
    band = (s >= ELBOW) & (s <= WRIST)
    # radially about the forearm's own centre line (the arm is not straight along the principal axis)
    centre = v[band].mean(axis=0)
    rel = v - centre
    radial = rel - np.outer(rel @ axis, axis)
    window = np.where(band, np.sin(np.pi * (s - ELBOW) / (WRIST - ELBOW)) ** 2, 0.0)
    thick = v + (THICKEN * window)[:, None] * radial
    # two bones: the upper arm stays, the forearm and hand turn about the elbow, the palm's side in
    near = np.abs(s - ELBOW) <= 0.02
    joint = v[near].mean(axis=0)
    w = 1.0 / (1.0 + np.exp(-(s - ELBOW) / BEND_WIDTH))
    rot = rotation(axes[1], BEND_DEGREES)
    return (1 - w)[:, None] * thick + w[:, None] * ((thick - joint) @ rot.T + joint)


def write_obj(path, header, v, f):
    """An OBJ of positions to 6 decimals, as arm.obj has them (and no last bits that depend on the BLAS)."""
    lines = [f"# {line}" for line in header]
    lines += ["v " + " ".join(f"{x:.6f}" for x in p) for p in v]
    lines += ["f " + " ".join(str(int(i) + 1) for i in t) for t in f]
    path.write_text("\n".join(lines) + "\n")


def main():
    m = read_mesh(str(HERE / "arm.obj"))
    v, f = np.asarray(m.vertices, dtype=np.float64), np.asarray(m.faces, dtype=np.int64)
    _, axes, s = frame(v)
    diagonal = bounding_diagonal(v)
    sv, sf = sleeve(v, f, s, diagonal)
    write_obj(HERE / "arm_sleeve.obj", [f"a sleeve: arm.obj's forearm ({SLEEVE[0]} <= s <= {SLEEVE[1]} along its "
                                        f"principal axis) offset {OFFSET:g} x its diagonal along the vertex normals",
                                        "made by tools/make_fit_examples.py from arm.obj (MIT, see SOURCE.md)"],
              sv, sf)
    nv = new_shape(v, axes, s)
    write_obj(HERE / "arm_new.obj", [f"a new body: arm.obj, forearm thickened {THICKEN:g}, bent {BEND_DEGREES:g} "
                                     "degrees at the elbow (two-bone linear blend skinning)",
                                     "made by tools/make_fit_examples.py from arm.obj (MIT, see SOURCE.md)"], nv, f)
    moved = np.linalg.norm(nv - v, axis=1).max() / diagonal
    print(f"wrote {HERE / 'arm_sleeve.obj'}: {len(sv)} vertices, {len(sf)} triangles")
    print(f"wrote {HERE / 'arm_new.obj'}: {len(nv)} vertices, moved up to {moved:.3f} of the diagonal")


if __name__ == "__main__":
    main()
