"""OFF (OFF, COFF, NOFF, CNOFF): reader and writer."""

import re

import numpy as np

from ..errors import MeshIOError
from ._common import (
    AttrNote,
    Corrupt,
    Mesh,
    checked_colors,
    checked_uint8,
    corner_indices,
    drop_notes,
    faces_from_polygons,
    float_format,
    positions,
)
from .atomic import atomic_write


def read_off(path, data, merge):
    text = data.decode("utf-8", errors="replace")
    lines = []
    for line in text.splitlines():
        line = line.split("#", 1)[0].strip()
        if line:
            lines.append(line.split())
    if not lines:
        raise MeshIOError(f"{path}: file is empty")
    m = re.fullmatch(r"(ST)?(C)?(N)?(4)?(n)?OFF", lines[0][0])
    if m is None:
        raise Corrupt(f"first keyword is {lines[0][0]!r}, not OFF")
    if m.group(1) or m.group(4) or m.group(5):
        raise Corrupt(f"{lines[0][0]} variant is not supported (only OFF, COFF, NOFF, CNOFF)")
    has_c, has_n = bool(m.group(2)), bool(m.group(3))
    rest = lines[0][1:]
    if rest and rest[0].upper() == "BINARY":
        raise Corrupt("binary OFF is not supported")
    body = lines[1:]
    if not rest:
        if not body:
            raise Corrupt("missing the vertex/face count line")
        rest, body = body[0], body[1:]
    try:
        nv, nf = int(rest[0]), int(rest[1])
    except (ValueError, IndexError):
        raise Corrupt("bad vertex/face count line") from None
    if nv == 0:
        raise MeshIOError(f"{path}: contains no vertices")
    if len(body) < nv + nf:
        raise Corrupt(f"expects {nv} vertices and {nf} faces but has {len(body)} data lines")
    vrows = body[:nv]
    try:
        vertices = np.array([r[:3] for r in vrows], dtype=np.float64)
    except ValueError:
        raise Corrupt("a vertex line holds something that is not a number, or fewer than 3") from None
    colors = None
    if has_c:
        start = 6 if has_n else 3
        crow = [r[start:] for r in vrows]
        if all(len(c) in (3, 4) for c in crow) and len({len(c) for c in crow}) == 1:
            is_float = any(("." in t or "e" in t.lower()) for c in crow[:50] for t in c)
            try:
                colors = np.array(crow, dtype=np.float64)
            except ValueError:
                raise Corrupt("a vertex colour holds something that is not a number") from None
            # integer colours are 0..255, float ones 0..1 (or 0..255 when one exceeds 1): checked, never cast blind
            colors = checked_colors(path, colors) if is_float else checked_uint8(path, colors)
        else:
            colors = None
    polys = []
    for j, r in enumerate(body[nv: nv + nf]):
        try:
            k = int(r[0])
        except ValueError:
            raise Corrupt(f"face {j} does not start with its vertex count ({r[0][:20]!r})") from None
        if k < 3:
            raise Corrupt(f"face {j} has {k} vertices; a face needs at least 3")
        if len(r) < 1 + k:
            raise Corrupt(f"face {j} declares {k} vertices but lists {len(r) - 1}")
        polys.append(r[1: 1 + k])
    sizes = np.fromiter((len(q) for q in polys), dtype=np.int64, count=len(polys))
    corners = [tok for q in polys for tok in q]
    flat = []
    for at, tok in enumerate(corners):
        try:
            flat.append(int(tok))
        except ValueError:
            j = int(np.searchsorted(np.cumsum(sizes), at, side="right"))
            raise Corrupt(f"face {j} has a non-integer vertex index {tok[:20]}") from None
    flat = corner_indices(flat, sizes, nv)  # Python ints of any size: checked before any cast
    ends = np.cumsum(sizes)
    faces, polygons = faces_from_polygons([flat[e - k:e] for k, e in zip(sizes.tolist(), ends.tolist(), strict=True)])
    mesh = Mesh(vertices, faces, colors=colors, polygons=polygons)
    if has_c and colors is None:
        mesh.warnings.append(AttrNote(f"{path}: vertex colours dropped (unsupported COFF colour form)"))
    return mesh


def write_off(path, d, float32, normals, notes):
    f = float_format(float32)
    drop_notes(notes, path, "OFF", uv=d.uv, quality=d.quality)
    if normals:
        notes.append(f"{path}: OFF normals are not written")
    with atomic_write(path, "w") as fh:
        pos = positions(d, float32)
        if d.colors is not None:
            c = d.colors if d.colors.shape[1] == 4 else np.column_stack((d.colors, np.full(len(pos), 255, np.uint8)))
            fh.write(f"COFF\n{len(pos)} {d.n_faces} 0\n")
            np.savetxt(fh, np.column_stack((pos.astype(np.float64), c)), fmt=f"{f} {f} {f} %d %d %d %d")
        else:
            fh.write(f"OFF\n{len(pos)} {d.n_faces} 0\n")
            np.savetxt(fh, pos, fmt=f"{f} {f} {f}")
        if d.polygons is None:
            if len(d.faces):
                np.savetxt(fh, d.faces, fmt="3 %d %d %d")
        else:
            for q in d.polygons:
                fh.write(f"{len(q)} " + " ".join(str(i) for i in q) + "\n")
