"""``bind`` and ``deform``: the same input preparation, then the coordinates written to a bind file or
applied to the poses as they are computed."""

from __future__ import annotations

import contextlib
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from .._typing import Memory, PathLike
from ..errors import OptionError, PointsOutsideCageError
from ._animations import Animations, CacheOptions, check_fps, check_memory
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
from ._outputs import check_bind_name, check_bind_output, early_folder_check
from ._posed import normals_mode, write_poses
from ._run import Events, Run, cluster, outputs_together
from .apply import jacobian_rows, normal_count, pose_groups, pose_plan, pose_positions


@dataclass
class Prepared:
    """The inputs of a bind or a deform, read and checked: the mesh (:class:`gcdeform.io.Mesh`), the rest
    cage (:class:`RestCage`) and the points the coordinates are computed at."""

    kind: str
    mesh_path: str
    cage_path: str
    mesh: object
    rest: object
    points: np.ndarray

    def binder(self, exit_faces, dtype=np.float64, scheduler=None):
        """The coordinate strategy for these points (:class:`gcdeform.binders.Binder`)."""
        from ..binders import Binder

        r = self.rest
        return Binder(self.kind, r.vertices, r.faces, exit_faces=exit_faces, dtype=dtype, split=r.split,
                      plain=use_plain(len(self.points), r.faces, scheduler))

    def record(self, where, sources=False):
        """A :class:`gcdeform.bindfile.Bind` without coordinates: what a bind file or a posed mesh carries
        (the mesh's attributes, the cage, ``where`` the points lie); ``sources``: with the input names."""
        from .. import bindfile

        r = self.rest
        names = dict(mesh_source=self.mesh_path, cage_source=self.cage_path) if sources else {}
        return bindfile.from_mesh(None, None, where.arrays, self.mesh, r.vertices, r.faces, kind=self.kind,
                                  cage_flipped=r.flipped, cage_split=r.split, **names)


def prepare(run, mesh, cage, *, kind, exit_faces, fix_orientation, merge, quads):
    """Read and check the inputs of a bind or a deform (``kind`` parsed already): the kind against the
    cage's dimension first, then the mesh, the cage (with its exit faces and quad scheme) and the points."""
    mesh, cage = os.fspath(mesh), os.fspath(cage)
    if kind == "mvc" and exit_faces is not None:
        raise OptionError("exit faces apply to Green Coordinates only (mean value coordinates extend outside as "
                          "they are)", reason="mvc_exit")
    kinds_for_dim([kind], cage_dim(cage))
    m = load_mesh(mesh, merge, run)
    rest = checked_cage(cage, run, fix_orientation, default_quads(quads, kind, exit_faces),
                        exit_faces if kind == "green" else None)
    warn_split_exit_faces(cage, rest, exit_faces, run)
    return Prepared(kind, mesh, cage, m, rest, mesh_points(m.vertices, rest.vertices, mesh))


@dataclass
class BindResult:
    """What :func:`bind_file` wrote; ``as_dict()`` is the command's JSON, ``gcdeform.bind/1``.

    Attributes
    ----------
    output : str
        The bind file written.
    kind : str
        The coordinates: ``"green"`` or ``"mvc"``.
    dim : int
        2 or 3.
    points : int
        The points bound (the mesh's vertices).
    cage_vertices, cage_faces : int
        The cage's vertices, and its faces as bound (triangles of a split; edges in 2D).
    exterior, on_surface : int
        Points outside the cage (continued through exit faces), and on it.
    cage_flipped : bool
        The cage was inside out and its faces were flipped (``fix_orientation``).
    dtype : str
        The stored coordinates' dtype.
    split : str
        How faces of more than three corners were taken: ``split4``, ``fan``, ``bilinear`` or ``none``.
    cage_polygons : int
        The cage file's faces.
    quads : int
        Of them, bilinear quads.
    warnings : list of str
        The warnings the call gave, each once.
    """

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
    split: str = "none"
    cage_polygons: int = 0
    quads: int = 0
    warnings: list[str] = field(default_factory=list)

    def as_dict(self) -> dict:
        """The command's JSON document, ``gcdeform.bind/1``."""
        return dict(schema="gcdeform.bind/1", **{k: v for k, v in self.__dict__.items()})


Kind = Literal["green", "mvc"]
Scheme = Literal["bilinear", "split4", "fan"]


@outputs_together
def bind_file(mesh: PathLike, cage: PathLike, output: PathLike, *, kind: Kind = "green",
              exit_faces: Sequence[int] | Literal["auto"] | None = None, float32: bool = False,
              fix_orientation: bool = False, merge: bool = False, quads: Scheme | None = None, force: bool = True,
              memory: Memory = None, scheduler: object = None, events: Events | None = None) -> BindResult:
    """Bind every vertex of a mesh file to a cage file, and write the bind file.

    The coordinates are computed and written a chunk of points at a time: the
    file never has to fit in memory. A failed bind leaves no output.

    Parameters
    ----------
    mesh : path
        The mesh (OBJ, PLY, OFF, STL, glTF, or a ``.npy``/``.xyz`` point set).
    cage : path
        The cage: a closed, outward triangle or polygon mesh around the mesh (3D), or a polygon
        file (2D).
    output : path
        ``NAME.npz``, or ``NAME.zarr`` (a folder, or an fsspec URL such as
        ``s3://bucket/NAME.zarr``): a Zarr v3 store chunked by rows.
    kind : {"green", "mvc"}
        Green coordinates, or mean value coordinates (3D).
    exit_faces : sequence of int or "auto", optional
        The faces (edges in 2D) that points outside the cage leave through, or ``"auto"`` for
        each point's nearest; for a cage with polygons, triangles of the split, as
        ``info_file(..., faces=True)`` lists them. Without them, points outside are refused.
    float32 : bool
        Store the coordinates as float32 (computed in float64).
    fix_orientation : bool
        Flip an inside-out cage instead of refusing it.
    merge : bool
        Keep the file's positions where UV seams would split them.
    quads : {"bilinear", "split4", "fan"}, optional
        How cage faces of more than three corners are taken (:mod:`gcdeform.polygons`). The default
        is ``"bilinear"`` for a cage of triangles and quads (exact bilinear patches), else
        ``"split4"`` (around each face's centre); ``"split4"`` too with exit faces or ``kind="mvc"``.
    force : bool
        Replace an existing output (else refuse).
    memory : int or str, optional
        The memory budget (bytes or e.g. ``"2GB"``; default ``GCDEFORM_MEMORY`` or 1 GB).
    scheduler : str or distributed.Client, optional
        Run the chunks on a Dask cluster (:mod:`gcdeform.distributed`): an address, ``"local:N"``,
        or a ``distributed.Client``; default ``DASK_SCHEDULER_ADDRESS``. Writes a ``.zarr`` store
        only (its chunks are written by the workers).
    events : Events, optional
        Where warnings and progress go (default: nowhere).

    Returns
    -------
    BindResult

    Raises
    ------
    CageError
        For an unusable cage.
    PointsOutsideCageError
        For points outside the cage without exit faces.
    MeshIOError
        For an unreadable input or an output that cannot be written.

    See Also
    --------
    bind : the same in memory, arrays in, a :class:`Binding` out.

    Examples
    --------
    >>> import gcdeform, tempfile, os
    >>> from gcdeform.data import example
    >>> out = os.path.join(tempfile.mkdtemp(), "arm.npz")
    >>> r = gcdeform.bind_file(example("arm.obj"), example("arm_cage.obj"), out)
    >>> r.points, r.cage_vertices, r.cage_faces, r.exterior
    (2089, 58, 112, 0)
    """
    from .. import bindfile
    from ..budget import coordinate_rows, memory_budget
    from ..distributed import bind_to_store, scheduler_address
    from ..streaming import Locations, WriteBehind, bind_chunks

    run = Run(events)
    kind = parse_kinds([kind])[0]
    output = os.fspath(output)
    budget = memory_budget(memory)
    check_bind_name(output)
    address = scheduler_address(scheduler)
    if address is not None and not bindfile.is_store(output):
        raise OptionError(f"{output}: a bind on a Dask cluster writes a Zarr store (NAME.zarr, a shared path or URL "
                          "every worker reaches); an .npz is written by one process", reason="scheduler_npz")
    check_bind_output(output, [os.fspath(mesh), os.fspath(cage)], force)
    job = prepare(run, mesh, cage, kind=kind, exit_faces=exit_faces, fix_orientation=fix_orientation, merge=merge,
                  quads=quads)
    rest, pts = job.rest, job.points
    run.kernels(kernel_module(kind, rest.dim), scheduler=scheduler)
    binder = job.binder(exit_faces, np.float32 if float32 else np.float64, scheduler)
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
            w.finish(job.record(where, sources=True))
    except PointsOutsideCageError as e:
        raise e.about(job.mesh_path) from None
    finally:
        close()
    return BindResult(output=output, kind=kind, dim=rest.dim, points=int(len(pts)),
                      cage_vertices=int(len(rest.vertices)), cage_faces=int(len(rest.faces)),
                      exterior=int(where["exterior"].sum()), on_surface=int(where["on_surface"].sum()),
                      cage_flipped=bool(rest.flipped), dtype=str(binder.dtype), split=rest.scheme,
                      cage_polygons=rest.polygon_count, quads=rest.quad_count, warnings=run.warnings)


@dataclass
class DeformResult:
    """What :func:`deform_files` wrote; ``as_dict()`` is the command's JSON, ``gcdeform.deform/1``.

    Attributes
    ----------
    outputs : list of str
        The files written, one per pose in order (one for an animation).
    poses : list of str
        Each pose's label (see :class:`ApplyResult`).
    kind : str
        The coordinates: ``"green"`` or ``"mvc"``.
    points, exterior, on_surface : int
        The points deformed; of them, outside the cage and on it.
    cage_flipped : bool
        The cage was inside out and its faces were flipped.
    warnings : list of str
        The warnings the call gave, each once.
    """

    outputs: list[str]
    poses: list[str]
    kind: str
    points: int
    exterior: int
    on_surface: int
    cage_flipped: bool
    warnings: list[str] = field(default_factory=list)

    def as_dict(self) -> dict:
        """The command's JSON document, ``gcdeform.deform/1``."""
        return dict(schema="gcdeform.deform/1", **{k: v for k, v in self.__dict__.items() if k != "warnings"})


@outputs_together
def deform_files(mesh: PathLike, cage: PathLike, poses: Sequence[PathLike], output: PathLike, *,
                 kind: Kind = "green", exit_faces: Sequence[int] | Literal["auto"] | None = None,
                 frames: int | None = None, fps: float | None = None, float32: bool = False,
                 normals: str | None = None, frame_range: str | slice | None = None, up_axis: str | None = None,
                 meters_per_unit: float | None = None,
                 fix_orientation: bool = False, merge: bool = False, quads: Scheme | None = None,
                 force: bool = True, memory: Memory = None, scheduler: object = None,
                 events: Events | None = None) -> DeformResult:
    """Bind and apply in one pass: deform a mesh file by each deformed cage file.

    The coordinates are computed a chunk of points at a time, applied to every
    pose of a group, then dropped: they are never stored, so a mesh whose bind
    file would not fit on disk deforms in the memory budget. When the poses'
    positions do not fit in half the budget at once, the coordinates are
    computed again for each group of poses (computing them is as fast as
    reading them). The result equals :func:`bind_file` then
    :func:`apply_files`, to rounding.

    Parameters
    ----------
    mesh, cage : path
        As in :func:`bind_file`.
    poses, output : paths
        As in :func:`apply_files`.
    kind, exit_faces, fix_orientation, merge, quads, memory, scheduler, events
        As in :func:`bind_file`.
    frames, fps, float32, normals, frame_range, up_axis, meters_per_unit, force
        As in :func:`apply_files`.

    Returns
    -------
    DeformResult

    Examples
    --------
    >>> import gcdeform, tempfile, os
    >>> from gcdeform.data import example
    >>> out = os.path.join(tempfile.mkdtemp(), "posed.ply")
    >>> r = gcdeform.deform_files(example("arm.obj"), example("arm_cage.obj"), [example("arm_cage_pose1.obj")], out)
    >>> r.points, [os.path.basename(p) for p in r.outputs]
    (2089, ['posed.ply'])
    """
    from ..budget import coordinate_rows, memory_budget
    from ..streaming import Locations

    run = Run(events)
    early_folder_check(output)
    kind = parse_kinds([kind])[0]
    budget = memory_budget(memory)
    if fps is not None:
        check_fps(fps)
    CacheOptions(up_axis, meters_per_unit).checked()  # a bad option before any work
    job = prepare(run, mesh, cage, kind=kind, exit_faces=exit_faces, fix_orientation=fix_orientation, merge=merge,
                  quads=quads)
    rest, pts, d = job.rest, job.points, job.rest.dim
    plan = pose_plan(poses, output, rest, frames, [job.mesh_path, job.cage_path], force, frame_range, run.warn)
    fps = check_fps(fps if fps is not None else plan.poses.fps or 24.0)  # the animation's own, if it gives one
    options = CacheOptions(up_axis, meters_per_unit).checked(plan.poses.up_axis, plan.poses.meters_per_unit)
    stack = plan.stack
    binder = job.binder(exit_faces, scheduler=scheduler)
    where, n = Locations(len(pts)), len(pts)
    attrs = job.record(where)  # what the outputs carry
    normals = normals_mode(normals, attrs)
    check_memory(plan.spans, n, budget, normals)
    run.kernels(kernel_module(kind, d), "apply", *([kernel_module(kind, d, gradients=True)]
                                                    if normals == "jacobian" else []), scheduler=scheduler)
    groups = pose_groups(budget, len(stack), n, d, normal_count(attrs, normals))
    update, close = run.progress(n * len(groups), "deform")
    try:
        with contextlib.ExitStack() as ctx:
            client, task_budget = cluster(ctx, scheduler, budget)
            rows = coordinate_rows(task_budget, binder.columns, binder.dtype.itemsize)
            if client is None:
                rows = binder.reserve(rows, n)
            anim = None if plan.spans is None else ctx.enter_context(
                Animations(run, plan.spans, fps, normals, options,
                           jacobian_rows(budget, max(g1 - g0 for g0, g1 in groups))))
            for gi, (g0, g1) in enumerate(groups):
                pos = pose_positions(client, ("mesh", pts), n, rest, stack[g0:g1], rows, binder=binder, where=where,
                                     progress=lambda e, gi=gi: update(gi * n + e))
                b = job.record(where)  # the points' places, filled by the first group
                b.mesh_source = job.mesh_path
                if anim is not None:
                    anim.write(b, g0, pos, stack[g0:g1])
                else:
                    write_poses(run, plan.names[g0:g1], pos, b, float32, stack[g0:g1], normals,
                                jacobian_rows(budget, g1 - g0))
    except PointsOutsideCageError as e:
        raise e.about(job.mesh_path) from None
    finally:
        close()
    return DeformResult(outputs=plan.names, poses=plan.labels, kind=kind, points=int(n),
                        exterior=int(where["exterior"].sum()), on_surface=int(where["on_surface"].sum()),
                        cage_flipped=bool(rest.flipped), warnings=run.warnings)
