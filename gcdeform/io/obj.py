"""Wavefront OBJ: gcdeform's own reader and writer."""

import re

import numpy as np

from ..errors import MeshIOError
from ._common import (
    AttrNote,
    Corners,
    Corrupt,
    Mesh,
    corner_indices,
    corner_uvs,
    drop_notes,
    float_format,
    positions,
    triangulate,
    vertex_normals,
)
from .atomic import atomic_write


def _obj_relative(i, count, lineno, what):
    if i >= 0:
        return i
    if count + 1 + i < 1:
        raise Corrupt(f"line {lineno}: relative {what} index {i} points before the first one")
    return count + 1 + i


def read_obj(path, data, merge):
    """An OBJ's positions and faces, with its per-corner texture and normal indices (:class:`Corners`).

    Positions are the ``v`` lines, never split at UV seams or hard edges: the
    ``vt`` lines (verbatim) and each corner's ``vt`` and ``vn`` index are kept
    as the file gives them. ``Mesh.uv`` is also set, per position, where the
    file has no seams (for formats that store one UV per vertex). ``merge``
    is accepted and changes nothing here.
    """
    text = data.decode("utf-8", errors="replace")
    if "\\\n" in text or "\\\r\n" in text:
        text = re.sub(r"\\\r?\n", " ", text)
    pos, vts, vt_lines, vns = [], [], [], []
    corner_v, corner_t, corner_n, sizes = [], [], [], []  # flat 1-based indices as written, corners per face
    textured, normaled, face_lines = [], [], []  # per face: gives texture / normal indices; its line
    kept, kept_before, dropped = [], [], 0  # statements written back verbatim, the face each precedes
    for lineno, line in enumerate(text.splitlines(), 1):
        parts = line.split()
        if not parts:
            continue
        key = parts[0]
        if key == "v":
            if len(parts) < 4:
                raise Corrupt(f"line {lineno}: a 'v' line needs 3 coordinates")
            pos.append(parts)
        elif key == "vt":
            if len(parts) < 2:
                raise Corrupt(f"line {lineno}: a 'vt' line needs a coordinate")
            vts.append((parts[1], parts[2] if len(parts) > 2 else "0"))
            vt_lines.append(line)
        elif key == "vn":
            if len(parts) < 4:
                raise Corrupt(f"line {lineno}: a 'vn' line needs 3 coordinates")
            vns.append(parts[1:4])
        elif key == "f":
            k = len(parts) - 1
            if k < 3:
                raise Corrupt(f"line {lineno}: a face needs at least 3 vertices")
            try:
                split = [t.split("/") for t in parts[1:]]
                fv = [int(a[0]) for a in split]
                ft = [int(a[1]) for a in split if len(a) > 1 and a[1]]
                fn = [int(a[2]) for a in split if len(a) > 2 and a[2]]
            except ValueError:
                raise Corrupt(f"line {lineno}: bad face {line.strip()!r}") from None
            for got, what in ((ft, "texture"), (fn, "normal")):
                if got and len(got) != k:
                    raise Corrupt(f"line {lineno}: face gives {what} indices for some corners only")
            if "-" in line:  # relative indices count back from the last 'v'/'vt'/'vn' line so far
                fv = [_obj_relative(i, len(pos), lineno, "vertex") for i in fv]
                ft = [_obj_relative(i, len(vts), lineno, "texture") for i in ft]
                fn = [_obj_relative(i, len(vns), lineno, "normal") for i in fn]
            corner_v.extend(fv)
            corner_t.extend(ft)
            corner_n.extend(fn)
            sizes.append(k)
            face_lines.append(lineno)
            textured.append(bool(ft))
            normaled.append(bool(fn))
        elif key in _KEPT:
            if key in ("l", "p") and "-" in line:  # relative indices count from where the line was
                dropped += 1
                continue
            kept.append(line)
            kept_before.append(len(sizes))
        # vp, comments, free-form geometry, ...: not needed here
    warnings = []
    if not pos:
        raise MeshIOError(f"{path}: contains no vertices ('v' lines)")
    n = len(pos)
    widths = {len(r) for r in pos}
    try:
        if len(widths) == 1:
            arr = np.array([r[1:] for r in pos], dtype=np.float64)
        else:
            arr = np.array([r[1:4] for r in pos], dtype=np.float64)
    except ValueError:
        raise Corrupt("a 'v' line holds something that is not a number") from None
    vertices = arr[:, :3]
    colors = None
    if len(widths) == 1 and arr.shape[1] in (6, 7):
        colors = arr[:, 3:]
    elif max(widths) >= 7:
        warnings.append(AttrNote(f"{path}: vertex colours dropped (only some 'v' lines have them)"))
    sizes = np.array(sizes, dtype=np.int64)
    at = (lambda j: f"line {face_lines[j]}: the face")  # noqa: E731  (names an offending face by its line)
    cv = corner_indices(corner_v, sizes, n, at, "vertex", base=1)
    if np.all(sizes == 3):  # also a point set: no faces
        faces, polygons = cv.reshape(-1, 3), None
    else:
        polygons = [tuple(q.tolist()) for q in np.split(cv, np.cumsum(sizes)[:-1])]
        faces = triangulate(polygons)
    corners, uv = Corners(), None
    vt = _corner_table(path, vts, 2, textured, "UVs", "vt", "texture", warnings)
    if vt is not None:
        ct = corner_indices(corner_t, sizes, len(vt), at, "texture coordinate", base=1)
        corners.vt_text, corners.corner_vt = "".join(t + "\n" for t in vt_lines), ct
        uv = corner_uvs(path, n, cv, vt[ct], True, [])  # None at seams: the corners keep them
    vn = _corner_table(path, vns, 3, normaled, "normals", "vn", "normal", warnings)
    if vn is not None:
        corners.vn, corners.corner_vn = vn, corner_indices(corner_n, sizes, len(vn), at, "normal", base=1)
    if dropped:
        warnings.append(AttrNote(f"{path}: {dropped} 'l'/'p' line(s) with relative indices dropped"))
    obj_lines = (kept, np.array(kept_before, dtype=np.int64)) if kept else None
    return Mesh(vertices, faces, uv=uv, colors=colors, polygons=polygons, corners=corners or None,
                obj_lines=obj_lines, warnings=warnings)


#: statements kept verbatim, in place among the faces: grouping, materials, smoothing, lines and points
_KEPT = frozenset(("o", "g", "s", "usemtl", "mtllib", "l", "p"))


def _corner_table(path, rows, width, given, what, key, index_name, warnings):
    """An OBJ's ``vt`` or ``vn`` lines as a float table when every face gives their indices; None (noted)
    when only some faces do or the lines hold NaN or inf; None when no face does."""
    if not any(given):
        return None
    if not all(given):
        warnings.append(AttrNote(f"{path}: {what} dropped (only some faces give {index_name} indices)"))
        return None
    try:
        table = np.array(rows, dtype=np.float64).reshape(-1, width)
    except ValueError:
        raise Corrupt(f"a '{key}' line holds something that is not a number") from None
    if not np.all(np.isfinite(table)):
        warnings.append(AttrNote(f"{path}: {what} dropped (NaN or inf in '{key}' lines)"))
        return None
    return table


def write_obj(path, d, float32, normals, notes):
    """Write an OBJ: positions, then the corners' ``vt`` lines (verbatim) and ``vn`` lines, then faces
    whose corners carry ``v[/vt][/vn]`` indices.

    Normals, first found: ``d.corners.vn`` with its corner indices (as given,
    e.g. transformed by the deformation), ``d.normals`` per vertex, or with
    ``normals`` area-weighted ones recomputed from the positions.
    """
    f = float_format(float32)
    c = d.corners
    with atomic_write(path, "w") as fh:
        fh.write(f"# written by gcdeform\n# {len(d.vertices)} vertices, {d.n_faces} faces\n")
        vcols = positions(d, float32)
        vfmt = f"v {f} {f} {f}"
        if d.colors is not None:
            if d.colors.shape[1] == 4:
                notes.append(f"{path}: OBJ stores RGB vertex colours only; alpha dropped")
            vcols = np.column_stack((vcols.astype(np.float64), d.colors[:, :3] / 255.0))
            vfmt += " %.6g %.6g %.6g"
        np.savetxt(fh, vcols, fmt=vfmt)
        drop_notes(notes, path, "OBJ", quality=d.quality)
        vt_of, vn_of = None, None  # per corner: the vt / vn index (0-based) of each face corner, or None
        if c is not None and c.corner_vt is not None and d.n_faces:
            fh.write(c.vt_text)
            vt_of = c.corner_vt
        elif d.uv is not None:
            np.savetxt(fh, d.uv.astype(np.float32) if float32 else d.uv, fmt=f"vt {f} {f}")
            vt_of = "vertex"
        vn = None
        if d.n_faces and c is not None and c.corner_vn is not None:
            vn, vn_of = c.vn, c.corner_vn
        elif d.n_faces and d.normals is not None:
            vn, vn_of = d.normals, "vertex"
        elif d.n_faces and normals:
            vn, vn_of = vertex_normals(d.vertices, d.triangles()), "vertex"
        if vn is not None:
            np.savetxt(fh, vn, fmt=f"vn {f} {f} {f}")
        if d.n_faces == 0:  # a point set: its statements (p lines, groups) after the positions
            if d.obj_lines is not None:
                fh.writelines(ln + "\n" for ln in d.obj_lines[0])
            return
        flat = np.concatenate([np.asarray(q, np.int64) for q in d.polygons]) if d.polygons is not None \
            else d.faces.reshape(-1)
        cols = [flat] + [flat if isinstance(of, str) else of for of in (vt_of, vn_of) if of is not None]
        corner = {(False, False): "%d", (True, False): "%d/%d", (False, True): "%d//%d",
                  (True, True): "%d/%d/%d"}[vt_of is not None, vn_of is not None]
        table = np.column_stack(cols) + 1
        lines, before = d.obj_lines if d.obj_lines is not None else ([], np.zeros(0, np.int64))
        at = {}  # face index -> the statements written just before it
        for ln, i in zip(lines, before, strict=True):
            at.setdefault(min(int(i), d.n_faces), []).append(ln + "\n")
        cuts = np.unique(np.concatenate((before, [0, d.n_faces])).clip(0, d.n_faces))
        sizes = np.array([len(q) for q in d.polygons]) if d.polygons is not None else np.full(d.n_faces, 3)
        starts = np.concatenate(([0], np.cumsum(sizes)))
        for a, b in zip(cuts[:-1], cuts[1:], strict=True):  # faces a..b-1, after the statements before face a
            fh.writelines(at.get(int(a), ()))
            if d.polygons is None:
                np.savetxt(fh, table[3 * a:3 * b].reshape(b - a, -1), fmt="f " + " ".join([corner] * 3))
            else:
                for q in range(a, b):
                    fh.write("f " + " ".join(corner % tuple(r) for r in table[starts[q]:starts[q + 1]]) + "\n")
        fh.writelines(at.get(d.n_faces, ()))
