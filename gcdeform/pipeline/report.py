"""``report``: the distortion of each pose from the Jacobians, its gates, per-vertex data, heatmaps
and plots."""

from __future__ import annotations

import contextlib
import functools
import os
import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from .._typing import Memory, PathLike
from ..analysis.gates import parse_gate
from ..errors import OptionError
from ._inputs import RestCage, kernel_module, load_bind, read_poses, with_z
from ._outputs import check_outputs, early_folder_check, output_names, require_extension
from ._posed import output_faces
from ._run import Events, Run, cluster, outputs_together
from .apply import pose_groups, pose_positions


@dataclass
class GateFailure:
    """A report gate that a pose did not pass.

    Attributes
    ----------
    cage : str
        The pose's label.
    gate : str
        The gate: ``"max_distortion"`` or ``"no_inversions"`` (the flags), else its text
        (:mod:`gcdeform.analysis.gates`, e.g. ``"conformal.p95<=1.5"``).
    value : float or None
        The pose's value of the gate's statistic (None: none could be computed).
    threshold : float
        The gate's limit (0 inverted vertices for ``no_inversions``).
    """

    cage: str
    gate: str
    value: float | None
    threshold: float

    def __str__(self) -> str:
        if self.gate == "max_distortion":
            return f"{self.cage}: maximum conformal distortion {self.value:.6g} exceeds {self.threshold:g}"
        if self.gate == "no_inversions":
            return f"{self.cage}: {int(self.value or 0)} inverted vertex(es) (det DF <= 0)"
        shown = "no value (every point left out)" if self.value is None else f"{self.value:.6g}"
        return f"{self.cage}: {self.gate} fails: {shown} against {self.threshold:g}"


@dataclass
class ReportResult:
    """The distortion report of :func:`report_files` or :meth:`Binding.report`.

    Attributes
    ----------
    doc : dict
        The JSON document ``gcdeform.report/1``: per pose (``cages``), each metric's statistics.
    outputs : list of str
        The files written (heatmaps, per-vertex data, plot).
    gate_failures : list of GateFailure
        The gates that failed (the JSON's ``gates`` booleans are true where a gate passed).
    warnings : list of str
        The warnings the call gave, each once.
    """

    doc: dict
    outputs: list[str]
    gate_failures: list[GateFailure]
    warnings: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        """Whether every gate passed."""
        return not self.gate_failures

    def as_dict(self) -> dict:
        """The command's JSON document, ``gcdeform.report/1``."""
        return self.doc


def gate_failures(summaries):
    """The :class:`GateFailure` of each failed check of each pose summary
    (:func:`gcdeform.analysis.report.cage_summary`)."""
    return [GateFailure(s["cage"], c["flag"] or c["gate"], c["value"], c["threshold"])
            for s in summaries for c in s["checks"] if not c["passed"]]


def write_junit(path, xml_bytes: bytes) -> None:
    """Write a JUnit document (:func:`gcdeform.analysis.junit.junit_xml`) atomically, as every gcdeform
    output: in place with the current output batch's other outputs; on any exception nothing is, and an
    existing file is kept. ``TypeError`` if ``xml_bytes`` is not bytes; :class:`MeshIOError` if the folder
    is missing or cannot be written.

    >>> import os, tempfile
    >>> from gcdeform.analysis.junit import junit_xml
    >>> with tempfile.TemporaryDirectory() as d:
    ...     write_junit(os.path.join(d, "gates.xml"), junit_xml("gcdeform.report", [], time=0.0))
    ...     os.listdir(d)
    ['gates.xml']
    """
    from ..io.atomic import atomic_write

    if not isinstance(xml_bytes, (bytes, bytearray, memoryview)):
        raise TypeError(f"write_junit wants the document's bytes, got {type(xml_bytes).__name__}")
    with atomic_write(path, "wb") as fh:
        fh.write(xml_bytes)


def write_gate_junit(path, command, summaries, seconds, inputs):
    """The gates of a run as JUnit XML (:mod:`gcdeform.analysis.junit`): one testsuite, ``gcdeform.COMMAND``,
    one testcase per (cage, gate), named by the gate, its classname the cage's label; a failure's message the line
    the command prints on stderr; the suite's properties the command line, the version and each input's
    size and SHA-256 (files up to 64 MB; a bigger one by its size and modification time)."""
    import datetime
    import hashlib
    import platform
    import shlex
    import sys

    from .. import __version__
    from ..analysis.junit import Case, iso_timestamp, junit_xml

    cases = []
    for s in summaries:
        for c in s["checks"]:
            f = GateFailure(s["cage"], c["flag"] or c["gate"], c["value"], c["threshold"])
            text = None if c["passed"] else f"gate failed ({c['gate']}): {f}"
            # the classname's dots are a hierarchy to CI viewers: the cage's (file extensions) become _
            cases.append(Case(classname=f"gcdeform.{command}.{s['cage'].replace('.', '_')}", name=c["gate"], time=0.0,
                              failure=text if c["value"] is not None else None,
                              error=text if c["value"] is None else None,
                              properties=dict(value=c["value"], threshold=c["threshold"])))
    props = {"command": shlex.join(sys.argv), "gcdeform": __version__}
    for i, p in enumerate(inputs):
        p = os.fspath(p)
        if os.path.isfile(p) and os.path.getsize(p) <= 64 * 2**20:
            with open(p, "rb") as fh:
                props[f"input {i}"] = f"{p} sha256:{hashlib.file_digest(fh, 'sha256').hexdigest()}"
        elif os.path.exists(p):
            st = os.stat(p)
            when = iso_timestamp(datetime.datetime.fromtimestamp(st.st_mtime, datetime.timezone.utc))
            props[f"input {i}"] = f"{p} {st.st_size} bytes, modified {when}"
    write_junit(path, junit_xml(f"gcdeform.{command}", cases, time=seconds, properties=props,
                                timestamp=iso_timestamp(), hostname=platform.node()))


def report_doc(source, b, summaries):
    """The ``gcdeform.report/1`` document of a bind (:class:`gcdeform.bindfile.Bind`) and its poses'
    summaries (:func:`gcdeform.analysis.report.cage_summary`)."""
    from ..analysis import report as rp

    return dict(schema=rp.SCHEMA, coords=source, points=int(b.points),
                exterior=int(b.extra.get("exterior", np.zeros(0, bool)).sum()),
                on_surface=int(b.extra.get("on_surface", np.zeros(0, bool)).sum()),
                weighting="vertex-area" if len(b.mesh_faces) else "uniform", cages=summaries)


def report_document(b, stack, labels, *, max_distortion=None, no_inversions=False, gates=(), rows, plain=None):
    """The report of poses ``stack`` (K, V, d) of a bind held in memory, as a :class:`ReportResult`
    (:meth:`gcdeform.Binding.report`)."""
    from ..analysis import report as rp
    from ..streaming import distortion_chunks

    pts = np.ascontiguousarray(b.mesh_vertices[:, :b.dim])
    weights = rp.vertex_areas(b.mesh_vertices, b.mesh_faces, relative=True) if len(b.mesh_faces) else None
    m = distortion_chunks(b.kind, pts, b.cage_vertices, b.cage_faces, stack, rows,
                          exit_face=b.extra.get("exit_face"), on_surface=b.extra.get("on_surface"), split=b.split,
                          plain=plain)
    gates = [parse_gate(g) for g in gates]
    summaries = [rp.cage_summary(labels[k], k, {x: m[x][k] for x in rp.METRICS}, weights, max_distortion,
                                 no_inversions, gates) for k in range(len(stack))]
    return ReportResult(doc=report_doc(b.path or "(in memory)", b, summaries), outputs=[],
                        gate_failures=gate_failures(summaries))


@outputs_together
def report_files(bind: PathLike, poses: Sequence[PathLike], *, per_vertex: PathLike | None = None,
                 heatmap: PathLike | None = None, metric: str = "conformal", vmin: float | None = None,
                 vmax: float | None = None, plot: PathLike | None = None, max_distortion: float | None = None,
                 no_inversions: bool = False, gates: Sequence[str] = (), junit: PathLike | None = None,
                 frame_range: str | slice | None = None, force: bool = True, memory: Memory = None,
                 scheduler: object = None, events: Events | None = None) -> ReportResult:
    """The distortion of the deformation by each deformed cage file, for a bind file.

    At each bound point, the Jacobian DF of the deformation and its signed
    singular values give the metrics of :data:`gcdeform.analysis.report.METRICS`
    (conformal, isometric, area/volume, det); each pose's statistics are
    exact, weighted by vertex area on a mesh.

    Parameters
    ----------
    bind : path
        The bind file.
    poses : sequence of paths
        Deformed cage files (as in :func:`apply_files`).
    per_vertex : path, optional
        Write per-vertex data (``.npz``): the Jacobian, the singular values and each metric.
    heatmap : path, optional
        Write the deformed mesh coloured by ``metric`` (``.ply``); a pattern for several poses.
    metric : str
        The metric of the heatmap and the plot.
    vmin, vmax : float, optional
        The colour range (default: the data's minimum and 99th percentile).
    plot : path, optional
        Write a picture of ``metric`` (``.png``): histograms, or a per-pose summary for many poses.
    max_distortion : float, optional
        Gate: fails where a pose's maximum conformal distortion exceeds it.
    no_inversions : bool
        Gate: fails where a pose inverts any vertex (det DF <= 0).
    gates : sequence of str
        More gates, each ``METRIC.STAT OP NUMBER`` (:mod:`gcdeform.analysis.gates`), e.g.
        ``"conformal.p95<=1.5"``, ``"det.min>0"``, ``"inverted.fraction<=0.001"``. The two above
        are spellings of ``conformal.max<=X`` and ``inverted.count<=0``.
    junit : path, optional
        Write the gates as JUnit XML (``.xml``): a testcase per (pose, gate), failed or passed
        (:func:`write_gate_junit`); written when gates fail too.
    frame_range, force, memory, scheduler, events
        As in :func:`apply_files`.

    Returns
    -------
    ReportResult
        ``ok`` is False when a gate failed; ``gate_failures`` lists them.

    Notes
    -----
    Poses go in groups, the Jacobians of a group chunk by chunk of points, and
    the per-vertex data are written group by group. ``heatmap`` and ``plot``
    keep the chosen metric of every point and pose (8 K N bytes, on top of the
    budget): the colour range and the pictures need all of it.

    Examples
    --------
    >>> import gcdeform, tempfile, os
    >>> from gcdeform.data import example
    >>> b = gcdeform.bind_file(example("arm.obj"), example("arm_cage.obj"), os.path.join(tempfile.mkdtemp(), "a.npz"))
    >>> r = gcdeform.report_files(b.output, [example("arm_cage_pose1.obj")], max_distortion=1.2)
    >>> r.ok, [(f.gate, f.threshold) for f in r.gate_failures]
    (False, [('max_distortion', 1.2)])
    """
    from ..analysis import plots
    from ..analysis import report as rp
    from ..bindfile.npz_writer import NpzStreamWriter
    from ..budget import chunk_rows, memory_budget, pose_group, ranges
    from ..distributed import distortion
    from ..io import atomic_write, write_mesh
    from ..streaming import distortion_chunks

    run, started = Run(events), time.perf_counter()
    gates = [parse_gate(g) for g in gates]  # a bad one before any work
    if metric not in rp.METRICS:
        raise OptionError(f"unknown metric {metric!r}; choose from {', '.join(rp.METRICS)}")
    if vmin is not None and vmax is not None and not vmin < vmax:
        raise OptionError(f"the colour range start {vmin} must be below its end {vmax}", reason="vrange")
    poses = [os.fspath(c) for c in poses]
    if not poses:
        raise OptionError("no deformed cages given")
    for name in (per_vertex, heatmap, plot, junit):
        early_folder_check(name)
    if plot or heatmap:  # before any work, not after it
        from ..analysis.plots import require_matplotlib

        require_matplotlib()
    budget = memory_budget(memory)
    require_extension(plot, ".png", "the plot")
    require_extension(per_vertex, ".npz", "per-vertex data")
    require_extension(junit, ".xml", "the JUnit report")
    b = load_bind(bind)
    rest = RestCage.of_bind(b)
    stack, stems, labels = read_poses(poses, rest, frame_range, warn=run.warn)
    heat_names = output_names(heatmap, stems, len(stack) > 1) if heatmap else []
    outputs = heat_names + [os.fspath(x) for x in (per_vertex, plot, junit) if x]
    check_outputs(outputs, [bind, *poses], force)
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
                                                     max_distortion, no_inversions, gates))
                if kept is not None:
                    kept[g0:g1] = m[metric]
                if pv is not None:
                    _write_per_vertex(pv, m, g0, k_poses, n, d)
            if pv is not None:
                pv.put("cages", np.array(labels, dtype=np.str_))
    finally:
        close()
    doc = report_doc(os.fspath(bind), b, summaries)
    if kept is not None:  # the pictures: every pose's metric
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
    if junit:
        write_gate_junit(junit, "report", summaries, time.perf_counter() - started, [bind, *poses])
    return ReportResult(doc=doc, outputs=outputs, gate_failures=gate_failures(summaries),
                        warnings=run.warnings)


def _write_per_vertex(writer, m, g0, k_poses, n, d):
    """One pose group's per-vertex data into the per-vertex .npz: members (K, n, ...), or (n, ...) for one pose."""
    for key, v in m.items():
        if g0 == 0:
            writer.create(key, ((k_poses,) if k_poses > 1 else ()) + v.shape[1:], v.dtype)
        writer.write_rows(key, g0, v if k_poses > 1 else v[0])
