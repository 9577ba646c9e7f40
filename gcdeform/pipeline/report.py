"""``report``: the distortion of each pose from the Jacobians, its gates, per-vertex data, heatmaps
and plots."""

from __future__ import annotations

import contextlib
import functools
import os
from dataclasses import dataclass, field

import numpy as np

from ..errors import OptionError
from ._inputs import RestCage, kernel_module, load_bind, read_poses, with_z
from ._outputs import check_outputs, early_folder_check, output_names, require_extension
from ._posed import output_faces
from ._run import Run, cluster, outputs_together
from .apply import pose_groups, pose_positions


@dataclass
class GateFailure:
    """A report gate a pose did not pass."""

    cage: str
    gate: str  # "max_distortion" | "no_inversions"
    value: float  # the pose's maximum conformal distortion, or its inverted vertex count
    threshold: float  # the gate's limit (0 inverted vertices for no_inversions)

    def __str__(self):
        if self.gate == "max_distortion":
            return f"{self.cage}: maximum conformal distortion {self.value:.6g} exceeds {self.threshold:g}"
        return f"{self.cage}: {int(self.value)} inverted vertex(es) (det DF <= 0)"


@dataclass
class ReportResult:
    """The distortion report of :func:`report_files`: ``doc`` is its JSON (``gcdeform.report/1``)."""

    doc: dict
    outputs: list
    gate_failures: list
    warnings: list = field(default_factory=list)

    @property
    def passed(self):
        return not self.gate_failures

    def as_dict(self):
        return self.doc


def _gate_failures(summaries, max_distortion, no_inversions):
    out = []
    for s in summaries:
        if s["gates"]["max_distortion"] is False:
            out.append(GateFailure(s["cage"], "max_distortion", s["metrics"]["conformal"]["max"], max_distortion))
        if s["gates"]["no_inversions"] is False:
            out.append(GateFailure(s["cage"], "no_inversions", s["inverted"], 0))
    return out


@outputs_together
def report_files(coords, cages, *, per_vertex=None, heatmap=None, metric="conformal", vmin=None, vmax=None,
                 plot=None, max_distortion=None, no_inversions=False, force=True, memory=None, scheduler=None,
                 events=None):
    """Distortion of the deformation by each deformed cage file in ``cages``, for the bind file ``coords``.

    per_vertex     : write per-vertex data (.npz): jacobian, singular_values and each metric
    heatmap        : write the deformed mesh coloured by ``metric`` (.ply); a pattern for several cages
    vmin, vmax     : the colour range (default: the data's minimum and 99th percentile)
    plot           : write a picture of ``metric`` (.png): histograms, or a per-pose summary for many poses
    max_distortion : gate: fails where a pose's maximum conformal distortion exceeds it
    no_inversions  : gate: fails where a pose inverts any vertex (det DF <= 0)
    memory         : the memory budget (bytes or e.g. ``"2GB"``; default ``GCDEFORM_MEMORY`` or 1 GB)
    scheduler      : run the chunks on a Dask cluster (see :func:`bind_file`)

    Poses go in groups, the Jacobians of a group chunk by chunk of points;
    each pose's statistics are exact (computed from all its points once the
    group is done), and the per-vertex data are written group by group.
    ``heatmap`` and ``plot`` keep the chosen metric of every point and pose
    (8 K N bytes, on top of the budget): the colour range and the pictures
    need all of it.
    Returns a :class:`ReportResult`; ``gate_failures`` lists the failed gates
    (the JSON's ``gates`` booleans are true where a gate passed).
    """
    from ..analysis import plots
    from ..analysis import report as rp
    from ..budget import chunk_rows, memory_budget, pose_group, ranges
    from ..distributed import distortion
    from ..io import atomic_write, write_mesh
    from ..io.npzstream import NpzStreamWriter
    from ..streaming import distortion_chunks

    run = Run(events)
    if metric not in rp.METRICS:
        raise OptionError(f"unknown metric {metric!r}; choose from {', '.join(rp.METRICS)}")
    if vmin is not None and vmax is not None and not vmin < vmax:
        raise OptionError(f"the colour range start {vmin} must be below its end {vmax}", reason="vrange")
    cages = [os.fspath(c) for c in cages]
    if not cages:
        raise OptionError("no deformed cages given")
    for name in (per_vertex, heatmap, plot):
        early_folder_check(name)
    budget = memory_budget(memory)
    require_extension(plot, ".png", "the plot")
    require_extension(per_vertex, ".npz", "per-vertex data")
    b = load_bind(run, coords)
    rest = RestCage.of_bind(b)
    stack, stems, labels = read_poses(cages, rest)
    heat_names = output_names(heatmap, stems, len(stack) > 1) if heatmap else []
    outputs = heat_names + [os.fspath(x) for x in (per_vertex, plot) if x]
    check_outputs(outputs, [coords, *cages], force)
    run.kernels(kernel_module(b.kind, b.dim, gradients=True), f"svd3._kernel{b.dim}",  # this dimension's only
                scheduler=scheduler)
    n, k_poses, d = b.points, len(stack), b.dim
    pts = np.ascontiguousarray(b.mesh_vertices[:, :d])
    has_faces = len(b.mesh_faces) > 0
    weights = rp.vertex_areas(b.mesh_vertices, b.mesh_faces, relative=True) if has_faces else None
    # per point and pose: the metrics and singular values, and with per-vertex data the Jacobian
    per_point = 8 * (len(rp.METRICS) + d + (d * d if per_vertex else 0))
    group = pose_group(budget, n * per_point)
    kept = np.empty((k_poses, n)) if (plot or heatmap) else None  # the pictures' metric, every pose
    summaries = []
    update, close = run.progress(n * k_poses, "report")
    try:
        with contextlib.ExitStack() as ctx:
            client, task_budget = cluster(ctx, scheduler, budget)
            rows = chunk_rows(task_budget, group * per_point * 4)  # a chunk's Jacobians, metrics, kernel scratch
            pv = None
            if per_vertex:
                pv = ctx.enter_context(NpzStreamWriter(ctx.enter_context(atomic_write(per_vertex))))
            for g0, g1 in ranges(k_poses, group):
                run_chunks = distortion_chunks if client is None else functools.partial(distortion, client)
                m = run_chunks(b.kind, pts, b.cage_vertices, b.cage_faces, stack[g0:g1], rows,
                               exit_face=b.extra.get("exit_face"), on_surface=b.extra.get("on_surface"),
                               keep_jacobians=bool(per_vertex), split=b.split,
                               progress=lambda e, g0=g0, g1=g1: update(g0 * n + (g1 - g0) * e))
                for k in range(g0, g1):
                    summaries.append(rp.cage_summary(labels[k], k, {x: m[x][k - g0] for x in rp.METRICS}, weights,
                                                     max_distortion, no_inversions))
                if kept is not None:
                    kept[g0:g1] = m[metric]
                if pv is not None:
                    _write_per_vertex(pv, m, g0, k_poses, n, d)
            if pv is not None:
                pv.put("cages", np.array(labels, dtype=np.str_))
    finally:
        close()
    doc = dict(schema=rp.SCHEMA, coords=os.fspath(coords), points=int(n),
               exterior=int(b.extra.get("exterior", np.zeros(0, bool)).sum()),
               on_surface=int(b.extra.get("on_surface", np.zeros(0, bool)).sum()),
               weighting="vertex-area" if has_faces else "uniform", cages=summaries)
    if heatmap:
        lo = float(np.nanmin(kept)) if vmin is None else vmin
        hi = float(np.nanquantile(kept, 0.99)) if vmax is None else vmax
        doc["heatmap"] = dict(metric=metric, vmin=lo, vmax=hi, files=heat_names)
        rows_c = chunk_rows(budget, (b.phi.shape[1] + b.psi.shape[1]) * b.phi.dtype.itemsize)
        faces = output_faces(b)
        for g0, g1 in pose_groups(budget, k_poses, n, d):
            pos = with_z(pose_positions(None, ("bind", b), n, rest, stack[g0:g1], rows_c, dtype=b.phi.dtype),
                          b.mesh_vertices)
            for k in range(g0, g1):
                run.warn(write_mesh(heat_names[k], pos[k - g0], faces=faces,
                                    colors=plots.colormap(kept[k], lo, hi), quality=kept[k]))
    if plot:
        with atomic_write(plot, "wb") as fh:
            plots.plot_report(fh, labels, list(kept), weights, metric,
                              threshold=max_distortion if metric == "conformal" else None)
    return ReportResult(doc=doc, outputs=outputs, gate_failures=_gate_failures(summaries, max_distortion,
                                                                               no_inversions),
                        warnings=run.warnings)


def _write_per_vertex(writer, m, g0, k_poses, n, d):
    """One pose group's per-vertex data into the per-vertex .npz: members (K, n, ...), or (n, ...) for one pose."""
    for key, v in m.items():
        if g0 == 0:
            writer.create(key, ((k_poses,) if k_poses > 1 else ()) + v.shape[1:], v.dtype)
        writer.write_rows(key, g0, v if k_poses > 1 else v[0])
