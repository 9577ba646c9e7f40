"""``apply``: a bind file's coordinates times each pose, a group of poses per read of the coordinates."""

from __future__ import annotations

import contextlib
import os
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from .._typing import Memory, PathLike
from ..errors import OptionError
from ._animations import Animations, CacheOptions, check_fps, check_memory
from ._inputs import RestCage, kernel_module, load_bind, read_poses
from ._outputs import check_outputs, early_folder_check, output_names, writable_formats
from ._posed import normals_mode, write_poses
from ._run import Events, Run, cluster, outputs_together


@dataclass
class ApplyResult:
    """What :func:`apply_files` wrote.

    Attributes
    ----------
    outputs : list of str
        The files written, one per pose in order (one for an animation).
    poses : list of str
        Each pose's label: its file, ``FILE[k]`` for a stack's poses, ``frame i`` for frames.
    warnings : list of str
        The warnings the call gave, each once.
    """

    outputs: list[str]
    poses: list[str]
    warnings: list[str] = field(default_factory=list)

    def as_dict(self) -> dict:
        """The command's JSON document, ``gcdeform.apply/1``."""
        return dict(schema="gcdeform.apply/1", outputs=self.outputs, poses=self.poses)


@dataclass
class PosePlan:
    """The poses of apply/deform and where they go: the (K,V,d) stack, a label per pose, the output names
    and, when the poses go into animation files, the poses each holds; what the cage animations among the
    inputs state (:class:`~gcdeform.pipeline._inputs.PoseFiles`)."""

    stack: np.ndarray
    labels: list[str]
    names: list[str]
    spans: list | None
    poses: object = None


def pose_plan(poses, output, rest, frames, inputs, force, frame_range=None, warn=None):
    """The :class:`PosePlan` of apply/deform (output names checked) from the cage files, matched against
    ``rest`` (a :class:`RestCage`)."""
    from ..poses import interpolate_frames
    from ._animations import animation_spans, is_animation

    poses = [os.fspath(c) for c in poses]
    if not poses:
        raise OptionError("no deformed cages given")
    output = os.fspath(output)
    files = read_poses(poses, rest, frame_range, detail=True, warn=warn)
    stack, stems, labels, sources = files.stack, files.stems, files.labels, files.sources
    if frames is not None:
        if int(frames) < 2:
            raise OptionError(f"frames must be at least 2, got {frames}")
        if len(stack) < 2:
            raise OptionError("frames need at least two cages to interpolate between")
        if "{stem}" in output and "{index" not in output:
            raise OptionError(f"{output}: frames need {{index}} in the output pattern, or one animation file "
                              "named without a pattern")
        stack = interpolate_frames(stack, int(frames))
        stems, sources = [f"frame{i}" for i in range(len(stack))], [0] * len(stack)
        labels = [f"frame {i}" for i in range(len(stack))]
    spans = None
    if is_animation(output, len(stack), frames):
        spans = animation_spans(output, stems, sources)  # one file each: every frame of the run, or of one input
        names = [sp.name for sp in spans]
    else:
        names = output_names(output, stems, len(stack) > 1 or frames is not None)
    check_outputs(names, [*inputs, *poses], force)
    writable_formats(names)  # before any work: a deform would otherwise fail after its first pose group
    if frames is not None:
        files.fps = None  # interpolated frames have no rate of their own
    return PosePlan(stack, labels, names, spans, files)


def pose_groups(budget, k, n, d, normals=0):
    """(start, stop) of the pose groups: each group's positions ((n, d) float64 per pose, twice) and
    ``normals`` moved normals ((3,) float64 per pose, twice) in half the budget."""
    from ..budget import pose_group, ranges

    return ranges(k, pose_group(budget, 2 * (n * d + 3 * normals) * 8))


def normal_count(b, normals):
    """How many normals a pose moves (at most one per corner or vertex), for the pose groups' sizes."""
    if normals != "jacobian":
        return 0
    return len(b.extra["mesh_corner_vn"]) if "mesh_corner_vn" in b.extra else len(b.mesh_vertices)


def jacobian_rows(budget, poses):
    """Points per chunk of the normals' Jacobians: (K, c, 3, 3) float64 and the kernels' scratch."""
    from ..budget import chunk_rows

    return chunk_rows(budget, 4 * 9 * 8 * poses)


def stored_chunks(b, rows):
    """``(start, stop, phi, psi)`` chunks of a bind's coordinates, read into two reused buffers."""
    from ..budget import ranges

    n, (nv, nt) = b.points, (b.phi.shape[1], b.psi.shape[1])
    rows = b.whole_chunks(rows)
    bufs = (np.empty((min(rows, n), nv), dtype=b.phi.dtype), np.empty((min(rows, n), nt), dtype=b.psi.dtype))
    for s, e in ranges(n, rows):
        phi, psi = b.rows(s, e, out=(bufs[0][:e - s], bufs[1][:e - s]), finite=False)  # the positions are checked
        yield s, e, phi, psi


def pose_positions(client, source, n, rest, stack, rows, *, dtype=np.float64, binder=None, where=None,
               progress=None):
    """One pose group's positions (K, n, d), here or on a cluster, from ``source``:
    ``("bind", bind)`` (stored coordinates) or ``("mesh", points)`` with ``binder`` (computed, ``where`` filled);
    ``rest`` the rest cage (:class:`RestCage`)."""
    from .. import distributed, streaming
    from ..constants import PLAIN_MAX_WORDS
    from ..plain import small

    args = (n, rest.vertices, stack, rest.faces)
    words = n * (len(rest.vertices) + len(rest.faces))  # the coordinates (about: a split's centres aside)
    plain = small(words, PLAIN_MAX_WORDS)  # a small job: numpy's product and checksums, nothing compiled
    if client is not None:
        spec = ("bind", shared_path(source[1].path)) if source[0] == "bind" else source
        return distributed.positions(client, spec, *args, rows, dtype=dtype, where=where, binder=binder,
                                     progress=progress, split=rest.split)
    if source[0] == "bind":
        from ..constants import APPLY_SPAN_BYTES, ROT64_MIN_ROW_BYTES
        from ..deformation import ROW_KERNEL_COLUMNS
        from ..plain import thread_count

        b, span = source[1], source[1].span_rows
        if span:  # whole checksummed chunks, about APPLY_SPAN_BYTES of them
            span *= max(1, APPLY_SPAN_BYTES // (span * (b.phi.shape[1] + b.psi.shape[1]) * b.phi.dtype.itemsize))
        # every thread's span within what the budget gives one chunk, and few columns (the row kernel)
        if span and span * thread_count() <= rows and len(stack) * stack.shape[2] <= ROW_KERNEL_COLUMNS:
            # checksummed chunks, each read, checked and multiplied by one thread while in cache; with
            # ROT64s and rows wide enough, checked by the product's own pass (the CRC-32C pass costs ~25%)
            rot = b.rot64_checked and (b.phi.shape[1] + b.psi.shape[1]) * b.phi.dtype.itemsize >= ROT64_MIN_ROW_BYTES
            return streaming.positions_read(lambda s, e, bufs: b.rows(s, e, out=bufs, finite=False, verify=not rot),
                                            n, (b.phi.shape[1], b.psi.shape[1]), span, *args[1:], dtype=dtype,
                                            split=rest.split, explain=b.check_finite,
                                            verify=b.check_rot64 if rot else None, chunk_rows=b.span_rows,
                                            plain=plain)
        chunks = stored_chunks(b, rows)
    else:
        chunks = streaming.bind_chunks(binder, source[1], rows, where, progress=progress)
    return streaming.positions(chunks, *args, dtype=dtype, split=rest.split,
                               explain=b.check_finite if source[0] == "bind" else None, plain=plain)


def shared_path(path):
    """A bind's path as workers must open it: absolute, unless it is a URL."""
    return path if "://" in path else os.path.abspath(path)


@outputs_together
def apply_files(bind: PathLike, poses: Sequence[PathLike], output: PathLike, *, frames: int | None = None,
                fps: float | None = None, float32: bool = False, normals: str | None = None,
                frame_range: str | slice | None = None, up_axis: str | None = None,
                meters_per_unit: float | None = None,
                force: bool = True, memory: Memory = None, scheduler: object = None,
                events: Events | None = None) -> ApplyResult:
    """Deform the mesh of a bind file by each deformed cage file: one output per pose.

    Parameters
    ----------
    bind : path
        The bind file (``.npz`` or ``.zarr``) that :func:`bind_file` wrote.
    poses : sequence of paths
        Deformed cage files, each with the rest cage's vertices in its order (a ``.npy`` stack
        (K, V, d) gives K poses).
    output : path
        One output path, or with several poses a pattern with ``{stem}`` and/or ``{index}``
        (format spec allowed, e.g. ``f{index:04d}.ply``). With several poses (or ``frames``), one
        ``.glb`` name without a pattern is one animated file: a morph target per frame and a
        weights channel stepping through them at ``fps``. A point cache, ``.pc2``, ``.mdd`` or a
        USD stage (``.usd``, ``.usdc``, ``.usda``, with the ``usd`` extra), holds every pose as a
        frame (with ``{stem}``, one file per input); see :mod:`gcdeform.io.cache`.
    frames : int, optional
        Write this many frames evenly spaced along the linear path through the poses.
    fps : float, optional
        The animation's frames per second. Default: the rate of the cage animations given as poses,
        where they state one and agree (MDD, USD, glTF; divided by a frame range's step), else 24.
    frame_range : str or slice, optional
        ``"A:B[:STEP]"``: which frames of each point-cache or animation pose file (counted from 0,
        B excluded, as a Python slice).
    up_axis, meters_per_unit : optional
        What a USD output states of its space (``"Y"`` or ``"Z"``; the length of a unit in metres).
        Default: a USD cage animation's, else ``"Y"`` and 1.
    float32 : bool
        Write float32 positions.
    normals : {"jacobian", "recompute", "keep", "drop"}, optional
        ``"jacobian"`` (the default when the bound mesh has normals: each moved by the map,
        ``cof(J) n`` normalised, so hard edges stay hard), ``"recompute"`` (area-weighted from the
        written positions; the default otherwise, for the formats that store normals), ``"keep"``
        (written unchanged) or ``"drop"``.
    force : bool
        Replace existing outputs (else refuse).
    memory : int or str, optional
        The memory budget (bytes or e.g. ``"2GB"``; default ``GCDEFORM_MEMORY`` or 1 GB).
    scheduler : str or distributed.Client, optional
        Run the chunks on a Dask cluster (see :func:`bind_file`); the workers read the bind file,
        which must be on a path (or URL) they reach.
    events : Events, optional
        Where warnings and progress go (default: nowhere).

    Returns
    -------
    ApplyResult
        The outputs written, one per pose, in order.

    Notes
    -----
    The coordinates are read a chunk of rows at a time (never the whole matrix) and applied to a
    group of poses with one product per chunk; a group is as many poses as the budget holds the
    positions of, so the coordinates are read once per group. Each output is written atomically as
    its group completes (a point cache: its frames appended group by group); a failed call leaves
    none.

    Examples
    --------
    >>> import gcdeform, tempfile, os
    >>> from gcdeform.data import example
    >>> d = tempfile.mkdtemp()
    >>> b = gcdeform.bind_file(example("arm.obj"), example("arm_cage.obj"), os.path.join(d, "arm.npz"))
    >>> r = gcdeform.apply_files(b.output, [example("arm_cage_pose1.obj")], os.path.join(d, "posed.obj"))
    >>> [os.path.basename(p) for p in r.outputs]
    ['posed.obj']
    """
    from ..budget import chunk_rows, memory_budget

    run = Run(events)
    early_folder_check(output)
    budget = memory_budget(memory)
    if fps is not None:
        check_fps(fps)
    CacheOptions(up_axis, meters_per_unit).checked()  # a bad option before any work
    b = load_bind(bind)
    normals = normals_mode(normals, b)
    rest = RestCage.of_bind(b)
    plan = pose_plan(poses, output, rest, frames, [bind], force, frame_range, run.warn)
    fps = check_fps(fps if fps is not None else plan.poses.fps or 24.0)  # the animation's own, if it gives one
    options = CacheOptions(up_axis, meters_per_unit).checked(plan.poses.up_axis, plan.poses.meters_per_unit)
    run.kernels("apply", *([kernel_module(b.kind, b.dim, gradients=True)] if normals == "jacobian" else []),
                scheduler=scheduler)
    n, d, stack = b.points, b.dim, plan.stack
    check_memory(plan.spans, n, budget, normals)
    update, close = run.progress(len(stack), "apply", unit="pose")
    try:
        with contextlib.ExitStack() as ctx:
            client, task_budget = cluster(ctx, scheduler, budget)
            rows = chunk_rows(task_budget, (b.phi.shape[1] + b.psi.shape[1]) * b.phi.dtype.itemsize)
            groups = pose_groups(budget, len(stack), n, d, normal_count(b, normals))
            anim = None if plan.spans is None else ctx.enter_context(
                Animations(run, plan.spans, fps, normals, options,
                           jacobian_rows(budget, max(g1 - g0 for g0, g1 in groups))))
            for g0, g1 in groups:
                pos = pose_positions(client, ("bind", b), n, rest, stack[g0:g1], rows, dtype=b.phi.dtype)
                if anim is not None:
                    anim.write(b, g0, pos, stack[g0:g1])
                else:
                    write_poses(run, plan.names[g0:g1], pos, b, float32, stack[g0:g1], normals,
                                jacobian_rows(budget, g1 - g0))
                update(g1)
    finally:
        close()
    return ApplyResult(outputs=plan.names, poses=plan.labels, warnings=run.warnings)
