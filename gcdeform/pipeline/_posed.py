"""Writing posed meshes: each pose's file with the bind's faces, UVs, colours and normals (moved by
the Jacobian), splats mapped, a bound glTF scene posed in a copy of it (the files that hold many poses:
:mod:`._animations`)."""

from __future__ import annotations

import os

import numpy as np

from ..errors import MeshIOError, OptionError
from ._inputs import use_plain, with_z
from ._outputs import stores_normals


def output_faces(b):
    """The faces to write for a bind: its polygons when the mesh had any, else its triangles (None: a point set)."""
    sizes = b.extra.get("mesh_polygon_sizes")
    if sizes is not None:
        return np.split(b.extra["mesh_polygon_corners"], np.cumsum(sizes)[:-1])
    return b.mesh_faces if len(b.mesh_faces) else None


NORMALS = ("jacobian", "recompute", "keep", "drop")


def has_normals(b):
    return "mesh_corner_vn" in b.extra or "mesh_normals" in b.extra


def normals_mode(normals, b):
    """The normals option checked against what the bind holds: None means the default (see :func:`apply_files`)."""
    if normals is None:
        return "jacobian" if has_normals(b) else "auto"
    if normals not in NORMALS:
        raise OptionError(f"unknown normals mode {normals!r}; choose from {', '.join(NORMALS)}")
    if normals in ("jacobian", "keep") and not has_normals(b):
        raise OptionError(f"normals {normals!r}: the bound mesh has no normals to "
                          f"{'move' if normals == 'jacobian' else normals}; use recompute or drop", reason="normals")
    return normals


def corners_of(b, vn=None):
    """The bind's per-corner data as a :class:`gcdeform.io.Corners` (normals ``vn`` with their corner
    indices if given as ``(vn, corner_vn)``), or None."""
    from ..io import Corners

    e = b.extra
    c = Corners()
    if "mesh_corner_vt" in e:
        c.vt_text, c.corner_vt = e["mesh_vt_text"].tobytes().decode("utf-8"), e["mesh_corner_vt"]
    if vn is not None:
        c.vn, c.corner_vn = vn
    return c or None


def bind_jacobians(b, at, poses):
    """DF at the bound points ``at`` (a slice or indices) for ``poses`` ((V,d) or (K,V,d)), with each point's
    exit face and on-cage flag from the bind (:func:`gcdeform.coordinates.jacobians_kind`)."""
    from ..coordinates import jacobians_kind

    e = b.extra
    pts = b.mesh_vertices[at, :b.dim]
    # the whole bind's choice of path, not this chunk's (gcdeform.plain)
    plain = use_plain(len(b.mesh_vertices), b.cage_faces)
    return jacobians_kind(b.kind, np.ascontiguousarray(pts), b.cage_vertices, b.cage_faces, poses,
                          exit_face=e["exit_face"][at] if "exit_face" in e else None,
                          on_surface=e["on_surface"][at] if "on_surface" in e else None, split=b.split,
                          plain=plain)


def moved_normals(b, stack, rows, run):
    """Per pose, the bind's normals moved by the deformation: ``((K,P,3) normals, (C,) corner indices)``.

    A normal n at mesh vertex x becomes ``cof(J) n`` normalised, J = DF(x)
    (:mod:`gcdeform.normals`). An OBJ ``vn`` shared by corners at several
    positions becomes one normal per (position, vn) pair, since J differs
    between them; corners that shared one at the same position still do.
    Also returns each pair's vertex. Where J is undefined (points on the
    cage) the normals are NaN (:func:`fill_undefined_normals`).
    """
    from ..budget import ranges
    from ..normals import transform_normals

    e = b.extra
    if "mesh_normals" in e:  # one per vertex
        at, vn, corner_pair = np.arange(len(b.mesh_vertices)), e["mesh_normals"], None
    else:
        corner_v = e["mesh_polygon_corners"] if "mesh_polygon_sizes" in e else b.mesh_faces.reshape(-1)
        cvn = e["mesh_corner_vn"]
        if len(e["mesh_vn"]) == len(b.mesh_vertices) and np.array_equal(cvn, corner_v):  # v//v: one per vertex
            at, vn, corner_pair = np.arange(len(b.mesh_vertices)), e["mesh_vn"], cvn
        else:
            pairs, corner_pair = np.unique(np.column_stack((corner_v, cvn)), axis=0, return_inverse=True)
            at, vn, corner_pair = pairs[:, 0], e["mesh_vn"][pairs[:, 1]], corner_pair.reshape(-1)
    out = np.empty((len(stack), len(at), 3))
    for s, t in ranges(len(at), rows):  # pairs are sorted by vertex: a chunk is a run of vertices
        v, pair_of = np.unique(at[s:t], return_inverse=True)  # each vertex's J once, for all its pairs
        out[:, s:t] = transform_normals(bind_jacobians(b, v, stack)[:, pair_of.reshape(-1)], vn[s:t])
    out[:, ~np.any(vn != 0, axis=1)] = 0.0  # no normal given (3DGS files write zeros): none written
    return out, corner_pair, at


#: the vertex properties of a 3D Gaussian splat PLY (besides x y z, opacity and colour, which stay)
SPLAT_SCALES, SPLAT_ROTATION = ("scale_0", "scale_1", "scale_2"), ("rot_0", "rot_1", "rot_2", "rot_3")


def splat_rest(names):
    """The f_rest_* property names of a splat record, in order, or None when it is not a 3DGS splat."""
    if not set(SPLAT_SCALES + SPLAT_ROTATION) <= set(names):
        return None
    rest = sorted((n for n in names if n.startswith("f_rest_") and n[7:].isdigit()), key=lambda n: int(n[7:]))
    return rest if [int(n[7:]) for n in rest] == list(range(len(rest))) else None


def moved_splats(run, b, record, pose, rows):
    """A splat PLY's vertex record with each Gaussian mapped by the pose (:mod:`gcdeform.splats`):
    covariance ``J S J^T`` refactored into log scales and a rotation, the view-dependent SH rotated
    by J's polar rotation; centres are set by the caller, opacity and DC colour stay.
    Points where J is undefined (on the cage) keep their Gaussian, noted."""
    from ..budget import ranges
    from ..splats import deform_gaussians, polar_rotation, rotate_sh, sh_degree

    out = record.copy()
    rest = splat_rest(record.dtype.names)
    if rest and (len(rest) % 3 or (len(rest) // 3 + 1) != (sh_degree(len(rest) // 3) + 1) ** 2):
        run.warn(f"{b.path or b.mesh_source}: {len(rest)} f_rest values are not an SH degree 1-3 in three "
                 "channels; the view-dependent colour is not rotated")
        rest = []
    kept = 0
    for s, t in ranges(len(record), rows):
        jac = bind_jacobians(b, slice(s, t), pose)
        ok = np.isfinite(jac).all(axis=(1, 2))
        kept += int(np.count_nonzero(~ok))
        rows_ok = np.arange(s, t)[ok]
        jac = jac[ok]
        scales = np.column_stack([record[n][rows_ok] for n in SPLAT_SCALES]).astype(np.float64)
        quats = np.column_stack([record[n][rows_ok] for n in SPLAT_ROTATION]).astype(np.float64)
        scales, quats = deform_gaussians(jac, scales, quats)
        for j, n in enumerate(SPLAT_SCALES):
            out[n][rows_ok] = scales[:, j]
        for j, n in enumerate(SPLAT_ROTATION):
            out[n][rows_ok] = quats[:, j]
        if rest:
            coeffs = rotate_sh(np.column_stack([record[n][rows_ok] for n in rest]), polar_rotation(jac))
            for j, n in enumerate(rest):
                out[n][rows_ok] = coeffs[:, j]
    if kept:
        run.warn(f"{b.path or b.mesh_source}: {kept} splats lie on the cage, where the map's Jacobian is "
                 "undefined; their shapes and colours are kept as they were")
    return out


def fill_undefined_normals(run, b, normals, at, pos):
    """Normals left NaN by :func:`moved_normals` (J undefined: points on the cage) from the deformed mesh."""
    from ..io._common import vertex_normals

    bad = ~np.isfinite(normals).all(axis=1)
    if bad.any():
        normals[bad] = vertex_normals(pos, b.mesh_faces)[at[bad]]
        run.warn(f"{b.path or b.mesh_source}: {int(np.unique(at[bad]).size)} vertices lie on the cage, where the "
                 "map's Jacobian is undefined; their normals are recomputed from the deformed mesh")
    return normals


def write_poses(run, names, positions, b, float32, stack=None, normals="auto", rows=65536):
    """Write each pose's deformed mesh (positions (K,N,d)), with the bind's faces, UVs, colours, normals
    and other PLY vertex properties, splats mapped (``normals`` from :func:`normals_mode`; ``stack``
    the group's poses (K,V,d), for the Jacobians)."""
    from .. import bindfile
    from ..io import write_mesh

    faces, extra = output_faces(b), b.extra
    per_vertex = "mesh_normals" in extra
    stores = ((".obj", ".ply") + ((".glb",) if "mesh_gltf" in extra else ())) if per_vertex else (".obj",)
    wanted = normals == "jacobian" and any(os.path.splitext(x)[1].lower() in stores for x in names)
    moved = moved_normals(b, stack, rows, run) if wanted else None  # no Jacobians when no output takes them
    record, faces_rec = bindfile.vertex_record(b), bindfile.face_record(b)
    splat = record is not None and splat_rest(record.dtype.names) is not None
    if splat and b.dim != 3:
        raise OptionError("3D Gaussian splats need a 3D cage", reason="splats_2d")
    lines = None
    if "mesh_obj_lines" in extra:
        lines = (extra["mesh_obj_lines"].tobytes().decode("utf-8").split("\n")[:-1], extra["mesh_obj_lines_before"])
    for k, (name, pos) in enumerate(zip(names, with_z(positions, b.mesh_vertices), strict=True)):
        vectors = None  # the normals to write: per vertex, or (vn, corner_vn) per corner
        if normals == "keep" or (normals == "jacobian" and os.path.splitext(name)[1].lower() not in stores):
            vectors = extra["mesh_normals"] if per_vertex else (extra["mesh_vn"], extra["mesh_corner_vn"])
            # a format that cannot store them drops them, noted
        elif normals == "jacobian":
            filled = fill_undefined_normals(run, b, moved[0][k], moved[2], pos)
            vectors = filled if per_vertex else (filled, moved[1])
        recompute = normals == "recompute" or (normals == "auto" and stores_normals(name)) or (
            normals == "jacobian" and name.lower().endswith((".glb", ".gltf")))  # trimesh's writer: recomputed
        if "mesh_gltf" in extra and name.lower().endswith(".glb"):
            write_scene_pose(run, name, b, pos, stack[k], vectors if per_vertex and normals != "drop" else None, rows)
            continue
        if "mesh_gltf" in extra and name.lower().endswith(".gltf"):
            run.warn(f"{name}: the scene is written as one mesh (nodes, materials and animations dropped); "
                     "write a .glb to keep the scene")
        rec = record
        if splat and name.lower().endswith(".ply"):
            rec = moved_splats(run, b, record, stack[k], rows)
        elif splat:
            run.warn(f"{name}: only a PLY holds 3D Gaussian splats; the centres alone are written")
        run.warn(write_mesh(name, pos, faces=faces, uv=extra.get("mesh_uv"), colors=extra.get("mesh_colors"),
                            float32=float32, normals=recompute, corners=corners_of(b, None if per_vertex else vectors),
                            point_normals=vectors if per_vertex and not name.lower().endswith((".glb", ".gltf"))
                            else None, obj_lines=lines, vertex_record=rec, face_record=faces_rec))


def write_scene_pose(run, name, b, pos, pose, normals, rows):
    """One pose of a bound glTF scene, written into a copy of it (:func:`gcdeform.io.gltf.write_scene`);
    its tangents, if any, moved by the Jacobians (computed chunk by chunk)."""
    from ..budget import ranges
    from ..io.gltf import has_tangents, write_scene

    glb = b.extra["mesh_gltf"].tobytes()
    jac = None
    if has_tangents(glb):
        jac = np.empty((len(b.mesh_vertices), 3, 3))
        for s, t in ranges(len(b.mesh_vertices), rows):
            jac[s:t] = bind_jacobians(b, slice(s, t), pose)
    if normals is None:  # a scene's NORMAL accessors are never left stale: recomputed (also for "drop")
        from ..io._common import vertex_normals

        normals = vertex_normals(pos, b.mesh_faces)
    try:
        run.warn(write_scene(name, glb, pos, normals, jac))
    except OSError as exc:
        raise MeshIOError(f"{name}: cannot write ({exc.strerror or exc})") from exc
