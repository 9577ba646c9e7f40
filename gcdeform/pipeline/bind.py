"""``bind`` and ``deform``: the same input preparation, then the coordinates written to a bind file or
applied to the poses as they are computed."""

from __future__ import annotations

import contextlib
import os
from dataclasses import dataclass, field

import numpy as np

from ..errors import OptionError, PointsOutsideCageError
from ._inputs import (
    cage_dim,
    checked_cage,
    default_quads,
    kernel_module,
    kinds_for_dim,
    load_mesh,
    mesh_points,
    parse_kinds,
    use_plain,
    warn_split_exit_faces,
)
from ._outputs import check_bind_name, check_bind_output, early_folder_check, is_animation
from ._posed import normals_mode, write_glb_animation, write_poses
from ._run import Run, cluster, outputs_together
from .apply import check_fps, jacobian_rows, normal_count, pose_groups, pose_plan, pose_positions


@dataclass
class BindResult:
    """What :func:`bind_file` wrote."""

    output: str
    kind: str
    dim: int
    points: int
    cage_vertices: int
    cage_faces: int
    exterior: int
    on_surface: int
    cage_flipped: bool
    dtype: str
    split: str = "none"  # how faces of more than 3 corners were taken: split4, fan, bilinear, or none
    cage_polygons: int = 0  # the cage file's faces
    quads: int = 0  # of them, bilinear quads
    warnings: list = field(default_factory=list)

    def as_dict(self):
        return dict(schema="gcdeform.bind/1", **{k: v for k, v in self.__dict__.items()})


@outputs_together
def bind_file(mesh, cage, output, *, coords="green", exit_faces=None, float32=False, fix_orientation=False,
              merge=False, quads=None, force=True, memory=None, scheduler=None, events=None):
    """Bind every vertex of the mesh file ``mesh`` to the cage file ``cage``; write the bind file ``output``.

    output          : ``NAME.npz``, or ``NAME.zarr`` (a folder, or an fsspec URL such as
                      ``s3://bucket/NAME.zarr``): a Zarr v3 store chunked by rows
    coords          : ``"green"`` (Green Coordinates) or ``"mvc"`` (mean value coordinates, 3D)
    exit_faces      : None, a list of cage face indices (edges in 2D), or ``"auto"``:
                      the faces that points outside the cage leave through (for a cage
                      with polygons, triangles of the split, as ``info_file(..., faces=True)`` lists them)
    float32         : store the coordinates as float32 (computed in float64)
    fix_orientation : flip an inside-out cage instead of refusing it
    merge           : keep the file's positions where UV seams would split them
    quads           : how cage faces of more than three corners become triangles:
                      ``"split4"`` (default; around each face's centre, no corner preferred)
                      or ``"fan"`` (from each face's first corner); see :mod:`gcdeform.polygons`
    force           : replace an existing output (else refuse)
    memory          : the memory budget (bytes or e.g. ``"2GB"``; default ``GCDEFORM_MEMORY`` or 1 GB)
    scheduler       : run the chunks on a Dask cluster (:mod:`gcdeform.distributed`): an address,
                      ``"local:N"``, or a ``distributed.Client``; default ``DASK_SCHEDULER_ADDRESS``.
                      Writes a ``.zarr`` store only (its chunks are written by the workers)

    The coordinates are computed and written a chunk of points at a time: the
    file never has to fit in memory. Returns a :class:`BindResult`. Raises
    :class:`~gcdeform.errors.CageError` for an unusable cage,
    :class:`~gcdeform.errors.PointsOutsideCageError` for points outside
    without exit faces, :class:`~gcdeform.errors.MeshIOError` for unreadable
    files; a failed bind leaves no output.
    """
    from ..budget import coordinate_rows, memory_budget
    from ..coordinates import Binder
    from ..distributed import bind_to_store, scheduler_address
    from ..io import bindfile
    from ..streaming import Locations, WriteBehind, bind_chunks

    run = Run(events)
    kind = parse_kinds([coords])[0]
    mesh, cage, output = os.fspath(mesh), os.fspath(cage), os.fspath(output)
    budget = memory_budget(memory)
    check_bind_name(output)
    address = scheduler_address(scheduler)
    if address is not None and not bindfile.is_store(output):
        raise OptionError(f"{output}: a bind on a Dask cluster writes a Zarr store (NAME.zarr, a shared path or URL "
                          "every worker reaches); an .npz is written by one process", reason="scheduler_npz")
    check_bind_output(output, [mesh, cage], force)
    kinds_for_dim([kind], cage_dim(cage))
    m = load_mesh(mesh, merge, run)
    rest = checked_cage(cage, run, fix_orientation, default_quads(quads, kind, exit_faces),
                         exit_faces if kind == "green" else None)
    cv, cf, flipped = rest.vertices, rest.faces, rest.flipped
    warn_split_exit_faces(cage, rest, exit_faces, run)
    pts = mesh_points(m.vertices, cv, mesh)
    run.kernels(kernel_module(kind, cv.shape[1]), scheduler=scheduler)
    binder = Binder(kind, cv, cf, exit_faces=exit_faces, dtype=np.float32 if float32 else np.float64,
                    split=rest.split, plain=use_plain(len(pts), cf, scheduler))
    where = Locations(len(pts))
    update, close = run.progress(len(pts), "bind")
    try:
        with contextlib.ExitStack() as ctx:
            client, task_budget = cluster(ctx, scheduler, budget)
            sets = 1 if client is not None else 2  # here: one chunk is written while the next is computed
            rows = coordinate_rows(task_budget, binder.columns, binder.dtype.itemsize, sets=sets)
            if client is None:  # the chunks' buffers, here (workers have their own)
                rows = binder.reserve(rows, len(pts), sets=sets)
            w = ctx.enter_context(bindfile.BindWriter(output, len(pts), binder.columns, binder.dtype, rows,
                                                      force=force))
            if client is not None:
                bind_to_store(client, binder, pts, w.target, rows, where, progress=update)
            else:
                failing = False  # points outside, no exit faces: the rest is computed to name them all, not written
                with WriteBehind() as behind:
                    for s, e, phi, psi in bind_chunks(binder, pts, rows, where, progress=update):
                        failing = failing or (binder.exit_faces is None and bool(where["exterior"][s:e].any()))
                        if not failing:
                            behind(w.write_rows, s, phi, psi)
            w.finish(bindfile.from_mesh(None, None, where.arrays, m, cv, cf, kind=kind, cage_flipped=flipped,
                                        mesh_source=mesh, cage_source=cage, cage_split=rest.split))
    except PointsOutsideCageError as e:
        raise e.about(mesh) from None
    finally:
        close()
    return BindResult(output=output, kind=kind, dim=int(cv.shape[1]), points=int(len(pts)),
                      cage_vertices=int(len(cv)), cage_faces=int(len(cf)), exterior=int(where["exterior"].sum()),
                      on_surface=int(where["on_surface"].sum()), cage_flipped=bool(flipped),
                      dtype=str(binder.dtype), split=rest.split.rule if rest.split is not None else "none",
                      cage_polygons=len(rest.split.polygons) if rest.split is not None else int(len(cf)),
                      quads=int(len(rest.split.quads)) if rest.bilinear else 0,
                      warnings=run.warnings)


@dataclass
class DeformResult:
    """What :func:`deform_files` wrote: one output per pose, in order, and where the points lay."""

    outputs: list
    poses: list
    kind: str
    points: int
    exterior: int
    on_surface: int
    cage_flipped: bool
    warnings: list = field(default_factory=list)

    def as_dict(self):
        return dict(schema="gcdeform.deform/1", **{k: v for k, v in self.__dict__.items() if k != "warnings"})


@outputs_together
def deform_files(mesh, cage, cages, output, *, coords="green", exit_faces=None, frames=None, fps=24.0,
                 float32=False, normals=None, fix_orientation=False, merge=False, quads=None, force=True,
                 memory=None, scheduler=None, events=None):
    """Bind and apply in one pass: deform the mesh file ``mesh`` by each deformed cage file in ``cages``.

    The options are those of :func:`bind_file` and :func:`apply_files`
    (``float32`` writes float32 positions and ``normals`` chooses what becomes
    of the mesh's normals, as in apply). The coordinates are
    computed a chunk of points at a time, applied to every pose of a group,
    then dropped: they are never stored, so a mesh whose bind file would not
    fit on disk deforms in the memory budget. When the poses' positions do not
    fit in half the budget at once, the coordinates are computed again for
    each group of poses (computing them is as fast as reading them). The
    result equals bind + apply (to rounding). Returns a :class:`DeformResult`.
    """
    from ..budget import coordinate_rows, memory_budget
    from ..coordinates import Binder
    from ..io import bindfile
    from ..streaming import Locations

    run = Run(events)
    early_folder_check(output)
    kind = parse_kinds([coords])[0]
    mesh, cage = os.fspath(mesh), os.fspath(cage)
    budget, fps = memory_budget(memory), check_fps(fps)
    kinds_for_dim([kind], cage_dim(cage))
    m = load_mesh(mesh, merge, run)
    rest = checked_cage(cage, run, fix_orientation, default_quads(quads, kind, exit_faces),
                         exit_faces if kind == "green" else None)
    cv, cf, flipped = rest.vertices, rest.faces, rest.flipped
    warn_split_exit_faces(cage, rest, exit_faces, run)
    pts = mesh_points(m.vertices, cv, mesh)
    stack, labels, names = pose_plan(cages, output, rest, frames, [mesh, cage], force)
    binder = Binder(kind, cv, cf, exit_faces=exit_faces, split=rest.split, plain=use_plain(len(pts), cf, scheduler))
    where, n = Locations(len(pts)), len(pts)
    attrs = bindfile.from_mesh(None, None, where.arrays, m, cv, cf, kind=kind,  # what the outputs carry
                               cage_flipped=flipped, cage_split=rest.split)
    normals = normals_mode(normals, attrs)
    run.kernels(kernel_module(kind, cv.shape[1]), "apply",
                *([kernel_module(kind, cv.shape[1], gradients=True)] if normals == "jacobian" else []),
                scheduler=scheduler)
    groups = pose_groups(budget, len(stack), n, cv.shape[1],
                          normal_count(attrs, normals))
    update, close = run.progress(n * len(groups), "deform")
    try:
        with contextlib.ExitStack() as ctx:
            client, task_budget = cluster(ctx, scheduler, budget)
            rows = coordinate_rows(task_budget, binder.columns, binder.dtype.itemsize)
            if client is None:
                rows = binder.reserve(rows, n)
            anim = np.empty((len(stack), n, cv.shape[1])) if is_animation(output, len(stack), frames) else None
            for gi, (g0, g1) in enumerate(groups):
                pos = pose_positions(client, ("mesh", pts), n, rest, stack[g0:g1], rows, binder=binder, where=where,
                                 progress=lambda e, gi=gi: update(gi * n + e))
                b = bindfile.from_mesh(None, None, where.arrays, m, cv, cf, kind=kind, mesh_source=mesh,
                                       cage_flipped=flipped, cage_split=rest.split)
                if anim is not None:
                    anim[g0:g1] = pos
                else:
                    write_poses(run, names[g0:g1], pos, b, float32, stack[g0:g1], normals,
                                 jacobian_rows(budget, g1 - g0))
            if anim is not None:
                write_glb_animation(run, names[0], b, anim, fps, stack, normals, jacobian_rows(budget, len(stack)))
    except PointsOutsideCageError as e:
        raise e.about(mesh) from None
    finally:
        close()
    return DeformResult(outputs=names, poses=labels, kind=kind, points=int(n),
                        exterior=int(where["exterior"].sum()), on_surface=int(where["on_surface"].sum()),
                        cage_flipped=bool(flipped), warnings=run.warnings)
