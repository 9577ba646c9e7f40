"""``info``: what a bind file holds, or how ``bind`` would take a cage file's faces."""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from .._typing import PathLike
from ..errors import BindFileError, MeshIOError, OptionError
from ._inputs import load_cage
from ._run import Events, Run, notice_scoped


@dataclass
class InfoResult:
    """What a bind file (or a cage file) holds (:func:`info_file`).

    Attributes
    ----------
    doc : dict
        The JSON document ``gcdeform.info/1``.
    """

    doc: dict

    def as_dict(self) -> dict:
        """The command's JSON document, ``gcdeform.info/1``."""
        return self.doc

def _face_table(faces, split):
    """Each cage triangle (as bind numbers them) with its corners and the cage file's face it comes from;
    then a bilinear cage's quads, numbered after the triangles."""
    owner = split.face_polygon if split is not None else np.arange(len(faces))
    polys = split.polygons if split is not None else list(faces)
    cells = list(faces) + (list(split.quads) if split is not None and split.quads is not None else [])
    owner = np.concatenate([owner, split.quad_polygon]) if len(cells) > len(faces) else owner
    return [dict(face=j, corners=[int(x) for x in f], polygon=int(owner[j]),
                 polygon_corners=[int(x) for x in polys[owner[j]]]) for j, f in enumerate(cells)]


@notice_scoped
def info_file(path: PathLike, *, faces: bool = False, quads: str | None = None,
              events: Events | None = None) -> InfoResult:
    """What a bind file holds: sizes, dtype, sources, hashes, version; or how a cage file's faces bind.

    ``split`` says how the cage's faces of more than three corners became its
    ``cage_faces`` triangles (``split4``, ``fan``, ``bilinear``, or ``none`` for a
    triangle cage). For a cage file with polygons and no ``quads``, ``split`` is
    split4's (the numbering exit faces take) and ``bind_split`` says how a bind
    without exit faces takes its faces (``bilinear`` for triangles and quads). A
    cage file's document has ``kind`` ``"cage"`` and only the cage's members.

    Parameters
    ----------
    path : path
        A bind file (``.npz``, ``.zarr``) or a cage file.
    faces : bool
        Add ``faces``: each triangle's index (what exit faces take), its corners (indices from
        ``cage_vertices`` up are polygon centres) and the cage file's face it comes from.
    quads : {"bilinear", "split4", "fan"}, optional
        For a cage file: the scheme to list the faces of (a bind file's is fixed).
    events : Events, optional
        Where warnings go.

    Returns
    -------
    InfoResult

    Examples
    --------
    >>> import gcdeform
    >>> from gcdeform.data import example
    >>> d = gcdeform.info_file(example("arm_cage.obj")).doc
    >>> d["kind"], d["cage_vertices"], d["cage_faces"]
    ('cage', 58, 112)
    """
    from .. import bindfile

    path = os.fspath(path)
    if not (bindfile.is_store(path) or path.lower().endswith(".npz")):
        try:
            rest = load_cage(path, Run(events), quads or "split4")  # the numbers --exit-faces takes by default
        except MeshIOError as e:
            raise BindFileError(f"{path}: not a gcdeform bind file (.npz, .zarr) or a cage file "
                                f"({str(e).removeprefix(path + ': ')})") from None
        split = rest.split
        doc = dict(schema="gcdeform.info/1", file=path, kind="cage", dim=int(rest.vertices.shape[1]),
                   cage_vertices=int(len(rest.vertices)), cage_faces=int(len(rest.faces)),
                   split=split.rule if split is not None else "none",
                   cage_polygons=len(split.polygons) if split is not None else int(len(rest.faces)))
        if quads is None and split is not None:
            # the faces listed are split4's, the numbers --exit-faces takes; a plain bind may split otherwise
            from ..polygons import default_split

            doc["bind_split"] = default_split(split.polygons)
        if faces:
            doc["faces"] = _face_table(rest.faces, split)
        return InfoResult(doc)
    if quads is not None:
        raise OptionError(f"{path}: a bind file's split is fixed at bind time (it is {quads!r} only if bound so); "
                          "quads applies to a cage file", reason="quads")
    b = bindfile.load(path, lazy=True)
    doc = dict(
        schema="gcdeform.info/1", file=path, format_version=b.format_version, kind=b.kind,
        dim=b.dim, points=int(b.phi.shape[0]), mesh_faces=int(len(b.mesh_faces)),
        cage_vertices=int(b.cage_vertices.shape[0]), cage_faces=int(b.cage_faces.shape[0]),
        split=b.split.rule if b.split is not None else "none",
        cage_polygons=len(b.split.polygons) if b.split is not None else int(b.cage_faces.shape[0]),
        exterior=int(b.extra.get("exterior", np.zeros(0, bool)).sum()),
        on_surface=int(b.extra.get("on_surface", np.zeros(0, bool)).sum()),
        dtype=str(b.phi.dtype), uv=_uv_kind(b.extra),
        normals="per corner" if "mesh_corner_vn" in b.extra else "none",
        mesh_source=b.mesh_source, cage_source=b.cage_source,
        mesh_sha256=b.mesh_sha256, cage_sha256=b.cage_sha256, written_by=b.version,
        size_bytes=bindfile.size_bytes(path))
    if faces:
        doc["faces"] = _face_table(b.cage_faces, b.split)
    return InfoResult(doc)


def _uv_kind(extra):
    """How a bind carries UVs: per face corner (OBJ vt indices), per vertex, or none."""
    return "per corner" if "mesh_corner_vt" in extra else ("per vertex" if "mesh_uv" in extra else "none")
