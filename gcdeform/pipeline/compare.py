"""``compare``: the distortion of several coordinate kinds and quad schemes on the same poses."""

from __future__ import annotations

import os
import time
from collections.abc import Sequence
from dataclasses import dataclass, field

from .._typing import PathLike
from ..analysis.gates import parse_gate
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
    read_poses,
    use_plain,
    with_z,
)
from ._outputs import check_outputs, early_folder_check, output_names, require_extension, stores_normals
from ._run import Events, Run, outputs_together
from .report import gate_failures, write_gate_junit


@dataclass
class CompareResult:
    """Distortion per pose and coordinate kind (:func:`compare_files`).

    Attributes
    ----------
    doc : dict
        The JSON document ``gcdeform.compare/1``: per pose, each kind's statistics.
    outputs : list of str
        The files written (deformed meshes, plot).
    warnings : list of str
        The warnings the call gave, each once.
    gate_failures : list of GateFailure
        The gates that failed, per pose and kind (the cage named ``"POSE (KIND)"``).
    """

    doc: dict
    outputs: list[str]
    warnings: list[str] = field(default_factory=list)
    gate_failures: list = field(default_factory=list)

    @property
    def ok(self) -> bool:
        """Whether every gate passed, for every kind."""
        return not self.gate_failures

    def as_dict(self) -> dict:
        """The command's JSON document, ``gcdeform.compare/1``."""
        return self.doc


@outputs_together
def compare_files(mesh: PathLike, cage: PathLike, poses: Sequence[PathLike], *,
                  kinds: str | Sequence[str] = ("green", "mvc"), plot: PathLike | None = None,
                  output: PathLike | None = None, exit_faces: Sequence[int] | str | None = None, merge: bool = False,
                  quads: str | Sequence[str] | None = None, frame_range: str | slice | None = None,
                  gates: Sequence[str] = (), junit: PathLike | None = None, force: bool = True,
                  events: Events | None = None) -> CompareResult:
    """Deform a mesh file by each pose with several coordinate kinds and compare their distortion.

    Every kind is checked against the cage's dimension before any work.

    Parameters
    ----------
    mesh, cage : path
        As in :func:`bind_file`.
    poses : sequence of paths
        Deformed cage files (as in :func:`apply_files`; ``frame_range`` as there).
    kinds : str or sequence of str
        Coordinate kinds, e.g. ``("green", "mvc")`` or ``"green,mvc"``.
    gates : sequence of str
        Gates evaluated for every pose and kind, as in :func:`report_files`.
    junit : path, optional
        Write them as JUnit XML, a testcase per (pose and kind, gate), as in :func:`report_files`.
    plot : path, optional
        Write the conformal distortion histograms of the kinds overlaid (``.png``).
    output : path, optional
        Write each deformed mesh: a pattern with ``{kind}`` (and ``{stem}``/``{index}``).
    exit_faces, merge : optional
        As in :func:`bind_file` (exit faces for Green coordinates).
    quads : str or sequence of str, optional
        How the cage's faces of more than three corners are taken (:data:`gcdeform.polygons.SPLITS`),
        or several, e.g. ``"bilinear,split4,fan"``: every kind with every one (mean value
        coordinates skip ``bilinear``), labelled ``kind-scheme``. Default: each kind as
        :func:`bind_file` takes it.
    force, events
        As in :func:`apply_files`.

    Returns
    -------
    CompareResult

    Examples
    --------
    >>> import gcdeform
    >>> from gcdeform.data import example
    >>> r = gcdeform.compare_files(example("arm.obj"), example("arm_cage.obj"), [example("arm_cage_pose1.obj")])
    >>> r.doc["kinds"], sorted(r.doc["poses"][0]["kinds"]["mvc"]["metrics"])[:2]
    (['green', 'mvc'], ['conformal', 'det'])
    """
    from ..analysis import plots
    from ..analysis import report as rp
    from ..coordinates import bind_kind, jacobians_kind
    from ..deformation import deform
    from ..io import atomic_write, write_mesh
    from ..metrics import distortion
    from ..polygons import check_split

    run, started = Run(events), time.perf_counter()
    gates = [parse_gate(g) for g in gates]  # a bad one before any work
    chosen = parse_kinds(kinds)
    schemes = [None] if quads is None else [check_split(q.strip()) for q in
                                            (quads.split(",") if isinstance(quads, str) else quads) if q.strip()]
    # no --quads: each kind as bind takes it by default (Green: bilinear quads, mean value: split4)
    mesh, cage, poses = os.fspath(mesh), os.fspath(cage), [os.fspath(p) for p in poses]
    if not poses:
        raise OptionError("no deformed cages given")
    if not schemes:
        raise OptionError("no quad scheme given", reason="quads")
    require_extension(plot, ".png", "the plot")
    require_extension(junit, ".xml", "the JUnit report")
    if output and "{kind}" not in os.fspath(output):
        raise OptionError(f"{output}: the output pattern needs {{kind}}")
    for name in (plot, output, junit):
        early_folder_check(name)
    if plot:  # before any work, not after it
        from ..analysis.plots import require_matplotlib

        require_matplotlib()
    kinds_for_dim(chosen, cage_dim(cage))  # before any work
    m = load_mesh(mesh, merge, run)
    default = {k: default_quads(None, k, exit_faces if k == "green" else None) for k in chosen}
    wanted = {default[k] for k in chosen} if schemes == [None] else set(schemes)
    rests = {q: checked_cage(cage, run, False, q) for q in sorted(wanted, key=str)}
    rest = next(iter(rests.values()))
    if rest.split is None:  # no faces of more than three corners: one scheme is all of them
        schemes = schemes[:1]
    if schemes == [None]:
        columns = [(kind, default[kind]) for kind in chosen]
    else:
        columns = [(kind, q) for q in schemes for kind in chosen if not (kind == "mvc" and q == "bilinear")]
    if not columns:
        raise OptionError("mean value coordinates do not take bilinear quads: add a split (quads='split4' or "
                          "'fan') or compare kind='green' alone", reason="quads")
    name_of = {c: c[0] if len(schemes) == 1 else f"{c[0]}-{c[1]}" for c in columns}
    cv = rest.vertices
    if exit_faces is not None and chosen == ["mvc"]:
        raise OptionError("exit faces apply to Green Coordinates only")
    pts = mesh_points(m.vertices, cv, mesh)
    run.kernels(*{kernel_module(k, cv.shape[1], g) for k in chosen for g in (False, True)},
                f"svd3._kernel{cv.shape[1]}")
    stack, stems, labels = read_poses(poses, rest, frame_range, warn=run.warn)
    names = {c: output_names(os.fspath(output).replace("{kind}", name_of[c]), stems, len(stack) > 1)
             for c in columns} if output else {}
    outputs = [n for c in columns for n in names.get(c, [])] + [os.fspath(x) for x in (plot, junit) if x]
    check_outputs(outputs, [mesh, cage, *poses], force)
    has_faces = len(m.faces) > 0
    weights = rp.vertex_areas(m.vertices, m.faces, relative=True) if has_faces else None
    results, on_surface = {}, None  # on_surface from the first Green bind: left out of every kind's statistics
    for c in sorted(columns, key=lambda c: c[0] != "green"):
        kind, r = c[0], rests[c[1]]
        update, close = run.progress(len(pts), name_of[c])
        try:
            phi, psi, where = bind_kind(kind, pts, cv, r.faces, exit_faces=exit_faces if kind == "green" else None,
                                        progress=update, split=r.split, plain=use_plain(len(pts), r.faces))
        except PointsOutsideCageError as e:
            raise e.about(mesh) from None
        finally:
            close()
        on_surface = where["on_surface"] if kind == "green" and on_surface is None else on_surface
        jac = jacobians_kind(kind, pts, cv, r.faces, stack, exit_face=where["exit_face"], on_surface=on_surface,
                             split=r.split)
        results[name_of[c]] = distortion(jac)
        if output:
            positions = with_z(deform(phi, psi, cv, r.faces, stack, split=r.split), m.vertices)
            for k, name in enumerate(names[c]):
                run.warn(write_mesh(name, positions[k], faces=m.faces if has_faces else None,
                                    normals=stores_normals(name)))
    shown = [name_of[c] for c in columns]
    summaries: list[dict] = []
    doc = dict(schema="gcdeform.compare/1", mesh=mesh, cage=cage, points=int(len(pts)),
               weighting="vertex-area" if has_faces else "uniform", kinds=shown, poses=summaries)
    for k, label in enumerate(labels):
        summaries.append(dict(cage=label, index=k, kinds={
            kind: rp.cage_summary(label, k, {x: results[kind][x][k] for x in rp.METRICS}, weights, gates=gates)
            for kind in shown}))
    if plot:
        with atomic_write(plot, "wb") as fh:
            plots.plot_comparison(fh, labels, {kind: list(results[kind]["conformal"]) for kind in shown}, weights)
    named = [{**s["kinds"][kind], "cage": f"{s['cage']} ({kind})"} for s in summaries for kind in shown]
    failures = gate_failures(named)
    if junit:
        write_gate_junit(junit, "compare", named, time.perf_counter() - started, [mesh, cage, *poses])
    return CompareResult(doc=doc, outputs=outputs, warnings=run.warnings, gate_failures=failures)
