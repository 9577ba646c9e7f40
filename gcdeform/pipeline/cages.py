"""Cage files: ``check`` (validation and enclosure), ``cage`` (generation) and ``cage --repair``."""

from __future__ import annotations

import os
from dataclasses import dataclass, field

import numpy as np

from .._typing import PathLike
from ..errors import CageError, MeshIOError, OptionError
from ._inputs import check_kernels, load_cage, load_mesh, mesh_points, run_checks
from ._outputs import check_output
from ._run import Events, Run, notice_scoped, outputs_together


@dataclass
class CheckResult:
    """The findings of :func:`check_files`.

    Attributes
    ----------
    doc : dict
        The JSON document ``gcdeform.check/1``.
    findings : list of gcdeform.analysis.check.Finding
        Each with a level (``error``, ``warning``, ``info``), a code, a message and a count.
    """

    doc: dict
    findings: list

    @property
    def ok(self) -> bool:
        """Whether no finding is an error: the cage can be bound (and encloses the mesh, if given)."""
        return self.doc["ok"]

    def as_dict(self) -> dict:
        """The command's JSON document, ``gcdeform.check/1``."""
        return self.doc


@notice_scoped
def check_files(cage: PathLike, *, mesh: PathLike | None = None, quads: str | None = None,
                events: Events | None = None) -> CheckResult:
    """Validate a cage file and, with a mesh file, how it encloses the mesh's vertices.

    A cage that is not usable is a finding, not an exception; an unreadable file raises.

    Parameters
    ----------
    cage : path
        The cage file.
    mesh : path, optional
        A mesh (or point set) file the cage should enclose.
    quads : {"bilinear", "split4", "fan"}, optional
        Faces of more than three corners are checked as this scheme takes them (as in
        :func:`bind_file`; ``faces`` in the document counts the triangles).
    events : Events, optional
        Where warnings and progress go.

    Returns
    -------
    CheckResult
        ``doc`` has ``cage``, ``dim``, ``vertices``, ``faces``; with a mesh ``mesh``,
        ``mesh_vertices``, ``inside_fraction``, ``outside``, ``on_surface``,
        ``max_outside_distance``, ``min_clearance`` (null when no vertex is strictly inside);
        ``findings`` and ``ok``.

    Examples
    --------
    >>> import gcdeform
    >>> from gcdeform.data import example
    >>> r = gcdeform.check_files(example("arm_cage.obj"), mesh=example("arm.obj"))
    >>> r.ok, r.doc["inside_fraction"]
    (True, 1.0)
    """
    from ..analysis.check import check_enclosure

    run = Run(events)
    cage = os.fspath(cage)
    rest = load_cage(cage, run, quads)
    cv, cf = rest.surface() if rest.vertices.shape[1] == 3 else (rest.vertices, rest.faces)  # as bind sees it
    dim = int(cv.shape[1])
    run.kernels(*check_kernels(dim), *((f"distance._distance_{dim}d",) if mesh else ()))
    findings = run_checks(rest, run)
    doc = dict(schema="gcdeform.check/1", cage=cage, dim=dim, vertices=int(len(rest.vertices)), faces=int(len(cf)))
    if rest.split is not None:
        doc.update(polygons=len(rest.split.polygons), split=rest.split.rule)
    if mesh and not any(x.level == "error" for x in findings):
        mesh = os.fspath(mesh)
        m = load_mesh(mesh, True, run)  # positions only: UV seams are no concern here
        summary, more = check_enclosure(cv, cf, mesh_points(m.vertices, cv, mesh))
        doc.update(mesh=mesh, mesh_vertices=int(len(m.vertices)), **summary)
        findings += more
    doc["findings"] = [x.as_dict() for x in findings]
    doc["ok"] = not any(x.level == "error" for x in findings)
    return CheckResult(doc=doc, findings=findings)


@dataclass
class CageResult:
    """What :func:`cage_file` wrote; ``as_dict()`` is the command's JSON, ``gcdeform.cage/1``.

    Attributes
    ----------
    output : str
        The cage file written.
    mesh : str
        The mesh it encloses.
    mesh_vertices, mesh_faces : int
        The mesh's size.
    stats : dict
        The cage's faces, vertices, genus, clearances, fit, volume ratio and seconds
        (:func:`gcdeform.cagegen.generate_cage`).
    warnings : list of str
        The warnings the call gave, each once.
    """

    output: str
    mesh: str
    mesh_vertices: int
    mesh_faces: int
    stats: dict
    warnings: list[str] = field(default_factory=list)

    def as_dict(self) -> dict:
        """The command's JSON document, ``gcdeform.cage/1``."""
        return dict(schema="gcdeform.cage/1", output=self.output, mesh=self.mesh, mesh_vertices=self.mesh_vertices,
                    mesh_faces=self.mesh_faces, **self.stats, warnings=list(self.warnings))


@outputs_together
def cage_file(mesh: PathLike, output: PathLike, *, faces: int = 500, offset: float | None = None,
              quad_dominant: bool = False, force: bool = True, events: Events | None = None) -> CageResult:
    """Generate a cage for a mesh (or point set) file and write it.

    The cage is closed, manifold, outward, free of self-intersections, and holds
    every mesh vertex strictly inside with a clearance of at least half the
    offset: :func:`check_files` accepts it. The write is atomic.

    Parameters
    ----------
    mesh : path
        The mesh or point set to enclose.
    output : path
        The cage file to write (OBJ, PLY, OFF; STL and glTF for triangle cages).
    faces : int
        At most this many faces (at least 20).
    offset : float, optional
        The offset surface's distance, a fraction of the mesh's bounding-box diagonal (default
        0.02, then 0.025, 0.015, 0.03 in turn; see :func:`gcdeform.cagegen.generate_cage`).
    quad_dominant : bool
        Pair triangles into quads where nearly coplanar, checked as :func:`bind_file` splits them
        (``split4``); write it to a format that keeps polygons (OBJ, PLY, OFF).
    force : bool
        Replace an existing output (else refuse).
    events : Events, optional
        Where warnings and progress go.

    Returns
    -------
    CageResult

    Examples
    --------
    >>> import gcdeform, os, tempfile
    >>> from gcdeform.data import example
    >>> out = os.path.join(tempfile.mkdtemp(), "cage.obj")
    >>> r = gcdeform.cage_file(example("arm.obj"), out, faces=120)
    >>> r.stats["faces"] <= 120, gcdeform.check_files(out, mesh=example("arm.obj")).ok
    (True, True)
    """
    from ..cagegen import generate_cage
    from ..io import write_mesh

    run = Run(events)
    mesh, output = os.fspath(mesh), os.fspath(output)
    if isinstance(faces, bool) or not isinstance(faces, (int, np.integer)):
        raise OptionError(f"the face count must be an integer, got {faces!r}", reason="faces")
    check_output(output, [mesh], force)
    from ..io import read_mesh

    m = read_mesh(mesh, merge=True)  # positions only: what a loader says of UVs is no concern here
    run.warn([w for w in m.warnings if "UVs dropped" not in w])
    if m.vertices.shape[1] != 3:
        raise MeshIOError(f"{mesh}: a cage is generated around 3D vertices, got {m.vertices.shape[1]} columns")
    mf = m.faces if len(m.faces) else None
    run.kernels("distance._distance_3d", "winding", "intersect", "green3d._kernel")
    bar = {}

    def update(done, total):  # stages: shown however small the mesh (each takes a second or more)
        if "update" not in bar:
            bar["update"], bar["close"] = run.progress(total, "cage", "stage")
        bar["update"](done)

    try:
        c = generate_cage(m.vertices, mf, max_faces=int(faces), offset=offset, quad_dominant=bool(quad_dominant),
                          progress=update)
    except CageError as e:
        raise e.about(mesh) from None
    finally:
        bar.get("close", lambda: None)()
    run.warn(write_mesh(output, c.vertices, faces=c.polygons if c.polygons is not None else c.faces))
    return CageResult(output=output, mesh=mesh, mesh_vertices=int(len(m.vertices)),
                      mesh_faces=int(len(m.faces)), stats=c.stats, warnings=run.warnings)


@dataclass
class RepairResult:
    """What :func:`repair_file` wrote; ``as_dict()`` is the command's JSON, ``gcdeform.repair/1``.

    Attributes
    ----------
    output, cage : str
        The repaired cage written, and the input.
    vertices, faces : int
        The repaired cage's size.
    changes : list of gcdeform.cagerepair.Change
        What was changed, each naming the faces it touched.
    kept : list of int
        The input vertex each output vertex is: a pose of the input cage becomes ``pose[kept]``.
    warnings : list of str
        The warnings the call gave, each once.
    """

    output: str
    cage: str
    vertices: int
    faces: int
    changes: list
    kept: list[int]
    warnings: list[str] = field(default_factory=list)

    def as_dict(self) -> dict:
        """The command's JSON document, ``gcdeform.repair/1``."""
        return dict(schema="gcdeform.repair/1", cage=self.cage, output=self.output, vertices=self.vertices,
                    faces=self.faces, changes=[c.as_dict() for c in self.changes], kept=self.kept)


@outputs_together
def repair_file(cage: PathLike, output: PathLike, *, force: bool = True, events: Events | None = None) -> RepairResult:
    """Repair a cage file (:func:`gcdeform.cagerepair.repair_cage`) and write the result.

    Removes OBJ line elements, faces that use a vertex twice, duplicate faces
    and unreferenced vertices; closes holes of at most
    :data:`~gcdeform.cagerepair.MAX_HOLE_EDGES` edges; orients every face
    consistently and outward. Vertices keep their order; faces keep theirs,
    the hole patches come last. What cannot be fixed without changing the
    shape raises :class:`~gcdeform.errors.CageError` with the reason, and
    nothing is written.

    Parameters
    ----------
    cage : path
        The cage file to repair.
    output : path
        The repaired cage (OBJ, PLY, OFF; glTF for triangles only).
    force : bool
        Replace an existing output (else refuse).
    events : Events, optional
        Where warnings go.

    Returns
    -------
    RepairResult

    Examples
    --------
    >>> import gcdeform, os, tempfile
    >>> from gcdeform.io import write_mesh
    >>> d = tempfile.mkdtemp()
    >>> v, f = gcdeform.unit_cube()
    >>> notes = write_mesh(os.path.join(d, "inside_out.obj"), v, f[:, ::-1])
    >>> r = gcdeform.repair_file(os.path.join(d, "inside_out.obj"), os.path.join(d, "fixed.obj"))
    >>> [c.kind for c in r.changes], gcdeform.check_files(r.output).ok
    (['orientation'], True)
    """
    from ..cagerepair import Change, repair_cage
    from ..io import read_mesh, write_mesh

    run = Run(events)
    cage, output = os.fspath(cage), os.fspath(output)
    check_output(output, [cage], force)
    if output.lower().endswith(".stl"):
        raise OptionError(f"{output}: STL stores no shared vertices (they would be merged and renumbered); "
                          "write the repaired cage as .obj, .ply or .off", reason="repair_format")
    m = read_mesh(cage, merge=True)
    run.warn([w for w in m.warnings if "UVs dropped" not in w])
    if m.is_point_set:
        raise MeshIOError(f"{cage}: has no faces; a cage needs faces")
    if m.vertices.shape[1] != 3:
        raise MeshIOError(f"{cage}: a cage needs 3-D vertices, got {m.vertices.shape[1]} columns")
    polygons = m.polygons if m.polygons is not None else list(m.faces)
    try:
        r = repair_cage(m.vertices, polygons)
    except CageError as e:
        raise CageError(f"{cage}: cannot repair: {e}", reason=e.reason) from None
    lines = [ln for ln in (m.obj_lines[0] if m.obj_lines is not None else []) if ln.split()[:1] in (["l"], ["p"])]
    changes = list(r.changes)
    if lines:
        changes.insert(0, Change("lines", f"removed {len(lines)} line/point element(s) (OBJ l, p)"))
    if output.lower().endswith((".glb", ".gltf")) and any(len(p) > 3 for p in r.polygons):
        raise OptionError(f"{output}: glTF holds triangles only; write a cage with quads as .obj, .ply or .off",
                          reason="repair_format")
    run.warn(write_mesh(output, r.vertices, faces=r.polygons))
    return RepairResult(output=output, cage=cage, vertices=int(len(r.vertices)), faces=len(r.polygons),
                        changes=changes, kept=[int(x) for x in r.kept], warnings=run.warnings)
