"""Wavefront OBJ: gcdeform's own reader and writer."""

import re

import numpy as np

from ..errors import MeshIOError
from ._common import (
    AttrNote,
    Corrupt,
    Mesh,
    corner_uvs,
    drop_notes,
    float_format,
    positions,
    text_polys,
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
    text = data.decode("utf-8", errors="replace")
    if "\\\n" in text or "\\\r\n" in text:
        text = re.sub(r"\\\r?\n", " ", text)
    pos, vts = [], []
    corner_v, corner_t, sizes = [], [], []  # flat 1-based indices as written, corners per face
    textured = []  # per face: gives texture indices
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
        elif key == "f":
            k = len(parts) - 1
            if k < 3:
                raise Corrupt(f"line {lineno}: a face needs at least 3 vertices")
            try:
                if "/" not in line:
                    fv, ft = [int(t) for t in parts[1:]], None
                else:
                    split = [t.split("/") for t in parts[1:]]
                    fv = [int(a[0]) for a in split]
                    ft = [int(a[1]) for a in split if len(a) > 1 and a[1]]
                    if not ft:
                        ft = None
                    elif len(ft) != k:
                        raise Corrupt(f"line {lineno}: face gives texture indices for some corners only")
            except ValueError:
                raise Corrupt(f"line {lineno}: bad face {line.strip()!r}") from None
            if "-" in line:  # relative indices count back from the last 'v'/'vt' line so far
                fv = [_obj_relative(i, len(pos), lineno, "vertex") for i in fv]
                if ft is not None:
                    ft = [_obj_relative(i, len(vts), lineno, "texture") for i in ft]
            corner_v.extend(fv)
            sizes.append(k)
            textured.append(ft is not None)
            if ft is not None:
                corner_t.extend(ft)
        # vn, vp, l, p, o, g, s, usemtl, mtllib, ...: not needed here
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
    cv = np.array(corner_v, dtype=np.int64) - 1
    if cv.size and (cv.min() < 0 or cv.max() >= n):
        bad = int(cv.min() + 1 if cv.min() < 0 else cv.max() + 1)
        raise Corrupt(f"a face refers to vertex {bad}, but the file has {n} 'v' lines")
    sizes = np.array(sizes, dtype=np.int64)
    if np.all(sizes == 3):  # also a point set: no faces
        faces, polygons = cv.reshape(-1, 3), None
    else:
        polygons = [tuple(q.tolist()) for q in np.split(cv, np.cumsum(sizes)[:-1])]
        faces = triangulate(polygons)
    uv = None
    has_t = any(textured)
    if has_t and not all(textured):
        warnings.append(AttrNote(f"{path}: UVs dropped (only some faces give texture indices)"))
    elif has_t:
        try:
            vt = np.array(vts, dtype=np.float64).reshape(-1, 2)
        except ValueError:
            raise Corrupt("a 'vt' line holds something that is not a number") from None
        ct = np.array(corner_t, dtype=np.int64) - 1
        if ct.min() < 0 or ct.max() >= len(vt):
            bad = int(ct.min() + 1 if ct.min() < 0 else ct.max() + 1)
            raise Corrupt(f"a face refers to texture coordinate {bad}, but the file has {len(vt)} 'vt' lines")
        uv = corner_uvs(path, n, cv, vt[ct], merge, warnings)
    return Mesh(vertices, faces, uv=uv, colors=colors, polygons=polygons, warnings=warnings)


def write_obj(path, d, float32, normals, notes):
    f = float_format(float32)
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
        if d.uv is not None:
            np.savetxt(fh, d.uv.astype(np.float32) if float32 else d.uv, fmt=f"vt {f} {f}")
        has_n = normals and d.n_faces > 0
        if has_n:
            np.savetxt(fh, vertex_normals(d.vertices, d.triangles()), fmt="vn %.9g %.9g %.9g")
        drop_notes(notes, path, "OBJ", quality=d.quality)
        if d.n_faces == 0:
            return
        if d.uv is not None and has_n:
            reps, corner = 3, "%d/%d/%d"
        elif d.uv is not None:
            reps, corner = 2, "%d/%d"
        elif has_n:
            reps, corner = 2, "%d//%d"
        else:
            reps, corner = 1, "%d"
        if d.polygons is None:
            np.savetxt(fh, np.repeat(d.faces + 1, reps, axis=1), fmt="f " + " ".join([corner] * 3))
        else:
            text_polys(fh, "f ", d.polygons, lambda i: corner % ((i + 1,) * reps))
